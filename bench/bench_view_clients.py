"""The live view under hostile clients (issue 20): N WebSocket clients that subscribe to every
channel and then never read, next to the simulator (twice real time: the camera at 20 frames
a second) and the view, each its own process.

Figures, every second for `--seconds`: the view's resident memory (VmRSS, MB), how many of
the slow clients the view still holds, and at the end how many 'Broken pipe' lines the view
logged. One well-behaved client (it reads) is there all along: the camera frames it received
in the last 10 s say whether the view still serves.

    source env.sh && python bench/bench_view_clients.py [--clients 50] [--seconds 60]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'test'))
sys.path.insert(0, str(REPO / 'src' / 'delfly_bringup' / 'test'))  # ws_peer
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ['ROS_DOMAIN_ID'] = str(150 + os.getpid() % 50)

from bench_view import free_port  # noqa: E402
from graph_helpers import RunningGraph  # noqa: E402
from ws_peer import PeerError, RawPeer  # noqa: E402


def rss_mb(pid: int) -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    return float('nan')


def connect(
    port: int, subprotocol: str, deadline: float, topics: list[str] | None = None
) -> RawPeer:
    """A client subscribed to these advertised topics (None: all; retries while the view
    starts)."""
    while True:
        try:
            peer = RawPeer(port, (subprotocol,))
            if peer.status != 101:
                raise PeerError(f'HTTP {peer.status}: {peer.body[:200]!r}')
            peer.read_json('advertise')
            peer.subscribe(topics)
            return peer
        except (OSError, PeerError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--clients', type=int, default=50)
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument('--subprotocol', default='foxglove.sdk.v1')
    args = parser.parse_args(argv)
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        processes = [
            {
                'name': 'view',
                'package': 'delfly_bringup',
                'executable': 'view_node',
                'parameters': {'port': port, 'http_port': -1},
            },
            {
                'name': 'sim',
                'package': 'delfly_sim_bridge',
                'executable': 'sim_node',
                'parameters': {'use_sim_time': False, 'real_time_factor': 2.0, 'seed': 1},
            },
        ]
        logs = Path(tmp) / 'logs'
        with RunningGraph(processes, logs, use_sim_time=True) as graph:
            good = connect(port, args.subprotocol, time.monotonic() + 60, ['/camera/image_raw'])
            good.read_messages(1, timeout=30)  # the simulator flies
            pid = graph.pid('view')
            before = rss_mb(pid)
            slow = [
                connect(port, args.subprotocol, time.monotonic() + 10) for _ in range(args.clients)
            ]
            print(f'BENCH view_clients_rss_start {before:.0f} MB clients={len(slow)}')
            start = time.monotonic()
            peak = before
            frames: list[int] = []
            while (elapsed := time.monotonic() - start) < args.seconds:
                frames.append(sum(good.receive_for(1.0).values()))
                rss = rss_mb(pid)
                peak = max(peak, rss)
                if len(frames) % 5 == 0:
                    held = sum(1 for p in slow if not p.is_closed())
                    print(f'  t={elapsed:5.1f} s rss={rss:6.0f} MB slow clients held={held}')
                    sys.stdout.flush()
            after = rss_mb(pid)
            recent = sum(frames[-10:])
            held = sum(1 for p in slow if not p.is_closed())
            for peer in slow:
                peer.close(clean=False)
            good.close()
            time.sleep(2.0)
        log = (logs / 'view.log').read_text(errors='replace')
    print(f'BENCH view_clients_rss_end {after:.0f} MB peak={peak:.0f}MB start={before:.0f}MB')
    print(f'BENCH view_clients_slow_held_at_end {held} of {args.clients}')
    print(f'BENCH view_clients_good_client_frames_last_10s {recent}')
    print(f'BENCH view_clients_broken_pipe_lines {log.count("Broken pipe")}')
    print(f'BENCH view_clients_slow_disconnect_lines {log.count("a client that does not read")}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
