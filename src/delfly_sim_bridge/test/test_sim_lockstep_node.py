"""The sim node in lockstep (docs/lockstep.md), over DDS in a private context: it starts once
the graph is up, steps a frame only on the answer to the last one (a TwistStamped with its
stamp), which steers it; plain cmd_vel does not; a missing answer times out, counted."""

import math
import time

import pytest

rclpy = pytest.importorskip('rclpy')
from delfly_runtime.qos import RELIABLE, SENSOR_DATA  # noqa: E402
from delfly_sim_bridge.sim_node import SimNode  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import Twist, TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Image, Range  # noqa: E402

pytestmark = pytest.mark.node

TIMEOUT = 1.0  # lockstep_timeout, wall s


def spin_until(executor, condition, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.01)
    return condition()


def spin_for(executor, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)


def test_the_sim_node_steps_only_on_answers_and_times_out_counted(context):
    executor = SingleThreadedExecutor(context=context)
    sim = SimNode(
        context=context,
        parameter_overrides=[
            Parameter('lockstep', value=True),
            Parameter('lockstep_timeout', value=TIMEOUT),
            Parameter('real_time_factor', value=0.0),  # as fast as the answers come
            Parameter('publish_clock', value=False),
        ],
    )
    probe = rclpy.create_node('lockstep_probe', context=context)
    executor.add_node(sim)
    executor.add_node(probe)
    odom: list[Odometry] = []
    diagnostics: list[dict[str, str]] = []

    def on_diagnostics(msg: DiagnosticArray) -> None:
        diagnostics.extend({kv.key: kv.value for kv in s.values} for s in msg.status)

    try:
        spin_for(executor, 1.5)
        assert sim.frame_count == 0  # no controller, no readers: not started
        probe.create_subscription(Odometry, 'odom', odom.append, SENSOR_DATA)
        probe.create_subscription(Image, 'camera/image_raw', lambda _m: None, SENSOR_DATA)
        probe.create_subscription(Range, 'proximity', lambda _m: None, SENSOR_DATA)
        probe.create_subscription(DiagnosticArray, 'diagnostics', on_diagnostics, RELIABLE)
        answers = probe.create_publisher(TwistStamped, 'cmd_vel_stamped', RELIABLE)
        plain = probe.create_publisher(Twist, 'cmd_vel', RELIABLE)
        assert spin_until(executor, lambda: len(odom) == 1)  # the graph is up: frame 1
        spin_for(executor, 0.3)
        assert len(odom) == 1 and sim.frame_count == 1  # waits for the answer
        plain.publish(Twist())  # plain cmd_vel does not answer
        spin_for(executor, 0.3)
        assert sim.frame_count == 1

        def answer(msg: Odometry, speed: float, yaw_rate: float) -> None:
            reply = TwistStamped()
            reply.header.stamp = msg.header.stamp
            reply.twist.linear.x, reply.twist.angular.z = speed, yaw_rate
            answers.publish(reply)

        answer(odom[0], 0.3, 0.4)
        assert spin_until(executor, lambda: len(odom) == 2)
        spin_for(executor, 0.3)
        assert len(odom) == 2  # one answer, one frame
        assert math.isclose(odom[1].twist.twist.angular.z, 0.4)  # the answer steers
        answer(odom[0], 0.3, 0.0)  # an answer to the old frame: late, counted, no step
        spin_for(executor, 0.3)
        assert sim.frame_count == 2 and sim.lockstep.late_answers == 1
        # No answer to frame 2: stepped on after lockstep_timeout, counted.
        assert spin_until(executor, lambda: len(odom) == 3, timeout=TIMEOUT + 5)
        assert spin_until(
            executor, lambda: diagnostics and diagnostics[-1].get('lockstep_timeouts') == '1'
        )
        assert diagnostics[-1]['lockstep_answers'] == '1'
    finally:
        executor.shutdown()
        probe.destroy_node()
        sim.destroy_node()
