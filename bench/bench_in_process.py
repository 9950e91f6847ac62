"""What a subscription in the same process costs over DDS, against the runtime's hand-off.

rclpy has no intra-process communication: a message between two nodes of one process is
serialized, handed to the middleware, delivered to the local reader, and taken and
deserialized when the executor wakes up. A composed vehicle (delfly launch --compose) hands
its images, histograms and estimates straight to the same-process subscriber instead
(delfly_runtime/local.py), while still publishing them on DDS for other processes; the DDS
copy is then recognised by its header and dropped. Per message type of the hot path (a
128 x 96 rgb8 image, 36 kB; a 3-region histogram array, R = 24), in one process, one
publisher node and one subscriber node, rclpy's single-threaded executor:

    BENCH in_process_<type>_<dds|hand_off> publish_to_callback p50=<us> p99=<us>
        cpu=<us>/message

publish_to_callback: from the publish call to the subscriber's callback being entered
(perf_counter); cpu: the process's CPU time per message until its DDS copy was taken too
(dropped, for the hand-off), so it includes what the hand-off does not save. Messages are
sent one at a time, each after the previous one's DDS copy arrived. Run from the repository
root:

    source env.sh && python bench/bench_in_process.py [--messages 2000]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from typing import Any

import rclpy
from delfly_runtime.qos import RELIABLE, SENSOR_DATA
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import Image

from delfly_runtime import local
from delfly_ssl_msgs.msg import TextonHistogram, TextonHistogramArray


def image() -> Image:
    msg = Image(height=96, width=128, encoding='rgb8', step=128 * 3)
    msg.data = bytes(96 * 128 * 3)
    msg.header.frame_id = 'camera'
    return msg


def histograms() -> TextonHistogramArray:
    msg = TextonHistogramArray()
    msg.header.frame_id = 'camera'
    msg.histograms = [
        TextonHistogram(region=name, num_patches=70, bins=[1.0 / 24] * 24)
        for name in ('front', 'left', 'right')
    ]
    return msg


def percentile(values: list[float], share: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(share * len(ordered)))]


def measure(
    make: Callable[[], Any], qos: Any, hand_off: bool, messages: int, context: Any
) -> tuple[list[float], float]:
    """Publish-to-callback times (s; of the messages that arrived) and CPU seconds per
    message, in one mode."""
    local.enable(hand_off)
    source = Node('source', context=context)
    sink = Node('sink', context=context)
    entered: dict[int, float] = {}
    seen: list[int] = []

    def on_message(msg: Any) -> None:
        entered.setdefault(msg.header.stamp.nanosec, time.perf_counter())

    msg_type = type(make())
    publisher = local.hand_off_publisher(source, msg_type, 'topic', qos)
    local.hand_off_subscription(sink, msg_type, 'topic', on_message, qos)
    probe = sink.create_subscription(  # sees every DDS copy, handed over or not
        msg_type, 'topic', lambda msg: seen.append(msg.header.stamp.nanosec), qos
    )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(source)
    executor.add_node(sink)
    deadline = time.monotonic() + 10.0
    while publisher.publisher.get_subscription_count() < 2 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    msg = make()
    times: list[float] = []
    cpu = 0.0
    for index in range(1, messages + 1):
        msg.header.stamp.nanosec = index
        started_cpu = time.process_time()
        started = time.perf_counter()
        publisher.publish(msg)
        given_up = time.monotonic() + 2.0  # a best-effort copy may be lost: go on
        while (not seen or seen[-1] != index) and time.monotonic() < given_up:
            executor.spin_once(timeout_sec=0.1)
        cpu += time.process_time() - started_cpu
        if index in entered:
            times.append(entered[index] - started)
    sink.destroy_subscription(probe)
    executor.shutdown()
    local.forget(sink)
    source.destroy_node()
    sink.destroy_node()
    local.enable(False)
    return times, cpu / messages


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--messages', type=int, default=2000, help='per type and mode')
    args = parser.parse_args(argv)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=100 + os.getpid() % 100)
    try:
        for name, make, qos in (
            ('image', image, SENSOR_DATA),
            ('histograms', histograms, RELIABLE),
        ):
            for mode in ('dds', 'hand_off'):  # alternated by type: load moves both alike
                times, cpu = measure(make, qos, mode == 'hand_off', args.messages, context)
                print(
                    f'BENCH in_process_{name}_{mode} received={len(times)}/{args.messages} '
                    'publish_to_callback '
                    f'p50={percentile(times, 0.5) * 1e6:.0f}us '
                    f'p99={percentile(times, 0.99) * 1e6:.0f}us cpu={cpu * 1e6:.0f}us/message '
                    f'load={os.getloadavg()[0]:.2f}',
                    flush=True,
                )
    finally:
        context.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
