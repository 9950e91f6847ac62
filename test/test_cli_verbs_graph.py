"""The `delfly` verbs against a running graph: a learner and a proximity node as separate
processes (the project's launcher), each verb run as its own `delfly` process over DDS, the
results checked here through a probe node or the learner's files.

One graph serves the module (start-up dominates on a busy machine); it runs in a domain of
its own, which every test of the module uses.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import yaml
from delfly_runtime.qos import RELIABLE, STATUS
from graph_helpers import Probe, RunningGraph
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from delfly_ssl_msgs.msg import LearnerStatus

pytestmark = pytest.mark.integration
DOMAIN = str(1 + (int(os.environ.get('ROS_DOMAIN_ID', '1')) + 101) % 200)


def delfly(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, '-m', 'delfly_bringup.cli', *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, 'ROS_DOMAIN_ID': DOMAIN},
    )


@pytest.fixture(autouse=True)
def own_ros_domain(monkeypatch):
    """Every test of this module in the module graph's domain (overrides the conftest's)."""
    monkeypatch.setenv('ROS_DOMAIN_ID', DOMAIN)
    yield


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('verbs')
    os.environ['ROS_DOMAIN_ID'] = DOMAIN
    processes = [
        {
            'name': 'learner',
            'package': 'delfly_ssl_learner',
            'executable': 'learner_node',
            'parameters': {
                'model_directory': str(tmp / 'models'),
                'status_period': 0.2,
                'dictionary_id': 'cli-test',  # the dictionary of the frame published below
            },
        },
        {'name': 'proximity', 'package': 'delfly_ssl_learner', 'executable': 'proximity_node'},
    ]
    running = RunningGraph(processes, tmp / 'logs')
    running.models = tmp / 'models'
    with running:
        probe = Probe('verbs_probe')
        try:
            # The moment the issue measured: right after the nodes appear, not later.
            up = probe.spin_until(
                lambda: (
                    {'learner', 'proximity'}
                    <= {name for name, _ in probe.node.get_node_names_and_namespaces()}
                ),
                timeout=60,
            )
            assert up, running.log()
        finally:
            probe.close()
        yield running
        delfly('daemon', 'stop')
    assert running.status == 0, running.log()


def test_topic_info_right_after_start_sees_both_ends(graph):
    done = delfly('topic', 'info', '/near_collision', '-v')
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == 'Type: delfly_ssl_msgs/msg/NearCollision'
    assert 'Publisher count: 1' in lines and 'Subscription count: 1' in lines, (
        done.stdout + graph.log()
    )
    # -v: each endpoint as ros2 prints it: node, type, type hash, GID, the whole QoS profile
    subscriber = lines.index('Node name: learner')
    assert lines[subscriber : subscriber + 3] == [
        'Node name: learner',
        'Node namespace: /',
        'Topic type: delfly_ssl_msgs/msg/NearCollision',
    ]
    assert lines[subscriber + 4] == 'Endpoint type: SUBSCRIPTION'
    assert lines[subscriber + 5].startswith('GID: ') and lines[subscriber + 6] == 'QoS profile:'
    assert '  Reliability: RELIABLE' in lines and '  Deadline: Infinite' in lines


def test_node_list_and_info(graph):
    done = delfly('node', 'list')
    assert done.returncode == 0, done.stderr
    nodes = done.stdout.splitlines()
    assert {'/learner', '/proximity'} <= set(nodes) and nodes == sorted(nodes), graph.log()
    assert not any(name.rsplit('/', 1)[-1].startswith('_') for name in nodes)  # hidden ones
    done = delfly('node', 'info', '/learner')
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == '/learner'
    sections = [line.strip() for line in lines if not line.startswith('    ')][1:]
    assert sections == [
        'Subscribers:',
        'Publishers:',
        'Service Servers:',
        'Service Clients:',
        'Action Servers:',
        'Action Clients:',
    ]
    text = done.stdout
    subscribers = text[text.index('Subscribers:') : text.index('Publishers:')]
    assert '    /near_collision: delfly_ssl_msgs/msg/NearCollision' in subscribers
    servers = text[text.index('Service Servers:') : text.index('Service Clients:')]
    assert '    /learner/save: delfly_ssl_msgs/srv/SaveModel' in servers
    done = delfly('node', 'info', '/nobody', '--spin-time', '0.5')
    assert done.returncode == 1 and 'node /nobody not found' in done.stderr


def test_param_list_get_set_dump(graph):
    done = delfly('param', 'list', '/learner')
    assert done.returncode == 0, done.stderr
    assert {'  k', '  default_speed', '  model_directory'} <= set(done.stdout.splitlines())
    done = delfly('param', 'list', '--param-type', '--filter', '^k$', 'learner')
    assert done.stdout.splitlines() == ['  k (type: integer)'], done.stdout
    assert delfly('param', 'get', '/learner', 'k').stdout == 'Integer value is: 5\n'
    done = delfly('param', 'set', '/learner', 'default_speed', '0.6')
    assert (done.returncode, done.stdout) == (0, 'Set parameter successful\n'), done.stderr
    assert delfly('param', 'get', '/learner', 'default_speed').stdout == 'Double value is: 0.6\n'
    refused = delfly('param', 'set', '/learner', 'autosave_period', '-1.0')
    assert refused.returncode == 1 and 'Set parameter failed' in refused.stderr
    assert 'autosave_period' in refused.stderr  # the node's own reason
    read_only = delfly('param', 'set', '/learner', 'capacity', '7')
    assert read_only.returncode == 1 and 'read-only' in read_only.stderr
    done = delfly('param', 'set', '/learner', 'k', '7')  # a tuning parameter: at run time
    assert (done.returncode, done.stdout) == (0, 'Set parameter successful\n'), done.stderr
    assert delfly('param', 'get', '/learner', 'k').stdout == 'Integer value is: 7\n'
    delfly('param', 'set', '/learner', 'k', '5')
    done = delfly('param', 'get', '/learner', 'no_such_parameter')
    assert (done.returncode, done.stdout) == (1, 'Parameter not set.\n')
    done = delfly('param', 'dump', '/learner')
    assert done.returncode == 0, done.stderr
    dumped = yaml.safe_load(done.stdout)['/learner']['ros__parameters']
    assert dumped['default_speed'] == 0.6 and dumped['k'] == 5
    assert dumped['model_directory'] == str(graph.models)
    everyone = delfly('param', 'list')
    assert {'/learner:', '/proximity:'} <= set(everyone.stdout.splitlines()), everyone.stderr


def test_param_set_of_a_parameter_the_node_lacks_names_it(graph):
    done = delfly('param', 'set', '/learner', 'nonexistent', '1')
    assert done.returncode == 1
    assert done.stderr.startswith(
        "Set parameter failed: parameter 'nonexistent' does not exist on /learner"
    ), done.stderr
    assert '[]' not in done.stderr  # rclpy's own reason was 'undeclared parameter(s): []'
    done = delfly('param', 'set', '/learner', 'defualt_speed', '0.5')
    assert "did you mean 'default_speed'?" in done.stderr, done.stderr


def test_param_describe_delete_and_load(graph, tmp_path):
    done = delfly('param', 'describe', '/learner', 'capacity', 'k', 'default_speed')
    assert done.returncode == 0, done.stderr
    assert done.stdout == (
        'Parameter name: capacity\n'
        '  Type: integer\n'
        '  Description: stored points of knn_clustered and knn_fifo\n'
        '  Constraints:\n'
        '    Read only: true\n'
        '    Additional constraints: 1..200000\n'
        'Parameter name: k\n'
        '  Type: integer\n'
        '  Description: neighbours averaged by the k-NN learners\n'
        '  Constraints:\n'
        '    Additional constraints: 1..1000\n'
        'Parameter name: default_speed\n'
        '  Type: double\n'
        '  Description: speed for labelling without odometry, m/s\n'
        '  Constraints:\n'
        '    Additional constraints: a finite number > 0\n'
    )
    missing = delfly('param', 'describe', '/learner', 'nope')
    assert missing.returncode == 1 and "parameter 'nope' does not exist on /learner" in (
        missing.stderr
    )
    refused = delfly('param', 'delete', '/learner', 'default_speed')
    assert (refused.returncode, refused.stdout) == (1, '')
    assert refused.stderr.startswith('Deleting parameter failed: '), refused.stderr
    assert delfly('param', 'get', '/learner', 'default_speed').returncode == 0  # still there
    params = tmp_path / 'more.yaml'
    params.write_text(
        '/**/learner:\n  ros__parameters:\n    default_speed: 0.65\n    capacity: 300\n'
        '/**/proximity:\n  ros__parameters:\n    trigger_distance: 9.0\n'
        '/**:\n  ros__parameters:\n    autosave_period: 45.0\n'
    )
    done = delfly('param', 'load', '/learner', str(params))
    assert done.returncode == 1  # capacity is read-only
    assert done.stdout.splitlines() == [
        'Set parameter default_speed successful',
        'Set parameter autosave_period successful',
    ], done.stdout
    assert done.stderr.startswith('Set parameter capacity failed: '), done.stderr
    assert delfly('param', 'get', '/learner', 'default_speed').stdout == 'Double value is: 0.65\n'
    assert delfly('param', 'get', '/learner', 'autosave_period').stdout == (
        'Double value is: 45.0\n'
    )
    done = delfly('param', 'load', '/learner', str(params), '--no-use-wildcard')
    assert 'autosave_period' not in done.stdout + done.stderr
    assert delfly('param', 'get', '/proximity', 'trigger_distance').stdout != (
        'Double value is: 9.0\n'
    )  # the proximity key was not the learner's
    missing = delfly('param', 'load', '/learner', str(tmp_path / 'none.yaml'))
    assert missing.returncode == 1 and 'does not exist' in missing.stderr


def test_the_daemon_is_per_domain_and_stops_on_request(graph):
    delfly('node', 'list')  # the verbs start it on first use
    status = delfly('daemon', 'status')
    assert status.returncode == 0 and f'ROS_DOMAIN_ID {DOMAIN},' in status.stdout, status.stdout
    pid = int(status.stdout.split('(pid ')[1].split(',')[0])
    other = str(1 + (int(DOMAIN) + 50) % 200)
    elsewhere = subprocess.run(
        [sys.executable, '-m', 'delfly_bringup.cli', 'node', 'list', '--spin-time', '1'],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, 'ROS_DOMAIN_ID': other},
    )
    try:
        assert elsewhere.returncode == 0, elsewhere.stderr
        assert '/learner' not in elsewhere.stdout  # another domain's daemon: not this graph
        other_status = subprocess.run(
            [sys.executable, '-m', 'delfly_bringup.cli', 'daemon', 'status'],
            capture_output=True,
            text=True,
            timeout=30,
            env={**os.environ, 'ROS_DOMAIN_ID': other},
        )
        assert f'ROS_DOMAIN_ID {other},' in other_status.stdout
        assert f'(pid {pid},' not in other_status.stdout
        # another discovery range, same domain: another daemon too
        subnet = subprocess.run(
            [sys.executable, '-m', 'delfly_bringup.cli', 'daemon', 'status'],
            capture_output=True,
            text=True,
            timeout=30,
            env={**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'},
        )
        assert subnet.returncode == 1 and subnet.stdout == 'The daemon is not running\n'
    finally:
        subprocess.run(
            [sys.executable, '-m', 'delfly_bringup.cli', 'daemon', 'stop'],
            capture_output=True,
            timeout=30,
            env={**os.environ, 'ROS_DOMAIN_ID': other},
        )
    assert delfly('daemon', 'stop').stdout == 'The daemon has been stopped\n'
    assert delfly('daemon', 'status').returncode == 1
    assert delfly('daemon', 'stop').stdout == 'The daemon is not running\n'
    # the next verb starts a fresh one, which sees the graph again
    done = delfly('node', 'list')
    assert '/learner' in done.stdout.splitlines(), done.stderr
    assert delfly('daemon', 'start').stdout == 'The daemon is already running\n'


def test_service_list_and_call_save_reset_load(graph):
    done = delfly('service', 'list', '-t')
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert '/learner/save [delfly_ssl_msgs/srv/SaveModel]' in lines
    assert '/learner/reset [std_srvs/srv/Trigger]' in lines
    assert delfly('service', 'type', '/learner/load').stdout == 'delfly_ssl_msgs/srv/LoadModel\n'
    empty = delfly('service', 'call', '/learner/save', 'delfly_ssl_msgs/srv/SaveModel')
    assert 'success=False' in empty.stdout and 'nothing to save' in empty.stdout, empty.stdout
    # One histogram frame (published with topic pub) gives the learner something to save.
    frame = (
        '{header: {stamp: {sec: 1}}, dictionary_id: cli-test, '
        'histograms: [{region: front, num_patches: 70, bins: [0.25, 0.25, 0.5]}]}'
    )
    done = delfly(
        'topic', 'pub', '-t', '1', '/textons/histograms',
        'delfly_ssl_msgs/msg/TextonHistogramArray', frame,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    done = delfly(
        'service', 'call', '/learner/save', 'delfly_ssl_msgs/srv/SaveModel', '{path: c.json}'
    )
    assert done.returncode == 0, done.stderr
    # ros2's wait line comes first when the service is not discovered yet
    assert done.stdout.removeprefix('waiting for service to become available...\n').startswith(
        "requester: making request: delfly_ssl_msgs.srv.SaveModel_Request(path='c.json')\n\n"
        'response:\ndelfly_ssl_msgs.srv.SaveModel_Response(success=True'
    ), done.stdout
    assert (graph.models / 'default' / 'c.json').is_file()  # inside the vehicle's folder
    done = delfly('service', 'call', 'learner/reset', 'std_srvs/srv/Trigger')
    assert 'std_srvs.srv.Trigger_Response(success=True' in done.stdout, done.stderr
    done = delfly(
        'service', 'call', '/learner/load', 'delfly_ssl_msgs/srv/LoadModel', 'path: c.json'
    )
    assert 'LoadModel_Response(success=True' in done.stdout, done.stdout + done.stderr
    bad = delfly('service', 'call', '/learner/save', 'delfly_ssl_msgs/srv/SaveModel', '{pth: x}')
    assert bad.returncode == 1 and 'pth: no such field (fields: path)' in bad.stderr
    absent = delfly('service', 'call', '/nobody/x', 'std_srvs/srv/Trigger', '--timeout', '1')
    assert absent.returncode == 1 and 'not available within 1 s' in absent.stderr


def test_topic_pub_reaches_the_learner_and_a_subscriber(graph):
    probe = Probe('pub_probe')
    try:
        statuses = probe.collect(LearnerStatus, 'learner/status', STATUS)
        assert probe.spin_until(lambda: bool(statuses), timeout=30)
        before = statuses[-1].near_collisions
        done = delfly(
            'topic',
            'pub',
            '--once',
            '/near_collision',
            'delfly_ssl_msgs/msg/NearCollision',
            '{header: {stamp: {sec: 4}}, trigger_distance: 0.5, speed: 0.55}',
        )
        assert done.returncode == 0, done.stderr
        out = done.stdout.removeprefix('Waiting for at least 1 matching subscription(s)...\n')
        assert out.startswith('publisher: beginning loop\npublishing #1: '), out
        assert probe.spin_until(lambda: statuses[-1].near_collisions == before + 1, timeout=20), (
            statuses[-1]
        )
        # Latched on both ends: the verb waits until it has matched the subscriber, but the
        # subscriber may match the verb's writer a moment later and, volatile, would miss the
        # first message (DDS's race, ros2's verb has it too; seen under load in CI).
        latched = QoSProfile(
            depth=10,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        received = probe.collect(String, 'cli_pub', latched)
        done = delfly(
            'topic',
            'pub',
            '-t',
            '3',
            '-r',
            '20',
            '--qos-durability',
            'transient_local',
            '--keep-alive',
            '3',
            'cli_pub',
            'std_msgs/String',
            'data: hi',
        )
        assert done.returncode == 0, done.stderr
        assert probe.spin_until(lambda: len(received) == 3, timeout=10), received
        assert {message.data for message in received} == {'hi'}
        bad = delfly('topic', 'pub', '--once', 'x', 'std_msgs/msg/String', '{data: [1]}')
        assert bad.returncode == 1 and 'data' in bad.stderr
    finally:
        probe.close()


def test_bag_record_all_then_info_and_play(graph, tmp_path):
    """record -a (split by size) while the test publishes, info on the result, play it back."""
    probe = Probe('bag_probe')
    bag = tmp_path / 'bag'
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'delfly_bringup.cli', 'bag', 'record', '-a', '-x', 'rosout',
         '-o', str(bag), '-b', '20000', '--compression-mode', 'none'],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, 'ROS_DOMAIN_ID': DOMAIN},
    )  # fmt: skip
    try:
        # A history deep enough for all 200: the recorder's reader may match this writer a
        # moment after the writer has matched it (DDS's race), and reliable repair then
        # resends what the history still holds.
        publisher = probe.node.create_publisher(String, 'bagged', 250)
        assert probe.spin_until(lambda: publisher.get_subscription_count() > 0, timeout=40)
        probe.spin_for(0.5)
        for index in range(200):
            publisher.publish(String(data=f'{index:04d}' + 'x' * 500))
            probe.spin_for(0.01)
        probe.spin_for(1.0)
        recorder.send_signal(2)
        output, _ = recorder.communicate(timeout=20)
        assert recorder.returncode == 0 and 'Traceback' not in output, output
        done = delfly('bag', 'info', str(bag))
        assert done.returncode == 0, done.stderr
        text = done.stdout
        assert 'Topic: /bagged | Type: std_msgs/msg/String | Count: 200 |' in text, text
        assert 'Topic: /learner/status | Type: delfly_ssl_msgs/msg/LearnerStatus' in text
        assert '/rosout' not in text  # excluded by -x
        files = sorted(bag.glob('*.mcap'))
        assert len(files) > 1 and files[0].name == 'bag_0.mcap', files  # split at 20 kB
        received = probe.collect(String, 'bagged', RELIABLE)
        player = subprocess.Popen(
            [sys.executable, '-m', 'delfly_bringup.cli', 'bag', 'play', str(bag),
             '--topics', '/bagged', '--delay', '3'],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, 'ROS_DOMAIN_ID': DOMAIN},
        )  # fmt: skip
        deadline = time.monotonic() + 60
        while player.poll() is None and time.monotonic() < deadline:
            probe.spin_for(0.1)
        probe.spin_for(0.5)
        output = player.communicate(timeout=10)[0]
        assert player.returncode == 0, output
        # --delay 3 lets the reliable link match first: in order, none twice, (nearly) all.
        datas = [message.data[:4] for message in received]
        assert len(datas) >= 195 and datas == sorted(set(datas)), datas[:10]
    finally:
        if recorder.poll() is None:
            recorder.kill()
        probe.close()


def test_bag_info_of_a_missing_bag(tmp_path):
    done = delfly('bag', 'info', str(tmp_path / 'none'))
    assert done.returncode == 1 and 'does not exist' in done.stderr


def test_bag_record_needs_topics():
    done = delfly('bag', 'record')
    assert done.returncode == 2 and '-a/--all' in done.stderr


@pytest.mark.parametrize('name', ['sim_learning'])
def test_installed_graph_lists_its_arguments(name):
    done = delfly('launch', name, '--show-args')
    assert done.returncode == 0, done.stderr
    assert "    'namespace':" in done.stdout and "        (default: '1.0')" in done.stdout
