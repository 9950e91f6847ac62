"""Link supervision that never sleeps (issue 10, finding 7), over real UDP and TCP sockets on
loopback and a real pty: the link loss is seen within the 2 s heartbeat timeout on every
transport, while the transport is down or reconnecting too; diagnostics are honest at every
moment; the link recovers; a flood cannot cause a false loss; kernel drops are counted.

The time bounds are the design's functional contract (heartbeat_timeout 2 s) with margin for
a loaded machine, not benchmarks; bench/bench_link_loss.py measures the figures.
"""

import os
import socket
import threading
import time

import pytest
from delfly_hw_bridge.mavlink.dialect import mavlink2
from delfly_hw_bridge.mavlink.framing import FrameEncoder, FrameParser
from delfly_hw_bridge.mavlink.link import LinkConfig, MavlinkLink
from delfly_hw_bridge.mavlink.signing import SignatureVerifier
from delfly_hw_bridge.mavlink.supervision import LinkState
from link_peers import LossRun

pytestmark = pytest.mark.unit

TIMEOUT = 2.0  # LinkConfig's and the bridge's default heartbeat_timeout
BOUND = 2.5  # contract + margin


@pytest.mark.parametrize(
    ('kind', 'how'),
    [
        ('udp', 'silent'),
        ('tcp', 'silent'),  # the connection stays, the vehicle stops talking
        ('tcp', 'vanish'),  # connection and listener gone: the link reconnects in vain
        ('serial', 'silent'),
        ('serial', 'vanish'),  # the pty master closes: the device disappears
    ],
)
def test_loss_within_the_timeout_honest_state_and_recovery(kind, how):
    run = LossRun(kind, how)
    try:
        assert run.link.config.heartbeat_timeout == TIMEOUT
        detected = run.run()
        assert detected is not None, f'{kind}/{how}: no loss within 4 s {run.samples[-3:]}'
        print(
            f'\nMEASURED {kind}/{how}: loss seen {detected:.3f} s after the last heartbeat '
            f'(link: {run.lost_event.since_heartbeat:.3f} s)'
        )
        assert TIMEOUT <= run.lost_event.since_heartbeat < BOUND
        assert detected < BOUND
        # After the loss the state stays lost while the peer is away.
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            run.sample()
            time.sleep(0.02)
        for t, summary, transport, since in run.samples:
            # Time since the last heartbeat is the truth at every moment (the link stamps a
            # heartbeat when it reads it, a few ms after the peer sent it). A sample taken
            # between the peer's last send and the link's read of it counts from the heartbeat
            # before, one period earlier.
            behind = t - run.last_heartbeat
            not_read_yet = behind < 0.2 and since == pytest.approx(
                behind + run.peer.period, abs=0.05
            )
            assert since == pytest.approx(behind, abs=0.2) or not_read_yet, (since, behind)
            if t > run.lost_seen:
                assert summary == 'lost'
            if how == 'vanish' and t - run.cut > 0.25:
                # The transport is known to be down: never reported connected.
                assert summary != 'connected' and transport != 'connected', t - run.cut
        if how == 'vanish':
            assert {s[1] for s in run.samples if s[0] < run.lost_seen} >= {'reconnecting'}
        if how == 'vanish' and kind == 'serial':
            return  # a pty does not come back under the same name
        if how == 'vanish':
            run.peer.come_back()
        else:
            run.peer.beat()
        connected, _ = run.wait(LinkState.CONNECTED, 4.0)
        assert connected is not None, f'{kind}/{how}: no recovery'
        stats = run.link.stats()
        assert stats.losses == 1 and stats.recoveries == 1 and stats.summary == 'connected'
    finally:
        run.close()


