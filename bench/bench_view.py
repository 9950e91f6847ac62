"""What the live view costs the running graph: the learning graph in the simulator (sim at
twice real time, histogram, proximity, learner, avoidance; each its own process over DDS),
measured three times: without the view, with the view and no client, and with the view and a
WebSocket client subscribed to the camera, its annotations and the scene (tools/web/probe.mjs).

Figures per run, over the same wall-clock window after a warm-up:

- image -> estimate latency: a probe node receives each camera image and the estimates of
  that image (same stamp); the difference of the two arrival times (median and p95, ms). The
  probe's own image subscription is there in every run, so the runs compare fairly.
- CPU of the graph's learning processes (sum of user + system time of sim, histogram,
  proximity, learner, avoidance / wall time, %), and of the view process alone.
- estimates per wall second (frames the learner kept up with).

Other sessions share the machine, so the runs without and with the idle view alternate
(`--rounds`), and the summary compares their medians.

    source env.sh && python bench/bench_view.py [--seconds 20] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'test'))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ['ROS_DOMAIN_ID'] = str(150 + os.getpid() % 50)

from delfly_runtime.qos import RELIABLE, SENSOR_DATA  # noqa: E402
from graph_helpers import Probe, RunningGraph, learning_processes  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from delfly_ssl_msgs.msg import DistanceEstimateArray  # noqa: E402

LEARNING = ('sim', 'histogram', 'proximity', 'learner', 'avoidance')
TICKS = os.sysconf('SC_CLK_TCK')


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process and its waited-for children (from /proc)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return sum(int(v) for v in fields[11:15]) / TICKS


def run(label: str, view: bool, client: bool, seconds: float, warmup: float) -> dict | None:
    """One run; prints its BENCH lines and returns its figures (None if nothing arrived)."""
    ports = {'port': free_port(), 'http_port': -1} if view else None
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        probe = Probe('bench_view_probe')
        images: dict[int, float] = {}
        latencies: list[float] = []
        estimates = 0

        def on_image(msg: Image) -> None:
            images[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = time.monotonic()

        def on_estimates(msg: DistanceEstimateArray) -> None:
            nonlocal estimates
            arrived = images.pop(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, None)
            if measuring:
                estimates += 1
                if arrived is not None:
                    latencies.append(time.monotonic() - arrived)

        measuring = False
        probe.node.create_subscription(Image, 'camera/image_raw', on_image, SENSOR_DATA)
        probe.node.create_subscription(
            DistanceEstimateArray, 'distance/estimates', on_estimates, RELIABLE
        )
        graph = RunningGraph(
            learning_processes(
                tmp_path / 'models', sim={'real_time_factor': 2.0, 'seed': 1}, view=ports
            ),
            tmp_path / 'logs',
            use_sim_time=True,
        )
        watcher = None
        try:
            with graph:
                probe.spin_for(warmup)
                if client:
                    watcher = subprocess.Popen(
                        [
                            'node',
                            str(REPO / 'tools/web/probe.mjs'),
                            f'ws://127.0.0.1:{ports["port"]}',
                        ]
                        + ['/camera/image_raw', '/camera/annotations', '/view/scene']
                        + ['--count', '1000000', '--timeout', str(seconds + 30)],
                        stdout=subprocess.DEVNULL,
                        cwd=REPO / 'tools/web',
                    )
                    probe.spin_for(2.0)
                pids = {name: graph.pid(name) for name in (*LEARNING, *(['view'] if view else []))}
                start_cpu = {name: cpu_seconds(pid) for name, pid in pids.items()}
                start = time.monotonic()
                measuring = True
                probe.spin_for(seconds)
                measuring = False
                wall = time.monotonic() - start
                cpu = {n: (cpu_seconds(p) - start_cpu[n]) / wall for n, p in pids.items()}
        finally:
            if watcher is not None:
                watcher.terminate()
                watcher.wait(10)
            probe.close()
    if not latencies:
        print(f'BENCH view_{label} failed: no estimates arrived', file=sys.stderr)
        return None
    latencies.sort()
    median = statistics.median(latencies) * 1e3
    p95 = latencies[int(0.95 * (len(latencies) - 1))] * 1e3
    learning = 100 * sum(cpu[n] for n in LEARNING)
    print(f'BENCH view_latency_image_to_estimate_{label} {median:.1f} ms p95={p95:.1f}ms')
    print(
        f'BENCH view_graph_cpu_{label} {learning:.1f} % '
        + ' '.join(f'{n}={100 * cpu[n]:.1f}%' for n in LEARNING)
    )
    if view:
        print(f'BENCH view_process_cpu_{label} {100 * cpu["view"]:.1f} %')
    print(f'BENCH view_estimates_rate_{label} {estimates / wall:.1f} /s')
    sys.stdout.flush()
    return {'latency': median, 'graph_cpu': learning, 'view_cpu': 100 * cpu.get('view', 0.0)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=20.0, help='measured wall seconds')
    parser.add_argument('--warmup', type=float, default=8.0, help='seconds before measuring')
    parser.add_argument('--rounds', type=int, default=2, help='alternating off/on runs')
    args = parser.parse_args(argv)
    timing = {'seconds': args.seconds, 'warmup': args.warmup}
    off, idle = [], []
    for index in range(args.rounds):
        off.append(run(f'off_{index}', view=False, client=False, **timing))
        idle.append(run(f'on_no_client_{index}', view=True, client=False, **timing))
    run('on_with_client', view=True, client=True, **timing)
    off, idle = [r for r in off if r], [r for r in idle if r]
    if not (off and idle):
        return 1

    def median(runs: list[dict], key: str) -> float:
        return statistics.median(r[key] for r in runs)

    print(
        f'BENCH view_cost_no_client_latency '
        f'{median(idle, "latency") - median(off, "latency"):+.1f} ms '
        f'off={median(off, "latency"):.1f}ms on={median(idle, "latency"):.1f}ms'
    )
    print(
        f'BENCH view_cost_no_client_graph_cpu '
        f'{median(idle, "graph_cpu") - median(off, "graph_cpu"):+.1f} % '
        f'off={median(off, "graph_cpu"):.1f}% on={median(idle, "graph_cpu"):.1f}%'
    )
    print(f'BENCH view_cost_no_client_view_cpu {median(idle, "view_cpu"):.1f} %')
    return 0


if __name__ == '__main__':
    sys.exit(main())
