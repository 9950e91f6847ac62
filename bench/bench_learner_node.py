"""Does the learner node keep up? The real learner_node process over DDS, per executor.

For each executor the node's `executor` parameter selects (rclpy's thread pool as shipped
before, `group_threads` as shipped now, everything on one thread), one learner process is
started and a publisher process feeds it, in this order:

1. training: 8 x (64 frames, one near collision), so estimates come from a full k-NN store;
2. `rate20`: valid histograms at 20/s for 10 s; `rate1000`: at 1,000/s for 3 s;
3. `flood_same_topic`: 1,000/s of refused frames (duplicate region) on textons/histograms
   with 20/s valid frames among them, 5 s; `flood_odom`: 1,000/s odometry, 20/s frames.

This process subscribes to distance/estimates and prints, per executor and phase,

    BENCH learner_<executor>_<phase>_estimated <fraction> of <n> frames p50=<ms> p99=<ms>
        cpu=<ms>/message

(latency: publish to estimate arrival, both on CLOCK_MONOTONIC; cpu: the learner process's
user + system time over the phase and 1 s after it, per message sent to it, valid or
flood, which a loaded machine disturbs far less than the fractions and latencies).
Run from the repository root: `source env.sh && python bench/bench_learner_node.py
[executor ...]`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

EXECUTORS = ('multi_threaded', 'group_threads', 'single_threaded')
REGIONS = ('full', 'front', 'left')
BINS = 24
PHASES = (  # name, valid frames per s, seconds, flood per s, flood topic
    ('rate20', 20, 10.0, 0, ''),
    ('rate1000', 1000, 3.0, 0, ''),
    ('flood_same_topic', 20, 5.0, 1000, 'textons/histograms'),
    ('flood_odom', 20, 5.0, 1000, 'odom'),
)


def learner_executable() -> str:
    from ament_index_python.packages import get_package_prefix

    return str(
        Path(get_package_prefix('delfly_ssl_learner')) / 'lib/delfly_ssl_learner/learner_node'
    )


# -- the publisher process ------------------------------------------------------------------------


def publish() -> None:
    """Train, then run the phases; print one JSON line per phase with the stamps sent."""
    import numpy as np
    import rclpy
    from delfly_runtime.qos import RELIABLE, SENSOR_DATA
    from nav_msgs.msg import Odometry

    from delfly_ssl_msgs.msg import NearCollision, TextonHistogram, TextonHistogramArray

    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    frames = node.create_publisher(TextonHistogramArray, 'textons/histograms', RELIABLE)
    near = node.create_publisher(NearCollision, 'near_collision', RELIABLE)
    odom = node.create_publisher(Odometry, 'odom', SENSOR_DATA)
    rng = np.random.default_rng(1)

    def frame(stamp_ns: int, refused: bool = False) -> TextonHistogramArray:
        msg = TextonHistogramArray(dictionary_id='bench')
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
        names = ('front', 'front') if refused else REGIONS
        for name in names:
            bins = rng.random(BINS)
            msg.histograms.append(TextonHistogram(region=name, bins=(bins / bins.sum()).tolist()))
        return msg

    while frames.get_subscription_count() == 0 or near.get_subscription_count() == 0:
        time.sleep(0.05)
    time.sleep(1.0)
    for _ in range(8):
        for _ in range(64):
            frames.publish(frame(time.monotonic_ns()))
            time.sleep(0.01)
        collision = NearCollision(trigger_distance=0.5, speed=0.55)
        collision.header.stamp.sec, collision.header.stamp.nanosec = divmod(
            time.monotonic_ns(), 10**9
        )
        near.publish(collision)
        time.sleep(0.2)
    time.sleep(1.0)
    flood_odom = Odometry()
    flood_odom.pose.pose.orientation.w = 1.0
    flood_odom.twist.twist.linear.x = 0.55
    for name, rate, seconds, flood_rate, flood_topic in PHASES:
        print(json.dumps({'start': name}), flush=True)
        sent: list[int] = []
        flooded = 0
        start = time.monotonic()
        next_valid, next_flood = start, start
        while (now := time.monotonic()) < start + seconds:
            if now >= next_valid:
                stamp = time.monotonic_ns()
                frames.publish(frame(stamp))
                sent.append(stamp)
                next_valid += 1.0 / rate
            elif flood_rate and now >= next_flood:
                if flood_topic == 'odom':
                    flood_odom.header.stamp.sec, flood_odom.header.stamp.nanosec = divmod(
                        time.monotonic_ns(), 10**9
                    )
                    odom.publish(flood_odom)
                else:
                    frames.publish(frame(time.monotonic_ns(), refused=True))
                flooded += 1
                next_flood += 1.0 / flood_rate
            else:
                time.sleep(min(next_valid, next_flood if flood_rate else next_valid) - now)
        print(json.dumps({'phase': name, 'sent': sent, 'flooded': flooded}), flush=True)
        time.sleep(1.5)  # let the learner drain before the next phase
    node.destroy_node()
    rclpy.try_shutdown()


# -- the measuring process -----------------------------------------------------------------------


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (Linux /proc), s."""
    fields = Path(f'/proc/{pid}/stat').read_text().rpartition(')')[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float('nan')


def run(executor: str, models: Path) -> None:
    import rclpy
    from delfly_runtime.qos import RELIABLE
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile

    from delfly_ssl_msgs.msg import DistanceEstimateArray

    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_receiver', context=context)
    arrivals: dict[int, int] = {}

    def on_estimates(msg: DistanceEstimateArray) -> None:
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        arrivals.setdefault(stamp, time.monotonic_ns())

    deep = QoSProfile(depth=5000, reliability=RELIABLE.reliability)  # never the bottleneck
    node.create_subscription(DistanceEstimateArray, 'distance/estimates', on_estimates, deep)
    spinner = SingleThreadedExecutor(context=context)
    spinner.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            spinner.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    learner = subprocess.Popen(
        [
            learner_executable(),
            '--ros-args',
            '-p',
            f'executor:={executor}',
            '-p',
            f'model_directory:={models / executor}',
            '-p',
            'dictionary_id:=bench',  # the dictionary the fed histograms are made with
            '-p',
            'autoload:=false',
            '-p',
            'autosave:=true',
            '-p',
            'autosave_period:=1.0',
            '--log-level',
            'warn',
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    publisher = subprocess.Popen(
        [sys.executable, __file__, '--publish'], stdout=subprocess.PIPE, text=True
    )
    try:
        cpu = 0.0
        for line in publisher.stdout:
            phase = json.loads(line)
            if 'start' in phase:
                cpu = cpu_seconds(learner.pid)
                continue
            sent = phase['sent']
            time.sleep(1.0)
            latencies = [(arrivals[s] - s) * 1e-6 for s in sent if s in arrivals]
            used = cpu_seconds(learner.pid) - cpu  # the phase and 1 s of draining
            per_message = used / (len(sent) + phase['flooded']) * 1e3
            print(
                f'BENCH learner_{executor}_{phase["phase"]}_estimated '
                f'{len(latencies) / len(sent):.3f} of {len(sent)} frames '
                f'p50={percentile(latencies, 0.5):.1f}ms p99={percentile(latencies, 0.99):.1f}ms '
                f'cpu={per_message:.3f}ms/message',
                flush=True,
            )
        publisher.wait(timeout=30)
    finally:
        for process in (publisher, learner):
            if process.poll() is None:
                process.terminate()
                process.wait(timeout=30)
        stop.set()
        thread.join(timeout=5)
        spinner.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def main() -> None:
    if sys.argv[1:] == ['--publish']:
        publish()
        return
    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 50))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    chosen = sys.argv[1:] or EXECUTORS
    with tempfile.TemporaryDirectory(prefix='bench_learner_') as tmp:
        for executor in chosen:
            run(executor, Path(tmp))


if __name__ == '__main__':
    main()
