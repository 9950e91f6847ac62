"""Latency of the live graph: image → estimate and image → cmd_vel, per camera rate.

The real histogram, proximity, learner and avoidance nodes run as separate processes over
DDS, started by the project's launcher (the replay_learning / sim_learning layout, without
the simulator or the replay node), in a ROS domain of their own with temporary model and log
folders. A publisher process replays the images and proximity readings of a recorded flight
(bags/sim_flight_40s, looped) at a given camera rate with new header stamps (the node clock,
every node on wall time). This process is the probe: it takes the wall time
(CLOCK_MONOTONIC) of each image's arrival and of the arrival of the estimate with the same
header stamp, and of the first cmd_vel after that estimate (the avoidance node publishes
cmd_vel on its own 10 Hz timer, so this figure includes up to one timer period by design).

Per setting (`defaults`: the config files' values, 48 textons, 20 × 14 patches, 1.5 m /
1.8 m thresholds, with the shipped default dictionary; `paper`: experiments/operating_point.py's
paper preset, R = 24 raw textons from textons_paper_r24.json, 10 × 7 patches, 1.2 m; both with
a dictionary file, i.e. the steady state after the in-flight dictionary)
the graph is started once, warmed up with one pass over the flight (its near collisions fill
the learner's store), then each rate runs for `--seconds`. It prints

    BENCH live_<setting>_<rate>hz_estimate estimated=<fraction> of <n> frames p50=<ms>
        p90=<ms> p99=<ms> max=<ms> images=<fraction> histograms=<fraction> near_collisions=<n>
        samples=<n>/<capacity> load=<1-min load average>
    BENCH live_<setting>_<rate>hz_cmd_vel p50=<ms> p90=<ms> p99=<ms> max=<ms> of <n>
    BENCH live_<setting>_<rate>hz_stage_histogram p50=<ms> ... (image -> its histogram)
    BENCH live_<setting>_<rate>hz_stage_learner p50=<ms> ... (histogram -> its estimate)

(fraction: estimates received for the frames the publisher sent; images, histograms: the
fractions whose image and histogram arrived here, so a frame lost with its image seen here
and its histogram not was lost in the histogram node, one with its histogram seen and its
estimate not in the learner; near_collisions: those the
learner labelled during the window, which exercise labelling, the batch insert and
autosave; samples: the learner's store, training samples / capacity, at the end; the two
stages split the image -> estimate time between the histogram and the learner node, each
with one DDS hop). Run from the repository root:

    source env.sh && python bench/bench_live_latency.py [--quick] [--rates 10,30,100]
        [--settings paper,defaults] [--seconds 20] [--executor group_threads]
        [--command-on-estimate] [--compose]

`--compose` runs the four nodes in one process (delfly launch --compose): the histogram
reaches the learner, and the estimate the avoidance node, inside it (their DDS copies still
reach the probe).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from arrival_probe import ArrivalProbe

REPO = Path(__file__).resolve().parent.parent
BAG = REPO / 'bags' / 'sim_flight_40s'
CONFIG = '$(find-pkg-share delfly_ssl_learner)/config'
SETTINGS = ('paper', 'defaults')


def setting_parameters(setting: str) -> dict[str, dict[str, Any]]:
    """Parameters over the config files, per graph process, of one setting: the steady
    state (the dictionary from its file, as after the in-flight one is frozen)."""
    from delfly_bringup.experiments.operating_point import (
        PAPER_DICTIONARY,
        paper_parameters,
        shipped_dictionary,
    )

    if setting == 'defaults':
        return {'histogram': {'dictionary_mode': 'file'}}  # the shipped default dictionary
    parameters = paper_parameters()
    histogram = dict(parameters.get('histogram', {}))
    histogram.pop('in_flight_textons', None)
    histogram.update(dictionary_mode='file', dictionary_file=shipped_dictionary(PAPER_DICTIONARY))
    return {**parameters, 'histogram': histogram}


def graph_processes(
    setting: str, folder: Path, executor: str | None, command_on_estimate: bool = False
) -> list[dict]:
    """The four learning nodes (the replay_learning graph plus avoidance), installed configs."""
    extra = setting_parameters(setting)
    if command_on_estimate:
        extra.setdefault('avoidance', {})['command_on_estimate'] = True
    processes = []
    for name in ('histogram', 'proximity', 'learner', 'avoidance'):
        parameters: dict[str, Any] = dict(extra.get(name, {}))
        if name == 'learner':
            parameters['model_directory'] = str(folder / 'models')
            parameters['autoload'] = False
        if executor:
            parameters['executor'] = executor
        processes.append(
            {
                'name': name,
                'package': 'delfly_ssl_learner',
                'executable': f'{name}_node',
                'parameters': [f'{CONFIG}/{name}.yaml', parameters],
            }
        )
    return processes


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float('nan')


# -- the publisher process ------------------------------------------------------------------------


def flight(bag: Path) -> list[tuple[Any, list[Any]]]:
    """The bag's images, each with the proximity readings recorded after it (until the next)."""
    from delfly_sim_bridge.bag.reader import BagReader
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image, Range

    frames: list[tuple[Any, list[Any]]] = []
    for item in BagReader(bag).messages(['/camera/image_raw', '/proximity']):
        if item.topic == '/camera/image_raw':
            frames.append((deserialize_message(item.data, Image), []))
        elif frames:  # readings before the first image are left out
            frames[-1][1].append(deserialize_message(item.data, Range))
    return frames


