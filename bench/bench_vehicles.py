"""How many simulated DelFlies does this ground station carry at 10 Hz, every frame estimated?

For N = 1, 2, 3, ... the script runs the multi-vehicle graph's layout with N vehicles
(graphs/multi_vehicle.yaml: per vehicle a simulator in its own room on its own clock, the
histogram, proximity, learner and avoidance nodes, the installed executables, one process
each, started by the project's launcher), lets it warm up, and then for `--window` seconds
receives every vehicle's images and estimates in this process. Per N it prints

    BENCH vehicles_<mode>_<N>_estimated <fraction> of <frames> frames rate=<Hz> p50=<ms>
        p99=<ms> cpu=<cores> rss=<MB>/vehicle pss=<MB>/vehicle load=<1-min load average>

fraction: estimates received for the frames the simulators published in the window (every
frame has a sim stamp k/10 s, so the frames published between two stamps are known exactly);
rate: frames per wall second per vehicle (10 when the simulators keep real time);
latency: an image's arrival here to its estimate's arrival here (both on CLOCK_MONOTONIC;
histogram + learner + two DDS hops); cpu: the user + system time of the graph's processes
over the window per wall second (cores busy; what other load disturbs least); rss, pss: the
resident memory of the graph's processes at the end of the window per vehicle (RSS counts
the shared libraries in every process; PSS shares them out). A mode stops after the first N
whose fraction is below 0.99 or whose rate is below 9.5 Hz, and prints
`BENCH vehicles_<mode>_carried <N>`.

Modes (`--modes separate,composed`, side by side at each N): `separate`, each node a process
(the graphs' default); `composed`, each vehicle's simulator, histogram, proximity, learner
and avoidance nodes in one process (`delfly launch --compose`, delfly_bringup/compose.py).

The histograms use the shipped dictionary (dictionary_mode file): the steady state of a
flight, not the 30 s of in-flight dictionary learning at its start. Everything runs in a ROS
domain of its own (--domain, localhost discovery) with temporary model, dictionary and log
folders. Run from the repository root: `source env.sh && python bench/bench_vehicles.py`.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

from arrival_probe import ArrivalProbe

ROOMS = ('paper', 'studio', 'workshop', 'gallery', 'tiled', 'hall')
CONFIG = '$(find-pkg-share delfly_ssl_learner)/config'
FRAME_PERIOD = 0.1  # s of sim time between frames (the simulator's 10 Hz)


def vehicle_processes(vehicle: str, index: int, folder: Path) -> list[dict]:
    """The processes of one vehicle, as graphs/multi_vehicle.yaml lays them out."""
    common = {'namespace': vehicle, 'remappings': {'/clock': f'/{vehicle}/clock'}}

    def node(name: str, package: str, parameters: object) -> dict:
        return {
            'name': f'{vehicle}_{name}',
            'node_name': name,
            'package': package,
            'executable': f'{name}_node',
            'parameters': parameters,
            **common,
        }

    return [
        node(
            'histogram',
            'delfly_ssl_learner',
            [f'{CONFIG}/histogram.yaml', {'dictionary_mode': 'file'}],
        ),
        node('proximity', 'delfly_ssl_learner', f'{CONFIG}/proximity.yaml'),
        node(
            'learner',
            'delfly_ssl_learner',
            [f'{CONFIG}/learner.yaml', {'model_directory': str(folder / 'models')}],
        ),
        node('avoidance', 'delfly_ssl_learner', f'{CONFIG}/avoidance.yaml'),
        node(
            'sim',
            'delfly_sim_bridge',
            {
                'use_sim_time': False,
                'real_time_factor': 1.0,
                'room': ROOMS[index % len(ROOMS)],
                'seed': index + 1,
            },
        ),
    ]


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float('nan')


def cpu_seconds(pids: list[int]) -> float:
    """User + system CPU time of processes so far (Linux /proc), s; a vanished one counts 0."""
    total = 0
    for pid in pids:
        try:
            fields = Path(f'/proc/{pid}/stat').read_text().rpartition(')')[2].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])
    return total / os.sysconf('SC_CLK_TCK')


def stamp_ticks(stamp: object) -> int:
    """A sim stamp as a frame number (stamps are multiples of FRAME_PERIOD)."""
    return round((stamp.sec + stamp.nanosec * 1e-9) / FRAME_PERIOD)


class Receiver(ArrivalProbe):
    """This process's node: image and estimate arrival times per vehicle, keyed by frame."""

    def __init__(self, vehicles: list[str]) -> None:
        from delfly_runtime.qos import RELIABLE, SENSOR_DATA
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import Image

        from delfly_ssl_msgs.msg import DistanceEstimateArray

        super().__init__('bench_vehicles')
        self.images: dict[str, dict[int, int]] = {v: {} for v in vehicles}
        self.estimates: dict[str, dict[int, int]] = {v: {} for v in vehicles}
        deep = QoSProfile(depth=1000, reliability=RELIABLE.reliability)  # never the bottleneck
        for vehicle in vehicles:
            self.node.create_subscription(
                Image,
                f'/{vehicle}/camera/image_raw',
                self.keeper(self.images[vehicle], stamp_ticks),
                SENSOR_DATA,
            )
            self.node.create_subscription(
                DistanceEstimateArray,
                f'/{vehicle}/distance/estimates',
                self.keeper(self.estimates[vehicle], stamp_ticks),
                deep,
            )
        self.start()


def memory_mb(pids: list[int]) -> tuple[float, float]:
    """RSS and PSS (MB) of processes together (Linux /proc); a vanished one counts 0."""
    rss = pss = 0
    for pid in pids:
        try:
            for line in Path(f'/proc/{pid}/smaps_rollup').read_text().splitlines():
                if line.startswith('Rss:'):
                    rss += int(line.split()[1])
                elif line.startswith('Pss:'):
                    pss += int(line.split()[1])
        except OSError:
            continue
    return rss / 1024, pss / 1024


