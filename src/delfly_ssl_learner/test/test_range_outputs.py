"""Each region's estimate as sensor_msgs/Range, and the nav2 costmap example that reads them.

A learner node in a private context, fed real messages: once trained it publishes
distance/range/<region> beside distance/estimates, in the frame <camera frame>_<region> with
the strip's field of view; nothing while untrained; and config/nav2_range_costmap.yaml names
exactly those topics, their type's sensor model and the frames they carry."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml
from delfly_runtime.qos import SENSOR_DATA
from delfly_ssl_learner.core.range_views import region_views
from rclpy.parameter import Parameter
from sensor_msgs.msg import Range
from test_learning_nodes import LearnerHarness, histogram_array, scene_bins

pytestmark = pytest.mark.node

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'nav2_range_costmap.yaml'


class RangeHarness(LearnerHarness):
    """A learner plus best-effort Range subscribers, as nav2's range layer subscribes."""

    def __init__(self, ctx, model_dir: Path, topics: list[str], **overrides) -> None:
        super().__init__(ctx, model_dir, **overrides)
        self.ranges: dict[str, list[Range]] = {topic: [] for topic in topics}
        for topic in topics:
            self.probe.create_subscription(Range, topic, self.ranges[topic].append, SENSOR_DATA)

    def frames(self, stamp: float, count: int, distance: float, frame_id: str = 'camera'):
        for index in range(count):
            msg = histogram_array(stamp + index * 0.1, scene_bins(distance))
            msg.header.frame_id = frame_id
            self.histograms.publish(msg)
        return stamp + count * 0.1


def test_a_trained_learner_publishes_each_regions_estimate_as_a_range(context, tmp_path):
    topics = ['distance/range/front', 'distance/range/left']
    harness = RangeHarness(context, tmp_path, topics)
    try:
        harness.frames(0.0, 5, 2.0)
        assert harness.spin_until(lambda: len(harness.estimates) >= 5)
        harness.spin_for(0.3)
        assert all(not got for got in harness.ranges.values())  # untrained: NaN, no reading
        stamp = harness.fly_approach(0.0, 1.0)
        stamp = harness.fly_approach(0.0, stamp + 1.0)
        before = len(harness.ranges['distance/range/front'])
        harness.frames(stamp + 1.0, 3, 1.2, frame_id='rover_camera')
        assert harness.spin_until(
            lambda: all(len(got) >= before + 3 for got in harness.ranges.values())
        )
        front, left = (harness.ranges[topic][-1] for topic in topics)
        views = region_views(0.5, math.radians(60.0), 'rover_camera')
        assert front.header.frame_id == 'rover_camera_front' == views['front'].frame_id
        assert left.header.frame_id == 'rover_camera_left'
        assert front.field_of_view == pytest.approx(views['front'].field_of_view, abs=1e-6)
        assert (front.min_range, front.max_range) == (0.0, 5.0)  # max_label_distance
        assert front.radiation_type == Range.INFRARED
        estimate = {e.region: e for e in harness.estimates[-1].estimates}['front']
        assert front.range == pytest.approx(estimate.distance_filtered, abs=1e-6)
        assert 0.0 <= front.range <= front.max_range and abs(front.range - 1.2) < 0.4
        # Raw estimates on request, set at run time.
        harness.node.set_parameters([Parameter('range_estimate', value='raw')])
        harness.frames(stamp + 2.0, 1, 1.2, frame_id='rover_camera')
        assert harness.spin_until(lambda: len(harness.ranges[topics[0]]) >= before + 4)
        estimate = {e.region: e for e in harness.estimates[-1].estimates}['front']
        assert harness.ranges[topics[0]][-1].range == pytest.approx(estimate.distance, abs=1e-6)
    finally:
        harness.close()


def test_range_outputs_can_be_turned_off(context, tmp_path):
    harness = RangeHarness(context, tmp_path, ['distance/range/front'], range_outputs=False)
    try:
        stamp = harness.fly_approach(0.0, 1.0)
        harness.frames(stamp + 1.0, 3, 1.0)
        assert harness.spin_until(lambda: harness.estimates[-1].training_samples > 0)
        harness.spin_for(0.3)
        assert harness.ranges['distance/range/front'] == []
        published = dict(harness.node.get_publisher_names_and_types_by_node('learner', '/'))
        assert not any(topic.startswith('/distance/range') for topic in published)
    finally:
        harness.close()


def test_the_nav2_costmap_example_reads_what_the_learner_publishes(context, tmp_path):
    """The worked example parses: its range layer's topics are the learner's Range topics
    (type sensor_msgs/msg/Range, as a running learner advertises them), its sensor type fits
    the readings (min_range < max_range: variable), and the region frames it lists are the
    frames those readings carry, with their directions and fields of view."""
    document = yaml.safe_load(CONFIG.read_text())
    costmap = document['local_costmap']['local_costmap']['ros__parameters']
    layer_name = next(
        name
        for name in costmap['plugins']
        if costmap[name]['plugin'] == 'nav2_costmap_2d::RangeSensorLayer'
    )
    layer = costmap[layer_name]
    assert layer['input_sensor_type'] == 'VARIABLE' and layer['enabled'] is True
    assert costmap['robot_base_frame'] == 'base_link'
    topics = layer['topics']
    harness = RangeHarness(context, tmp_path, topics)
    try:
        stamp = harness.fly_approach(0.0, 1.0)
        harness.frames(stamp + 1.0, 3, 1.5, frame_id='camera')  # the DelFly's camera frame
        assert harness.spin_until(lambda: all(len(got) >= 3 for got in harness.ranges.values()))
        advertised = dict(harness.node.get_publisher_names_and_types_by_node('learner', '/'))
        frames = document['region_frames']
        for topic in topics:
            assert advertised['/' + topic] == ['sensor_msgs/msg/Range'], topic
            reading = harness.ranges[topic][-1]
            assert reading.min_range < reading.max_range  # VARIABLE in nav2's terms
            frame = frames[reading.header.frame_id]
            region = reading.header.frame_id.removeprefix('camera_')
            view = region_views(0.5, harness.node.params['camera_fov'], 'camera')[region]
            assert frame['parent'] == 'camera'
            assert frame['yaw'] == pytest.approx(view.yaw, abs=1e-4)
            assert frame['field_of_view'] == pytest.approx(reading.field_of_view, abs=1e-4)
        assert sorted(frames) == sorted(harness.ranges[t][-1].header.frame_id for t in topics)
    finally:
        harness.close()
