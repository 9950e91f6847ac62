"""A rover graph written from the README alone works at the first try (issue 23).

The graph is the README's own block (section "Your own robot", after the `rover-graph`
marker), written to a file as it stands and started with `delfly launch FILE` as a user
would; only `model_directory:=` (the argument the graph declares) points into the test's
folder, and HOME is the test's too. This process is the rover: a simulated one in a textured
room seen through a forward-looking camera, published as 320x240 bgr8 images on
/front_cam/image_raw, an ultrasonic sensor (sensor_msgs/Range, 0.02..4 m, +inf beyond) on
/sonar and wheel odometry on /wheel_odom, with stamps at 10 Hz sent faster than real time.
The test checks that estimates come, that they follow the true distance, and the Range
outputs (topic, frame, field of view, limits)."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from delfly_runtime.qos import RELIABLE, SENSOR_DATA, STATUS
from delfly_sim_bridge.sim import SimConfig, Simulator
from graph_helpers import Probe
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image, Range

from delfly_ssl_msgs.msg import DistanceEstimateArray, LearnerStatus

pytestmark = pytest.mark.integration

README = Path(__file__).resolve().parents[1] / 'README.md'
FRAMES = 1100  # 110 s of stamps: 30 s for the dictionary, then learning
SONAR_MAX = 4.0


def readme_rover_graph() -> str:
    """The YAML block after the README's rover-graph marker, as it stands."""
    text = README.read_text(encoding='utf-8')
    after = text[text.index('<!-- rover-graph') :]
    match = re.search(r'```yaml\n(.*?)```', after, re.DOTALL)
    assert match is not None, 'no yaml block after the rover-graph marker'
    return match.group(1)


def stamp_of(seconds: float) -> Time:
    whole = math.floor(seconds)
    return Time(sec=int(whole), nanosec=int(round((seconds - whole) * 1e9)))


class Rover:
    """A simulated rover's camera, sonar and wheel odometry as ROS messages."""

    def __init__(self) -> None:
        self.sim = Simulator(SimConfig(camera_yaw_offset_deg=0.0), 7)

    def step(self) -> tuple[Image, Range, Odometry, float]:
        frame = self.sim.step()
        stamp = stamp_of(1.0 + frame.stamp)
        bgr = cv2.resize(frame.image, (320, 240), interpolation=cv2.INTER_LINEAR)[:, :, ::-1]
        image = Image(height=240, width=320, encoding='bgr8', step=320 * 3)
        image.header.stamp, image.header.frame_id = stamp, 'front_cam'
        image.data = np.ascontiguousarray(bgr).tobytes()
        truth = float(frame.ground_truth_range)
        sonar = Range(radiation_type=Range.ULTRASOUND, field_of_view=0.5)
        sonar.header.stamp, sonar.header.frame_id = stamp, 'sonar'
        sonar.min_range, sonar.max_range = 0.02, SONAR_MAX
        sonar.range = truth if truth <= SONAR_MAX else math.inf
        odom = Odometry(child_frame_id='base_link')
        odom.header.stamp, odom.header.frame_id = stamp, 'odom'
        odom.pose.pose.position.x, odom.pose.pose.position.y = float(frame.x), float(frame.y)
        odom.pose.pose.orientation.z = math.sin(frame.yaw / 2)
        odom.pose.pose.orientation.w = math.cos(frame.yaw / 2)
        odom.twist.twist.linear.x = float(frame.forward_speed)
        odom.twist.twist.angular.z = float(frame.yaw_rate)
        return image, sonar, odom, truth