def test_tcp_connect_to_a_hung_server_does_not_stall_supervision():
    """A server whose accept queue is full never answers the SYN: connect hangs."""
    hung = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    hung.bind(('127.0.0.1', 0))
    hung.listen(0)
    port = hung.getsockname()[1]
    fillers = []
    for _ in range(3):  # fill the accept queue (backlog 0 still admits one or two)
        filler = socket.socket()
        filler.setblocking(False)
        filler.connect_ex(('127.0.0.1', port))
        fillers.append(filler)
    time.sleep(0.1)
    link = MavlinkLink(
        LinkConfig(f'tcp:127.0.0.1:{port}', target_system=1, heartbeat_period=0.1),
        lambda frame: None,
    )
    ticks = []
    link.add_periodic(0.05, ticks.append)
    started = time.monotonic()
    link.start(wait_open=0.0)
    try:
        time.sleep(1.5)
        stats = link.stats()
    finally:
        link.stop()
        for sock in [*fillers, hung]:
            sock.close()
    # The I/O loop kept turning: timers ran at their 20 Hz (a blocking connect would hold
    # them for the 2 s connect timeout), and the link honestly says it has no transport.
    gaps = [b - a for a, b in zip([started, *ticks], ticks, strict=False)]
    print(f'\nMEASURED timer gaps while connecting: max {max(gaps):.3f} s')
    assert len(ticks) >= 20 and max(gaps) < 0.5
    assert stats.transport_state == 'disconnected' and stats.summary == 'waiting'


def test_kernel_drops_are_counted_on_udp():
    """The reader is stalled while a small socket buffer overflows; SO_RXQ_OVFL tells."""
    release = threading.Event()
    handed_on = []

    def on_frame(frame):
        handed_on.append(frame)
        if len(handed_on) == 1:
            release.wait(5.0)  # the I/O thread is busy elsewhere (a slow handler)

    link = MavlinkLink(
        LinkConfig('udpin:127.0.0.1:0', target_system=1, receive_buffer=4096), on_frame
    )
    link.start()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    address = ('127.0.0.1', link.transport.local_port)
    encoder = FrameEncoder(1, 1)

    def datagram(i):  # yawspeed 1.0: no zero trimming, every datagram has the same length
        return encoder.pack(encoder.codec.attitude_encode(i, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))

    try:
        assert link.stats().receive_drops == 0
        sender.sendto(datagram(0), address)
        deadline = time.monotonic() + 2.0
        while not handed_on and time.monotonic() < deadline:
            time.sleep(0.01)
        assert handed_on, 'the first datagram never arrived'
        flood = 2000
        for i in range(flood):
            sender.sendto(datagram(i + 1), address)
        release.set()
        time.sleep(0.3)
        sender.sendto(datagram(flood + 1), address)  # carries the drop count up to now
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            stats = link.stats()
            size = len(datagram(0))
            seen = stats.counters['frames_ok'] + stats.counters['shed_bytes'] // size
            if seen + (stats.receive_drops or 0) >= flood + 2:
                break
            time.sleep(0.02)
    finally:
        release.set()
        link.stop()
        sender.close()
    counters = stats.counters
    print(
        f'\nMEASURED kernel drops: {stats.receive_drops} of {flood + 2} datagrams into a '
        f'{4096} B buffer; {counters["frames_ok"]} decoded, '
        f'{counters["shed_bytes"] // size} shed'
    )
    assert stats.receive_drops > flood // 2
    # Every datagram is accounted for exactly once: decoded, shed or dropped by the kernel.
    assert counters['frames_ok'] + counters['shed_bytes'] // size + stats.receive_drops == (
        flood + 2
    )
    assert counters['shed_bytes'] % size == 0


