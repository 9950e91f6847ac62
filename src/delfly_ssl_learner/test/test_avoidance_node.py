"""avoidance node over real DDS in a private context: estimates and near collisions in,
cmd_vel out, on wall time and on sim time (/clock)."""

import math
import time

import pytest
import rclpy  # noqa: E402
from delfly_runtime.qos import DIAGNOSTICS, RELIABLE  # noqa: E402
from delfly_ssl_learner.avoidance_node import AvoidanceNode  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import Twist  # noqa: E402
from node_harness import Harness  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from delfly_ssl_msgs.msg import DistanceEstimate, DistanceEstimateArray, NearCollision  # noqa: E402

pytestmark = pytest.mark.node

CLOCK_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def estimate_array(front, left, extra=()):
    msg = DistanceEstimateArray()
    msg.learner = 'knn_clustered'
    for region, value in (('front', front), ('left', left), *extra):
        msg.estimates.append(
            DistanceEstimate(
                region=region, distance=value, distance_filtered=value, spread=math.nan
            )
        )
    return msg


# The tests read against the paper's flight values; the shipped defaults are the measured,
# larger ones (docs/results.md). Overrides given by a test win.
PAPER_VALUES = {'front_threshold': 1.2, 'left_threshold': 1.5, 'vision_turn_rate': 1.0}


class Graph(Harness):
    def __init__(self, context, overrides=()):
        given = {p.name for p in overrides}
        paper = [Parameter(k, value=v) for k, v in PAPER_VALUES.items() if k not in given]
        node = AvoidanceNode(context=context, parameter_overrides=paper + list(overrides))
        super().__init__(context, node)
        self.twists, self.diagnostics = [], []
        self.probe.create_subscription(Twist, 'cmd_vel', self.twists.append, RELIABLE)
        self.probe.create_subscription(
            DiagnosticArray, 'diagnostics', self.diagnostics.append, DIAGNOSTICS
        )
        self.estimates = self.probe.create_publisher(
            DistanceEstimateArray, 'distance/estimates', RELIABLE
        )
        self.near = self.probe.create_publisher(NearCollision, 'near_collision', RELIABLE)
        self.clock = self.probe.create_publisher(Clock, '/clock', CLOCK_QOS)
        assert self.spin_until(
            lambda: (
                self.estimates.get_subscription_count() > 0
                and self.near.get_subscription_count() > 0
                and self.probe.count_publishers('cmd_vel') > 0
            )
        )

    def send_estimates(self, front, left, extra=(), stamp=None):
        count = self.node.controller.counters.estimate_messages
        msg = estimate_array(front, left, extra)
        if stamp is not None:
            msg.header.stamp = rclpy.time.Time(seconds=stamp).to_msg()
        self.estimates.publish(msg)
        assert self.spin_until(lambda: self.node.controller.counters.estimate_messages > count)

    def send_near_collision(self):
        count = self.node.controller.counters.near_collisions
        self.near.publish(NearCollision(trigger_distance=0.45, speed=0.55))
        assert self.spin_until(lambda: self.node.controller.counters.near_collisions > count)

    def wait_twist(self, linear_x, angular_z, timeout=5.0):
        """Spin until the latest cmd_vel is this command (older ones may still be queued)."""

        def latest_matches():
            if not self.twists:
                return False
            twist = self.twists[-1]
            return math.isclose(twist.linear.x, linear_x, abs_tol=1e-9) and math.isclose(
                twist.angular.z, angular_z, abs_tol=1e-9
            )

        return self.spin_until(latest_matches, timeout)


def test_vision_rules_near_collision_and_bad_estimates(context):
    graph = Graph(
        context,
        [
            Parameter('vision_start_time', value=0.0),
            Parameter('rate', value=50.0),
            Parameter('evasive_direction', value='right'),
            Parameter('diagnostics_period', value=0.1),
        ],
    )
    try:
        assert graph.wait_twist(0.3, 0.0)  # no estimates yet: stale, reduced speed
        graph.send_estimates(math.nan, math.nan)  # untrained learner: proximity-only
        assert graph.wait_twist(0.55, 0.0)
        graph.send_estimates(1.0, 3.0)  # front below 1.2: turn left
        assert graph.wait_twist(0.55, 1.0)
        graph.send_estimates(3.0, 3.0)
        assert graph.wait_twist(0.55, 0.0)
        graph.send_estimates(3.0, 1.4)  # left below 1.5: turn left
        assert graph.wait_twist(0.55, 1.0)
        graph.send_near_collision()  # evasive turn, to the right as configured
        assert graph.wait_twist(0.05, -1.5)
        # Bad estimates: negative and duplicated regions are counted, never crash the node.
        graph.send_estimates(-1.0, 3.0, extra=(('left', 0.1),))
        rejected = graph.node.rejections.counts
        assert rejected == {'duplicate_region': 1, 'negative_estimate': 1}

        # A diagnostics message published before the rejections may still be on its way:
        # wait for one that counts them.
        def latest_values() -> dict[str, str]:
            if not graph.diagnostics:
                return {}
            return {kv.key: kv.value for kv in graph.diagnostics[-1].status[0].values}

        assert graph.spin_until(lambda: 'rejected_duplicate_region' in latest_values())
        values = latest_values()
        assert values['mode'] == 'vision'
        assert values['near_collisions'] == '1'
        assert values['rejected_duplicate_region'] == '1'
    finally:
        graph.close()


