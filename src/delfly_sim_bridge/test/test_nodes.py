"""The sim, replay and record nodes in one private rclpy context (DDS isolated)."""

import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy')
from delfly_runtime.qos import CLOCK, SENSOR_DATA  # noqa: E402
from delfly_sim_bridge.bag import BagReader  # noqa: E402
from delfly_sim_bridge.record_node import RecordNode  # noqa: E402
from delfly_sim_bridge.replay_node import ReplayNode  # noqa: E402
from delfly_sim_bridge.sim_node import SimNode  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Image, Range  # noqa: E402

pytestmark = pytest.mark.node

SAMPLE = Path(__file__).resolve().parents[3] / 'bags' / 'sim_flight_40s'


def spin_until(executor, condition, timeout=15.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.01)
    return condition()


def test_sim_replay_and_record_nodes(context, tmp_path):
    ctx = context
    executor = SingleThreadedExecutor(context=ctx)
    try:
        sim = SimNode(
            context=ctx,
            parameter_overrides=[Parameter('real_time_factor', value=0.0)],
        )
        probe = rclpy.create_node('probe', context=ctx)
        images, ranges, clocks = [], [], []
        probe.create_subscription(Image, 'camera/image_raw', images.append, SENSOR_DATA)
        probe.create_subscription(Range, 'proximity', ranges.append, SENSOR_DATA)
        probe.create_subscription(Clock, '/clock', clocks.append, CLOCK)
        recorder = RecordNode(
            context=ctx,
            parameter_overrides=[
                Parameter('output', value=str(tmp_path / 'rec')),
                Parameter('topics', value=['proximity', 'camera/image_raw']),
            ],
        )
        for node in (sim, probe, recorder):
            executor.add_node(node)
        assert spin_until(executor, lambda: len(images) >= 20 and recorder.received >= 20)
        assert (images[0].width, images[0].height, images[0].encoding) == (128, 96, 'rgb8')
        assert sim.autopilot_active
        executor.remove_node(recorder)
        recorder.close()
        reader = BagReader(tmp_path / 'rec')
        assert set(reader.topics) == {'/proximity', '/camera/image_raw'}
        assert sum(reader.counts.values()) >= 20
        executor.remove_node(sim)
        sim.destroy_node()
        clocks.clear()
        replay = ReplayNode(
            context=ctx,
            parameter_overrides=[
                Parameter('bag', value=str(SAMPLE)),
                Parameter('rate', value=40.0),
                Parameter('loop', value=True),
                Parameter('topics', value=['proximity']),
            ],
        )
        executor.add_node(replay)
        assert spin_until(executor, lambda: replay.published > 300, timeout=20.0)
        clocks.clear()

        def jumped_back():
            stamps = [c.clock.sec * 10**9 + c.clock.nanosec for c in clocks]
            return any(b < a for a, b in zip(stamps, stamps[1:], strict=False))

        assert spin_until(executor, jumped_back, timeout=20.0)  # 40 s bag at 40x: ~1 s a pass
        assert replay.published > 400  # the second pass has begun
    finally:
        executor.shutdown()


def proximity_replay(context, **parameters) -> ReplayNode:
    """A replay of the sample's proximity readings at 20x, with these parameters too."""
    given = {'bag': str(SAMPLE), 'rate': 20.0, 'topics': ['proximity'], **parameters}
    return ReplayNode(
        context=context,
        parameter_overrides=[Parameter(name, value=value) for name, value in given.items()],
    )


def test_the_replay_waits_for_its_subscribers_then_plays(context):
    """wait_for_subscribers: nothing is played (not even /clock) until each named topic has a
    subscriber; then the whole bag from its start. A topic nobody takes: played after
    wait_timeout, with a WARN."""
    executor = SingleThreadedExecutor(context=context)
    try:
        # a topic name of this test's own (the other tests' subscribers may linger in the
        # graph for a moment after their nodes are gone)
        replay = proximity_replay(
            context,
            remap=['proximity:=waited_proximity'],
            wait_for_subscribers=['waited_proximity'],
        )
        executor.add_node(replay)
        time.sleep(0.5)
        spin_until(executor, lambda: False, timeout=1.0)
        assert replay.published == 0 and replay.awaited == ['waited_proximity']  # nobody listens
        probe = rclpy.create_node('waiting_probe', context=context)
        ranges = []
        probe.create_subscription(Range, 'waited_proximity', ranges.append, SENSOR_DATA)
        executor.add_node(probe)
        assert spin_until(executor, lambda: replay.published > 50)
        assert replay.awaited == []
        first = min(r.header.stamp.sec * 10**9 + r.header.stamp.nanosec for r in ranges)
        recorded = BagReader(SAMPLE)
        assert ranges and first <= recorded.start_ns + 10**9  # from the bag's first second
        lonely = proximity_replay(
            context, wait_for_subscribers=['nobody_reads_this'], wait_timeout=0.5
        )
        executor.add_node(lonely)
        assert spin_until(executor, lambda: lonely.published > 10)  # after the timeout
    finally:
        executor.shutdown()