def test_the_readme_rover_graph_works_at_the_first_try(tmp_path):
    graph = tmp_path / 'my_rover.yaml'
    graph.write_text(readme_rover_graph(), encoding='utf-8')
    env = {**os.environ, 'HOME': str(tmp_path), 'ROS_LOG_DIR': str(tmp_path / 'ros_logs')}
    log = open(tmp_path / 'launch.log', 'w+', encoding='utf-8')  # noqa: SIM115 - read at the end
    launch = subprocess.Popen(
        [
            sys.executable,
            '-m',
            'delfly_bringup.cli',
            'launch',
            str(graph),
            f'model_directory:={tmp_path / "models"}',
            '--colour',
            'never',
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
    )
    probe = Probe('rover')
    node = probe.node
    camera = node.create_publisher(Image, '/front_cam/image_raw', SENSOR_DATA)
    sonar = node.create_publisher(Range, '/sonar', SENSOR_DATA)
    odom = node.create_publisher(Odometry, '/wheel_odom', SENSOR_DATA)
    estimates = probe.collect(DistanceEstimateArray, '/distance/estimates', RELIABLE)
    ranges = probe.collect(Range, '/distance/range/full', SENSOR_DATA)
    status = probe.collect(LearnerStatus, '/learner/status', STATUS)

    def output() -> str:
        log.flush()
        return (tmp_path / 'launch.log').read_text(encoding='utf-8')

    rover = Rover()
    truths: dict[tuple[int, int], float] = {}
    try:
        assert probe.spin_until(
            lambda: (
                camera.get_subscription_count() > 0
                and sonar.get_subscription_count() > 0
                and odom.get_subscription_count() > 0
                and node.count_publishers('/distance/estimates') > 0
            ),
            timeout=60,
        ), output()
        probe.spin_for(1.0)
        started = time.monotonic()
        for index in range(FRAMES):
            image, reading, wheels, truth = rover.step()
            truths[(image.header.stamp.sec, image.header.stamp.nanosec)] = truth
            odom.publish(wheels)
            sonar.publish(reading)
            camera.publish(image)
            # About 25 frames a second of wall time (2.5 x real time), spinning meanwhile.
            probe.spin_until(lambda i=index: time.monotonic() >= started + (i + 1) / 25, 1.0)
        probe.spin_for(3.0)
        assert launch.poll() is None, output()
    finally:
        probe.close()
        launch.terminate()
        try:
            launch.wait(timeout=30)
        except subprocess.TimeoutExpired:
            launch.kill()
        log.close()
    text = (tmp_path / 'launch.log').read_text(encoding='utf-8')
    assert 'ERROR' not in text and 'Traceback' not in text, text
    # Estimates: every frame after the dictionary froze, then trained ones that follow the
    # true distance ahead.
    assert len(estimates) > 400, text
    trained = [e for e in estimates if e.training_samples > 0]
    assert len(trained) > 150, text
    assert all(e.learner == 'knn_clustered' for e in estimates)
    assert {x.region for e in trained for x in e.estimates} == {'full'}
    pairs = np.array(
        [
            (e.estimates[0].distance, truths[(e.header.stamp.sec, e.header.stamp.nanosec)])
            for e in trained
            if (e.header.stamp.sec, e.header.stamp.nanosec) in truths
        ]
    )
    assert np.all(np.isfinite(pairs[:, 0])) and np.all(pairs[:, 0] >= 0)
    r = float(np.corrcoef(pairs[:, 0], pairs[:, 1])[0, 1])
    assert r > 0.4, r
    # The Range outputs: one per trained frame, in the camera's frame for the region, with
    # the lens's field of view, within [0, max_label_distance].
    assert len(ranges) >= 0.9 * len(trained), (len(ranges), len(trained))
    assert {x.header.frame_id for x in ranges} == {'front_cam_full'}
    assert all(x.field_of_view == pytest.approx(1.047, abs=1e-3) for x in ranges)
    assert all(x.min_range == 0.0 and x.max_range == 5.0 for x in ranges)
    assert all(0.0 <= x.range <= 5.0 for x in ranges)
    # The learner scores itself against the sonar (remapped onto ground_truth/range).
    assert status and status[-1].training_samples > 0 and status[-1].near_collisions >= 3
    assert math.isfinite(status[-1].correlation), status[-1]
    # Its model and dictionary in the graph's folder, for the vehicle `default`.
    folder = tmp_path / 'models' / 'default'
    assert (folder / 'textons_in_flight.json').is_file()
    assert list(folder.glob('knn_clustered-*.json')), sorted(folder.iterdir())
    print(f'rover: {len(estimates)} estimates, {len(trained)} trained, r {r:.2f}')
