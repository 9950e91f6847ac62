"""`delfly launch --compose`: which processes become one, with what, and its command line.

(The node tables the launcher checks parameters against import the node modules, hence the
node tier; nothing is started here. test/test_composed_graph.py runs a composed vehicle.)
"""

from __future__ import annotations

import pytest
import yaml
from delfly_bringup.compose import (
    compose_graph,
    composed_name,
    member_arguments,
    parse_members,
)
from delfly_bringup.composed_nodes import main
from delfly_bringup.errors import GraphError
from delfly_bringup.graph import apply_overrides, find_graph, load_graph, parse_graph
from delfly_bringup.launcher import build_command

pytestmark = pytest.mark.node

VEHICLES = ('delfly1', 'delfly2', 'delfly3')


def test_each_vehicle_of_the_multi_vehicle_graph_becomes_one_process(tmp_path):
    graph = load_graph(find_graph('multi_vehicle'), {'model_directory': '/m'})
    apply_overrides(graph, ['delfly2_learner.k=3'])  # under the original process names
    composed = compose_graph(graph)
    assert [spec.name for spec in composed.processes] == [f'{v}_vehicle' for v in VEHICLES]
    assert len(graph.processes) == 15  # the original graph is left as it was
    for vehicle in VEHICLES:
        spec = composed.process(f'{vehicle}_vehicle')
        assert spec.namespace == f'/{vehicle}' and spec.is_ros_node
        assert [m.ros_name for m in spec.members] == [
            'histogram',
            'proximity',
            'learner',
            'avoidance',
            'sim',
        ]
        assert spec.required and spec.respawn and spec.respawn_max == 5  # the learner's
    argv = build_command(composed.process('delfly2_vehicle'), composed, tmp_path / 'params')
    assert argv[0].endswith('/lib/delfly_bringup/composed_nodes')
    members = parse_members(argv[1:])
    assert [module for module, _ in members] == [
        'delfly_ssl_learner.histogram_node',
        'delfly_ssl_learner.proximity_node',
        'delfly_ssl_learner.learner_node',
        'delfly_ssl_learner.avoidance_node',
        'delfly_sim_bridge.sim_node',
    ]
    learner = members[2][1]
    assert learner[:5] == ['--ros-args', '-r', '__node:=learner', '-r', '__ns:=/delfly2']
    assert learner[-2:] == ['-r', '/clock:=/delfly2/clock']  # its own remappings
    # Each node's own params files, as its separate process would get them.
    own = [learner[i + 1] for i, word in enumerate(learner) if word == '--params-file']
    assert own[1].endswith('share/delfly_ssl_learner/config/learner.yaml')
    written = yaml.safe_load((tmp_path / 'params' / 'delfly2_learner.yaml').read_text())
    assert written == {'/delfly2/learner': {'ros__parameters': {'model_directory': '/m', 'k': 3}}}
    files: dict = {}
    build_command(composed.process('delfly2_vehicle'), composed, tmp_path / 'x', files)
    # launch --print: nothing written; the five graph-wide files and three nodes' own
    assert not (tmp_path / 'x').exists() and len(files) == 8


def test_only_the_composable_nodes_of_one_namespace_are_composed(tmp_path):
    learning = [
        {'name': n, 'package': 'delfly_ssl_learner', 'executable': f'{n}_node'}
        for n in ('histogram', 'learner')
    ]
    data = {
        'processes': [
            {'name': 'replay', 'package': 'delfly_sim_bridge', 'executable': 'replay_node'},
            *learning,
            {**learning[1], 'name': 'other_learner', 'namespace': 'other'},  # alone: as it is
            {'name': 'tool', 'command': ['true']},
        ]
    }
    graph = parse_graph(data, tmp_path / 'g.yaml')
    composed = compose_graph(graph)
    assert [s.name for s in composed.processes] == ['replay', 'vehicle', 'other_learner', 'tool']
    vehicle = composed.process('vehicle')
    assert not vehicle.respawn and [m.name for m in vehicle.members] == ['histogram', 'learner']
    assert (
        compose_graph(parse_graph({'processes': data['processes'][:1]}, graph.source)) is not None
    )
    clash = parse_graph(
        {'processes': [*data['processes'][:3], {**data['processes'][0], 'name': 'vehicle',
                                                'node_name': 'sim2'}]},
        graph.source,
    )  # fmt: skip
    with pytest.raises(GraphError, match="a process named 'vehicle' already"):
        compose_graph(clash)
    assert composed_name('/') == 'vehicle' and composed_name('/a/b') == 'a_b_vehicle'


def test_the_container_command_line_is_read_back_and_refused_when_malformed(capsys):
    line = [
        *member_arguments('a.b', ['--ros-args', '-r', '__node:=x']),
        *member_arguments('c', []),
    ]
    assert parse_members(line) == [('a.b', ['--ros-args', '-r', '__node:=x']), ('c', [])]
    for bad in ([], ['--ros-args'], ['--node'], ['--node', 'a', '--node']):
        with pytest.raises(ValueError):
            parse_members(bad)
    for words, status in ((['--node', 'json'], 2), (['--node', 'no.such.module'], 2), ([], 2)):
        with pytest.raises(SystemExit) as ended:
            main(words)
        assert ended.value.code == status
    assert 'json has no ENTRY' in capsys.readouterr().err
    with pytest.raises(SystemExit) as ended:
        main(['--help'])
    assert ended.value.code == 0 and 'usage: composed_nodes' in capsys.readouterr().out