def stale_after_0_3_s(context):
    """Vision on at once, estimates stale after 0.3 s, fast cmd_vel and diagnostics."""
    return Graph(
        context,
        [
            Parameter('vision_start_time', value=0.0),
            Parameter('rate', value=50.0),
            Parameter('estimate_timeout', value=0.3),
            Parameter('diagnostics_period', value=0.1),
        ],
    )


def test_stale_estimates_slow_down_and_are_flagged(context):
    graph = stale_after_0_3_s(context)
    try:
        graph.send_estimates(0.8, 3.0)
        assert graph.wait_twist(0.55, 1.0)
        # No estimates for longer than the timeout: proximity-only at the stale speed.
        assert graph.wait_twist(0.3, 0.0)
        assert graph.node.controller.counters.estimate_messages == 1
        graph.diagnostics.clear()
        assert graph.spin_until(lambda: graph.diagnostics)
        status = graph.diagnostics[-1].status[0]
        assert status.level == bytes([1])
        assert {kv.key: kv.value for kv in status.values}['estimates_stale'] == 'true'
    finally:
        graph.close()


def test_sim_time_drives_the_timer_and_the_vision_switch(context):
    graph = Graph(
        context,
        [
            Parameter('use_sim_time', value=True),
            Parameter('vision_start_time', value=5.0),
            Parameter('vision_start_reference', value='clock'),
            Parameter('estimate_timeout', value=100.0),
        ],
    )
    try:

        def tick(seconds):
            graph.clock.publish(Clock(clock=rclpy.time.Time(seconds=seconds).to_msg()))

        tick(1.0)
        assert graph.spin_until(lambda: graph.node.get_clock().now().nanoseconds == int(1e9))
        graph.send_estimates(0.5, 0.5)  # close, but vision starts at sim time 5 s
        graph.spin_until(lambda: False, timeout=0.2)  # let the tick of the jump to 1 s pass
        graph.twists.clear()
        graph.spin_until(lambda: graph.twists, timeout=0.3)
        assert graph.twists == []  # sim time stands still: no timer ticks
        for step in range(1, 11):
            tick(1.0 + 0.1 * step)
            graph.spin_until(lambda s=step: len(graph.twists) >= s, timeout=2.0)
        assert len(graph.twists) >= 5
        assert all(t.angular.z == 0.0 and t.linear.x == pytest.approx(0.55) for t in graph.twists)
        tick(5.5)
        graph.send_estimates(0.5, 0.5)
        graph.twists.clear()
        tick(5.6)
        assert graph.spin_until(lambda: graph.twists)
        assert graph.twists[-1].angular.z == pytest.approx(1.0)
    finally:
        graph.close()


@pytest.mark.parametrize('compensated', [True, False])
def test_an_estimate_of_an_older_image_turns_earlier_and_its_age_is_reported(context, compensated):
    """On sim time: front 1.4 m (threshold 1.2 m) from an image of 0.4 s ago is 0.22 m
    nearer by now: with lag_compensation the vehicle turns, without it flies on; either way
    diagnostics report the estimate's age."""
    graph = Graph(
        context,
        [
            Parameter('use_sim_time', value=True),
            Parameter('vision_start_time', value=0.0),
            Parameter('lag_compensation', value=compensated),
        ],
    )
    try:
        graph.clock.publish(Clock(clock=rclpy.time.Time(seconds=10.0).to_msg()))
        assert graph.spin_until(lambda: graph.node.get_clock().now().nanoseconds == int(10e9))
        graph.send_estimates(1.4, 3.0, stamp=9.6)
        published = graph.node.published
        graph.clock.publish(Clock(clock=rclpy.time.Time(seconds=10.1).to_msg()))
        assert graph.spin_until(lambda: graph.node.published > published)  # a tick at 10.1 s
        behaviour = graph.node.controller.status().behaviour
        assert behaviour == ('vision_turn' if compensated else 'straight')
        assert graph.wait_twist(0.55, 1.0 if compensated else 0.0)

        def after_the_estimate() -> dict[str, str] | None:
            """The values of the last diagnostics made after the estimate (ones made before
            it may still be on their way)."""
            for array in reversed(graph.diagnostics):
                values = {kv.key: kv.value for kv in array.status[0].values}
                if values['estimate_messages'] == '1':
                    return values
            return None

        graph.clock.publish(Clock(clock=rclpy.time.Time(seconds=11.2).to_msg()))
        assert graph.spin_until(lambda: after_the_estimate() is not None)
        values = after_the_estimate()
        assert values is not None
        assert float(values['estimate_age_ms_last']) == pytest.approx(400.0)
        assert float(values['estimate_age_ms_max']) == pytest.approx(400.0)
        assert values['stamp_clock_mismatches'] == '0'
    finally:
        graph.close()


