"""proximity node over real DDS in a private context: Range in, NearCollision out."""

import math

import pytest
from delfly_runtime.qos import DIAGNOSTICS, RELIABLE, SENSOR_DATA  # noqa: E402
from delfly_ssl_learner.proximity_node import ProximityNode, range_rejection  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from node_harness import Harness  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Range  # noqa: E402

from delfly_ssl_msgs.msg import NearCollision  # noqa: E402

pytestmark = pytest.mark.node


def make_range(value, t, low=0.05, high=2.0):
    msg = Range()
    msg.header.frame_id = 'ir'
    msg.header.stamp.sec = int(t)
    msg.header.stamp.nanosec = int(round((t - int(t)) * 1e9))
    msg.range, msg.min_range, msg.max_range = float(value), float(low), float(high)
    return msg


class Graph(Harness):
    """Node under test + a probe node with publishers and recording subscriptions."""

    def __init__(self, context, overrides=(), debounce=2):
        node = ProximityNode(
            context=context,
            parameter_overrides=[Parameter('debounce', value=debounce), *overrides],
        )
        super().__init__(context, node)
        self.events, self.diagnostics = [], []
        self.probe.create_subscription(
            NearCollision, 'near_collision', self.events.append, RELIABLE
        )
        self.probe.create_subscription(
            DiagnosticArray, 'diagnostics', self.diagnostics.append, DIAGNOSTICS
        )
        self.ranges = self.probe.create_publisher(Range, 'proximity', SENSOR_DATA)
        self.odom = self.probe.create_publisher(Odometry, 'odom', SENSOR_DATA)
        assert self.spin_until(lambda: self.ranges.get_subscription_count() > 0)
        assert self.spin_until(
            lambda: (
                self.node.count_publishers('proximity') > 0
                and self.probe.count_subscribers('near_collision') > 0
            )
        )

    def feed(self, values, t0=100.0, dt=0.1, **limits):
        """Publish readings one by one (best effort: wait until each one has arrived)."""
        for i, value in enumerate(values):
            seen = self.seen()
            self.ranges.publish(make_range(value, t0 + i * dt, **limits))
            assert self.spin_until(lambda s=seen: self.seen() > s), f'reading {i} lost'

    def seen(self):
        counters = self.node.detector.counters
        return counters.accepted + self.node.rejections.total


def test_range_rejection_rules():
    assert range_rejection(make_range(math.nan, 0)) == 'nan'
    assert range_rejection(make_range(-0.2, 0)) == 'negative'
    assert range_rejection(make_range(3.0, 0)) == 'out_of_limits'
    assert range_rejection(make_range(0.01, 0)) == 'out_of_limits'
    assert range_rejection(make_range(1.0, 0, low=1.0, high=0.5)) == 'bad_limits'
    assert range_rejection(make_range(1.0, 0, low=math.nan)) == 'bad_limits'
    assert range_rejection(make_range(math.inf, 0)) is None  # REP-117: nothing in range
    assert range_rejection(make_range(-math.inf, 0)) is None  # REP-117: closer than min
    assert range_rejection(make_range(0.4, 0)) is None


def test_debounced_trigger_rearm_and_message_fields(context):
    graph = Graph(context)
    try:
        # Approach: 1.0, 0.8, 0.45 (run starts), 0.4 (debounce 2: fires), then hovering near.
        graph.feed([1.0, 0.8, 0.45, 0.4, 0.3, 0.45, 0.55])
        assert graph.spin_until(lambda: len(graph.events) >= 1)
        event = graph.events[0]
        assert event.trigger_distance == pytest.approx(0.45)
        assert event.speed == pytest.approx(0.55)
        assert event.header.frame_id == 'ir'
        stamp = event.header.stamp.sec + event.header.stamp.nanosec * 1e-9
        assert stamp == pytest.approx(100.2, abs=1e-6)  # the reading that started the run
        # Still near (0.55 < 0.5 + hysteresis): no re-arm, a second approach does not fire.
        graph.feed([0.4, 0.4, 0.4], t0=101.0)
        graph.spin_until(lambda: len(graph.events) > 1, timeout=0.3)
        assert len(graph.events) == 1
        # Gone (3 readings beyond 0.6): re-armed; the next approach fires again.
        graph.feed([1.0, 1.2, 1.5, 0.45, 0.42], t0=102.0)
        assert graph.spin_until(lambda: len(graph.events) == 2)
        assert graph.node.published == 2
    finally:
        graph.close()