def publish(args: argparse.Namespace) -> None:
    """Warm up with one pass, then each rate for its seconds; one JSON line per phase."""
    import rclpy
    from delfly_runtime.qos import RELIABLE, SENSOR_DATA
    from sensor_msgs.msg import Image, Range

    from delfly_ssl_msgs.msg import DistanceEstimateArray

    frames = flight(Path(args.bag))
    rclpy.init()
    node = rclpy.create_node('bench_camera')
    images = node.create_publisher(Image, 'camera/image_raw', SENSOR_DATA)
    ranges = node.create_publisher(Range, 'proximity', SENSOR_DATA)
    deadline = time.monotonic() + 120.0
    while images.get_subscription_count() < 2 or ranges.get_subscription_count() < 1:
        if time.monotonic() > deadline:
            raise SystemExit('the histogram node or the probe never subscribed')
        time.sleep(0.05)
    time.sleep(1.0)
    index = 0

    def run(rate: float, count: int) -> list[int]:
        nonlocal index
        sent: list[int] = []
        start = time.monotonic()
        for i in range(count):
            delay = start + i / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            image, readings = frames[index % len(frames)]
            index += 1
            stamp = node.get_clock().now().to_msg()
            image.header.stamp = stamp
            images.publish(image)
            sent.append(stamp.sec * 10**9 + stamp.nanosec)
            for reading in readings:
                reading.header.stamp = stamp
                ranges.publish(reading)
        return sent

    run(args.warmup_rate, args.warmup_frames)
    # Subscribed is not yet matched: on a loaded machine the histogram node and the learner
    # can still be pairing up after the fixed warm-up. Go on warming up until an estimate
    # has come back through the whole graph (at most a minute), then measure.
    returned: list[bool] = []
    estimates = node.create_subscription(
        DistanceEstimateArray, 'distance/estimates', lambda _: returned.append(True), RELIABLE
    )
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.2)
        if returned:
            break
        run(args.warmup_rate, 10)
    node.destroy_subscription(estimates)
    print(json.dumps({'warm': True}), flush=True)
    time.sleep(2.0)
    for rate in args.rates:
        print(json.dumps({'start': rate}), flush=True)
        sent = run(rate, max(1, round(rate * args.seconds)))
        print(json.dumps({'rate': rate, 'sent': sent}), flush=True)
        time.sleep(1.5)  # the last estimates are on their way
    node.destroy_node()
    rclpy.try_shutdown()


# -- the probe ------------------------------------------------------------------------------------