def measure(count: int, warmup: float, window: float, composed: bool = False) -> dict:
    """Run N vehicles; the figures of the window after every vehicle's first estimate."""
    from delfly_bringup.compose import compose_graph
    from delfly_bringup.graph import parse_graph
    from delfly_bringup.launcher import Launcher

    vehicles = [f'delfly{i + 1}' for i in range(count)]
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix='bench_vehicles_') as tmp:
        folder = Path(tmp)
        processes = [p for i, v in enumerate(vehicles) for p in vehicle_processes(v, i, folder)]
        graph = parse_graph(
            {'use_sim_time': True, 'processes': processes}, folder / 'multi_vehicle.yaml'
        )
        if composed:
            graph = compose_graph(graph)
        output = io.StringIO()
        launcher = Launcher(graph, log_dir=folder / 'logs', output=output, colour=False)
        thread = threading.Thread(
            target=launcher.run, kwargs={'install_signal_handlers': False}, daemon=True
        )
        receiver = Receiver(vehicles)
        thread.start()
        try:
            deadline = time.monotonic() + 60.0 + 15.0 * count  # start-up under load
            while not all(receiver.estimates[v] for v in vehicles):
                if time.monotonic() > deadline or not thread.is_alive():
                    silent = [v for v in vehicles if not receiver.estimates[v]]
                    lines = [
                        line
                        for line in output.getvalue().splitlines()
                        if any(f'{v}_' in line for v in silent) or '[launch]' in line
                    ]
                    raise SystemExit(
                        f'N={count}: no estimates from {", ".join(silent)}\n'
                        + '\n'.join(lines[-40:])
                    )
                time.sleep(0.2)
            time.sleep(warmup)
            pids = [c.popen.pid for c in launcher.children if c.popen is not None]
            first = {v: max(receiver.images[v], default=0) for v in vehicles}
            start, cpu = time.monotonic(), cpu_seconds(pids)
            time.sleep(window)
            wall = time.monotonic() - start
            cpu = cpu_seconds(pids) - cpu
            rss, pss = memory_mb(pids)
            last = {v: max(receiver.images[v], default=0) for v in vehicles}
            time.sleep(1.0)  # the last frames' estimates are on their way
        finally:
            launcher.request_stop('benchmark done')
            thread.join(30.0)
            receiver.close()
    frames = estimated = 0
    latencies: list[float] = []
    for v in vehicles:
        span = range(first[v] + 1, last[v] + 1)  # every frame the simulator published
        frames += len(span)
        for tick in span:
            if tick in receiver.estimates[v]:
                estimated += 1
                if tick in receiver.images[v]:
                    latencies.append(
                        (receiver.estimates[v][tick] - receiver.images[v][tick]) * 1e-6
                    )
    rate = frames / count / wall
    return {
        'fraction': estimated / frames if frames else 0.0,
        'frames': frames,
        'rate': rate,
        'p50': percentile(latencies, 0.5),
        'p99': percentile(latencies, 0.99),
        'load': load,
        'cores': cpu / wall,
        'rss': rss / count,
        'pss': pss / count,
        'processes': len(pids),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--start', type=int, default=1, help='fewest vehicles tried')
    parser.add_argument('--step', type=int, default=1, help='vehicles added per run')
    parser.add_argument('--max', type=int, default=16, help='most vehicles tried')
    parser.add_argument('--window', type=float, default=20.0, help='measured wall seconds')
    parser.add_argument('--warmup', type=float, default=5.0, help='s after the first estimates')
    parser.add_argument(  # <= 101: its DDS ports stay below Linux's ephemeral range
        '--domain', type=int, default=87, help='ROS domain of the run'
    )
    parser.add_argument(
        '--modes',
        default='separate',
        help='separate and/or composed, comma-separated: run side by side at each N',
    )
    args = parser.parse_args()
    modes = [mode for mode in args.modes.split(',') if mode]
    if not modes or set(modes) - {'separate', 'composed'}:
        parser.error('--modes: separate, composed or both')
    os.environ['ROS_DOMAIN_ID'] = str(args.domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_STATIC_PEERS', None)
    carried = dict.fromkeys(modes, 0)
    running = list(modes)
    tried = dict.fromkeys(modes, args.start)
    for count in range(args.start, args.max + 1, args.step):
        for mode in list(running):
            tried[mode] = count
            try:
                result = measure(count, args.warmup, args.window, mode == 'composed')
            except SystemExit as failed:  # no estimates from some vehicle: not carried
                print(f'# {mode} N={count}: {failed}', flush=True)
                running.remove(mode)
                continue
            print(
                f'BENCH vehicles_{mode}_{count}_estimated {result["fraction"]:.4f} of '
                f'{result["frames"]} frames rate={result["rate"]:.2f}Hz '
                f'p50={result["p50"]:.1f}ms p99={result["p99"]:.1f}ms '
                f'cpu={result["cores"]:.2f}cores rss={result["rss"]:.0f}MB/vehicle '
                f'pss={result["pss"]:.0f}MB/vehicle processes={result["processes"]} '
                f'load={result["load"]:.2f}',
                flush=True,
            )
            if result['fraction'] < 0.99 or result['rate'] < 9.5:
                running.remove(mode)
            else:
                carried[mode] = count
        if not running:
            break
    for mode in modes:
        print(
            f'BENCH vehicles_{mode}_carried {carried[mode]} at 10 Hz, every frame estimated '
            f'({os.cpu_count()} cores; tried N = {args.start}..{tried[mode]} step {args.step})',
            flush=True,
        )
    return 0


if __name__ == '__main__':
    sys.exit(main())
