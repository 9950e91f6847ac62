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
from delfly_bringup.cli.main import add_view_process, build_parser
from delfly_bringup.cli.rate import RateWindow
from delfly_ssl_learner.runtime.exit_status import EXIT_CONFIG

from delfly_bringup import (
    BringupError,
    GraphError,
    executable_path,
    find_graph,
    load_graph,
)

SOURCE = Path(__file__).resolve().parents[1]
REPO = SOURCE.parents[1]
DOMAIN = str(100 + os.getpid() % 100)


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


def test_topic_hz_info_and_list(sim_node):
    done = delfly('topic', 'hz', '/clitest/camera/image_raw', '--count', '2', '--window', '50')
    assert done.returncode == 0, done.stderr
    rates = [float(r) for r in re.findall(r'average rate: ([\d.]+)', done.stdout)]
    assert len(rates) == 2 and 4.0 < rates[-1] < 30.0, done.stdout  # 20 Hz asked, busy CPU
    assert re.search(r'min: [\d.]+s max: [\d.]+s std dev: [\d.]+s window: \d+', done.stdout)
    done = delfly('topic', 'info', 'clitest/proximity', '-v', '--spin-time', '10')
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[:2] == ['Type: sensor_msgs/msg/Range', 'Publisher count: 1']
    assert '/clitest/delfly_sim: sensor_msgs/msg/Range, best_effort, volatile' in done.stdout
    done = delfly('topic', 'list', '-t', '--spin-time', '3')
    assert '/clitest/odom [nav_msgs/msg/Odometry]' in done.stdout.splitlines()
    done = delfly('topic', 'info', '/clitest/nothing_here', '--spin-time', '0.3')
    assert done.returncode == 1 and 'unknown topic /clitest/nothing_here' in done.stderr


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


def test_launch_view_adds_the_view_process_to_the_graph() -> None:
    result = delfly('launch', 'sim_learning', '--view', '--print')
    assert result.returncode == 0, result.stderr
    lines = {line.split(':', 1)[0]: line for line in result.stdout.splitlines()}
    assert set(lines) == {'sim', 'histogram', 'proximity', 'learner', 'avoidance', 'view'}
    assert '/view_node --ros-args -r __node:=view -r __ns:=/ ' in lines['view']
    without = delfly('launch', 'sim_learning', '--print')
    assert 'view' not in {line.split(':', 1)[0] for line in without.stdout.splitlines()}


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


def test_delfly_view_refuses_a_port_in_use_with_the_reason() -> None:
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = delfly('view', '--port', str(port), '--http-port', '-1')
    assert result.returncode == EXIT_CONFIG  # a start-up error: one line, never respawned
    assert f'cannot start: cannot serve on 127.0.0.1:{port}' in result.stderr + result.stdout
    assert 'Traceback' not in result.stderr
