"""Two links over real UDP sockets on 127.0.0.1 (OS-chosen ports): the vehicle and the GCS."""

import os
import queue
import random
import time

import pytest
from delfly_hw_bridge.mavlink.dialect import mavlink2
from delfly_hw_bridge.mavlink.framing import FrameEncoder
from delfly_hw_bridge.mavlink.link import LinkConfig, MavlinkLink
from delfly_hw_bridge.mavlink.mapping import distance_sensor_to_range
from delfly_hw_bridge.mavlink.supervision import LinkState
from link_peers import first_wanted

pytestmark = pytest.mark.unit

KEY = bytes(range(100, 132))


class Pair:
    """A vehicle link (udpin, OS port) and a GCS link (udpout to it), frames queued."""

    def __init__(self, vehicle_key=None, gcs_key=None, timeout=2.0):
        self.vehicle_frames = queue.Queue()
        self.gcs_frames = queue.Queue()
        self.events = queue.Queue()
        self.vehicle = MavlinkLink(
            LinkConfig(
                'udpin:127.0.0.1:0',
                system_id=1,
                component_id=1,
                target_system=255,
                signing_key=vehicle_key,
                heartbeat_period=0.2,
            ),
            self.vehicle_frames.put,
        )
        self.vehicle.start()
        port = self.vehicle.transport.local_port
        self.gcs = MavlinkLink(
            LinkConfig(
                f'udpout:127.0.0.1:{port}',
                target_system=1,
                heartbeat_timeout=timeout,
                signing_key=gcs_key,
                reconnect_interval=0.5,
                heartbeat_period=0.2,
            ),
            self.gcs_frames.put,
            self.events.put,
        )
        self.gcs.start()

    def close(self):
        self.gcs.stop()
        self.vehicle.stop()

    def wait_gcs(self, msg_type, timeout=3.0):
        found = first_wanted(
            self.gcs_frames, lambda frame: frame.message.get_type() == msg_type, timeout, 0.1
        )
        if found is None:
            raise AssertionError(f'no {msg_type} within {timeout} s')
        return found[0]

    def wait_event(self, state, timeout):
        found = first_wanted(self.events, lambda event: event.state is state, timeout, 0.05)
        if found is None:
            raise AssertionError(f'no {state} within {timeout} s')
        return found


@pytest.fixture
def pair():
    p = Pair()
    yield p
    p.close()


def test_distance_sensor_over_udp_in_metres(pair):
    pair.wait_event(LinkState.CONNECTED, 3.0)
    pair.vehicle.send(lambda c: c.distance_sensor_encode(5, 2, 60, 37, 2, 0, 0, 0))
    frame = pair.wait_gcs('DISTANCE_SENSOR')
    assert distance_sensor_to_range(frame.message, 0.1).range == pytest.approx(0.37)
    assert frame.system_id == 1 and frame.component_id == 1


def test_wrong_system_id_is_ignored_and_counted(pair):
    pair.wait_event(LinkState.CONNECTED, 3.0)
    intruder = FrameEncoder(7, 1)
    for _ in range(5):
        pair.vehicle.send_raw(
            intruder.pack(intruder.codec.distance_sensor_encode(0, 2, 60, 10, 2, 0, 0, 0))
        )
    pair.vehicle.send(lambda c: c.attitude_encode(1, 0, 0, 0, 0, 0, 0))
    pair.wait_gcs('ATTITUDE')
    while not pair.gcs_frames.empty():
        assert pair.gcs_frames.get().system_id == 1
    assert pair.gcs.stats().foreign_system == 5


