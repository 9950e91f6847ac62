"""The `delfly` command: run, the wrapper script, message text, rate statistics, the topic
tools against a real sim node (DDS isolated by domain id), and `delfly view` / `launch --view`."""

from __future__ import annotations

import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from delfly_bringup.cli.main import add_view_process, build_parser
from delfly_bringup.cli.rate import RateWindow
from delfly_runtime.exit_status import EXIT_CONFIG

from delfly_bringup import (
    BringupError,
    GraphError,
    executable_path,
    find_graph,
    load_graph,
)

SOURCE = Path(__file__).resolve().parents[1]
REPO = SOURCE.parents[1]
DOMAIN = os.environ['ROS_DOMAIN_ID']  # this pytest process's (conftest.py)


def cli_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (str(SOURCE), env.get('PYTHONPATH')) if p)
    env['ROS_DOMAIN_ID'] = DOMAIN
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.update(extra)
    return env


def delfly(*args: str, timeout: float = 30.0, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, '-m', 'delfly_bringup.cli', *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=cli_env(**env),
    )


@pytest.fixture
def fake_prefix(tmp_path) -> Path:
    root = tmp_path / 'prefix'
    marker = root / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'fakepkg'
    marker.parent.mkdir(parents=True)
    marker.touch()
    script = root / 'lib' / 'fakepkg' / 'show'
    script.parent.mkdir(parents=True)
    script.write_text('#!/bin/sh\necho "args: $*"\nexit 4\n')
    script.chmod(0o755)
    return root


@pytest.mark.integration
def test_run_executes_the_package_executable_with_its_arguments(fake_prefix):
    done = delfly(
        'run',
        'fakepkg',
        'show',
        'a',
        '--ros-args',
        '-p',
        'x:=1',
        AMENT_PREFIX_PATH=str(fake_prefix),
    )
    assert (done.returncode, done.stdout) == (4, 'args: a --ros-args -p x:=1\n')
    done = delfly('run', 'fakepkg', AMENT_PREFIX_PATH=str(fake_prefix))
    assert (done.returncode, done.stdout) == (0, 'show\n')
    done = delfly('run', 'fakepkg', 'nope', AMENT_PREFIX_PATH=str(fake_prefix))
    assert done.returncode == 2 and "no executable 'nope' (it has: show)" in done.stderr
    done = delfly('run', 'ghost', 'x', AMENT_PREFIX_PATH=str(fake_prefix))
    assert done.returncode == 2 and "package 'ghost' not found" in done.stderr


@pytest.mark.integration
@pytest.mark.skipif(not (REPO / '.venv' / 'bin' / 'python').exists(), reason='no workspace')
def test_the_wrapper_script_runs_the_cli(fake_prefix):
    done = subprocess.run(
        [str(REPO / 'tools' / 'bin' / 'delfly'), 'run', 'fakepkg'],
        capture_output=True,
        text=True,
        timeout=30,
        env=cli_env(AMENT_PREFIX_PATH=str(fake_prefix)),
    )
    assert (done.returncode, done.stdout) == (0, 'show\n'), done.stderr


@pytest.mark.node
def test_topic_options_parse():
    args = build_parser().parse_args(
        ['topic', 'echo', 'learner/status', '--qos-durability', 'transient_local', '--once']
    )
    assert (args.verb, args.topic, args.qos_durability, args.once) == (
        'echo',
        'learner/status',
        'transient_local',
        True,
    )
    with pytest.raises(SystemExit):
        build_parser().parse_args(['topic', 'hz', 'x', '--qos-reliability', 'sometimes'])
    # ros2's spellings: the type as a positional argument, -w, -l/-f, --field, --csv
    args = build_parser().parse_args(
        [
            'topic',
            'echo',
            '/odom',
            'nav_msgs/msg/Odometry',
            '--field',
            'pose.pose',
            '--csv',
            '-l',
            '4',
        ]
    )
    assert (args.message_type, args.field, args.csv, args.max_items) == (
        'nav_msgs/msg/Odometry',
        'pose.pose',
        True,
        4,
    )
    assert build_parser().parse_args(['topic', 'hz', '/x', '-w', '5']).window == 5
    assert build_parser().parse_args(['topic', 'bw', '/x']).window == 100
    args = build_parser().parse_args(['param', 'describe', '/learner', 'k', 'merge'])
    assert args.parameter_names == ['k', 'merge']
    args = build_parser().parse_args(['param', 'load', 'learner', 'f.yaml', '--no-use-wildcard'])
    assert (args.parameter_file, args.no_use_wildcard) == ('f.yaml', True)


