"""The TCP transport over a real socket on 127.0.0.1: the test is the vehicle's TCP server,
the link is the client; the server drops the connection and the link reconnects."""

import queue
import socket
import threading
import time

import pytest
from delfly_hw_bridge.mavlink.framing import FrameEncoder, FrameParser
from delfly_hw_bridge.mavlink.link import LinkConfig, MavlinkLink
from delfly_hw_bridge.mavlink.supervision import LinkState

pytestmark = pytest.mark.unit


class VehicleServer:
    """Accepts one connection at a time and answers with heartbeats and ATTITUDE."""

    def __init__(self):
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(('127.0.0.1', 0))
        self.listener.listen(1)
        self.listener.settimeout(3.0)
        self.port = self.listener.getsockname()[1]
        self.encoder = FrameEncoder(1, 1)
        self.received = FrameParser()

    def accept(self):
        conn, _ = self.listener.accept()
        conn.settimeout(0.05)
        return conn

    def serve(self, conn, seconds, first_time_ms):
        """Send a heartbeat and an ATTITUDE every 50 ms; read what the link sends."""
        deadline = time.monotonic() + seconds
        t = first_time_ms
        while time.monotonic() < deadline:
            conn.sendall(
                self.encoder.pack(self.encoder.codec.heartbeat_encode(16, 0, 0, 0, 4))
                + self.encoder.pack(self.encoder.codec.attitude_encode(t, 0, 0, 0, 0, 0, 0))
            )
            t += 1
            try:
                data = conn.recv(4096)
            except TimeoutError:
                continue
            self.received.feed(data)
        return t

    def close(self):
        self.listener.close()


def start_accepted(link, server):
    """Start the link and return the server's end of its first connection."""
    # The link's first connect attempt blocks in start() until accept, so accept in a thread.
    accepted = []
    acceptor = threading.Thread(target=lambda: accepted.append(server.accept()))
    acceptor.start()
    link.start()
    acceptor.join(3.0)
    return accepted.pop()


def test_tcp_link_survives_the_peer_closing_and_reconnects():
    server = VehicleServer()
    frames = queue.Queue()
    events = queue.Queue()
    link = MavlinkLink(
        LinkConfig(
            f'tcp:127.0.0.1:{server.port}',
            target_system=1,
            reconnect_interval=0.2,
            heartbeat_period=0.1,
        ),
        frames.put,
        events.put,
    )
    try:
        first = start_accepted(link, server)
        next_time = server.serve(first, 0.6, 0)
        assert link.state is LinkState.CONNECTED
        heard_first = server.received.counters.frames_ok
        first.close()  # the vehicle (or a WiFi bridge) drops the TCP connection
        closed_at = time.monotonic()
        second = server.accept()  # the link comes back by itself
        reconnect = time.monotonic() - closed_at
        server.serve(second, 0.6, next_time)
        heard_second = server.received.counters.frames_ok - heard_first
        stats = link.stats()  # before the second close, after which the link reopens again
        second.close()
    finally:
        link.stop()
        server.close()
    times = []
    while not frames.empty():
        frame = frames.get()
        if frame.message.get_type() == 'ATTITUDE':
            times.append(frame.message.time_boot_ms)
    print(f'\nMEASURED TCP reconnect {reconnect * 1000:.1f} ms after the peer closed')
    # Frames of both connections arrived, in order, and the link never went down: the
    # reconnect is much faster than the heartbeat timeout.
    assert times and times == sorted(times)
    assert min(times) < next_time <= max(times)
    assert stats.reopens == 2 and stats.transport_errors >= 1
    assert stats.losses == 0
    assert reconnect < 1.5
    # And our heartbeats went out on both connections.
    assert heard_first >= 3 and heard_second >= 3


def test_tcp_link_keeps_retrying_while_nobody_listens():
    probe = socket.socket()
    probe.bind(('127.0.0.1', 0))
    port = probe.getsockname()[1]
    probe.close()  # a port with no listener: connection refused
    link = MavlinkLink(
        LinkConfig(f'tcp:127.0.0.1:{port}', target_system=1, reconnect_interval=0.1),
        lambda frame: None,
    )
    link.start()
    try:
        time.sleep(0.5)
        stats = link.stats()
    finally:
        link.stop()
    assert stats.reopens == 0 and stats.transport_errors >= 3
    assert not link.send(lambda c: c.heartbeat_encode(6, 8, 0, 0, 4))


def test_unknown_frame_last_before_the_peer_closes_is_counted():
    """The stream's last frame has no follower to confirm it; the close settles it."""
    server = VehicleServer()
    frames = queue.Queue()
    link = MavlinkLink(
        LinkConfig(f'tcp:127.0.0.1:{server.port}', target_system=1, reconnect_interval=0.2),
        frames.put,
    )
    encoder = server.encoder
    heartbeat = encoder.pack(encoder.codec.heartbeat_encode(16, 0, 0, 0, 4))
    unknown = bytearray(encoder.pack(encoder.codec.heartbeat_encode(6, 8, 0, 0, 4)))
    unknown[7:10] = (0xFF, 0xFF, 0x0F)  # a message id the dialect does not know
    try:
        conn = start_accepted(link, server)
        conn.sendall(heartbeat + bytes(unknown) + bytes(unknown))
        deadline = time.monotonic() + 5.0
        while frames.empty() and time.monotonic() < deadline:
            time.sleep(0.02)
        conn.close()
        while link.stats().counters['unknown_messages'] < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        stats = link.stats()
    finally:
        link.stop()
        server.close()
    assert frames.qsize() == 1 and stats.transport_errors >= 1
    # Before: 0 unknown (the last never settled) and the first counted as 21 garbage bytes.
    assert stats.counters['unknown_messages'] == 2
    assert stats.counters['garbage_bytes'] == 0
