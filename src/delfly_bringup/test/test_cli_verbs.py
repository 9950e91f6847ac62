"""The parts of the `delfly` verbs that need no running graph: messages from YAML, interface
definitions from the installed files, bag info, launch arguments, --ros-args, completion.
(The verbs against a running graph: test/test_cli_verbs_graph.py.)"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from delfly_bringup.cli.message_fields import (
    MessageFieldError,
    parse_values,
    set_message_fields,
)
from delfly_bringup.graph import parse_launch_arguments

from delfly_bringup import GraphError, parse_graph, show_arguments

SOURCE = Path(__file__).resolve().parents[1]
REPO = SOURCE.parents[1]
SAMPLE_BAG = REPO / 'bags' / 'sim_flight_40s'


def delfly(*args: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, '-m', 'delfly_bringup.cli', *args],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **env},
    )


# -- messages from YAML ---------------------------------------------------------------------------


@pytest.mark.node
def test_yaml_fills_nested_messages_arrays_and_coerces_integers_to_doubles():
    geometry = pytest.importorskip('geometry_msgs.msg')
    twist = set_message_fields(geometry.Twist(), parse_values('{linear: {x: 1, y: 0.5}}'))
    assert (twist.linear.x, twist.linear.y, twist.angular.z) == (1.0, 0.5, 0.0)
    msgs = pytest.importorskip('delfly_ssl_msgs.msg')
    array = set_message_fields(
        msgs.TextonHistogramArray(),
        parse_values(
            'header: {stamp: {sec: 3, nanosec: 5}, frame_id: cam}\n'
            'histograms: [{region: front, num_patches: 70, bins: [0.5, 0.5]}, {region: left}]'
        ),
    )
    assert (array.header.stamp.sec, array.header.stamp.nanosec) == (3, 5)
    assert [h.region for h in array.histograms] == ['front', 'left']
    assert list(array.histograms[0].bins) == [0.5, 0.5]
    assert parse_values('') == {} and parse_values(None) == {}


@pytest.mark.node
@pytest.mark.parametrize(
    ('text', 'error'),
    [
        ('{linear: {q: 1}}', 'linear.q: no such field (fields: x, y, z)'),
        ('{linear: 3}', 'linear: expected a mapping'),
        ("{linear: {x: 'fast'}}", 'linear.x: expected a number'),
        ('[1, 2]', 'must be a YAML mapping'),
        ('{linear: {x: 1', 'not valid YAML'),
    ],
)
def test_yaml_that_does_not_fit_is_a_clear_error(text, error):
    geometry = pytest.importorskip('geometry_msgs.msg')
    with pytest.raises(MessageFieldError, match=re.escape(error)):
        set_message_fields(geometry.Twist(), parse_values(text))


@pytest.mark.node
def test_yaml_types_of_strings_booleans_and_integers_are_checked():
    std = pytest.importorskip('std_msgs.msg')
    with pytest.raises(MessageFieldError, match='expected a string'):
        set_message_fields(std.String(), {'data': 12})
    with pytest.raises(MessageFieldError, match='expected true or false'):
        set_message_fields(std.Bool(), {'data': 1})
    with pytest.raises(MessageFieldError, match='expected an integer'):
        set_message_fields(std.Int32(), {'data': 1.5})
    with pytest.raises(MessageFieldError, match='expected a list'):
        set_message_fields(std.Float64MultiArray(), {'data': 1.0})
    assert set_message_fields(std.Float64MultiArray(), {'data': [1, 2]}).data.tolist() == [1, 2]


# -- interface ------------------------------------------------------------------------------------


@pytest.mark.integration
def test_interface_show_prints_the_definition_and_expands_nested_types():
    done = delfly('interface', 'show', 'delfly_ssl_msgs/srv/SaveModel')
    assert done.returncode == 0, done.stderr
    shipped = (REPO / 'src' / 'delfly_ssl_msgs' / 'srv' / 'SaveModel.srv').read_text()
    assert done.stdout == shipped.rstrip('\n') + '\n'
    done = delfly('interface', 'show', 'delfly_ssl_msgs/msg/NearCollision')
    lines = done.stdout.splitlines()
    header = lines.index('std_msgs/Header header     # when the proximity sensor fired')
    assert lines[header + 1 : header + 5] == [
        '\tbuiltin_interfaces/Time stamp',
        '\t\tint32 sec',
        '\t\tuint32 nanosec',
        '\tstring frame_id',
    ]
    bare = delfly('interface', 'show', 'sensor_msgs/Range', '--no-comments').stdout
    assert '#' not in bare and 'uint8 INFRARED=1' in bare.splitlines()
    done = delfly('interface', 'show', 'std_msgs/msg/Nope')
    assert done.returncode == 1 and 'unknown interface std_msgs/msg/Nope' in done.stderr


@pytest.mark.integration
def test_interface_list_and_package():
    done = delfly('interface', 'package', 'delfly_ssl_msgs')
    assert done.returncode == 0, done.stderr
    names = done.stdout.splitlines()
    assert 'delfly_ssl_msgs/msg/NearCollision' in names
    assert 'delfly_ssl_msgs/srv/SaveModel' in names
    listing = delfly('interface', 'list').stdout.splitlines()
    assert 'Messages:' in listing and '    std_msgs/msg/String' in listing


# -- bag info -------------------------------------------------------------------------------------


@pytest.mark.integration
@pytest.mark.skipif(not SAMPLE_BAG.is_dir(), reason='no sample bag')
def test_bag_info_matches_the_reader():
    from delfly_sim_bridge.bag import BagReader

    reader = BagReader(SAMPLE_BAG)
    done = delfly('bag', 'info', str(SAMPLE_BAG))
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == '' and lines[1].startswith('Files:             ')
    assert f'Messages:          {sum(reader.counts.values())}' in lines
    duration = (reader.end_ns - reader.start_ns) / 1e9
    shown = next(line for line in lines if line.startswith('Duration:'))
    assert float(shown.split()[1].rstrip('s')) == pytest.approx(duration, abs=1e-9)
    for topic, typename in reader.topics.items():
        row = f'Topic: {topic} | Type: {typename} | Count: {reader.counts[topic]} |'
        assert any(row in line for line in lines), row


# -- launch arguments -----------------------------------------------------------------------------


def graph_data(**top) -> dict:
    return {
        'arguments': {
            'namespace': {'default': '', 'description': 'namespace of every node'},
            'rate': {'default': '1.0'},
            'who': {'description': 'no default'},
        },
        'namespace': '$(var namespace)',
        'processes': [
            {
                'name': 'speaker',
                'command': ['echo', '$(var who)', 'at', '$(var rate)'],
            }
        ],
        **top,
    }


@pytest.mark.node
def test_launch_arguments_are_substituted_with_defaults(tmp_path):
    graph = parse_graph(graph_data(), tmp_path / 'g.yaml', {'who': 'me', 'namespace': 'delfly1'})
    assert graph.namespace == '/delfly1'
    assert graph.process('speaker').command[1:] == ['me', 'at', '1.0']
    assert graph.argument_values == {'namespace': 'delfly1', 'rate': '1.0', 'who': 'me'}
    text = show_arguments(graph.arguments)
    assert text.startswith("Arguments (pass arguments as '<name>:=<value>'):\n\n")
    assert "    'namespace':\n        namespace of every node\n        (default: '')\n" in text
    assert "    'rate':\n        no description given\n        (default: '1.0')\n" in text
    assert "    'who':\n        no default\n        (required: no default)" in text


@pytest.mark.node
def test_launch_argument_problems_are_all_reported(tmp_path):
    with pytest.raises(GraphError) as caught:
        parse_graph(graph_data(), tmp_path / 'g.yaml', {'typo': 'x'})
    problems = '\n'.join(caught.value.problems)
    assert "launch argument 'typo' is not declared" in problems
    assert "launch argument 'who' has no default: give who:=VALUE" in problems
    with pytest.raises(GraphError, match=r'\$\(var nope\): no such argument'):
        data = graph_data()
        data['processes'][0]['command'].append('$(var nope)')
        parse_graph(data, tmp_path / 'g.yaml', {'who': 'x'})
    assert parse_launch_arguments(['a:=1', 'b:=x:=y']) == {'a': '1', 'b': 'x:=y'}
    with pytest.raises(GraphError, match='launch arguments are name:=value'):
        parse_launch_arguments(['a=1'])


@pytest.mark.node
def test_a_parameter_from_a_launch_argument_has_the_yaml_type(tmp_path, monkeypatch):
    data = {
        'arguments': {'rate': {'default': '2.0'}, 'seed': {'default': '7'}},
        'processes': [
            {
                'name': 'sim',
                'package': 'fakepkg',
                'executable': 'node',
                'parameters': {
                    'rate': '$(var rate)',
                    'seed': '$(var seed)',
                    'tag': 's$(var seed)',
                },
            }
        ],
    }
    prefix = tmp_path / 'prefix'
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages').mkdir(parents=True)
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'fakepkg').touch()
    node = prefix / 'lib' / 'fakepkg' / 'node'
    node.parent.mkdir(parents=True)
    node.write_text('#!/bin/sh\n')
    node.chmod(0o755)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    spec = parse_graph(data, tmp_path / 'g.yaml').process('sim')
    assert spec.parameters == {'rate': 2.0, 'seed': 7, 'tag': 's7'}


def write_graph_file(tmp_path: Path) -> Path:
    path = tmp_path / 'g.yaml'
    path.write_text(yaml.safe_dump(graph_data()))
    return path


@pytest.mark.integration
def test_launch_cli_arguments_show_args_and_ros_args(tmp_path):
    path = write_graph_file(tmp_path)
    done = delfly('launch', str(path), '--show-args')
    assert done.returncode == 0 and "    'who':" in done.stdout, done.stderr
    done = delfly('launch', str(path), 'who:=you', '--print', '--log-dir', str(tmp_path / 'l'))
    assert done.returncode == 0 and done.stdout.endswith('echo you at 1.0\n'), done.stderr
    done = delfly('launch', str(path), 'who:=x', '--ros-args', '-r', '__ns:=/delfly1', '--print')
    assert done.returncode == 0, done.stderr
    refused = delfly('launch', str(path), 'who:=x', '--ros-args', '-p', 'a:=1', '--', '--print')
    assert refused.returncode == 2
    assert '--ros-args -p a:=1: only -r __ns:=/NAMESPACE is taken here' in refused.stderr
    no_ns = tmp_path / 'plain.yaml'
    no_ns.write_text(yaml.safe_dump({'processes': [{'name': 'a', 'command': ['true']}]}))
    done = delfly('launch', str(no_ns), '--ros-args', '-r', '__ns:=/d1')
    assert done.returncode == 2 and "declares no 'namespace' argument" in done.stderr
    done = delfly('launch', str(path), 'typo:=1', 'who:=x', '--print')
    assert done.returncode == 2 and "launch argument 'typo' is not declared" in done.stderr


@pytest.mark.integration
def test_namespace_from_ros_args_reaches_the_nodes(tmp_path):
    """An installed graph with a namespace argument: -r __ns:= becomes the node namespace."""
    done = delfly('launch', 'sim_learning', '--ros-args', '-r', '__ns:=/delfly1', '--print')
    if done.returncode == 2 and 'no such graph' in done.stderr:
        pytest.skip('workspace not built')
    assert done.returncode == 0, done.stderr
    commands = [line for line in done.stdout.splitlines() if not line.startswith('  ')]
    assert commands and all('-r __ns:=/delfly1 ' in line for line in commands), done.stdout


# -- shell completion -----------------------------------------------------------------------------


@pytest.mark.integration
def test_argcomplete_completes_verbs_and_options(tmp_path):
    pytest.importorskip('argcomplete')

    def complete(line: str) -> list[str]:
        out = tmp_path / 'completions'
        subprocess.run(
            [sys.executable, '-m', 'delfly_bringup.cli'],
            env={
                **os.environ,
                '_ARGCOMPLETE': '1',
                '_ARGCOMPLETE_IFS': '\n',
                'COMP_LINE': line,
                'COMP_POINT': str(len(line)),
                '_ARGCOMPLETE_STDOUT_FILENAME': str(out),
            },
            capture_output=True,
            timeout=60,
        )
        return out.read_text().split('\n')

    assert {'param', 'service', 'node'} <= {c.strip() for c in complete('delfly ')}
    assert {'dump', 'get', 'list', 'set'} <= {c.strip() for c in complete('delfly param ')}
    assert '--max-bag-size' in {c.strip() for c in complete('delfly bag record --max')}
