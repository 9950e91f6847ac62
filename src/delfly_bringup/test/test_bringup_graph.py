"""Graph files: validation (every problem at once), substitutions, generated ROS arguments.

Packages come from a fake ament prefix made per test, so nothing here depends on which
executables the workspace has built.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml
from delfly_bringup.errors import ExecutableNotFoundError, PackageNotFoundError
from delfly_bringup.graph import substitute
from delfly_bringup.launcher import node_fqn

from delfly_bringup import (
    GraphError,
    apply_overrides,
    build_command,
    executable_path,
    find_graph,
    installed_graphs,
    load_graph,
    package_executables,
    parse_graph,
)

pytestmark = pytest.mark.unit

SOURCES = Path(__file__).resolve().parents[2]
GRAPHS = SOURCES / 'delfly_bringup' / 'graphs'
FAKE_PACKAGES = {
    'delfly_sim_bridge': ['sim_node', 'replay_node', 'record_node'],
    'delfly_ssl_learner': ['histogram_node', 'proximity_node', 'learner_node', 'avoidance_node'],
    'delfly_hw_bridge': ['mavlink_bridge_node'],
    'delfly_bringup': ['view_node', 'delfly_emulator'],
}


@pytest.fixture
def prefix(tmp_path, monkeypatch) -> Path:
    """An ament prefix with the project's packages, each executable a tiny script."""
    root = tmp_path / 'prefix'
    for package, executables in FAKE_PACKAGES.items():
        marker = root / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
        share = root / 'share' / package
        share.mkdir(parents=True)
        config = SOURCES / package / 'config'  # installed to share/<package>/config
        if config.is_dir():
            shutil.copytree(config, share / 'config')
        for name in executables:
            path = root / 'lib' / package / name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text('#!/bin/sh\nexit 0\n')
            path.chmod(0o755)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(root))
    return root


def write_graph(folder: Path, data: object, name: str = 'graph.yaml') -> Path:
    path = folder / name
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


def test_packages_and_executables_are_found_on_the_prefix(prefix):
    assert executable_path('delfly_sim_bridge', 'sim_node') == (
        prefix / 'lib' / 'delfly_sim_bridge' / 'sim_node'
    )
    assert package_executables('delfly_bringup') == ['delfly_emulator', 'view_node']
    with pytest.raises(ExecutableNotFoundError, match='it has: record_node, replay_node'):
        executable_path('delfly_sim_bridge', 'nope')
    with pytest.raises(PackageNotFoundError, match='not_a_package'):
        executable_path('not_a_package', 'x')


