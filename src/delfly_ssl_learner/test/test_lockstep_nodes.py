"""The learning nodes in the simulator's lockstep (docs/lockstep.md), each over real DDS in a
private context: what each answers a frame with, and that the avoidance node answers a frame
once, only when both chains have, with no timer of its own."""

from __future__ import annotations

import math

import pytest
from builtin_interfaces.msg import Time
from delfly_runtime.qos import RELIABLE, SENSOR_DATA
from delfly_ssl_learner.avoidance_node import AvoidanceNode
from delfly_ssl_learner.core.avoidance import AvoidanceController
from delfly_ssl_learner.core.estimates import RegionEstimate
from delfly_ssl_learner.core.in_flight import FROZEN
from delfly_ssl_learner.proximity_node import ProximityNode
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from node_harness import Harness
from rclpy.parameter import Parameter
from sensor_msgs.msg import Range
from std_msgs.msg import Header
from test_avoidance_node import estimate_array
from test_histogram_node_in_flight import Flight, frame, image_msg, in_flight_node
from test_learning_nodes import OTHER_DICTIONARY, LearnerHarness, histogram_array, scene_bins

from delfly_ssl_msgs.msg import DistanceEstimateArray, NearCollision, TextonHistogramArray

pytestmark = pytest.mark.node


def stamp(seconds: float) -> Time:
    return Time(sec=int(seconds), nanosec=int(round((seconds % 1) * 1e9)))


def header(seconds: float) -> Header:
    return Header(stamp=stamp(seconds))


def seconds_of(msg_stamp: Time) -> float:
    return round(msg_stamp.sec + msg_stamp.nanosec * 1e-9, 6)


def test_the_avoidance_node_answers_each_frame_once_when_both_chains_have(context) -> None:
    node = AvoidanceNode(
        context=context,
        parameter_overrides=[
            Parameter('lockstep', value=True),
            Parameter('vision_start_time', value=0.0),
        ],
    )
    harness = Harness(context, node)
    answers: list[TwistStamped] = []
    twists: list[Twist] = []
    probe = harness.probe
    probe.create_subscription(TwistStamped, 'cmd_vel_stamped', answers.append, RELIABLE)
    probe.create_subscription(Twist, 'cmd_vel', twists.append, RELIABLE)
    checked = probe.create_publisher(Header, 'proximity/checked', RELIABLE)
    skipped = probe.create_publisher(Header, 'textons/skipped', RELIABLE)
    estimates = probe.create_publisher(DistanceEstimateArray, 'distance/estimates', RELIABLE)
    try:
        assert harness.spin_until(
            lambda: (
                all(p.get_subscription_count() for p in (checked, skipped, estimates))
                and probe.count_publishers('cmd_vel_stamped') > 0
            )
        )
        harness.spin_for(0.5)
        assert twists == [] and answers == []  # no timer in lockstep
        checked.publish(header(1.0))  # the range chain alone
        harness.spin_for(0.3)
        assert answers == []
        skipped.publish(header(1.0))  # and the vision chain: no histograms for this frame
        assert harness.spin_until(lambda: len(answers) == 1 and len(twists) == 1)
        assert seconds_of(answers[0].header.stamp) == 1.0
        # The next frame's estimate first, then its check: one answer at its stamp.
        near = estimate_array(0.4, 3.0)  # front near: a vision turn
        near.training_samples = 10
        near.header.stamp = stamp(1.1)
        estimates.publish(near)
        harness.spin_for(0.3)
        assert len(answers) == 1
        checked.publish(header(1.1))
        assert harness.spin_until(lambda: len(answers) == 2 and len(twists) == 2)
        assert seconds_of(answers[1].header.stamp) == 1.1
        assert answers[1].twist.angular.z > 0  # turns left, away from the near front
        assert twists[-1].angular.z == answers[1].twist.angular.z  # the same on cmd_vel
        checked.publish(header(1.1))  # a repeat answers nothing
        harness.spin_for(0.3)
        assert len(answers) == 2 and node.lockstep is not None and node.lockstep.answers == 2
    finally:
        harness.close()