@pytest.mark.node
@pytest.mark.parametrize(
    ('words', 'usage'),
    [
        (['topic', 'echo', '/x', 'a/msg/B', 'extra'], 'usage: delfly topic echo '),
        (['topic', 'hz', '/x', '--bogus'], 'usage: delfly topic hz '),
        (['param', 'get', '/learner'], 'usage: delfly param get '),
        (['node', 'info', '/a', '/b'], 'usage: delfly node info '),
        (['launch', 'sim_learning', '--nope'], 'usage: delfly launch '),
        (['topic', 'nope'], 'usage: delfly topic '),
    ],
)
def test_an_argument_error_prints_the_usage_of_the_verb(words, usage, capsys):
    from delfly_bringup.cli.main import main

    with pytest.raises(SystemExit) as stopped:
        main(words)
    assert stopped.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(usage), err
    assert 'usage: delfly [-h] COMMAND' not in err


@pytest.mark.node
def test_rate_window_statistics():
    window = RateWindow(window=4)
    assert window.report() is None
    for arrival in (0.0, 0.1, 0.2, 0.3, 0.5, 0.4):  # the last one is out of order: ignored
        window.add(arrival)
    report = window.report()
    assert report.window == 4  # periods 0.1 0.1 0.1 0.2 kept of the last four
    assert report.rate == pytest.approx(1 / 0.125)
    assert (report.min_period, report.max_period) == pytest.approx((0.1, 0.2))
    assert report.std_period == pytest.approx(math.sqrt(0.001875))
    assert report.text().startswith('average rate: 8.000\n\tmin: 0.100s max: 0.200s')
    with pytest.raises(ValueError):
        RateWindow(0)


@pytest.mark.node
def test_message_text_shortens_arrays_and_nests():
    sensor_msgs = pytest.importorskip('sensor_msgs.msg')
    from delfly_bringup.cli.message_text import format_message

    image = sensor_msgs.Image(height=2, width=20, encoding='rgb8', step=60)
    image.header.frame_id = 'cam: left'
    image.data = bytes(range(120))
    text = format_message(image, max_items=4)
    assert "  frame_id: 'cam: left'" in text.splitlines()
    assert "data: [0, 1, 2, 3, '...'] # 120 items" in text
    assert "'<sequence type: uint8, length: 120>'" in format_message(image, no_arr=True)
    cloud = sensor_msgs.PointCloud2(fields=[sensor_msgs.PointField(name='x', count=1)] * 3)
    lines = format_message(cloud, max_items=2).splitlines()
    assert lines.count('- name: x') == 2 and "- '... (1 more, 3 in all)'" in lines
    odom = pytest.importorskip('nav_msgs.msg').Odometry()
    assert "covariance: '<sequence type: double, length: 36>'" in format_message(odom, True)
    reading = sensor_msgs.Range(range=math.inf, min_range=float('nan'))
    text = format_message(reading)
    assert 'range: .inf' in text and 'min_range: .nan' in text


def sim_available() -> bool:
    try:
        executable_path('delfly_sim_bridge', 'sim_node')
    except BringupError:
        return False
    return pytest.importorskip('rclpy') is not None


@pytest.fixture(scope='module', autouse=True)
def stop_the_daemon_afterwards():
    """The verbs start the discovery daemon of the module's domain: stop it at the end."""
    yield
    delfly('daemon', 'stop')