def test_an_oblique_approach_turns_away_from_the_nearer_side(context):
    """vision_turn_direction away over DDS: the wall nearer on the left turns the vehicle
    right; head-on it turns left as the paper's."""
    graph = Graph(
        context,
        [
            Parameter('vision_start_time', value=0.0),
            Parameter('vision_turn_direction', value='away'),
        ],
    )
    try:
        graph.send_estimates(1.6, 0.9)
        assert graph.wait_twist(0.55, -1.0)
        graph.send_estimates(3.0, 3.0)
        assert graph.wait_twist(0.55, 0.0)
        graph.send_estimates(1.0, 1.1)
        assert graph.wait_twist(0.55, 1.0)
        assert graph.node.controller.counters.vision_turns_right == 1
    finally:
        graph.close()


def test_parameter_updates_are_validated_and_applied(context):
    graph = Graph(context)
    node = graph.node
    try:
        bad = [
            Parameter('front_threshold', value=-1.0),
            Parameter('rate', value=0.0),
            Parameter('evasive_direction', value='up'),
            Parameter('vision_start_time', value=-5.0),
            Parameter('evasive_angle_min', value=270.0),  # above evasive_angle_max
        ]
        for param in bad:
            result = node.set_parameters([param])[0]
            assert not result.successful, param.name
            assert param.name in result.reason
        assert not node.set_parameters([Parameter('seed', value=3)])[0].successful  # read-only
        assert node.set_parameters(
            [Parameter('front_threshold', value=2.0), Parameter('rate', value=40.0)]
        )[0].successful
        assert node.controller.config.front_threshold == 2.0
        start = len(graph.twists)
        graph.spin_until(lambda: len(graph.twists) >= start + 10, timeout=3.0)
        assert len(graph.twists) >= start + 10  # 40 Hz: ten ticks well within 3 s
    finally:
        graph.close()


def test_bad_initial_parameters_are_refused(context):
    with pytest.raises(ValueError, match='left_threshold'):
        AvoidanceNode(
            context=context, parameter_overrides=[Parameter('left_threshold', value=0.0)]
        )


def test_only_nan_estimates_from_a_trained_learner_are_stale(context):
    """A NaN estimate is no fresh estimate (issue 10, finding 8): the stale fallback fires."""
    graph = stale_after_0_3_s(context)
    try:
        graph.send_estimates(3.0, 3.0)
        assert graph.wait_twist(0.55, 0.0)
        nan = estimate_array(math.nan, math.nan)
        nan.training_samples = 12
        deadline = time.monotonic() + 1.5  # NaN keeps arriving at 20 Hz, past the timeout
        while time.monotonic() < deadline:
            graph.estimates.publish(nan)
            graph.spin_until(lambda: False, timeout=0.05)
        assert graph.wait_twist(0.3, 0.0)  # stale: proximity-only at the stale speed
        assert graph.node.rejections.counts['no_distance'] >= 20
        graph.diagnostics.clear()
        assert graph.spin_until(lambda: graph.diagnostics)
        values = {kv.key: kv.value for kv in graph.diagnostics[-1].status[0].values}
        assert values['estimates_stale'] == 'true'
        assert int(values['rejected_no_distance']) >= 20
    finally:
        graph.close()


@pytest.mark.parametrize('on_estimate', [True, False])
def test_command_on_estimate_publishes_cmd_vel_for_each_estimate(context, on_estimate):
    # A 0.05 Hz timer (its first cmd_vel after 20 s): every cmd_vel seen here in the test's
    # few seconds came from an estimate.
    graph = Graph(
        context,
        [
            Parameter('vision_start_time', value=0.0),
            Parameter('rate', value=0.05),
            Parameter('command_on_estimate', value=on_estimate),
        ],
    )
    try:
        graph.send_estimates(3.0, 3.0)  # clear ahead: straight
        graph.send_estimates(0.8, 3.0)  # front below its threshold: turn left
        graph.send_estimates(-1.0, 3.0)  # a negative distance is refused: no command
        if on_estimate:
            assert graph.spin_until(lambda: len(graph.twists) >= 2)
            graph.spin_until(lambda: False, timeout=0.5)  # nothing more is on its way
            assert [(t.linear.x, t.angular.z) for t in graph.twists] == [
                (0.55, 0.0),
                (0.55, PAPER_VALUES['vision_turn_rate']),
            ]
        else:
            graph.spin_until(lambda: False, timeout=1.0)
            assert graph.twists == []
    finally:
        graph.close()