def test_tcp_flood_with_a_slow_consumer_causes_no_false_loss():
    """20,000 frames/s over TCP into a handler as slow as a ROS publish (~0.2 ms/frame).

    Without shedding the stream backs up: heartbeats wait behind seconds of frames and the
    link is declared lost although the vehicle never stopped beating.
    """
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(('127.0.0.1', 0))
    listener.listen(1)
    port = listener.getsockname()[1]
    encoder = FrameEncoder(1, 1)
    stop = threading.Event()
    sent = {'frames': 0, 'heartbeats': 0, 'max_send_s': 0.0}

    def vehicle():
        conn, _ = listener.accept()
        next_heartbeat = start = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            blob = bytearray()
            if now >= next_heartbeat:
                blob += encoder.pack(encoder.codec.heartbeat_encode(16, 0, 0, 0, 4))
                sent['heartbeats'] += 1
                next_heartbeat += 1.0
            due = int((now - start) * 20000) - sent['frames']
            for _ in range(max(0, due)):
                blob += encoder.pack(
                    encoder.codec.attitude_encode(sent['frames'], 0, 0, 0, 0, 0, 1)
                )
                sent['frames'] += 1
            began = time.monotonic()
            try:
                conn.sendall(blob)
            except OSError:
                break
            sent['max_send_s'] = max(sent['max_send_s'], time.monotonic() - began)
            time.sleep(0.002)
        conn.close()

    handled = []

    def slow_handler(frame):
        handled.append(frame.message.get_msgId())
        time.sleep(0.0002)

    samples = []
    link = MavlinkLink(LinkConfig(f'tcp:127.0.0.1:{port}', target_system=1), slow_handler)
    peer = threading.Thread(target=vehicle)
    peer.start()
    link.start()
    try:
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline:
            samples.append(link.stats().summary)
            time.sleep(0.05)
        stats = link.stats()
    finally:
        stop.set()
        peer.join(3.0)
        link.stop()
        listener.close()
    rate = sent['frames'] / 6.0
    print(
        f'\nMEASURED TCP flood: {rate:.0f} frames/s sent, {len(handled)} handed on, '
        f'{stats.shed_reads} reads shed ({stats.counters["shed_bytes"]} B), '
        f'losses {stats.losses}, longest sendall {sent["max_send_s"]:.3f} s'
    )
    assert stats.losses == 0 and samples.count('lost') == 0
    assert samples[-1] == 'connected'
    # The reader kept up with the stream, so the vehicle could send at its 20,000/s (a
    # reader that falls behind fills the TCP window and holds the sender back).
    assert rate > 10000
    # Shedding happened (the handler cannot take 20,000/s), and no send waited long.
    assert stats.shed_reads > 0 and stats.counters['shed_bytes'] > 0
    assert sent['max_send_s'] < 1.0
    heartbeats = handled.count(mavlink2.MAVLINK_MSG_ID_HEARTBEAT)
    assert heartbeats >= sent['heartbeats'] - 1  # every heartbeat reached the supervisor


def _attitude_stream(encoder, count, heartbeat_every):
    stream = bytearray()
    heartbeats = []
    for i in range(count):
        if i % heartbeat_every == heartbeat_every // 2:
            frame = encoder.pack(encoder.codec.heartbeat_encode(16, 0, 0, 0, 4))
            heartbeats.append(frame)
            stream += frame
        stream += encoder.pack(encoder.codec.attitude_encode(i, 0.1, 0.2, 0.3, 0.0, 0.0, 1.0))
    return bytes(stream), heartbeats


def test_heartbeats_only_mode_finds_every_heartbeat_in_a_stream_and_resumes():
    encoder = FrameEncoder(1, 1)
    stream, heartbeats = _attitude_stream(encoder, 1000, 250)
    parser = FrameParser()
    found = []
    for start in range(0, len(stream), 97):  # chunks that split headers and frames
        found += parser.feed(stream[start : start + 97], heartbeats_only=True)
    assert (
        [f.message.get_type() for f in found]
        == ['HEARTBEAT'] * len(heartbeats)
        == ['HEARTBEAT'] * 4
    )
    counters = parser.counters
    kept = len(parser._buffer)
    assert counters.bytes_received == len(stream)
    assert counters.shed_bytes + kept + sum(map(len, heartbeats)) == len(stream)
    # Skipped frames are neither CRC errors, garbage nor "dropped on the way".
    assert counters.bad_crc == counters.garbage_bytes == counters.dropped_messages == 0
    # Back to normal: the next frames decode in full, without a false sequence gap.
    more, _ = _attitude_stream(encoder, 3, 100)
    assert [f.message.get_type() for f in parser.feed(more)][-3:] == ['ATTITUDE'] * 3
    assert parser.counters.dropped_messages == 0


def test_heartbeats_only_mode_still_checks_signatures():
    key = os.urandom(32)
    signed = FrameEncoder(1, 1, key=key)
    unsigned = FrameEncoder(1, 1)
    parser = FrameParser(SignatureVerifier(key), datagrams=True)
    good = signed.pack(signed.codec.heartbeat_encode(16, 0, 0, 0, 4))
    forged = unsigned.pack(unsigned.codec.heartbeat_encode(16, 0, 0, 0, 4))
    filler = signed.pack(signed.codec.attitude_encode(1, 0, 0, 0, 0, 0, 1))
    out = parser.feed(filler + forged + filler + good, heartbeats_only=True)
    assert len(out) == 1 and out[0].signed
    assert parser.counters.unsigned_refused == 1
    assert parser.counters.shed_bytes == 2 * len(filler)