def test_the_avoidance_node_takes_a_frames_inputs_in_the_in_process_order(context) -> None:
    """A frame's estimates arriving before its near collision (and before /clock) still
    steer as the in-process loop steers: near collision, then estimates, at the frame's
    stamp. Taken in on arrival, the near left of frame 1.2 turned the evasive turn right."""
    node = AvoidanceNode(
        context=context,
        parameter_overrides=[
            Parameter('lockstep', value=True),
            Parameter('vision_start_time', value=0.0),
            Parameter('evasive_direction', value='seen_side'),
        ],
    )
    reference = AvoidanceController(AvoidanceNode._config(node.params.values()))
    harness = Harness(context, node)
    answers: list[TwistStamped] = []
    probe = harness.probe
    probe.create_subscription(TwistStamped, 'cmd_vel_stamped', answers.append, RELIABLE)
    checked = probe.create_publisher(Header, 'proximity/checked', RELIABLE)
    near = probe.create_publisher(NearCollision, 'near_collision', RELIABLE)
    estimates = probe.create_publisher(DistanceEstimateArray, 'distance/estimates', RELIABLE)

    def frame_estimates(seconds: float, front: float, left: float) -> DistanceEstimateArray:
        msg = estimate_array(front, left)
        msg.training_samples = 10
        msg.header.stamp = stamp(seconds)
        return msg

    def regions(msg: DistanceEstimateArray) -> dict[str, RegionEstimate]:
        return {
            e.region: RegionEstimate(
                region=e.region,
                distance=float(e.distance),
                distance_filtered=float(e.distance_filtered),
                spread=float(e.spread),
            )
            for e in msg.estimates
        }

    try:
        assert harness.spin_until(
            lambda: (
                all(p.get_subscription_count() for p in (checked, near, estimates))
                and probe.count_publishers('cmd_vel_stamped') > 0
            )
        )
        harness.spin_for(0.5)
        open_room = frame_estimates(1.1, 3.0, 3.0)
        estimates.publish(open_room)
        checked.publish(header(1.1))
        assert harness.spin_until(lambda: len(answers) == 1)
        # Frame 1.2: its estimates (a wall near on the left) first, then its near collision.
        wall_left = frame_estimates(1.2, 3.0, 0.3)
        estimates.publish(wall_left)
        harness.spin_for(0.3)
        collision = NearCollision(trigger_distance=0.5, speed=0.55)
        collision.header.stamp = stamp(1.2)
        near.publish(collision)
        harness.spin_for(0.3)
        assert len(answers) == 1 and node._held.held == 2  # held for the frame's answer
        checked.publish(header(1.2))
        assert harness.spin_until(lambda: len(answers) == 2)
        reference.observe_estimates(1.1, regions(open_room), 1.1)
        reference.update(1.1)
        reference.observe_near_collision(1.2)  # the in-process order
        reference.observe_estimates(1.2, regions(wall_left), 1.2)
        expected = reference.update(1.2)
        assert node.controller.counters.evasive_turns == 1
        assert answers[1].twist.angular.z == pytest.approx(expected.angular_z, abs=1e-6)
        assert answers[1].twist.angular.z > 0  # left: the side seen open before the wall
        assert node._held.held == 0
    finally:
        harness.close()


def test_the_proximity_node_checks_every_reading_including_refused_ones(context) -> None:
    node = ProximityNode(context=context, parameter_overrides=[Parameter('lockstep', value=True)])
    harness = Harness(context, node)
    checks: list[Header] = []
    near: list[NearCollision] = []
    harness.probe.create_subscription(Header, 'proximity/checked', checks.append, RELIABLE)
    harness.probe.create_subscription(NearCollision, 'near_collision', near.append, RELIABLE)
    ranges = harness.probe.create_publisher(Range, 'proximity', SENSOR_DATA)
    try:
        assert harness.spin_until(lambda: ranges.get_subscription_count() > 0)
        for when, value, high in ((1.0, math.inf, 1.0), (1.1, 0.45, 1.0), (1.2, 0.4, -1.0)):
            reading = Range(range=value, min_range=0.02, max_range=high)
            reading.radiation_type = Range.INFRARED
            reading.field_of_view = 0.1
            reading.header.stamp = stamp(when)
            before = len(checks)
            ranges.publish(reading)
            assert harness.spin_until(lambda b=before: len(checks) > b)
        assert [seconds_of(h.stamp) for h in checks] == [1.0, 1.1, 1.2]  # 1.2: bad limits
        assert len(near) == 1 and seconds_of(near[0].header.stamp) == 1.1
        assert node.rejections.total == 1
    finally:
        harness.close()


