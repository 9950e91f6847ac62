"""The view node of the node tests: a ViewNode in the test's private context with a probe node
that publishes what the graph would (odometry, estimates, near collisions, camera images), on
one executor the test spins (`spin_until`) or, for what needs the executor while the test
thread waits on a socket (parameters and services through the view), on a thread of its own
(`background()`)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import rclpy
from delfly_bringup.view.view_node import ViewNode
from delfly_runtime.qos import RELIABLE, SENSOR_DATA
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image

from delfly_ssl_msgs.msg import (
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


def image(index: int, width: int = 128, height: int = 96) -> Image:
    """A camera frame of the simulator's size (rgb8), stamped index / 10 s."""
    msg = Image(width=width, height=height, encoding='rgb8', step=width * 3)
    msg.header.stamp.sec, msg.header.stamp.nanosec = index // 10, (index % 10) * 100_000_000
    msg.data = bytes([index % 256]) * (width * height * 3)
    return msg


class Harness:
    def __init__(self, context: Any, tmp_path: Any, **parameters: Any) -> None:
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
        self.camera = self.probe.create_publisher(Image, 'camera/image_raw', SENSOR_DATA)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        assert self.spin_until(lambda: self.odom.get_subscription_count() > 0)

    @property
    def port(self) -> int:
        """The view's WebSocket port (its gate)."""
        return self.node.gate.port

    def spin_until(self, condition: Callable[[], bool], timeout: float = 10.0) -> bool:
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

    @contextmanager
    def background(self) -> Iterator[None]:
        """The executor spins on a thread of its own while the block runs."""
        stop = threading.Event()

        def spin() -> None:
            while not stop.is_set():
                self.executor.spin_once(timeout_sec=0.02)

        thread = threading.Thread(target=spin, daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join(5.0)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.close()
        self.node.destroy_node()
        self.probe.destroy_node()
