"""The one `--set` parser (assignments.py) and the launcher's checks of `--set`, inline
parameters and params files against the node tables (node_tables.py, graph.py): typos are
refused with a did-you-mean, an integer is taken for a double, and `launch --print` writes
nothing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from delfly_bringup.assignments import (
    AssignmentError,
    Written,
    check_assignments,
    dataclass_table,
    did_you_mean,
    parse_and_check,
    parse_assignment,
    parse_assignments,
    plain,
    signature_table,
    typed_value,
)
from delfly_bringup.graph import check_parameters, node_key_matches
from delfly_bringup.node_tables import entry_module, node_table

from delfly_bringup import GraphError, apply_overrides, executable_path, find_graph, load_graph


@pytest.mark.node
def test_an_assignment_is_target_name_and_a_yaml_value():
    item = parse_assignment('learner.k=3')
    assert (item.target, item.name, item.text) == ('learner', 'k', 'learner.k=3')
    assert item.value == Written('3', 3) and plain(item.value) == 3
    assert parse_assignment('sim.room=a=b').value == 'a=b'  # only the first = splits
    assert parse_assignment('histogram.regions=[full, front]').value == ['full', 'front']
    assert parse_assignment('record.output=').value == ''


@pytest.mark.node
@pytest.mark.parametrize(
    ('text', 'problem'),
    [
        ('learner', 'expected target.name=value'),
        ('learner=3', 'expected target.name=value'),
        ('.k=3', 'expected target.name=value'),
        ('learner.k=[1', 'the value is not valid YAML'),
        ('learner.k={a: 1}', 'must be a scalar or a list'),
        ('learner.k=~', 'must be a scalar or a list'),
    ],
)
def test_a_malformed_assignment_is_refused_with_the_reason(text, problem):
    with pytest.raises(AssignmentError, match=problem):
        parse_assignment(text)


@pytest.mark.node
def test_every_problem_of_a_command_line_is_reported_at_once():
    with pytest.raises(AssignmentError) as caught:
        parse_assignments(['a', 'b.c=1', 'd=2'])
    assert len(caught.value.problems) == 2


@pytest.mark.node
def test_typed_values_take_integers_for_doubles_and_refuse_other_types():
    assert typed_value(1, 0.5) == 1.0 and isinstance(typed_value(1, 0.5), float)
    assert typed_value([1, 2.5], [0.0]) == [1.0, 2.5]
    assert typed_value(True, False) is True
    assert typed_value('x', None) == 'x'  # no default: anything goes
    with pytest.raises(ValueError, match=r'2.0 is a double; expected an integer \(write 2\)'):
        typed_value(2.0, 5)
    with pytest.raises(ValueError, match='expected a boolean'):
        typed_value(1, True)
    with pytest.raises(ValueError, match="expected a string \\(quote it: '12'\\)"):
        typed_value(12, 'name')
    with pytest.raises(ValueError, match=r'is a double; expected an integer'):
        typed_value(0.5, 3)
    with pytest.raises(ValueError, match='not a list'):
        typed_value('full', ['full'])
    with pytest.raises(ValueError, match=r'1 is an integer; expected a double \(write 1.0\)'):
        typed_value(1, 0.5, ints_for_doubles=False)


@pytest.mark.node
def test_checks_against_tables_name_the_closest_parameter_and_target():
    tables = {'learner': {'filter_time_constant': 0.3, 'k': 5}, 'free': None}
    with pytest.raises(AssignmentError) as caught:
        check_assignments(
            parse_assignments(
                ['learner.filter_time_constnt=0.5', 'lerner.k=3', 'learner.k=x', 'free.any=1']
            ),
            tables,
            'process',
        )
    problems = caught.value.problems
    assert problems == [
        "--set 'learner.filter_time_constnt=0.5': learner has no parameter "
        "'filter_time_constnt'; did you mean 'filter_time_constant'?",
        "--set 'lerner.k=3': no process 'lerner'; did you mean 'learner'? (known: learner, free)",
        "--set 'learner.k=x': learner: k: 'x' is a string; expected an integer",
    ]
    values = check_assignments(
        parse_assignments(['learner.filter_time_constant=1', 'free.any=[1]']), tables
    )
    assert values == {'learner': {'filter_time_constant': 1.0}, 'free': {'any': [1]}}
    assert did_you_mean('zzz', ['k']) == ''


@pytest.mark.node
def test_parse_and_check_gives_every_group_and_collects_parse_and_table_problems():
    tables = {'online': {'k': 5}, 'sim': None}
    assert parse_and_check(['online.k=3'], tables) == {'online': {'k': 3}, 'sim': {}}
    with pytest.raises(AssignmentError) as caught:
        parse_and_check(['bad', 'online.kk=1'], tables)
    assert len(caught.value.problems) == 2


@pytest.mark.node
def test_tables_from_dataclasses_and_signatures_keep_the_double_type():
    from delfly_ssl_learner.core.avoidance import AvoidanceConfig
    from delfly_ssl_learner.core.proximity import NearCollisionDetector

    table = dataclass_table(AvoidanceConfig)
    assert table and all(
        v is None or isinstance(v, (bool, int, float, str, list)) for v in table.values()
    )
    floats = [name for name, value in table.items() if isinstance(value, float)]
    assert floats  # a float field with an int default would be a double still
    detector = signature_table(NearCollisionDetector)
    assert detector and 'self' not in detector


# -- the node tables and the graph checks -------------------------------------------------------


@pytest.mark.node
def test_an_executable_names_its_node_module_and_table(tmp_path):
    learner = executable_path('delfly_ssl_learner', 'learner_node')
    assert entry_module(learner) == 'delfly_ssl_learner.learner_node'
    plain = tmp_path / 'plain'
    plain.write_text('#!/bin/sh\n')
    pip = tmp_path / 'pip'
    pip.write_text('#!/usr/bin/python\nimport sys\nfrom delfly_no_such.node import main\n')
    assert entry_module(plain) is None and entry_module(tmp_path / 'missing') is None
    assert entry_module(pip) == 'delfly_no_such.node' and node_table(pip) is None
    table = node_table(learner)
    assert table is not None
    from delfly_ssl_learner.learner_node import PARAMS

    assert {spec.name for spec in PARAMS} | {'use_sim_time', 'executor'} == set(table)
    assert isinstance(table['filter_time_constant'], float)


@pytest.mark.node
@pytest.mark.parametrize(
    ('key', 'fqn', 'matches'),
    [
        ('/**', '/delfly1/learner', True),
        ('/**/learner', '/learner', True),
        ('/**/learner', '/delfly1/learner', True),
        ('learner', '/learner', True),
        ('/learner', '/delfly1/learner', False),
        ('/*/learner', '/delfly1/learner', True),
        ('/*/learner', '/learner', False),
        ('/**/histogram', '/learner', False),
    ],
)
def test_params_file_node_keys_match_as_rcl_matches_them(key, fqn, matches):
    assert node_key_matches(key, fqn) is matches


def sim_learning():
    return load_graph(find_graph('sim_learning'))


@pytest.mark.node
def test_set_is_checked_against_the_node_tables_before_anything_starts():
    graph = sim_learning()
    with pytest.raises(GraphError) as caught:
        apply_overrides(
            graph,
            [
                'learner.filter_time_constnt=0.5',
                'learner.k=2.0',
                'nobody.k=1',
                'learner.default_speed=1',
            ],
        )
    problems = caught.value.problems
    assert len(problems) == 3, problems
    assert "did you mean 'filter_time_constant'?" in problems[0]
    assert 'expected an integer (write 2)' in problems[1]
    assert "no process 'nobody'" in problems[2]
    assert graph.process('learner').overrides == {}  # all or none
    apply_overrides(graph, ['learner.default_speed=1', 'learner.executor=single_threaded'])
    assert graph.process('learner').overrides == {
        'default_speed': 1.0,
        'executor': 'single_threaded',
    }
    assert isinstance(graph.process('learner').overrides['default_speed'], float)


@pytest.mark.node
def test_inline_parameters_and_params_files_are_checked_too(tmp_path):
    params = tmp_path / 'mine.yaml'
    params.write_text(
        yaml.safe_dump(
            {
                '/**/learner': {'ros__parameters': {'filter_time_constnt': 0.5, 'k': 3}},
                '/**': {'ros__parameters': {'someone_elses': 1, 'default_speed': 1}},
                '/**/histogram': {'ros__parameters': {'not_the_learners': 1}},
            },
            sort_keys=False,
        )
    )
    entry = {
        'name': 'learner',
        'package': 'delfly_ssl_learner',
        'executable': 'learner_node',
        'parameters': [str(params), {'default_speed': 1, 'capacty': 300}],
    }
    path = tmp_path / 'g.yaml'
    path.write_text(yaml.safe_dump({'processes': [entry]}))
    with pytest.raises(GraphError) as caught:
        load_graph(path)
    problems = caught.value.problems
    assert len(problems) == 3, problems
    assert problems[0].startswith('mine.yaml [/**/learner]: ')
    assert "'filter_time_constnt'; did you mean 'filter_time_constant'?" in problems[0]
    # a wildcard key may hold other nodes' names, but its values must fit this node's types
    assert problems[1].startswith('mine.yaml [/**]: ') and '(write 1.0)' in problems[1]
    assert problems[2] == (
        "parameters of learner (delfly_ssl_learner learner_node) has no parameter 'capacty'"
        "; did you mean 'capacity'?"
    )
    entry['parameters'] = [{'default_speed': 1}]
    path.write_text(yaml.safe_dump({'processes': [entry]}))
    spec = load_graph(path).process('learner')
    assert spec.parameters == {'default_speed': 1.0}
    assert check_parameters(spec) == []


@pytest.mark.node
def test_a_string_parameter_takes_the_text_as_written_on_the_command_line():
    """Issue 20: an all-digit dictionary_id was read as an integer, so the learner could not
    start (the launcher refused it, or the node did). The node table says string: the text
    as typed is the value; the other types still take the YAML value."""
    graph = sim_learning()
    apply_overrides(
        graph,
        [
            'learner.dictionary_id=1234567890123456',
            'learner.model_file=0123.json',
            'histogram.dictionary_file=0123',  # YAML 1.1 reads 0123 as the octal 83
            "learner.learner='knn'",  # quoted: the YAML string, as before
            'learner.k=0123',  # an integer parameter: YAML's 83, as ros2 reads it
            'learner.default_speed=1',
        ],
    )
    learner = graph.process('learner').overrides
    assert learner['dictionary_id'] == '1234567890123456' and learner['learner'] == 'knn'
    assert learner['model_file'] == '0123.json' and learner['k'] == 83
    assert isinstance(learner['default_speed'], float)
    assert graph.process('histogram').overrides == {'dictionary_file': '0123'}
    assert typed_value(Written('true', True), 'name') == 'true'
    assert typed_value(Written('1e5', 1e5), 0.5) == 1e5
    with pytest.raises(ValueError, match='expected a boolean'):
        typed_value(Written('1', 1), False)


@pytest.mark.node
def test_a_string_parameter_in_a_graph_file_is_the_text_written_there(tmp_path):
    path = tmp_path / 'g.yaml'
    path.write_text(
        'arguments:\n'
        "  id: {default: '0777', description: a dictionary id}\n"
        'processes:\n'
        '  - name: learner\n'
        '    package: delfly_ssl_learner\n'
        '    executable: learner_node\n'
        '    parameters:\n'
        '      - dictionary_id: 1234567890123456\n'
        '        model_file: $(var id)\n'
        '        k: 7\n'
        '        default_speed: 1\n'
        '  - name: histogram\n'
        '    package: delfly_ssl_learner\n'
        '    executable: histogram_node\n'
        '    parameters: {dictionary_file: 0123, seed: 017}\n'
    )
    graph = load_graph(path)
    learner = graph.process('learner').parameters
    assert learner == {
        'dictionary_id': '1234567890123456',
        'model_file': '0777',
        'k': 7,
        'default_speed': 1.0,
    }
    histogram = graph.process('histogram').parameters
    assert histogram == {'dictionary_file': '0123', 'seed': 15}
    assert all(not isinstance(v, Written) for v in (*learner.values(), *histogram.values()))
    # Launch arguments reach a string parameter as typed too.
    assert load_graph(path, {'id': '42'}).process('learner').parameters['model_file'] == '42'


@pytest.mark.node
def test_every_installed_graph_passes_its_own_checks():
    from delfly_bringup import installed_graphs

    names = installed_graphs()
    assert 'sim_learning' in names
    for name in names:
        given = {'bag': str(Path(__file__))} if name == 'replay_learning' else None
        load_graph(find_graph(name), given)


def launch(*words: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, '-m', 'delfly_bringup.cli', 'launch', 'sim_learning', *words],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )


@pytest.mark.integration
def test_launch_print_writes_no_log_folder(tmp_path):
    logs = tmp_path / 'logs'
    env = {**os.environ, 'ROS_LOG_DIR': str(tmp_path / 'ros_logs')}
    done = launch('--print', '--log-dir', str(logs), '--set', 'learner.default_speed=1', env=env)
    assert done.returncode == 0, done.stderr
    assert not logs.exists() and not (tmp_path / 'ros_logs').exists()
    lines = done.stdout.splitlines()
    assert any(
        line.startswith('learner: ') and str(logs / 'params' / 'learner.yaml') in line
        for line in lines
    )
    shown = lines.index(f'  # {logs / "params" / "learner.yaml"} (written at launch):')
    assert lines[shown + 1 : shown + 4] == [
        '  /learner:',
        '    ros__parameters:',
        '      default_speed: 1.0',
    ]
    done = launch('--print', '--set', 'learner.filter_time_constnt=0.5', env=env)
    assert done.returncode == 2
    assert "did you mean 'filter_time_constant'?" in done.stderr


def _learning_processes(graph):
    learners = [p for p in graph.processes if p.executable == 'learner_node']
    histograms = [p for p in graph.processes if p.executable == 'histogram_node']
    return learners, histograms


@pytest.mark.node
def test_every_graph_has_its_own_model_folder_and_a_model_directory_argument(tmp_path):
    """Models and dictionaries never mix between graphs: each graph's default folder is its
    own (~/.local/share/delfly_ssl/models/<graph>), and model_directory:= moves the learner's
    models and the in-flight dictionary together."""
    from delfly_bringup import installed_graphs

    seen: dict[str, str] = {}
    for name in installed_graphs():
        path = find_graph(name)
        given = {'bag': str(Path(__file__))} if name == 'replay_learning' else {}
        graph = load_graph(path, given)
        learners, histograms = _learning_processes(graph)
        assert learners, name
        declared = {argument.name: argument for argument in graph.arguments}
        assert declared['model_directory'].default == f'~/.local/share/delfly_ssl/models/{name}'
        folders = {p.parameters['model_directory'] for p in learners}
        folders |= {p.parameters['dictionary_directory'] for p in histograms}
        assert folders == {f'~/.local/share/delfly_ssl/models/{name}'}, name
        assert not set(folders) & set(seen), (name, seen)
        seen.update(dict.fromkeys(folders, name))
        moved = load_graph(path, {**given, 'model_directory': str(tmp_path / name)})
        learners, histograms = _learning_processes(moved)
        assert {p.parameters['model_directory'] for p in learners} == {str(tmp_path / name)}
        assert {p.parameters['dictionary_directory'] for p in histograms} == {str(tmp_path / name)}


@pytest.mark.node
def test_fresh_starts_every_learner_and_dictionary_from_nothing():
    from delfly_bringup.graph import start_fresh

    graph = load_graph(find_graph('multi_vehicle'))
    applied = start_fresh(graph)
    learners, histograms = _learning_processes(graph)
    assert len(learners) == len(histograms) == 3
    assert all(p.overrides == {'autoload': False} for p in learners)
    assert all(p.overrides == {'relearn_dictionary': True} for p in histograms)
    assert 'delfly2_learner.autoload=false' in applied
    assert 'delfly3_histogram.relearn_dictionary=true' in applied
    assert not any(p.overrides for p in graph.processes if p.executable == 'sim_node')
    apply_overrides(graph, ['delfly1_learner.autoload=true'])  # --set still has the last word
    assert graph.process('delfly1_learner').overrides == {'autoload': True}


@pytest.mark.node
def test_the_readmes_learning_only_command_maps_the_rovers_topics():
    """`delfly launch learning_only image:=... range:=... odom:=... regions:=[full]
    truth:=...` as "Your own robot" writes it: each topic lands on the node that reads it."""
    import re
    import shlex

    readme = (Path(__file__).resolve().parents[3] / 'README.md').read_text(encoding='utf-8')
    section = readme[readme.index('### Your own robot') : readme.index('### Parameters')]
    command = re.search(r'delfly launch learning_only (.*?\n.*?)\n', section).group(1)
    from delfly_bringup.graph import parse_launch_arguments

    given = parse_launch_arguments(shlex.split(command.replace('\\\n', ' ')))
    assert given == {
        'image': '/front_cam/image_raw',
        'range': '/sonar',
        'odom': '/wheel_odom',
        'regions': '[full]',
        'truth': '/sonar',
    }
    graph = load_graph(find_graph('learning_only'), given)
    assert graph.process('histogram').remappings == [('camera/image_raw', '/front_cam/image_raw')]
    assert graph.process('histogram').parameters['regions'] == ['full']
    assert dict(graph.process('proximity').remappings) == {
        'proximity': '/sonar',
        'odom': '/wheel_odom',
    }
    assert dict(graph.process('learner').remappings) == {
        'odom': '/wheel_odom',
        'cmd_vel': 'cmd_vel',
        'ground_truth/range': '/sonar',
    }
    assert [p.name for p in graph.processes] == ['histogram', 'proximity', 'learner']
