"""The sim node obeys cmd_vel, rejects non-finite commands and falls back to the autopilot.

Node level, over DDS in a private context: commands go in on cmd_vel, the vehicle's
behaviour is judged only from what the node publishes (odom, proximity, diagnostics).
"""

import math
import time

import pytest

rclpy = pytest.importorskip('rclpy')
from delfly_runtime.qos import RELIABLE, SENSOR_DATA  # noqa: E402
from delfly_sim_bridge.sim_node import SimNode  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import Twist  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Range  # noqa: E402

pytestmark = pytest.mark.node

SPEED, YAW_RATE = 0.3, 0.4  # a 0.75 m circle around the room centre: no wall contact
TIMEOUT = 1.0  # cmd_vel_timeout, sim s
AUTOPILOT_SPEED = 0.55  # the node's default `speed`
TRIGGER = 0.5  # the node's default autopilot_trigger_range


def spin_until(executor, condition, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.01)
    return condition()


def seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def yaw(odom: Odometry) -> float:
    q = odom.pose.pose.orientation
    return 2.0 * math.atan2(q.z, q.w)


def consecutive(odoms: list[Odometry], after: float):
    """(previous, next, heading change) for received frames one frame apart, after `after`."""
    for a, b in zip(odoms, odoms[1:], strict=False):
        ta, tb = seconds(a.header.stamp), seconds(b.header.stamp)
        if ta > after + 1e-6 and abs(tb - ta - 0.1) < 1e-6:
            turn = math.remainder(yaw(b) - yaw(a), math.tau)
            yield a, b, turn


class Probe:
    """Commands the sim on every odom while `commanding`; keeps what the sim publishes."""

    def __init__(self, ctx) -> None:
        self.node = rclpy.create_node('cmd_probe', context=ctx)
        self.pub = self.node.create_publisher(Twist, 'cmd_vel', RELIABLE)
        self.odom: list[Odometry] = []
        self.proximity: dict[float, float] = {}
        self.diagnostics: list[dict[str, str]] = []
        self.commanding = False
        self.node.create_subscription(Odometry, 'odom', self._on_odom, SENSOR_DATA)
        self.node.create_subscription(
            Range,
            'proximity',
            lambda m: self.proximity.update({round(seconds(m.header.stamp), 6): m.range}),
            SENSOR_DATA,
        )
        self.node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diag, RELIABLE)

    def command(self, speed: float, yaw_rate: float) -> None:
        msg = Twist()
        msg.linear.x, msg.angular.z = speed, yaw_rate
        self.pub.publish(msg)

    def _on_odom(self, msg: Odometry) -> None:
        self.odom.append(msg)
        if self.commanding:
            self.command(SPEED, YAW_RATE)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            self.diagnostics.append({'message': status.message, **values})


def test_sim_node_follows_cmd_vel_then_autopilot(context):
    ctx = context
    executor = SingleThreadedExecutor(context=ctx)
    try:
        sim = SimNode(
            context=ctx,
            parameter_overrides=[
                Parameter('real_time_factor', value=20.0),
                Parameter('cmd_vel_timeout', value=TIMEOUT),
                Parameter('publish_clock', value=False),
            ],
        )
        probe = Probe(ctx)
        executor.add_node(sim)
        executor.add_node(probe.node)
        assert spin_until(executor, lambda: probe.pub.get_subscription_count() > 0)
        assert spin_until(executor, lambda: len(probe.odom) > 0)
        # 1. commands: speed and yaw rate follow them
        probe.commanding = True
        probe.command(SPEED, YAW_RATE)
        assert spin_until(executor, lambda: not sim.autopilot_active)
        control_from = sim.sim.time  # stamp of the first frame flown under command

        def commanded() -> list[Odometry]:
            return [o for o in probe.odom if seconds(o.header.stamp) >= control_from - 1e-6]

        assert spin_until(executor, lambda: len(commanded()) >= 40)
        # 2. non-finite commands are rejected, counted, and change nothing
        probe.command(math.nan, YAW_RATE)
        probe.command(SPEED, math.inf)
        assert spin_until(
            executor,
            lambda: probe.diagnostics and probe.diagnostics[-1]['rejected_cmd_vel'] == '2',
        )
        assert probe.diagnostics[-1]['message'] == 'cmd_vel control'
        # the room's size (the default 4 m x 4 m), for a recorded flight's report
        assert probe.diagnostics[-1]['room_width'] == f'{sim.config.room_width:g}' == '4'
        assert probe.diagnostics[-1]['room_depth'] == f'{sim.config.room_depth:g}' == '4'
        assert probe.diagnostics[-1]['room_height'] == f'{sim.config.room_height:g}'
        # 3. silence: after cmd_vel_timeout the autopilot flies (and turns at a wall)
        probe.commanding = False
        executor.spin_once(timeout_sec=0.01)
        silent_from = seconds(probe.odom[-1].header.stamp)
        flown_commanded = commanded()
        assert spin_until(executor, lambda: sim.autopilot_active)
        autopilot_from = sim.sim.time
        # In sim time, whatever the machine's load: the first frame without a command is the
        # first whose start lies more than cmd_vel_timeout after the last command arrived.
        silence = sim.switched_at - sim.command_time
        frame = 1.0 / sim.config.frame_rate
        assert spin_until(
            executor, lambda: probe.diagnostics[-1]['message'] == 'autopilot', timeout=5.0
        )

        def turned_at_wall() -> bool:
            return any(abs(turn) > 0.01 for _, _, turn in consecutive(probe.odom, autopilot_from))

        assert spin_until(executor, turned_at_wall, timeout=15.0)
    finally:
        executor.shutdown()

    assert len(flown_commanded) >= 40
    for odom in flown_commanded:  # every frame flown under command, including after the NaN
        assert odom.twist.twist.linear.x == pytest.approx(SPEED, abs=1e-9)
        assert odom.twist.twist.angular.z == pytest.approx(YAW_RATE, abs=1e-9)
    assert TIMEOUT < silence <= TIMEOUT + frame + 1e-9, silence
    assert silent_from <= sim.command_time + 1e-9 < autopilot_from
    turns = checked = 0
    for before, after, turn in consecutive(probe.odom, autopilot_from):
        # the paper's pattern: straight at constant speed, instant heading changes at walls
        assert after.twist.twist.linear.x == pytest.approx(AUTOPILOT_SPEED, abs=1e-9)
        assert after.twist.twist.angular.z == pytest.approx(0.0, abs=1e-9)
        if abs(turn) > 1e-9:
            turns += 1
            reading = probe.proximity.get(round(seconds(before.header.stamp), 6))
            if reading is not None:  # best effort: that reading may have been dropped
                checked += 1
                assert reading <= TRIGGER  # turned because the wall was near
    assert turns >= 1 and checked >= 1