def test_a_full_graph_resolves_namespaces_paths_and_substitutions(prefix, tmp_path, monkeypatch):
    monkeypatch.setenv('DELFLY_TEST_BAG', '/data/bag1')
    (tmp_path / 'params').mkdir()
    (tmp_path / 'params' / 'sim.yaml').write_text('/**:\n  ros__parameters: {seed: 3}\n')
    path = write_graph(
        tmp_path,
        {
            'namespace': 'delfly1',
            'use_sim_time': True,
            'grace_period': 2,
            'env': {'A': 1},
            'processes': [
                {
                    'name': 'sim',
                    'package': 'delfly_sim_bridge',
                    'executable': 'sim_node',
                    'parameters': [
                        'params/sim.yaml',
                        {'use_sim_time': False, 'speed': 0.5, 'nested': {'x': [1, 2]}},
                    ],
                    'remappings': ['cmd_vel:=cmd_vel_safe'],
                },
                {
                    'name': 'replay',
                    'package': 'delfly_sim_bridge',
                    'executable': 'replay_node',
                    'namespace': 'sub',
                    'parameters': {'bag': '$(env DELFLY_TEST_BAG)', 'here': '$(graph-dir)/x'},
                    'remappings': {'/clock': '/bag_clock'},
                },
                {
                    'name': 'other',
                    'package': 'delfly_sim_bridge',
                    'executable': 'record_node',
                    'namespace': '/elsewhere',
                },
                {
                    'name': 'emulator',
                    'command': ['$(exec delfly_bringup delfly_emulator)', '--rate', 10],
                    'required': False,
                },
            ],
        },
    )
    graph = load_graph(path)
    assert [p.namespace for p in graph.processes[:3]] == ['/delfly1', '/delfly1/sub', '/elsewhere']
    assert graph.grace_period == 2.0 and graph.env == {'A': '1'}
    sim, replay, _, emulator = graph.processes
    assert sim.params_files == [tmp_path / 'params' / 'sim.yaml']
    assert replay.parameters == {'bag': '/data/bag1', 'here': f'{tmp_path.resolve()}/x'}
    assert replay.remappings == [('/clock', '/bag_clock')]
    assert emulator.command == [
        str(prefix / 'lib' / 'delfly_bringup' / 'delfly_emulator'),
        '--rate',
        '10',
    ]
    assert not emulator.is_ros_node and not emulator.required

    apply_overrides(graph, ['sim.speed=0.7', 'replay.topics=[a, b]', 'sim.name=x y'])
    argv = build_command(sim, graph, tmp_path / 'out')
    ros = argv[argv.index('--ros-args') + 1 :]
    assert argv[0] == str(prefix / 'lib' / 'delfly_sim_bridge' / 'sim_node')
    assert ros[:4] == ['-r', '__node:=sim', '-r', '__ns:=/delfly1']
    files = [ros[i + 1] for i, arg in enumerate(ros) if arg == '--params-file']
    # precedence: graph use_sim_time, then the node's files, then its inline parameters
    assert files[1] == str(tmp_path / 'params' / 'sim.yaml')
    assert yaml.safe_load(Path(files[0]).read_text()) == {
        '/**': {'ros__parameters': {'use_sim_time': True}}
    }
    inline = {'use_sim_time': False, 'speed': 0.7, 'nested': {'x': [1, 2]}, 'name': 'x y'}
    assert yaml.safe_load(Path(files[2]).read_text()) == {
        '/delfly1/sim': {'ros__parameters': inline}  # --set speed=0.7 beat the inline 0.5
    }
    assert '-p' not in ros
    assert ros[-2:] == ['-r', 'cmd_vel:=cmd_vel_safe']
    build_command(replay, graph, tmp_path / 'out')
    written = yaml.safe_load((tmp_path / 'out' / 'replay.yaml').read_text())
    assert written['/delfly1/sub/replay']['ros__parameters']['topics'] == ['a', 'b']
    assert build_command(emulator, graph, tmp_path / 'out') == emulator.command


def test_every_problem_is_reported_at_once(prefix, tmp_path):
    path = write_graph(
        tmp_path,
        {
            'namespace': 'bad namespace',
            'colour': 'blue',
            'processes': [
                {'name': 'sim', 'package': 'delfly_sim_bridge', 'executable': 'sim_nod'},
                {'name': 'sim', 'package': 'nopkg', 'executable': 'x', 'paramaters': {}},
                {'name': '9lives', 'command': ['/definitely/not/here']},
                {'name': 'typed', 'command': ['true'], 'required': 'yes', 'respawn_max': 1.5},
                {
                    'name': 'files',
                    'package': 'delfly_sim_bridge',
                    'executable': 'sim_node',
                    'parameters': ['missing.yaml', {'p': '$(nope x)'}],
                    'remappings': ['no_separator'],
                },
                {'name': 'mixed', 'command': ['true'], 'parameters': {'a': 1}},
                'just a string',
            ],
        },
    )
    with pytest.raises(GraphError) as caught:
        load_graph(path)
    text = '\n'.join(caught.value.problems)
    for expected in (
        "invalid namespace 'bad namespace'",
        "unknown top-level key 'colour'",
        "no executable 'sim_nod'",
        "package 'nopkg' not found",
        "unknown key 'paramaters'",
        "duplicate name 'sim'",
        'processes[2].name: required',
        "'/definitely/not/here' is not an executable",
        'required: expected a boolean, got str',
        'respawn_max: expected an integer, got float',
        'missing.yaml',
        'unknown substitution $(nope x)',
        "'no_separator' is not 'from:=to'",
        "unknown key 'parameters' for a plain 'command' process",
        'processes[6]: expected a mapping, got str',
    ):
        assert expected in text, expected
    assert len(caught.value.problems) >= 15