class Probe(ArrivalProbe):
    """This process's node: arrival times of images and estimates by stamp, and of cmd_vel."""

    def __init__(self) -> None:
        from delfly_runtime.qos import RELIABLE, SENSOR_DATA, STATUS
        from geometry_msgs.msg import Twist
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import Image

        from delfly_ssl_msgs.msg import DistanceEstimateArray, LearnerStatus, TextonHistogramArray

        super().__init__('bench_latency_probe')
        self.images: dict[int, int] = {}
        self.histograms: dict[int, int] = {}
        self.estimates: dict[int, int] = {}
        self.commands: list[int] = []
        self.near_collisions = 0
        self.samples = ''
        deep = QoSProfile(depth=1000, reliability=RELIABLE.reliability)  # never the bottleneck
        sensor = QoSProfile(depth=100, reliability=SENSOR_DATA.reliability)
        self.node.create_subscription(Image, 'camera/image_raw', self.keeper(self.images), sensor)
        self.node.create_subscription(
            TextonHistogramArray, 'textons/histograms', self.keeper(self.histograms), deep
        )
        self.node.create_subscription(
            DistanceEstimateArray, 'distance/estimates', self.keeper(self.estimates), deep
        )
        self.node.create_subscription(
            Twist, 'cmd_vel', lambda _: self.commands.append(time.monotonic_ns()), deep
        )
        self.node.create_subscription(LearnerStatus, 'learner/status', self._on_status, STATUS)
        self.start()

    def _on_status(self, msg: Any) -> None:
        self.near_collisions = msg.near_collisions
        self.samples = f'{msg.training_samples}/{msg.capacity}'


def figures(probe: Probe, sent: list[int]) -> dict[str, Any]:
    """Fraction estimated and the two latencies (ms) of the frames sent in one phase."""
    import bisect

    commands = sorted(probe.commands)
    to_estimate, to_command, stages = [], [], {'histogram': [], 'learner': []}
    estimated = 0
    for stamp in sent:
        arrived = probe.estimates.get(stamp)
        if arrived is None:
            continue
        estimated += 1
        image = probe.images.get(stamp)
        if image is None:
            continue
        to_estimate.append((arrived - image) * 1e-6)
        histogram = probe.histograms.get(stamp)
        if histogram is not None:  # image -> histogram (histogram node), -> estimate (learner)
            stages['histogram'].append((histogram - image) * 1e-6)
            stages['learner'].append((arrived - histogram) * 1e-6)
        after = bisect.bisect_left(commands, arrived)
        if after < len(commands):
            to_command.append((commands[after] - image) * 1e-6)
    histograms = sum(1 for stamp in sent if stamp in probe.histograms)
    images = sum(1 for stamp in sent if stamp in probe.images)
    return {
        'images': images / len(sent) if sent else 0.0,
        'histograms': histograms / len(sent) if sent else 0.0,
        'fraction': estimated / len(sent) if sent else 0.0,
        'frames': len(sent),
        'estimate': to_estimate,
        'command': to_command,
        **stages,
    }


def spread(values: list[float]) -> str:
    return ' '.join(
        f'{name}={percentile(values, q):.1f}ms'
        for name, q in (('p50', 0.5), ('p90', 0.9), ('p99', 0.99), ('max', 1.0))
    )