def test_garbage_and_crc_errors_over_udp(pair):
    pair.wait_event(LinkState.CONNECTED, 3.0)
    rng = random.Random(3)
    sender = FrameEncoder(1, 1)
    valid = 200
    for i in range(valid):
        good = sender.pack(sender.codec.attitude_encode(i, 0, 0, 0, 0, 0, 0))
        bad = bytearray(sender.pack(sender.codec.attitude_encode(i, 0, 0, 0, 0, 0, 0)))
        bad[12] ^= 0xFF
        junk = bytes(rng.choice([0xFD, 0xFE, rng.randrange(256)]) for _ in range(30))
        # One datagram: junk, a valid frame, a corrupted one, junk.
        pair.vehicle.send_raw(junk[:15] + good + bytes(bad) + junk[15:])
        if i % 50 == 49:
            time.sleep(0.01)  # stay inside the socket buffer
    got = set()
    deadline = time.monotonic() + 3.0
    while len(got) < valid and time.monotonic() < deadline:
        try:
            frame = pair.gcs_frames.get(timeout=0.1)
        except queue.Empty:
            continue
        if frame.message.get_type() == 'ATTITUDE':
            got.add(frame.message.time_boot_ms)
    counters = pair.gcs.stats().counters
    print(f'\nMEASURED UDP survival {len(got)}/{valid} = {len(got) / valid:.4f}', counters)
    assert len(got) == valid
    assert counters['bad_crc'] >= valid and counters['garbage_bytes'] >= valid * 30


def test_link_loss_detected_within_timeout_and_recovered():
    pair = Pair(timeout=1.0)
    try:
        pair.wait_event(LinkState.CONNECTED, 3.0)
        pair.vehicle.stop()  # the vehicle goes silent (radio out of range)
        cut = time.monotonic()
        lost, detected = pair.wait_event(LinkState.LOST, 3.0)
        print(
            f'\nMEASURED loss detection: {lost.since_heartbeat:.3f} s after the last '
            f'heartbeat, {detected - cut:.3f} s after the cut (timeout 1.0 s, hb 0.2 s)'
        )
        assert 1.0 <= lost.since_heartbeat < 1.2
        assert not pair.gcs.connected
        pair.vehicle.start()
        pair.wait_event(LinkState.CONNECTED, 3.0)
        stats = pair.gcs.stats()
        assert stats.losses == 1 and stats.recoveries == 1 and stats.reopens >= 2
    finally:
        pair.close()


def test_signing_accepted_over_udp():
    pair = Pair(vehicle_key=KEY, gcs_key=KEY)
    try:
        pair.wait_event(LinkState.CONNECTED, 3.0)
        pair.vehicle.send(lambda c: c.attitude_encode(9, 0, 0, 0, 0, 0, 0))
        assert pair.wait_gcs('ATTITUDE').signed
        # The vehicle accepted our signed heartbeats too.
        assert pair.vehicle.connected
    finally:
        pair.close()


def test_unsigned_and_wrongly_signed_refused_over_udp():
    pair = Pair(vehicle_key=None, gcs_key=KEY)
    try:
        intruder = FrameEncoder(1, 1, key=os.urandom(32))
        deadline = time.monotonic() + 3.0
        while pair.vehicle.state is not LinkState.CONNECTED and time.monotonic() < deadline:
            time.sleep(0.05)  # the vehicle learns where the GCS is from its heartbeats
        for _ in range(3):
            pair.vehicle.send_raw(intruder.pack(intruder.codec.heartbeat_encode(16, 0, 0, 0, 4)))
        time.sleep(0.6)
        counters = pair.gcs.stats().counters
        assert counters['unsigned_refused'] >= 2  # the vehicle's unsigned heartbeats
        assert counters['bad_signature_refused'] == 3
        assert pair.gcs.state is LinkState.WAITING  # nothing accepted, no link
        assert pair.gcs_frames.empty()
    finally:
        pair.close()


def test_commands_reach_the_vehicle(pair):
    pair.wait_event(LinkState.CONNECTED, 3.0)
    pair.gcs.send(lambda c: c.manual_control_encode(1, 550, 0, 500, -300, 0))
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        frame = pair.vehicle_frames.get(timeout=1.0)
        if frame.message.get_msgId() == mavlink2.MAVLINK_MSG_ID_MANUAL_CONTROL:
            assert (frame.message.x, frame.message.r, frame.message.z) == (550, -300, 500)
            return
    raise AssertionError('MANUAL_CONTROL not received')