def test_broken_files_and_overrides_are_refused(prefix, tmp_path):
    with pytest.raises(GraphError, match='not valid YAML'):
        load_graph(write_graph(tmp_path, 'processes: [\n'))
    with pytest.raises(GraphError, match='cannot read'):
        load_graph(tmp_path / 'absent.yaml')
    with pytest.raises(GraphError, match='a non-empty list is required'):
        parse_graph({'processes': []}, tmp_path / 'g.yaml')
    with pytest.raises(GraphError, match='must be a mapping'):
        parse_graph(['x'], tmp_path / 'g.yaml')
    graph = parse_graph(
        {
            'processes': [
                {'name': 'sim', 'package': 'delfly_sim_bridge', 'executable': 'sim_node'},
                {'name': 'cmd', 'command': ['true']},
            ]
        },
        tmp_path / 'g.yaml',
    )
    with pytest.raises(GraphError) as caught:
        apply_overrides(graph, ['nodot=1', 'ghost.a=1', 'cmd.a=1', 'sim.a={b: 1}', 'sim.a='])
    text = '\n'.join(caught.value.problems)
    assert "no process 'ghost'" in text and 'plain command' in text
    assert 'expected process.param=value' in text and 'scalar or a list' in text
    assert graph.process('sim').overrides == {}


def test_substitutions(prefix, tmp_path, monkeypatch):
    monkeypatch.delenv('DELFLY_UNSET_VARIABLE', raising=False)
    share = substitute('$(find-pkg-share delfly_ssl_learner)/graphs', tmp_path)
    assert share == f'{prefix}/share/delfly_ssl_learner/graphs'
    assert substitute('$(env DELFLY_UNSET_VARIABLE fallback)', tmp_path) == 'fallback'
    assert substitute('no substitution', tmp_path) == 'no substitution'
    with pytest.raises(Exception, match='DELFLY_UNSET_VARIABLE is not set'):
        substitute('$(env DELFLY_UNSET_VARIABLE)', tmp_path)
    with pytest.raises(Exception, match='not found'):
        substitute('$(find-pkg-share nopkg)', tmp_path)


@pytest.mark.parametrize(
    'name', ['sim_learning', 'replay_learning', 'hw_learning', 'emulated_flight', 'multi_vehicle']
)
def test_the_project_graphs_are_valid(prefix, name):
    graph = load_graph(GRAPHS / f'{name}.yaml')
    packages = {
        (p.command[0].split('/')[-2], p.command[0].split('/')[-1]) for p in graph.processes
    }
    for node in ('histogram_node', 'proximity_node', 'learner_node'):
        assert ('delfly_ssl_learner', node) in packages
    source = {
        'sim_learning': ('delfly_sim_bridge', 'sim_node'),
        'replay_learning': ('delfly_sim_bridge', 'replay_node'),
        'hw_learning': ('delfly_hw_bridge', 'mavlink_bridge_node'),
        'emulated_flight': ('delfly_bringup', 'delfly_emulator'),
        'multi_vehicle': ('delfly_sim_bridge', 'sim_node'),
    }[name]
    assert source in packages
    if name == 'emulated_flight':
        assert not graph.process('emulator').is_ros_node
        assert graph.process('mavlink_bridge').is_ros_node
    if name == 'replay_learning':
        assert 'bag' in graph.process('replay').parameters


