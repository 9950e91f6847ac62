"""The bridge node over real UDP on loopback: on-board histograms with their dictionary,
odom fallbacks, signing with the key file parameter, link-loss time at the default timeout."""

import math
import os
import queue
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('delfly_ssl_msgs.msg')
pytest.importorskip('delfly_ssl_learner.core.textons')

from delfly_hw_bridge.bridge_node import (  # noqa: E402
    NOT_MEASURED,
    BridgeConfigError,
    MavlinkBridgeNode,
)
from delfly_hw_bridge.emulator import (  # noqa: E402
    DelflyEmulator,
    EmulatorConfig,
    learner_histogram_source,
)
from delfly_hw_bridge.mavlink.dialect import mavlink2  # noqa: E402
from delfly_hw_bridge.mavlink.link import LinkConfig, MavlinkLink  # noqa: E402
from delfly_hw_bridge.mavlink.signing import SigningKeyError  # noqa: E402
from delfly_runtime.params import ParameterValidationError  # noqa: E402
from delfly_runtime.qos import DICTIONARY, RELIABLE, SENSOR_DATA  # noqa: E402
from delfly_ssl_learner.core.textons import (  # noqa: E402
    TextonDictionary as CoreTextonDictionary,
)
from delfly_ssl_learner.core.textons import learn_dictionary, save_dictionary  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import Twist  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Range  # noqa: E402
from textured_vehicle import TexturedVehicle  # noqa: E402

from delfly_ssl_msgs.msg import TextonDictionary, TextonHistogramArray  # noqa: E402

KEY = bytes(range(40, 72))


@pytest.fixture(scope='module')
def dictionary_file(tmp_path_factory):
    """A small dictionary learned from the vehicle's frames with the learning core's API."""
    vehicle = TexturedVehicle(seed=11)
    frames = [vehicle.step(0.1, None).image for _ in range(3)]
    dictionary = learn_dictionary(
        frames, num_textons=24, method='kmeans', patches_per_image=300, iterations=10, seed=1
    )
    path = tmp_path_factory.mktemp('textons') / 'room.textons'
    save_dictionary(dictionary, path)
    return str(path), dictionary.dictionary_id


