"""How long a `delfly` verb takes to answer on a running graph: each verb is its own
`delfly` process (what a user types), timed from start to exit, against the simulated
learning graph (sim at real time, histogram, proximity, learner, avoidance; each its own
process over DDS, in a domain of its own).

Modes, one after the other on the same graph:

- `daemon`: the verbs ask the discovery daemon (`delfly daemon`), started once before the
  timed runs and warmed by one untimed call: the warm graph a user has after the first verb;
- `no-daemon`: `--no-daemon`, each verb discovers the graph itself (the only way before the
  daemon existed);
- `plain`: no flag at all (on a CLI without a daemon, the `before` figures).

The first row, `python -c pass`, is the floor every verb pays before doing anything: the
interpreter's own start in this environment (its site hooks included), timed alike.

Each verb runs `--runs` times per mode; the table gives the median and the slowest (s) and
the load average of the machine, which other sessions share. The daemon is stopped at the
end.

    source env.sh && python bench/bench_cli_verbs.py [--runs 3] [--modes daemon no-daemon]
"""

from __future__ import annotations

import argparse
import json
import os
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

from graph_helpers import Probe, RunningGraph, learning_processes  # noqa: E402

# (label, words); words after the verb, as a user types them
BASELINE = 'python -c pass'  # the floor: this interpreter's start, same environment
VERBS = [
    ('node list', ['node', 'list']),
    ('node info', ['node', 'info', '/learner']),
    ('topic list', ['topic', 'list', '-t']),
    ('topic info -v', ['topic', 'info', '-v', '/distance/estimates']),
    ('topic type', ['topic', 'type', '/distance/estimates']),
    ('topic find', ['topic', 'find', 'delfly_ssl_msgs/msg/DistanceEstimateArray']),
    ('service list', ['service', 'list']),
    ('service type', ['service', 'type', '/learner/save']),
    ('param list', ['param', 'list', '/learner']),
    ('param get', ['param', 'get', '/learner', 'k']),
    ('param describe', ['param', 'describe', '/learner', 'k']),
    ('param set', ['param', 'set', '/learner', 'default_speed', '0.55']),
    ('topic echo --once', ['topic', 'echo', '--once', '/learner/status']),
]
NEW_VERBS = {'topic type', 'topic find', 'param describe'}  # not in the CLI before


def delfly(words: list[str], timeout: float = 120.0) -> tuple[float, int, str]:
    started = time.monotonic()
    command = (
        [sys.executable, '-c', 'pass']
        if words == [BASELINE]
        else [sys.executable, '-m', 'delfly_bringup.cli', *words]
    )
    done = subprocess.run(
        command,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    return time.monotonic() - started, done.returncode, done.stderr.strip()[-300:]


def has_daemon() -> bool:
    return delfly(['daemon', 'status'])[1] in (0, 1)


def measure(mode: str, runs: int, verbs: list[tuple[str, list[str]]]) -> dict[str, dict]:
    flag = {'daemon': [], 'no-daemon': ['--no-daemon'], 'plain': []}[mode]
    if mode == 'daemon':
        delfly(['daemon', 'start'])
        delfly(['node', 'list'])  # the first answer waits for discovery: the warm-up
    results = {}
    for label, words in verbs:
        times, failures = [], []
        for _ in range(runs):
            seconds, status, error = delfly([*words, *flag] if words != [BASELINE] else words)
            times.append(seconds)
            if status != 0:
                failures.append(error)
        results[label] = {
            'median': statistics.median(times),
            'max': max(times),
            'failed': len(failures),
            'error': failures[0] if failures else '',
            'load': os.getloadavg()[0],
        }
        print(f'  {mode:9} {label:18} {statistics.median(times):6.2f} s', flush=True)
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=3)
    parser.add_argument('--modes', nargs='+', default=['daemon', 'no-daemon'])
    parser.add_argument('--json', type=Path, help='also write the figures here')
    args = parser.parse_args()
    daemon = has_daemon()
    modes = [m for m in args.modes if m != 'daemon' or daemon]
    if 'daemon' in args.modes and not daemon:
        print('this CLI has no daemon: measuring plain only', flush=True)
        modes = ['plain']
    with tempfile.TemporaryDirectory(prefix='bench_cli_') as tmp:
        root = Path(tmp)
        os.environ['ROS_LOG_DIR'] = str(root / 'ros')
        processes = learning_processes(root / 'models', {'real_time_factor': 1.0})
        with RunningGraph(processes, root / 'logs', use_sim_time=True) as graph:
            probe = Probe('bench_cli_probe')
            try:
                up = probe.spin_until(
                    lambda: (
                        {'learner', 'proximity', 'histogram', 'avoidance'}
                        <= {n for n, _ in probe.node.get_node_names_and_namespaces()}
                    ),
                    timeout=90,
                )
            finally:
                probe.close()
            if not up:
                print(graph.log(), file=sys.stderr)
                return 1
            time.sleep(5.0)  # past start-up: the graph as a user finds it
            verbs = [(BASELINE, [BASELINE])]
            verbs += [v for v in VERBS if daemon or v[0] not in NEW_VERBS]
            figures = {mode: measure(mode, args.runs, verbs) for mode in modes}
            if daemon:
                delfly(['daemon', 'stop'])
    print(f'\n| verb | {" | ".join(f"{m} median (max), s" for m in modes)} |')
    print(f'|---|{"---|" * len(modes)}')
    for label, _ in verbs:
        cells = []
        for mode in modes:
            entry = figures[mode][label]
            failed = f' ({entry["failed"]} failed)' if entry['failed'] else ''
            cells.append(f'{entry["median"]:.2f} ({entry["max"]:.2f}){failed}')
        print(f'| `{label}` | {" | ".join(cells)} |')
    loads = [e['load'] for by in figures.values() for e in by.values()]
    print(f'\nload average (1 min) during the runs: {min(loads):.1f}-{max(loads):.1f}')
    errors = {
        f'{m} {v}': e['error'] for m, by in figures.items() for v, e in by.items() if e['error']
    }
    for where, error in errors.items():
        print(f'{where}: {error}', file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