@pytest.fixture(scope='module')
def sim_node():
    if not sim_available():
        pytest.skip('delfly_sim_bridge not installed')
    popen = subprocess.Popen(
        [
            str(executable_path('delfly_sim_bridge', 'sim_node')),
            '--ros-args',
            '-r',
            '__ns:=/clitest',
            '-p',
            'real_time_factor:=2.0',
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=cli_env(),
    )
    yield popen
    popen.send_signal(signal.SIGINT)
    try:
        popen.wait(10)
    except subprocess.TimeoutExpired:
        popen.kill()


@pytest.mark.integration
def test_topic_echo_once_and_no_arr(sim_node):
    done = delfly(
        'topic', 'echo', '/clitest/camera/image_raw', '--once', '--no-arr', '--timeout', '20'
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[-1] == '---' and lines.count('---') == 1
    assert {'width: 128', 'height: 96', 'encoding: rgb8', '  frame_id: camera'} <= set(lines)
    assert "data: '<sequence type: uint8, length: 36864>'" in lines
    done = delfly(
        'topic', 'echo', 'clitest/proximity', '--type', 'sensor_msgs/msg/Range', '--count', '2'
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.count('---\n') == 2 and done.stdout.count('radiation_type: 1') == 2


@pytest.mark.integration
def test_topic_echo_takes_the_type_as_an_argument_a_field_and_csv(sim_node):
    done = delfly('topic', 'echo', '/clitest/proximity', 'sensor_msgs/msg/Range', '--once')
    assert done.returncode == 0, done.stderr
    assert 'radiation_type: 1' in done.stdout
    done = delfly(
        'topic', 'echo', '/clitest/odom', '--field', 'pose.pose.position', '--count', '2'
    )
    assert done.returncode == 0, done.stderr
    blocks = done.stdout.split('---\n')
    assert len(blocks) == 3 and blocks[-1] == ''
    assert [line.split(':')[0] for line in blocks[0].splitlines()] == ['x', 'y', 'z']
    done = delfly('topic', 'echo', '/clitest/proximity', '--field', 'radiation_type', '--once')
    assert (done.returncode, done.stdout) == (0, '1\n---\n'), done.stderr
    done = delfly('topic', 'echo', '/clitest/proximity', '--csv', '--count', '2')
    assert done.returncode == 0, done.stderr
    rows = done.stdout.splitlines()
    # header (stamp sec, nanosec, frame_id), radiation_type, field_of_view, min, max, range,
    # variance: one line per message, no separators
    assert len(rows) == 2 and all(len(row.split(',')) == 9 for row in rows), rows
    assert rows[0].split(',')[3] == '1'
    done = delfly('topic', 'echo', '/clitest/odom', '--field', 'pose.nope', '--timeout', '10')
    assert done.returncode == 1
    assert "Invalid field 'pose.nope': pose.nope: no such field (fields: pose, covariance)" in (
        done.stderr
    )


@pytest.mark.integration
def test_topic_hz_info_and_list(sim_node):
    done = delfly('topic', 'hz', '/clitest/camera/image_raw', '--count', '2', '-w', '50')
    assert done.returncode == 0, done.stderr
    rates = [float(r) for r in re.findall(r'average rate: ([\d.]+)', done.stdout)]
    assert len(rates) == 2 and 4.0 < rates[-1] < 30.0, done.stdout  # 20 Hz asked, busy CPU
    assert re.search(r'min: [\d.]+s max: [\d.]+s std dev: [\d.]+s window: \d+', done.stdout)
    done = delfly('topic', 'info', 'clitest/proximity', '-v', '--spin-time', '10')
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[:3] == ['Type: sensor_msgs/msg/Range', '', 'Publisher count: 1']
    start = lines.index('Node name: delfly_sim')
    block = lines[start : start + 14]
    assert block[1:5] == [
        'Node namespace: /clitest',
        'Topic type: sensor_msgs/msg/Range',
        block[3],
        'Endpoint type: PUBLISHER',
    ] and block[3].startswith('Topic type hash: RIHS01_')
    assert re.fullmatch(r'GID: ([0-9a-f]{2}\.){15}[0-9a-f]{2}', block[5]), block[5]
    assert block[6:] == [
        'QoS profile:',
        '  Reliability: BEST_EFFORT',
        block[8],
        '  Durability: VOLATILE',
        '  Lifespan: Infinite',
        '  Deadline: Infinite',
        '  Liveliness: AUTOMATIC',
        '  Liveliness lease duration: Infinite',
    ] and block[8].startswith('  History (Depth): ')
    plain = delfly('topic', 'info', 'clitest/proximity')
    assert plain.stdout.splitlines()[:2] == ['Type: sensor_msgs/msg/Range', 'Publisher count: 1']
    done = delfly('topic', 'list', '-t', '--spin-time', '3')
    assert '/clitest/odom [nav_msgs/msg/Odometry]' in done.stdout.splitlines()
    done = delfly('topic', 'info', '/clitest/nothing_here', '--spin-time', '0.3')
    assert done.returncode == 1 and "Unknown topic '/clitest/nothing_here'" in done.stderr


@pytest.mark.integration
def test_topic_type_find_and_bw(sim_node):
    done = delfly('topic', 'type', 'clitest/odom')
    assert (done.returncode, done.stdout) == (0, 'nav_msgs/msg/Odometry\n'), done.stderr
    done = delfly('topic', 'type', '/clitest/none', '--spin-time', '0.3')
    assert done.returncode == 1 and "Unknown topic '/clitest/none'" in done.stderr
    done = delfly('topic', 'find', 'sensor_msgs/msg/Range')
    assert {'/clitest/proximity', '/clitest/ground_truth/range'} <= set(done.stdout.split())
    done = delfly('topic', 'find', 'nav_msgs/Odometry')  # pkg/Type is taken for pkg/msg/Type
    assert done.stdout.split() == ['/clitest/ground_truth/odom', '/clitest/odom']
    assert delfly('topic', 'find', 'nav_msgs/msg/Odometry', '-c').stdout == '2\n'
    done = delfly('topic', 'bw', '/clitest/camera/image_raw', '--count', '2', '-w', '20')
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == 'Subscribed to [/clitest/camera/image_raw]'
    reports = re.findall(r'^([\d.]+) (KB|MB)/s from (\d+) messages$', done.stdout, re.MULTILINE)
    assert len(reports) == 2, done.stdout
    # 128x96 rgb8 frames: 36864 bytes of pixels and a small header each
    sizes = re.findall(r'Message size mean: ([\d.]+) KB min: ([\d.]+) KB', done.stdout)
    assert sizes and 36.8 < float(sizes[-1][0]) < 37.2, done.stdout


@pytest.mark.integration
def test_the_verbs_answer_the_same_without_the_daemon(sim_node):
    for words in (
        ['topic', 'type', '/clitest/odom'],
        ['topic', 'find', 'sensor_msgs/msg/Range'],
        ['node', 'list'],
    ):
        with_daemon = delfly(*words)
        without = delfly(*words, '--no-daemon', '--spin-time', '3')
        assert with_daemon.returncode == without.returncode == 0, without.stderr
        assert with_daemon.stdout == without.stdout, words
    done = delfly('topic', 'info', '-v', '/clitest/proximity', '--no-daemon')
    assert done.returncode == 0 and 'Node name: delfly_sim' in done.stdout, done.stderr
    # no daemon can be had (no folder for its socket): the verb discovers by itself, and says so
    done = delfly('topic', 'type', '/clitest/odom', XDG_RUNTIME_DIR='/proc/no/such/folder')
    assert (done.returncode, done.stdout) == (0, 'nav_msgs/msg/Odometry\n'), done.stderr
    assert done.stderr.startswith('delfly: no daemon (no folder for the daemon')


@pytest.mark.integration
def test_topic_echo_gets_a_latched_message_with_adapted_qos():
    rclpy = pytest.importorskip('rclpy')
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    os.environ['ROS_DOMAIN_ID'] = DOMAIN
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node('latcher', context=ctx)
        qos = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        node.create_publisher(String, 'status_latched', qos).publish(String(data='learned'))
        done = delfly('topic', 'echo', 'status_latched', '--once', '--timeout', '15')
        assert (done.returncode, done.stdout) == (0, 'data: learned\n---\n'), done.stderr
        done = delfly(
            'topic', 'echo', 'status_latched', '--qos-durability', 'volatile', '--timeout', '4'
        )
        assert done.returncode == 1 and 'no message on /status_latched' in done.stderr
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


# -- delfly view and delfly launch --view ---------------------------------------------------


@pytest.mark.integration
def test_launch_view_adds_the_view_process_to_the_graph() -> None:
    result = delfly('launch', 'sim_learning', '--view', '--print')
    assert result.returncode == 0, result.stderr
    commands = [line for line in result.stdout.splitlines() if not line.startswith('  ')]
    lines = {line.split(':', 1)[0]: line for line in commands}  # '  ': a params file shown
    assert set(lines) == {'sim', 'histogram', 'proximity', 'learner', 'avoidance', 'view'}
    assert '/view_node --ros-args -r __node:=view -r __ns:=/ ' in lines['view']
    without = delfly('launch', 'sim_learning', '--print')
    assert 'view' not in {
        line.split(':', 1)[0] for line in without.stdout.splitlines() if not line.startswith('  ')
    }


@pytest.mark.integration
def test_launch_view_takes_set_and_launch_arguments(tmp_path) -> None:
    """`--set view.*` reaches the view (it was 'no process view'), and launch arguments may
    follow the options (`--view namespace:=delfly1`: argparse refused them)."""
    result = delfly(
        'launch', 'sim_learning', '--view', 'namespace:=delfly1', 'rate:=2.0',
        '--set', 'view.port=9911', '--set', 'view.client_publish=true',
        '--log-dir', str(tmp_path), '--print',
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    lines = {
        line.split(':', 1)[0]: line
        for line in result.stdout.splitlines()
        if not line.startswith('  ')
    }
    assert '-r __ns:=/delfly1 ' in lines['view'] and '-r __ns:=/delfly1 ' in lines['sim']
    # the params files it would write are printed below the view's command
    shown = result.stdout.split(lines['view'], 1)[1].split('\n', 1)[1]
    shown = '\n'.join(line[2:] for line in shown.splitlines() if line.startswith('  '))
    overrides = yaml.safe_load(shown.split('(written at launch):')[-1])
    values = overrides['/delfly1/view']['ros__parameters']
    assert (values['port'], values['client_publish']) == (9911, True)
    unknown = delfly('launch', 'sim_learning', '--view', 'bogus:=1', '--print')
    assert unknown.returncode == 2 and "launch argument 'bogus' is not declared" in unknown.stderr
    stray = delfly('launch', 'sim_learning', '--view', 'stray', '--print')
    assert stray.returncode == 2 and 'unrecognized arguments: stray' in stray.stderr


@pytest.mark.node
def test_the_view_joins_the_graphs_namespace_once() -> None:
    graph = load_graph(find_graph('sim_learning'))
    graph.namespace = '/delfly1'
    add_view_process(graph, {'port': 9000})
    view = graph.process('view')
    assert view.namespace == '/delfly1'
    assert view.parameters['port'] == 9000 and view.required is False
    with pytest.raises(GraphError, match="a process named 'view'"):
        add_view_process(graph)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


@pytest.mark.integration
def test_delfly_view_serves_until_ctrl_c() -> None:
    port = free_port()
    process = subprocess.Popen(
        [sys.executable, '-m', 'delfly_bringup.cli', 'view', '--port', str(port)]
        + ['--http-port', '-1'],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=cli_env(),
    )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                socket.create_connection(('127.0.0.1', port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.2)
        else:
            pytest.fail('delfly view never listened')
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=20)
    finally:
        process.kill()
    assert process.returncode == 0, output
    assert f'live view on ws://127.0.0.1:{port} (Foxglove' in output


@pytest.mark.integration
def test_delfly_view_refuses_a_port_in_use_with_the_reason() -> None:
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = delfly('view', '--port', str(port), '--http-port', '-1')
    assert result.returncode == EXIT_CONFIG  # a start-up error: one line, never respawned
    assert f'cannot start: cannot serve on 127.0.0.1:{port}' in result.stderr + result.stdout
    assert 'Traceback' not in result.stderr