class Graph:
    """A bridge node and a probe node on one executor, spun by the test."""

    def __init__(self, context, **params):
        self.bridge = MavlinkBridgeNode(
            context=context,
            parameter_overrides=[Parameter(k, value=v) for k, v in params.items()],
        )
        self.probe = rclpy.create_node('probe', context=context)
        self.seen = {'hist': [], 'odom': [], 'range': [], 'diag': []}
        self.probe.create_subscription(
            TextonHistogramArray, 'textons/histograms', self.seen['hist'].append, RELIABLE
        )
        self.probe.create_subscription(Odometry, 'odom', self.seen['odom'].append, SENSOR_DATA)
        self.probe.create_subscription(Range, 'proximity', self.seen['range'].append, SENSOR_DATA)
        self.probe.create_subscription(
            DiagnosticArray, 'diagnostics', self.seen['diag'].append, 10
        )
        self.cmd = self.probe.create_publisher(Twist, 'cmd_vel', RELIABLE)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.bridge)
        self.executor.add_node(self.probe)

    def spin_until(self, condition, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
            if condition():
                return True
        return False

    def values(self):
        return self.bridge.diagnostic_values()

    def close(self):
        self.executor.shutdown()
        self.bridge.destroy_node()
        self.probe.destroy_node()


def start_emulator(dictionary_path, **config):
    histograms, dictionary_id = learner_histogram_source(dictionary_path)
    config.setdefault('dictionary_id', dictionary_id)
    emulator = DelflyEmulator(
        EmulatorConfig(link='udpin:127.0.0.1:0', rate_hz=10.0, image_format='none', **config),
        TexturedVehicle(seed=5),
        histograms,
    )
    emulator.start()
    return emulator, emulator.link.transport.local_port


@pytest.mark.node
def test_onboard_histograms_reach_the_topic_and_odom_falls_back_to_vfr_hud(
    context, dictionary_file
):
    path, dictionary_id = dictionary_file
    emulator, port = start_emulator(path, odometry='vfr_hud')
    graph = Graph(context, link=f'udpout:127.0.0.1:{port}', dictionary_file=path)
    try:
        assert graph.spin_until(
            lambda: len(graph.seen['hist']) >= 3 and len(graph.seen['odom']) >= 5, 6.0
        ), graph.values()
        values = graph.values()
        speed = emulator.stats.last_frame.forward_speed
    finally:
        graph.close()
        emulator.stop()
    for msg in graph.seen['hist']:
        assert msg.dictionary_id == dictionary_id
        assert [h.region for h in msg.histograms] == ['full', 'front', 'left']
        for histogram in msg.histograms:
            assert len(histogram.bins) == 24 and histogram.num_patches > 0
            assert sum(histogram.bins) == pytest.approx(1.0, abs=1e-4)
    assert int(values['published_histograms']) >= len(graph.seen['hist'])
    # No LOCAL_POSITION_NED: odom comes from VFR_HUD, position marked as not measured.
    odom = graph.seen['odom'][-1]
    assert values['odom_source'] == 'vfr_hud' and int(values['published_odom_vfr_hud']) >= 4
    # Only the ATTITUDE before the very first VFR_HUD can have driven odom.
    assert int(values.get('published_odom_attitude', 0)) <= 1
    assert 'published_odom_local_position' not in values
    assert odom.twist.twist.linear.x == pytest.approx(speed, abs=0.15)
    assert odom.pose.covariance[0] == NOT_MEASURED and odom.twist.covariance[0] != NOT_MEASURED
    # ATTITUDE and DISTANCE_SENSOR carry time_boot_ms: stamps are vehicle time on ROS time,
    # never later than arrival; VFR_HUD has no time, so it is stamped on arrival.
    now = time.time()
    for msg in graph.seen['range'][-3:] + graph.seen['odom'][-3:]:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        assert now - 5.0 < stamp <= now


@pytest.mark.node
def test_the_board_dictionary_is_announced_latched(context, dictionary_file):
    """With dictionary_file the bridge announces it on textons/dictionary (latched), so a
    learner started later expects the dictionary of the on-board histograms; with
    announce_period 0 it is announced once only (the repeats: the next test)."""
    path, dictionary_id = dictionary_file
    graph = Graph(context, link='udpout:127.0.0.1:9', dictionary_file=path, announce_period=0.0)
    announced = []
    graph.probe.create_subscription(
        TextonDictionary, 'textons/dictionary', announced.append, DICTIONARY
    )  # joins after the one publish: only a latched message reaches it
    try:
        assert graph.spin_until(lambda: announced, 5.0)
        graph.spin_until(lambda: len(announced) > 1, 0.5)
    finally:
        graph.close()
    (msg,) = announced
    assert msg.dictionary_id == dictionary_id and msg.source == path
    assert msg.num_textons == 24 and msg.method == 'kmeans'
    textons = [msg.num_textons, msg.patch_size, msg.patch_size, 3]
    rebuilt = CoreTextonDictionary(np.reshape(msg.textons, textons))
    assert rebuilt.dictionary_id == dictionary_id
    # Without a dictionary file there are no textons to announce.
    graph = Graph(context, link='udpout:127.0.0.1:9', dictionary_id=dictionary_id)
    try:
        assert graph.bridge.count_publishers('textons/dictionary') == 0
    finally:
        graph.close()


@pytest.mark.node
def test_the_board_dictionary_announcement_is_repeated(context, dictionary_file):
    """The latched announcement is repeated every announce_period s (a late joiner whose DDS
    missed the latched copy still gets it), the same message each time."""
    path, dictionary_id = dictionary_file
    graph = Graph(context, link='udpout:127.0.0.1:9', dictionary_file=path, announce_period=0.2)
    announced = []
    graph.probe.create_subscription(
        TextonDictionary, 'textons/dictionary', announced.append, DICTIONARY
    )
    try:
        assert graph.spin_until(lambda: len(announced) >= 3, 10.0)
    finally:
        graph.close()
    assert {msg.dictionary_id for msg in announced} == {dictionary_id}
    assert len({tuple(msg.textons) for msg in announced}) == 1


@pytest.mark.node
def test_dictionary_mismatch_is_refused_and_odom_from_attitude_only(context, dictionary_file):
    path, _ = dictionary_file
    emulator, port = start_emulator(path, odometry='attitude')
    graph = Graph(context, link=f'udpout:127.0.0.1:{port}', dictionary_id='0123456789abcdef')
    try:
        assert graph.spin_until(
            lambda: (
                int(graph.values().get('rejected_dictionary_mismatch', 0)) >= 3
                and len(graph.seen['odom']) >= 3
            ),
            6.0,
        ), graph.values()
        values = graph.values()
    finally:
        graph.close()
        emulator.stop()
    assert graph.seen['hist'] == [] and 'published_histograms' not in values
    odom = graph.seen['odom'][-1]
    assert values['odom_source'] == 'attitude'
    assert math.isnan(odom.twist.twist.linear.x) and math.isnan(odom.pose.pose.position.x)
    assert odom.twist.covariance[0] == NOT_MEASURED and odom.pose.covariance[0] == NOT_MEASURED
    assert odom.pose.pose.orientation.w != 0.0 or odom.pose.pose.orientation.z != 0.0


@pytest.mark.node
def test_histograms_without_any_fingerprint_are_refused(context, dictionary_file):
    path, _ = dictionary_file
    emulator, port = start_emulator(path, dictionary_id='')
    graph = Graph(context, link=f'udpout:127.0.0.1:{port}')
    try:
        assert graph.spin_until(
            lambda: int(graph.values().get('rejected_dictionary_unknown', 0)) >= 2, 5.0
        ), graph.values()
    finally:
        graph.close()
        emulator.stop()
    assert graph.seen['hist'] == []


@pytest.mark.node
def test_bad_dictionary_file_and_key_file_stop_the_start(context, tmp_path):
    broken = tmp_path / 'broken.textons'
    broken.write_text('{"format": "delfly-ssl-textons"')
    with pytest.raises(BridgeConfigError):
        MavlinkBridgeNode(
            context=context,
            parameter_overrides=[
                Parameter('link', value='udpin:127.0.0.1:0'),
                Parameter('dictionary_file', value=str(broken)),
            ],
        )
    with pytest.raises(SigningKeyError):
        MavlinkBridgeNode(
            context=context,
            parameter_overrides=[
                Parameter('link', value='udpin:127.0.0.1:0'),
                Parameter('signing_key_file', value=str(tmp_path / 'missing.key')),
            ],
        )


def vehicle_link(port, key, frames):
    link = MavlinkLink(
        LinkConfig(
            f'udpout:127.0.0.1:{port}',
            system_id=1,
            component_id=1,
            target_system=255,
            signing_key=key,
            heartbeat_period=0.2,
        ),
        frames.put,
    )
    link.start()
    return link


@pytest.mark.node
def test_signing_through_the_node(context, tmp_path):
    key_file = tmp_path / 'mavlink.key'
    fd = os.open(key_file, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, KEY.hex().encode() + b'\n')
    os.close(fd)
    graph = Graph(context, link='udpin:127.0.0.1:0', signing_key_file=str(key_file))
    port = graph.bridge.link.transport.local_port
    frames = queue.Queue()
    try:
        # 1. A vehicle that does not sign: every heartbeat refused, the link never comes up.
        vehicle = vehicle_link(port, None, frames)
        graph.spin_until(lambda: int(graph.values()['unsigned_refused']) >= 3, 3.0)
        vehicle.stop()
        # 2. A vehicle signing with another key: refused as bad signatures.
        vehicle = vehicle_link(port, os.urandom(32), frames)
        graph.spin_until(lambda: int(graph.values()['bad_signature_refused']) >= 3, 3.0)
        vehicle.stop()
        refused = graph.values()
        assert refused['link_state'] == 'waiting' and graph.seen['range'] == []
        while not frames.empty():
            frames.get()
        # 3. The right key: accepted, and what the bridge sends back is signed.
        vehicle = vehicle_link(port, KEY, frames)
        assert graph.spin_until(lambda: graph.bridge.link.connected, 3.0)
        vehicle.send(lambda c: c.distance_sensor_encode(5, 2, 60, 44, 1, 0, 0, 0))
        twist = Twist()
        twist.linear.x = 0.5
        got = []

        def commanded():
            graph.cmd.publish(twist)
            while not frames.empty():
                got.append(frames.get())
            ids = {f.message.get_msgId() for f in got}
            return (
                graph.seen['range']
                and {
                    mavlink2.MAVLINK_MSG_ID_MANUAL_CONTROL,
                    mavlink2.MAVLINK_MSG_ID_HEARTBEAT,  # the bridge's own, at 1 Hz
                }
                <= ids
            )

        assert graph.spin_until(commanded, 3.5), graph.values()
        vehicle.stop()
        # Diagnostics (1 Hz) carry the refusal counters too.
        assert graph.spin_until(lambda: graph.seen['diag'], 2.0)
        published = {kv.key: kv.value for kv in graph.seen['diag'][-1].status[0].values}
    finally:
        graph.close()
    assert int(refused['unsigned_refused']) >= 3 and int(refused['bad_signature_refused']) >= 3
    assert int(published['unsigned_refused']) >= 3
    assert int(published['bad_signature_refused']) >= 3
    assert graph.seen['range'][-1].range == pytest.approx(0.44)
    assert got and all(f.signed for f in got)
    kinds = {f.message.get_type() for f in got}
    assert {'HEARTBEAT', 'MANUAL_CONTROL'} <= kinds
    print(
        f'\nsigning: refused {refused["unsigned_refused"]} unsigned, '
        f'{refused["bad_signature_refused"]} wrong-key; accepted {len(got)} signed frames'
    )


@pytest.mark.node
def test_link_loss_detection_time_at_the_default_timeout(context):
    graph = Graph(context, link='udpin:127.0.0.1:0')
    assert graph.bridge.get_parameter('heartbeat_timeout').value == 2.0
    port = graph.bridge.link.transport.local_port
    frames = queue.Queue()
    vehicle = MavlinkLink(  # heartbeats at the usual 1 Hz
        LinkConfig(f'udpout:127.0.0.1:{port}', system_id=1, component_id=1, target_system=255),
        frames.put,
    )
    vehicle.start()
    try:
        assert graph.spin_until(lambda: graph.bridge.link.connected, 3.0)
        graph.spin_until(lambda: False, 1.2)  # a second heartbeat at least
        vehicle.stop()
        cut = time.monotonic()
        assert graph.spin_until(lambda: graph.values()['link_state'] == 'lost', 4.0)
        detected = time.monotonic() - cut
        values = graph.values()
    finally:
        graph.close()
        vehicle.stop()
    since_heartbeat = float(values['last_loss_detection_s'])
    print(
        f'\nMEASURED link-loss detection at the default 2.0 s timeout: {since_heartbeat:.3f} s '
        f'after the last heartbeat, {detected:.3f} s after the vehicle went silent '
        '(heartbeats at 1 Hz)'
    )
    assert 2.0 <= since_heartbeat < 3.0
    assert 1.0 <= detected < 3.5
    assert values['losses'] == '1'


@pytest.mark.node
def test_params_file_lists_every_parameter_with_its_default(context):
    import yaml

    path = os.path.join(os.path.dirname(__file__), '..', 'config', 'bridge.yaml')
    with open(path, encoding='utf-8') as params_file:
        document = yaml.safe_load(params_file)['/**']['mavlink_bridge']['ros__parameters']
    node = MavlinkBridgeNode(
        context=context, parameter_overrides=[Parameter('link', value='udpin:127.0.0.1:0')]
    )
    try:
        declared = {
            name: node.get_parameter(name).value
            for name in node._parameters
            if name not in ('use_sim_time', 'start_type_description_service')
        }
    finally:
        node.destroy_node()
    declared['link'] = 'udpin:0.0.0.0:14550'  # the default, overridden above to a free port
    assert set(document) == set(declared)
    for name, value in declared.items():
        assert document[name] == (list(value) if isinstance(value, list | tuple) else value), name


def _manual_controls(peer, after):
    """(arrival, neutral?) of every MANUAL_CONTROL the vehicle got after `after`."""
    return [
        (t, f.message.x == 0 and f.message.r == 0)
        for t, f in peer.received('MANUAL_CONTROL')
        if t > after
    ]


@pytest.mark.node
def test_link_loss_safe_stop_then_silence_then_resume(context):
    """Issue 10: on loss the bridge stops commanding at once, sends stop_repeats neutral
    setpoints (as for stale cmd_vel), then nothing, although cmd_vel keeps coming; it
    resumes only once heartbeats are back."""
    from link_peers import UdpPeer

    peer = UdpPeer(period=1.0).start()  # a vehicle beating at the usual 1 Hz
    graph = Graph(context, link=peer.url)
    twist = Twist()
    twist.linear.x = 0.6

    def spin(seconds, until=lambda: False):
        deadline = time.monotonic() + seconds
        next_cmd = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_cmd:
                graph.cmd.publish(twist)  # the controller never stops publishing
                next_cmd = time.monotonic() + 0.1
            graph.executor.spin_once(timeout_sec=0.02)
            if until():
                return True
        return False

    try:
        peer.beat()
        assert spin(5.0, lambda: any(not n for _, n in _manual_controls(peer, 0.0)))
        spin(1.2)
        last = peer.silent()
        assert spin(4.0, lambda: graph.values()['link_state'] == 'lost'), graph.values()
        lost = graph.values()
        # When the bridge saw the loss, on its own clock: its last heartbeat + the timeout.
        # (On a loaded machine the peer thread's last heartbeat may reach it late.)
        bridge_last = time.monotonic() - float(lost['since_heartbeat_s'])
        detected = bridge_last + float(lost['last_loss_detection_s'])
        spin(1.5)  # cmd_vel still fresh all along
        after_loss = graph.values()
        beating_again = time.monotonic()
        peer.beat()
        assert spin(4.0, lambda: graph.values()['link_state'] == 'connected')
        back = time.monotonic()
        assert spin(2.0, lambda: any(not n for _, n in _manual_controls(peer, back)))
    finally:
        graph.close()
        peer.close()
    # Commanding went on until the loss was seen (the contract: 2 s after the last heartbeat)
    # and not one tick longer (one 20 Hz command period, plus delivery).
    commands = [(t, n) for t, n in _manual_controls(peer, last) if t < beating_again]
    flown = [t for t, neutral in commands if not neutral]
    neutral = [t for t, is_neutral in commands if is_neutral]
    print(
        f'\nMEASURED safe stop on loss: last setpoint {max(flown) - detected:+.3f} s from the '
        f'detection, {len(neutral)} neutral setpoints within '
        f'{max(neutral) - detected if neutral else float("nan"):.3f} s '
        f"(the vehicle's last heartbeat {last - bridge_last:+.3f} s from the bridge's)"
    )
    assert lost['losses'] == '1'

    # In arrival order: setpoints, then exactly the 5 neutral ones, then nothing.
    assert [n for _, n in commands] == [False] * len(flown) + [True] * 5
    assert flown and max(flown) < detected + 0.15  # 50 ms command period + scheduling
    assert min(neutral) >= detected - 0.01
    assert max(neutral) < detected + 0.6  # at the 20 Hz command rate
    # Then silence, for the 1.5 s of fresh cmd_vel until the heartbeats came back ...
    assert max(t for t, _ in commands) == max(neutral)
    assert beating_again - max(neutral) > 1.0
    # ... and commanding resumed after them.
    assert any(not n for _, n in _manual_controls(peer, beating_again))
    assert int(after_loss['published_setpoints_neutral']) == 5
    assert int(after_loss['safe_stops']) == 1
    assert lost['transport_state'] == 'connected'  # UDP can still send: the stop went out


@pytest.mark.node
def test_diagnostics_never_say_connected_while_the_tcp_peer_is_gone(context):
    from link_peers import TcpPeer

    peer = TcpPeer(period=1.0).start()
    graph = Graph(context, link=peer.url)
    samples = []

    def watch():
        values = graph.values()
        samples.append((time.monotonic(), values['link_state'], values.get('transport_state')))
        return values['link_state'] == 'lost'

    try:
        peer.beat()
        assert graph.spin_until(lambda: graph.values()['link_state'] == 'connected', 5.0)
        graph.spin_until(lambda: False, 1.2)
        last = peer.vanish()  # the vehicle's TCP server goes away
        cut = time.monotonic()
        assert graph.spin_until(watch, 4.0), samples[-3:]
        detected = time.monotonic() - last
        graph.seen['diag'].clear()
        assert graph.spin_until(lambda: graph.seen['diag'], 2.0)
        published = graph.seen['diag'][-1].status[0]
        values = graph.values()
    finally:
        graph.close()
        peer.close()
    print(f'\nMEASURED TCP loss at the node: seen {detected:.3f} s after the last heartbeat')
    assert detected < 2.5
    late = [(t - cut, s, tr) for t, s, tr in samples if t - cut > 0.25]
    assert late and all(s != 'connected' and tr != 'connected' for _, s, tr in late), late
    assert 'reconnecting' in {s for _, s, _ in samples}
    keys = {kv.key: kv.value for kv in published.values}
    assert keys['link_state'] == 'lost' and keys['transport_state'] == 'reconnecting'
    assert float(keys['since_heartbeat_s']) >= 2.0
    assert published.level == DiagnosticStatus.ERROR
    assert values['receive_drops'] == 'not measurable'  # TCP cannot tell (flow control)


FLOOD_SENDER = r"""
import socket, sys, time
from delfly_hw_bridge.mavlink.framing import FrameEncoder
port, rate, seconds = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
enc = FrameEncoder(1, 1)
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
address = ('127.0.0.1', port)
frames = [enc.pack(enc.codec.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 1)) for i in range(512)]
start = next_heartbeat = last_heartbeat = time.monotonic()
sent = heartbeats = 0
gap = 0.0
while time.monotonic() - start < seconds:
    now = time.monotonic()
    if now >= next_heartbeat:
        sock.sendto(enc.pack(enc.codec.heartbeat_encode(16, 0, 0, 0, 4)), address)
        heartbeats += 1
        gap, last_heartbeat = max(gap, now - last_heartbeat), now
        next_heartbeat = now + 0.5
    while sent < int((now - start) * rate):
        sock.sendto(frames[sent % 512], address)
        sent += 1
    time.sleep(0.0005)
sock.sendto(enc.pack(enc.codec.heartbeat_encode(16, 0, 0, 0, 4)), address)
time.sleep(0.2)
sock.sendto(enc.pack(enc.codec.distance_sensor_encode(1, 2, 60, 42, 1, 0, 0, 0)), address)
print(sent, heartbeats, time.monotonic() - start, gap, flush=True)
"""


@pytest.mark.integration
def test_udp_flood_of_20000_frames_per_second_causes_no_false_loss(context):
    """Issue 10: every ATTITUDE becomes an odom publish, far slower than 20,000/s. On main
    the socket overflowed, heartbeats were dropped with everything else and the link was
    declared lost; now the excess is shed (counted) and heartbeats always get through."""
    import subprocess
    import sys

    # Only the proximity marker is subscribed in this process: the graph's odom subscribers
    # live in other processes, and one here would fight the link thread for the GIL.
    graph = Graph(context, link='udpin:127.0.0.1:0')
    for subscription in list(graph.probe.subscriptions):
        if subscription.topic_name != '/proximity':
            graph.probe.destroy_subscription(subscription)
    port = graph.bridge.link.transport.local_port
    seconds = 6.0
    sender = subprocess.Popen(
        [sys.executable, '-c', FLOOD_SENDER, str(port), '20000', str(seconds)],
        stdout=subprocess.PIPE,
        text=True,
    )
    states = []
    try:
        graph.spin_until(lambda: states.append(graph.values()['link_state']), seconds + 0.1)
        assert graph.spin_until(lambda: graph.seen['range'], 3.0), 'the marker never came'
        sent, heartbeats, took, gap = sender.communicate(timeout=10.0)[0].split()
        values = graph.values()
    finally:
        if sender.poll() is None:
            sender.kill()
        graph.close()
    rate = int(sent) / float(took)
    print(
        f'\nMEASURED UDP flood at the node: {rate:.0f} frames/s for {float(took):.1f} s, '
        f'odom published {values.get("published_odom", 0)}, shed {values.get("shed_reads")} '
        f'reads ({values.get("shed_bytes")} B), kernel drops {values.get("receive_drops")}, '
        f'losses {values["losses"]}, longest gap between heartbeats sent {float(gap):.2f} s'
    )
    # A vehicle beating at 2 Hz: a real loss needs the sender itself starved for > 1.5 s.
    assert float(gap) < 1.5, f'the sender was starved ({gap} s), nothing to conclude'
    assert values['losses'] == '0' and 'lost' not in states, states.count('lost')
    assert states[-1] == 'connected'
    assert rate > 10000  # the flood did happen
    # The marker sent 0.2 s after the flood arrived and was published: nothing left behind.
    assert graph.seen['range'][-1].range == pytest.approx(0.42)
    assert int(values['receive_drops']) >= 0


@pytest.mark.node
def test_limit_updates_are_validated_together_and_applied(context):
    """The parameter table refuses a contradictory limit set and applies a valid one."""
    node = MavlinkBridgeNode(
        context=context, parameter_overrides=[Parameter('link', value='udpin:127.0.0.1:0')]
    )
    try:
        refused = node.set_parameters([Parameter('min_linear_x', value=2.0)])[0]
        assert not refused.successful and 'min_linear_x' in refused.reason
        assert node.get_parameter('min_linear_x').value == 0.0
        assert node._shaper.limits.min_linear_x == 0.0
        refused = node.set_parameters([Parameter('hover_thrust', value=1.5)])[0]
        assert not refused.successful and 'hover_thrust' in refused.reason
        accepted = node.set_parameters([Parameter('max_linear_x', value=0.8)])[0]
        assert accepted.successful
        assert node._shaper.limits.max_linear_x == 0.8
        read_only = node.set_parameters([Parameter('command_mode', value='attitude_target')])[0]
        assert not read_only.successful
    finally:
        node.destroy_node()


@pytest.mark.node
@pytest.mark.parametrize(
    'name, value, words',
    [
        ('command_rate_hz', 0.0, 'command_rate_hz'),
        ('command_mode', 'rc_override', 'command_mode'),
        ('link', 'carrier-pigeon:1', 'carrier-pigeon'),
        ('system_id', 0, 'system_id'),
        ('max_angular_z', -1.0, 'max_angular_z'),
    ],
)
def test_bad_start_parameters_are_refused_before_the_link_opens(context, name, value, words):
    """Each is a configuration error (EXIT_CONFIG from main), named in the reason."""
    overrides = {'link': 'udpin:127.0.0.1:0', name: value}
    with pytest.raises(ParameterValidationError, match=words):
        MavlinkBridgeNode(
            context=context,
            parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()],
        )


