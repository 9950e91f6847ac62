"""Link supervision figures (issue 10): link-loss time per transport, a flood, kernel drops.

- loss: a raw vehicle peer (UDP socket, TCP server, pty master; test/link_peers.py) beats
  at 5 Hz, then goes silent or vanishes; the time from its last heartbeat to the link's
  LOST event, at the default 2 s heartbeat timeout, over --runs runs: min/median/max.
- flood: --rate frames/s of ATTITUDE over UDP from another process, heartbeats at 1 Hz,
  into a link whose handler costs --handler-us per frame (the bridge's odom publish is
  ~200-400 us): losses, frames handed on, reads shed, kernel drops.
- drops: a stalled reader, a 4 KiB socket buffer, 2,000 datagrams: the SO_RXQ_OVFL count
  against the datagrams that never arrived.

    python bench/bench_link_loss.py [--runs 5] [--rate 20000] [--seconds 10]

Prints `BENCH <name> <value> <unit>` lines.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parents[1] / 'src' / 'delfly_hw_bridge'
sys.path.insert(0, str(_PACKAGE))
sys.path.insert(0, str(_PACKAGE / 'test'))

from delfly_hw_bridge.mavlink.framing import FrameEncoder  # noqa: E402
from delfly_hw_bridge.mavlink.link import LinkConfig, MavlinkLink  # noqa: E402
from link_peers import LossRun  # noqa: E402

CASES = [
    ('udp', 'silent'),
    ('tcp', 'silent'),
    ('tcp', 'vanish'),
    ('serial', 'silent'),
    ('serial', 'vanish'),
]

_SENDER = r"""
import socket, sys, time
from delfly_hw_bridge.mavlink.framing import FrameEncoder
port, rate, seconds = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
enc = FrameEncoder(1, 1)
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
frames = [enc.pack(enc.codec.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 1)) for i in range(512)]
start = next_heartbeat = time.monotonic()
sent = 0
while time.monotonic() - start < seconds:
    now = time.monotonic()
    if now >= next_heartbeat:
        sock.sendto(enc.pack(enc.codec.heartbeat_encode(16, 0, 0, 0, 4)), ('127.0.0.1', port))
        next_heartbeat = now + 1.0
    while sent < int((now - start) * rate):
        sock.sendto(frames[sent % 512], ('127.0.0.1', port))
        sent += 1
    time.sleep(0.0005)
print(sent, time.monotonic() - start, flush=True)
"""


def bench_loss(runs: int) -> None:
    for kind, how in CASES:
        times = []
        for _ in range(runs):
            run = LossRun(kind, how)
            try:
                detected = run.run(settle=0.5)
            finally:
                run.close()
            times.append(float('inf') if detected is None else detected)
        print(
            f'BENCH loss_{kind}_{how} {statistics.median(times):.3f} s '
            f'min={min(times):.3f} max={max(times):.3f} runs={runs} (timeout 2.0 s)'
        )


def bench_flood(rate: float, seconds: float, handler_us: float) -> None:
    handled = [0]

    def handler(frame) -> None:  # noqa: ANN001
        handled[0] += 1
        end = time.perf_counter() + handler_us * 1e-6
        while time.perf_counter() < end:
            pass  # CPU work, as a publish is

    events = []
    link = MavlinkLink(LinkConfig('udpin:127.0.0.1:0', target_system=1), handler, events.append)
    link.start()
    sender = subprocess.run(
        [sys.executable, '-c', _SENDER, str(link.transport.local_port), str(rate), str(seconds)],
        capture_output=True,
        text=True,
        check=True,
    )
    time.sleep(0.5)
    stats = link.stats()
    rcvbuf = link.transport.receive_buffer
    link.stop()
    sent, took = sender.stdout.split()
    print(
        f'BENCH flood_udp_losses {stats.losses} count rate={int(sent) / float(took):.0f}/s '
        f'seconds={float(took):.1f} handler={handler_us:.0f}us handed_on={handled[0]} '
        f'shed_reads={stats.shed_reads} kernel_drops={stats.receive_drops} '
        f'rcvbuf={rcvbuf} load={os.getloadavg()[0]:.1f}'
    )


def bench_drops() -> None:
    release = threading.Event()
    first = []

    def handler(frame) -> None:  # noqa: ANN001
        if not first:
            first.append(frame)
            release.wait(5.0)

    link = MavlinkLink(
        LinkConfig('udpin:127.0.0.1:0', target_system=1, receive_buffer=4096), handler
    )
    link.start()
    encoder = FrameEncoder(1, 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    address = ('127.0.0.1', link.transport.local_port)

    def datagram(i: int) -> bytes:
        return encoder.pack(encoder.codec.attitude_encode(i, 0, 0, 0, 0, 0, 1.0))

    sock.sendto(datagram(0), address)
    while not first:
        time.sleep(0.01)
    total = 2000
    for i in range(total):
        sock.sendto(datagram(i + 1), address)
    release.set()
    time.sleep(0.3)
    sock.sendto(datagram(total + 1), address)
    time.sleep(0.3)
    stats = link.stats()
    link.stop()
    arrived = stats.counters['frames_ok'] + stats.counters['shed_bytes'] // len(datagram(0))
    print(
        f'BENCH udp_kernel_drops {stats.receive_drops} datagrams sent={total + 2} '
        f'arrived={arrived} missing={total + 2 - arrived}'
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--runs', type=int, default=5)
    parser.add_argument('--rate', type=float, default=20000)
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--handler-us', type=float, default=300.0)
    parser.add_argument('--only', choices=('loss', 'flood', 'drops'), default=None)
    args = parser.parse_args()
    if args.only in (None, 'loss'):
        bench_loss(args.runs)
    if args.only in (None, 'flood'):
        bench_flood(args.rate, args.seconds, args.handler_us)
    if args.only in (None, 'drops'):
        bench_drops()


if __name__ == '__main__':
    main()