def test_default_fires_on_the_first_near_reading(context):
    graph = Graph(context, debounce=1)
    try:
        graph.feed([1.0, 0.45, 1.0])
        assert graph.spin_until(lambda: graph.events)
        assert graph.events[0].trigger_distance == pytest.approx(0.45)
    finally:
        graph.close()


def test_bad_readings_are_counted_never_fire_and_reported(context):
    graph = Graph(context, [Parameter('diagnostics_period', value=0.1)])
    try:
        # Rejected readings neither count towards nor break a debounce run: every near
        # reading here is followed by a valid far one.
        graph.feed([math.nan, -0.3, 0.3, 1.0, math.nan, 0.01, 5.0, 0.3, 1.0])
        graph.feed([0.3], t0=110.0, low=1.0, high=0.5)
        graph.spin_until(lambda: graph.events, timeout=0.3)
        assert graph.events == []
        assert graph.node.rejections.counts == {
            'nan': 2,
            'negative': 1,
            'out_of_limits': 2,
            'bad_limits': 1,
        }
        graph.diagnostics.clear()
        assert graph.spin_until(lambda: graph.diagnostics)
        values = {kv.key: kv.value for kv in graph.diagnostics[-1].status[0].values}
        assert values['rejected_nan'] == '2' and values['rejected_total'] == '6'
        assert graph.diagnostics[-1].status[0].level == bytes([1])  # WARN
        # -inf is a valid REP-117 reading ("too close"): it fires at min_range.
        graph.feed([-math.inf, -math.inf], t0=120.0)
        assert graph.spin_until(lambda: graph.events)
        assert graph.events[0].trigger_distance == pytest.approx(0.05)
    finally:
        graph.close()


def test_speed_from_odom_with_fallback_and_parameter_updates(context):
    graph = Graph(
        context, [Parameter('speed_source', value='odom'), Parameter('speed', value=0.4)]
    )
    try:
        graph.feed([0.3, 0.3], t0=10.0)  # no odom yet: falls back to the parameter
        assert graph.spin_until(lambda: len(graph.events) == 1)
        assert graph.events[0].speed == pytest.approx(0.4)
        assert graph.node.rejections.counts.get('odom_stale') == 1
        odom = Odometry()
        odom.twist.twist.linear.x, odom.twist.twist.linear.y = 0.3, 0.4
        graph.odom.publish(odom)
        assert graph.spin_until(lambda: graph.node._odom_speed is not None)
        graph.feed([1.5, 1.5, 1.5, 0.3, 0.3], t0=11.0)
        assert graph.spin_until(lambda: len(graph.events) == 2)
        assert graph.events[1].speed == pytest.approx(0.5)
        bad = Odometry()
        bad.twist.twist.linear.x = math.nan
        graph.odom.publish(bad)
        assert graph.spin_until(lambda: 'odom_nonfinite' in graph.node.rejections.counts)
        # Parameter updates are validated, and applied to the detector when accepted.
        node = graph.node
        assert not node.set_parameters([Parameter('trigger_distance', value=-1.0)])[0].successful
        assert not node.set_parameters([Parameter('debounce', value=0)])[0].successful
        assert not node.set_parameters([Parameter('speed_source', value='gps')])[0].successful
        assert node.set_parameters([Parameter('trigger_distance', value=0.8)])[0].successful
        assert node.detector.trigger_distance == 0.8
        assert node.detector.counters.events == 2  # counters survive the new detector
    finally:
        graph.close()