def measure(setting: str, args: argparse.Namespace) -> None:
    from delfly_bringup.graph import parse_graph
    from delfly_bringup.launcher import Launcher

    name = f'{setting}_composed' if args.compose else setting

    with tempfile.TemporaryDirectory(prefix='bench_live_latency_') as tmp:
        folder = Path(tmp)
        graph = parse_graph(
            {
                'use_sim_time': False,
                'processes': graph_processes(
                    setting, folder, args.executor, args.command_on_estimate
                ),
            },
            folder / 'live_latency.yaml',
        )
        if args.compose:  # the four nodes in one process (delfly launch --compose)
            from delfly_bringup.compose import compose_graph

            graph = compose_graph(graph)
        output = io.StringIO()
        launcher = Launcher(graph, log_dir=folder / 'logs', output=output, colour=False)
        thread = threading.Thread(
            target=launcher.run, kwargs={'install_signal_handlers': False}, daemon=True
        )
        probe = Probe()
        thread.start()
        command = [
            sys.executable,
            __file__,
            '--publish',
            '--bag',
            str(args.bag),
            '--rates',
            ','.join(f'{r:g}' for r in args.rates),
            '--seconds',
            str(args.seconds),
            '--warmup-frames',
            str(args.warmup_frames),
        ]
        publisher = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
        try:
            collisions = 0
            for line in publisher.stdout:
                phase = json.loads(line)
                if 'warm' in phase:
                    if not probe.estimates:
                        raise SystemExit(
                            f'{setting}: no estimates after the warm-up\n'
                            + '\n'.join(output.getvalue().splitlines()[-40:])
                        )
                    continue
                if 'start' in phase:
                    load = os.getloadavg()[0]
                    collisions = probe.near_collisions
                    continue
                time.sleep(1.2)  # the last status (1 Hz) counts the window's near collisions
                result = figures(probe, phase['sent'])
                rate = f'{phase["rate"]:g}'
                print(
                    f'BENCH live_{name}_{rate}hz_estimate estimated={result["fraction"]:.4f} '
                    f'of {result["frames"]} frames {spread(result["estimate"])} '
                    f'images={result["images"]:.4f} histograms={result["histograms"]:.4f} '
                    f'near_collisions={probe.near_collisions - collisions} '
                    f'samples={probe.samples} load={load:.2f}',
                    flush=True,
                )
                print(
                    f'BENCH live_{name}_{rate}hz_cmd_vel {spread(result["command"])} '
                    f'of {len(result["command"])}',
                    flush=True,
                )
                for stage in ('histogram', 'learner'):
                    print(
                        f'BENCH live_{name}_{rate}hz_stage_{stage} {spread(result[stage])}',
                        flush=True,
                    )
            if publisher.wait(timeout=60) != 0:
                raise SystemExit(f'{setting}: the publisher failed ({publisher.returncode})')
        finally:
            if publisher.poll() is None:
                publisher.terminate()
                publisher.wait(timeout=30)
            launcher.request_stop('benchmark done')
            thread.join(30.0)
            probe.close()


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='a short run (3 s per rate)')
    parser.add_argument('--rates', default='10,30,100', help='camera rates, Hz (comma list)')
    parser.add_argument('--settings', default=','.join(SETTINGS), help='paper,defaults')
    parser.add_argument('--seconds', type=float, default=20.0, help='measured s per rate')
    parser.add_argument(
        '--warmup-frames', type=int, default=2400, help='frames (at 100 Hz) before measuring'
    )
    parser.add_argument('--warmup-rate', type=float, default=100.0, help=argparse.SUPPRESS)
    parser.add_argument(
        '--executor', default='', help="every node's executor parameter (default: the nodes')"
    )
    parser.add_argument(
        '--command-on-estimate',
        action='store_true',
        help='the avoidance node publishes cmd_vel on each estimate too (default: timer only)',
    )
    parser.add_argument(  # <= 101: its DDS ports stay below Linux's ephemeral range
        '--domain', type=int, default=None, help='ROS domain of the run (default: by pid)'
    )
    parser.add_argument(
        '--compose',
        action='store_true',
        help='the four nodes in one process, histograms and estimates handed over inside it',
    )
    parser.add_argument('--bag', default=str(BAG), help='the flight whose images are replayed')
    parser.add_argument('--publish', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    args.rates = [float(r) for r in args.rates.split(',') if r]
    args.settings = [s for s in args.settings.split(',') if s]
    for setting in args.settings:
        if setting not in SETTINGS:
            parser.error(f'unknown setting {setting!r} (one of {", ".join(SETTINGS)})')
    if not Path(args.bag).exists():
        parser.error(f'--bag {args.bag} does not exist')
    if args.quick:
        args.seconds = min(args.seconds, 3.0)
        args.warmup_frames = min(args.warmup_frames, 120)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    if args.publish:
        publish(args)
        return 0
    if args.domain is not None:
        os.environ['ROS_DOMAIN_ID'] = str(args.domain)
    else:
        os.environ.setdefault('ROS_DOMAIN_ID', str(30 + os.getpid() % 70))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_STATIC_PEERS', None)
    for setting in args.settings:
        measure(setting, args)
    return 0


if __name__ == '__main__':
    sys.exit(main())
