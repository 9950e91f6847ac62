"""The learner node's trigger check over real DDS in a private context: with the proximity
readings it subscribes to, a near collision out of nothing (a false trigger) teaches nothing
and shows in learner/status (rejected_near_collisions) and diagnostics; a real approach still
teaches; the check's settings are parameters, validated."""

from __future__ import annotations

import math

import pytest
from delfly_runtime.params import ParameterValidationError
from delfly_runtime.qos import SENSOR_DATA
from delfly_ssl_learner.learner_node import LearnerNode
from rclpy.parameter import Parameter
from sensor_msgs.msg import Range
from test_learning_nodes import LearnerHarness, histogram_array, scene_bins

from delfly_ssl_msgs.msg import NearCollision

pytestmark = pytest.mark.node

MAX_RANGE = 0.6


def send(harness: LearnerHarness, proximity, stamp: float, distance: float, value: float):
    """One frame and its proximity reading; waits for the frame's estimates."""
    count = len(harness.estimates)
    msg = histogram_array(stamp, scene_bins(distance))
    reading = Range(range=float(value), min_range=0.02, max_range=MAX_RANGE)
    reading.header.stamp = msg.header.stamp
    proximity.publish(reading)
    harness.histograms.publish(msg)
    assert harness.spin_until(lambda: len(harness.estimates) > count)


def near_collision(harness: LearnerHarness, stamp: float, distance: float) -> None:
    collision = NearCollision(trigger_distance=float(distance), speed=0.55)
    collision.header.stamp = histogram_array(stamp, {}).header.stamp
    harness.near.publish(collision)


def test_a_false_trigger_is_refused_and_counted_and_a_real_one_teaches(context, tmp_path):
    harness = LearnerHarness(context, tmp_path, autosave=False)
    proximity = harness.probe.create_publisher(Range, 'proximity', SENSOR_DATA)
    assert harness.spin_until(lambda: proximity.get_subscription_count() > 0)
    node = harness.node
    try:
        # Far from the walls: the sensor reads nothing, then a spike fires the trigger.
        for index in range(20):
            send(harness, proximity, 1.0 + 0.1 * index, 3.0 - 0.055 * index, math.inf)
        assert harness.spin_until(lambda: node.session.online.counters.no_approach == 0)
        near_collision(harness, 2.95, 0.3)
        assert harness.spin_until(lambda: node.session.online.counters.no_approach == 1)
        assert node.session.online.labelled_total == 0
        assert node.rejections.counts.get('near_collision_no_approach') == 1
        assert harness.spin_until(
            lambda: harness.status and harness.status[-1].rejected_near_collisions == 1, timeout=3
        )
        values = {kv.key: kv.value for kv in harness.latest_diagnostics().values}
        assert values['input_no_approach'] == '1' and values['rejected_near_collisions'] == '1'
        # A real approach: the wall is seen coming (readings within 0.6 m, falling).
        stamp = 5.0
        for index in range(30):
            distance = 0.5 + 0.055 * (29 - index)
            value = distance if distance <= MAX_RANGE else math.inf
            send(harness, proximity, stamp + 0.1 * index, distance, value)
        near_collision(harness, stamp + 2.9, 0.5)
        assert harness.spin_until(lambda: node.session.online.labelled_total > 0)
        online = node.session.online
        assert online.near_collisions == 1 and online.counters.no_approach == 1
    finally:
        harness.close()


def test_the_check_settings_are_parameters_of_the_node(context, tmp_path):
    harness = LearnerHarness(
        context,
        tmp_path,
        autosave=False,
        trigger_approach_readings=2,
        trigger_doubt_distance=2.5,
    )
    try:
        config = harness.node.session.online.config
        assert config.trigger_approach_readings == 2 and config.trigger_doubt_distance == 2.5
        result = harness.node.set_parameters([Parameter('trigger_approach_readings', value=0)])
        assert result[0].successful
        assert harness.node.session.online.config.trigger_approach_readings == 0
        bad = Parameter('trigger_max_closing_speed', value=-1.0)
        assert not harness.node.set_parameters([bad])[0].successful
    finally:
        harness.close()
    with pytest.raises(ParameterValidationError):
        LearnerNode(
            context=context,
            parameter_overrides=[Parameter('trigger_approach_window', value=0.0)],
        )