def test_the_multi_vehicle_graph_keeps_each_vehicle_in_its_namespace_and_clock(prefix, tmp_path):
    graph = load_graph(
        GRAPHS / 'multi_vehicle.yaml', {'model_directory': '/m', 'in_flight_seconds': '2.0'}
    )
    vehicles = ('delfly1', 'delfly2', 'delfly3')
    nodes = ('histogram', 'proximity', 'learner', 'avoidance', 'sim')
    assert sorted(node_fqn(p) for p in graph.processes) == sorted(
        f'/{v}/{n}' for v in vehicles for n in nodes
    )
    for spec in graph.processes:
        vehicle = spec.namespace.strip('/')
        assert spec.name == f'{vehicle}_{spec.ros_name}'
        # each vehicle's nodes (the simulator too) use that vehicle's clock only
        assert spec.remappings == [('/clock', f'/{vehicle}/clock')]
    assert {graph.process(f'{v}_sim').parameters['room'] for v in vehicles} == {
        'paper',
        'studio',
        'workshop',
    }
    learner = graph.process('delfly2_learner')
    assert learner.parameters['model_directory'] == '/m'
    assert graph.process('delfly3_histogram').parameters['in_flight_seconds'] == 2.0
    apply_overrides(graph, ['delfly2_learner.k=3'])
    argv = build_command(learner, graph, tmp_path / 'out')
    ros = argv[argv.index('--ros-args') + 1 :]
    assert ros[:4] == ['-r', '__node:=learner', '-r', '__ns:=/delfly2']
    assert ros[-2:] == ['-r', '/clock:=/delfly2/clock']
    written = yaml.safe_load((tmp_path / 'out' / 'delfly2_learner.yaml').read_text())
    assert written == {'/delfly2/learner': {'ros__parameters': {'model_directory': '/m', 'k': 3}}}
    assert 'k' not in graph.process('delfly1_learner').overrides
    # A vehicle flies a room file when its room's name is emptied.
    furnished = load_graph(
        GRAPHS / 'multi_vehicle.yaml',
        {'model_directory': '/m', 'room2': '', 'room_file2': '/rooms/lab.yaml'},
    )
    second = furnished.process('delfly2_sim').parameters
    assert (second['room'], second['room_file']) == ('', '/rooms/lab.yaml')
    first = furnished.process('delfly1_sim').parameters
    assert (first['room'], first['room_file']) == ('paper', '')


def test_node_names_are_checked_and_two_processes_cannot_be_one_node(prefix, tmp_path):
    node = {'package': 'delfly_sim_bridge', 'executable': 'sim_node'}
    path = write_graph(
        tmp_path,
        {
            'processes': [
                {'name': 'a', 'node_name': 'sim', 'namespace': 'v1', **node},
                {'name': 'b', 'node_name': 'sim', 'namespace': 'v2', **node},  # fine: v2
                {'name': 'c', 'node_name': 'sim', 'namespace': 'v1', **node},
                {'name': 'd', 'node_name': '9lives', **node},
            ]
        },
    )
    with pytest.raises(GraphError) as error:
        load_graph(path)
    problems = error.value.problems
    assert 'processes[2]: a second ROS node /v1/sim' in problems
    assert any('processes[3] (d).node_name: letters, digits and _' in p for p in problems)
    assert len(problems) == 2


def test_installed_graphs_are_found_by_name(prefix):
    folder = prefix / 'share' / 'delfly_bringup' / 'graphs'
    folder.mkdir()
    (folder / 'b_graph.yaml').write_text('processes: []\n')
    (folder / 'a_graph.yaml').write_text('processes: []\n')
    assert installed_graphs() == ['a_graph', 'b_graph']
    assert find_graph('a_graph') == folder / 'a_graph.yaml'
    assert find_graph('b_graph.yaml') == folder / 'b_graph.yaml'
    with pytest.raises(GraphError, match='no such graph file'):
        find_graph('c_graph')
