"""The view node over real DDS in a private context: markers for RViz only while someone
subscribes, the camera left alone without a client, bad input counted, its page served over a
real socket, and a port in use refused with a reason."""

import json
import math
import os
import time
import urllib.error
import urllib.request

import pytest

os.environ['ROS_DOMAIN_ID'] = str(100 + (os.getpid() + 37) % 100)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import rclpy  # noqa: E402
from delfly_bringup.view.view_node import ViewNode, ViewStartError  # noqa: E402
from delfly_ssl_learner.runtime.qos import RELIABLE, SENSOR_DATA  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from delfly_ssl_msgs.msg import (  # noqa: E402
    DistanceEstimate,
    DistanceEstimateArray,
    NearCollision,
)


def odom(x: float, y: float, yaw: float = 0.0) -> Odometry:
    msg = Odometry()
    msg.header.frame_id = 'odom'
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = x, y, 1.0
    msg.pose.pose.orientation.z = math.sin(yaw / 2)
    msg.pose.pose.orientation.w = math.cos(yaw / 2)
    return msg


def estimates(front: float, left: float) -> DistanceEstimateArray:
    msg = DistanceEstimateArray(learner='knn_clustered', training_samples=10)
    msg.estimates = [
        DistanceEstimate(region=r, distance=d, distance_filtered=d, spread=0.1)
        for r, d in (('front', front), ('left', left))
    ]
    return msg


class Harness:
    def __init__(self, context, tmp_path, **parameters) -> None:
        values = {'port': 0, 'http_port': 0, 'sim_node': '', 'scene_period': 0.1, **parameters}
        self.node = ViewNode(
            context=context, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()]
        )
        self.probe = rclpy.create_node('probe', context=context)
        self.odom = self.probe.create_publisher(Odometry, 'odom', SENSOR_DATA)
        self.estimates = self.probe.create_publisher(
            DistanceEstimateArray, 'distance/estimates', RELIABLE
        )
        self.near = self.probe.create_publisher(NearCollision, 'near_collision', RELIABLE)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        assert self.spin_until(lambda: self.odom.get_subscription_count() > 0)

    def spin_until(self, condition, timeout=10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not condition():
            self.executor.spin_once(timeout_sec=0.02)
        return bool(condition())

    def fly(self, count: int) -> None:
        """Poses 10 cm apart along x; each waits until the view has it (best effort QoS)."""
        for i in range(count):
            before = len(self.node.scene.trajectory)
            self.odom.publish(odom(0.5 + 0.1 * i, 2.0))
            assert self.spin_until(lambda b=before: len(self.node.scene.trajectory) > b)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.close()
        self.node.destroy_node()
        self.probe.destroy_node()


LAZY = ('camera/image_raw', 'distance/estimates', 'diagnostics', 'ground_truth/range')


def test_markers_only_while_someone_subscribes_and_the_camera_untouched(context, tmp_path) -> None:
    harness = Harness(context, tmp_path, markers=True)
    try:
        harness.fly(5)
        harness.near.publish(NearCollision(trigger_distance=0.5, speed=0.55))
        assert harness.spin_until(lambda: len(harness.node.scene.near_collisions) == 1)
        harness.spin_until(lambda: False, timeout=0.5)  # five scene periods, nobody listening
        assert harness.node.counts['markers'] == 0
        # Nobody watches: the view subscribes only what the scene keeps as history.
        for topic in (*LAZY, 'learner/status'):
            assert harness.probe.count_subscribers(topic) == 0, topic
        received = []
        harness.probe.create_subscription(MarkerArray, 'view/markers', received.append, RELIABLE)
        # An RViz wants the markers: the estimate rays need the estimates, not the camera.
        assert harness.spin_until(lambda: harness.estimates.get_subscription_count() > 0)
        assert harness.probe.count_subscribers('camera/image_raw') == 0
        harness.spin_until(lambda: False, timeout=0.3)  # the new link matched at both ends
        harness.estimates.publish(estimates(1.5, 0.7))
        assert harness.spin_until(lambda: harness.node.counts['estimates'] == 1)
        assert harness.spin_until(
            lambda: len(received) >= 1 and len(received[-1].markers[1].points) == 4
        )
        markers = {m.ns: m for m in received[-1].markers}
        assert len(markers['trajectory'].points) == 5
        assert markers['trajectory'].points[-1].x == pytest.approx(0.9)
        assert len(markers['rays'].points) == 4  # front and left, from the last pose
        assert len(markers['near_collisions'].points) == 1
        assert 'room' not in markers  # no simulator asked (sim_node ''): no walls invented
    finally:
        harness.close()


def test_markers_are_off_by_default(context, tmp_path) -> None:
    harness = Harness(context, tmp_path)
    try:
        assert harness.probe.count_publishers('view/markers') == 0
    finally:
        harness.close()


def test_bad_poses_are_counted_and_the_view_keeps_drawing(context, tmp_path) -> None:
    harness = Harness(context, tmp_path)
    try:
        harness.fly(2)
        harness.odom.publish(odom(math.nan, 2.0))
        assert harness.spin_until(lambda: harness.node.rejections.counts.get('odom') == 1)
        harness.fly(1)  # the next good pose is drawn
        assert harness.node.scene.trajectory[-1][0] == pytest.approx(0.5)
        assert len(harness.node.scene.trajectory) == 3
    finally:
        harness.close()


def test_page_and_config_are_served_over_http(context, tmp_path) -> None:
    (tmp_path / 'index.html').write_text('<title>ground station</title>')
    harness = Harness(context, tmp_path, web_root=str(tmp_path))
    try:
        base = f'http://127.0.0.1:{harness.node.page.port}'
        with urllib.request.urlopen(f'{base}/config.json', timeout=5) as reply:
            config = json.loads(reply.read())
        assert config['port'] == harness.node.server.port > 0
        with urllib.request.urlopen(f'{base}/', timeout=5) as reply:
            assert b'ground station' in reply.read()
        with pytest.raises(urllib.error.HTTPError) as missing:
            urllib.request.urlopen(f'{base}/nothing.js', timeout=5)
        assert missing.value.code == 404
    finally:
        harness.close()


def test_unbuilt_page_says_how_to_build_it(context, tmp_path) -> None:
    harness = Harness(context, tmp_path, web_root=str(tmp_path / 'absent'))
    try:
        with pytest.raises(urllib.error.HTTPError) as reply:
            urllib.request.urlopen(f'http://127.0.0.1:{harness.node.page.port}/', timeout=5)
        assert reply.value.code == 503
        assert b'tools/setup builds it' in reply.value.read()
    finally:
        harness.close()


def test_a_port_in_use_is_refused_with_the_reason(context, tmp_path) -> None:
    harness = Harness(context, tmp_path)
    try:
        taken = harness.node.server.port
        with pytest.raises(ViewStartError, match=f'cannot serve on 127.0.0.1:{taken}'):
            ViewNode(
                context=context,
                parameter_overrides=[
                    Parameter('port', value=taken),
                    Parameter('sim_node', value=''),
                ],
            )
    finally:
        harness.close()
