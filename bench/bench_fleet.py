"""A 48-run room sweep here and on Dask: the same `delfly rooms` in one process, on a local
Dask cluster of 2 worker processes, and (--scheduler) on a running cluster.

The sweep is the six simulated rooms x eight seeds (48 runs; each flies the room suite's
three flights: A and the disturbed C to learn in, B held out), with the two k-NN learners
and short flights (--duration, --held-out-duration) so that it fits a few minutes on this
2-core machine. Each layout runs `delfly rooms` as a process of its own, in a temporary
folder, without a flight cache (every run renders its flights), and prints

    BENCH fleet_<layout>_48 wall=<s> speedup=<here / layout> equal=<yes|no> load=<1-min>

equal: rooms.json without its wall times (fleet.without_wall_times) is the in-process
run's to the last digit. First it prints what the machine gives two processes at once (a
pure-Python loop timed alone and as two processes side by side; 2.00 on two real cores):

    BENCH fleet_machine_parallel_speedup=<two loops' work per second / one's>

Run from the repository root:

    source env.sh && python bench/bench_fleet.py [--seeds 8] [--duration 20]
        [--held-out-duration 10] [--scheduler tcp://HOST:8786]

For a cluster of processes on loopback (as test/test_fleet_cluster.py starts it):

    dask scheduler --host 127.0.0.1 --port 8786 --no-dashboard &
    dask worker tcp://127.0.0.1:8786 --nworkers 2 --nthreads 1 --no-dashboard &
    python bench/bench_fleet.py --scheduler tcp://127.0.0.1:8786
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from delfly_bringup.experiments.fleet import without_wall_times

ROOMS = ('paper', 'studio', 'workshop', 'gallery', 'tiled', 'hall')


def load() -> str:
    return Path('/proc/loadavg').read_text().split()[0]


SPIN = (
    'import time\n'
    't = time.perf_counter()\n'
    'x = 0\n'
    'for i in range(10_000_000):\n'
    '    x += i\n'
    'print(time.perf_counter() - t)\n'
)


def parallel_speedup() -> float:
    """How much more work two CPU-bound processes get done at once than one alone."""

    def spin(count: int) -> float:
        processes = [
            subprocess.Popen([sys.executable, '-c', SPIN], stdout=subprocess.PIPE, text=True)
            for _ in range(count)
        ]
        return max(float(p.communicate()[0]) for p in processes)

    alone = min(spin(1) for _ in range(2))
    together = min(spin(2) for _ in range(2))
    return 2 * alone / together


def sweep(folder: Path, args: argparse.Namespace, where: list[str]) -> tuple[float, dict]:
    """One `delfly rooms` run of the sweep; its wall time and rooms.json."""
    command = [
        sys.executable, '-m', 'delfly_bringup.cli', 'rooms', '--rooms', *ROOMS,
        '--seeds', *(str(seed) for seed in range(1, args.seeds + 1)),
        '--duration', str(args.duration), '--held-out-duration', str(args.held_out_duration),
        '--set', 'in_flight.seconds=5', '--learners', 'knn_clustered', 'knn',
        '--output', str(folder), *where,
    ]  # fmt: skip
    started = time.monotonic()
    result = subprocess.run(
        command, capture_output=True, text=True, env={**os.environ, 'PYTHONUNBUFFERED': '1'}
    )
    wall = time.monotonic() - started
    if result.returncode != 0:
        raise SystemExit(f'{" ".join(where) or "here"} failed:\n{result.stderr[-3000:]}')
    return wall, json.loads((folder / 'rooms.json').read_text())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, default=8, help='seeds per room (8: 48 runs)')
    parser.add_argument('--duration', type=float, default=20.0, help='learning flights, s')
    parser.add_argument('--held-out-duration', type=float, default=10.0, help='flight B, s')
    parser.add_argument(
        '--local', action=argparse.BooleanOptionalAction, default=True,
        help='the local Dask cluster of 2 workers too (--no-local: here and --scheduler only)',
    )  # fmt: skip
    parser.add_argument('--scheduler', help='also on this running cluster (tcp://HOST:PORT)')
    args = parser.parse_args(argv)
    runs = len(ROOMS) * args.seeds
    print(f'BENCH fleet_machine_parallel_speedup={parallel_speedup():.2f}', flush=True)
    layouts = [('here', ['--jobs', '1'])]  # first: the reference
    if args.local:
        layouts.append(('local_dask_2', ['--jobs', '2']))
    if args.scheduler:
        layouts.append(('cluster', ['--scheduler', args.scheduler]))
    with tempfile.TemporaryDirectory(prefix='bench_fleet_') as tmp:
        reference: dict | None = None
        here_wall = 0.0
        for name, where in layouts:
            before = load()
            wall, document = sweep(Path(tmp) / name, args, where)
            if reference is None:
                reference, here_wall = without_wall_times(document), wall
            equal = without_wall_times(document) == reference
            print(
                f'BENCH fleet_{name}_{runs} wall={wall:.1f}s speedup={here_wall / wall:.2f} '
                f'equal={"yes" if equal else "no"} load={before}-{load()}',
                flush=True,
            )
    return 0


if __name__ == '__main__':
    sys.exit(main())