def test_the_histogram_node_learns_inline_and_answers_frames_without_histograms(
    context, tmp_path
) -> None:
    harness = Harness(context, in_flight_node(context, tmp_path, lockstep=True))
    flight = Flight(harness)
    skipped: list[Header] = []
    harness.probe.create_subscription(Header, 'textons/skipped', skipped.append, RELIABLE)
    node = harness.node
    try:
        for index in range(11):  # 1.0 s of frames: the 11th completes the collection
            flight.send(*frame(index))
        # Learned in the 11th image's callback: frozen as soon as it has been taken in.
        assert node.in_flight.state == FROZEN
        assert harness.spin_until(lambda: len(skipped) == 11)
        assert [seconds_of(h.stamp) for h in skipped] == [i / 10 for i in range(11)]
        flight.send(*frame(11))
        assert harness.spin_until(lambda: len(flight.histograms) == 1)
        bad = image_msg(1.2, frame(12)[1], 'rgb8')
        bad.encoding = 'yuv422'  # refused: answered without histograms all the same
        flight.camera.publish(bad)
        assert harness.spin_until(lambda: len(skipped) == 12)
        assert seconds_of(skipped[-1].stamp) == 1.2 and len(flight.histograms) == 1
    finally:
        harness.close()


def odom_at(seconds: float) -> Odometry:
    msg = Odometry()
    msg.header.stamp = stamp(seconds)
    msg.twist.twist.linear.x = 0.55
    msg.pose.pose.orientation.w = 1.0
    return msg


def test_the_learner_takes_a_frame_after_its_odometry_and_a_near_collision_after_its_frame(
    context, tmp_path
) -> None:
    harness = LearnerHarness(context, tmp_path, lockstep=True)
    skipped: list[Header] = []
    harness.probe.create_subscription(Header, 'distance/skipped', skipped.append, RELIABLE)
    checked = harness.probe.create_publisher(Header, 'proximity/checked', RELIABLE)
    online = harness.node.session.online
    try:
        assert harness.spin_until(lambda: checked.get_subscription_count() > 0)
        when = 1.0
        for index in range(10):  # an approach, each frame's odometry after its histograms
            when = 1.0 + index * 0.1
            distance = 0.5 + 0.055 * (9 - index)
            harness.histograms.publish(histogram_array(when, scene_bins(distance)))
            if index == 0:
                harness.spin_for(0.3)
                assert harness.estimates == []  # held for its odometry
            harness.odom.publish(odom_at(when))
            assert harness.spin_until(lambda n=index: len(harness.estimates) == n + 1)
        collision = NearCollision(trigger_distance=0.5, speed=0.55)
        collision.header.stamp = stamp(when)
        harness.near.publish(collision)
        harness.spin_for(0.3)
        assert online.labelled_total == 0  # its frame is not known yet
        checked.publish(header(when))  # the proximity node's check of the frame
        assert harness.spin_until(lambda: online.labelled_total > 0)
        # A refused frame is answered on distance/skipped.
        refused: TextonHistogramArray = histogram_array(2.0, scene_bins(1.0), OTHER_DICTIONARY)
        harness.histograms.publish(refused)
        harness.odom.publish(odom_at(2.0))
        assert harness.spin_until(lambda: len(skipped) == 1)
        assert seconds_of(skipped[0].stamp) == 2.0 and len(harness.estimates) == 10
    finally:
        harness.close()