@pytest.mark.node
def test_a_message_the_mapping_refuses_is_counted_by_type_and_the_node_goes_on(context):
    """Through the message id -> handler table over real UDP: a DISTANCE_SENSOR with
    impossible limits is rejected (counted as MappingError:DISTANCE_SENSOR, nothing
    published), a message without a handler is ignored, and a good reading still arrives."""
    graph = Graph(context, link='udpin:127.0.0.1:0')
    port = graph.bridge.link.transport.local_port
    vehicle = vehicle_link(port, None, queue.Queue())
    key = 'rejected_MappingError:DISTANCE_SENSOR'
    try:
        assert graph.spin_until(lambda: graph.bridge.link.connected, 3.0)
        # min_distance 60 cm above max_distance 44 cm: no REP-117 reading can be made of it.
        vehicle.send(lambda c: c.distance_sensor_encode(5, 60, 44, 50, 1, 0, 0, 0))
        vehicle.send(lambda c: c.system_time_encode(0, 1234))  # no handler: ignored
        assert graph.spin_until(lambda: graph.values().get(key) == '1', 3.0), graph.values()
        assert graph.seen['range'] == []
        vehicle.send(lambda c: c.distance_sensor_encode(5, 2, 60, 44, 1, 0, 0, 0))
        assert graph.spin_until(lambda: len(graph.seen['range']) == 1, 3.0)
        assert graph.seen['range'][0].range == pytest.approx(0.44)
        values = graph.values()
        assert values[key] == '1' and values['published_proximity'] == '1'
        assert values['handler_errors'] == '0'  # refused by the node, not a handler crash
    finally:
        vehicle.stop()
        graph.close()
