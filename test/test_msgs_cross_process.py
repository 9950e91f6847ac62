"""Every delfly_ssl_msgs message and service crosses from this process to another over DDS.

The publisher (or client) is this test process; the subscriber (or server) is a separate
Python process (ros_peer.py). Fields are compared as plain data after the round trip.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import rclpy
from builtin_interfaces.msg import Time
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from ros_peer import PING, message_to_dict
from std_msgs.msg import Header

from delfly_ssl_msgs.msg import (
    DistanceEstimate,
    DistanceEstimateArray,
    LearnerStatus,
    NearCollision,
    TextonHistogram,
    TextonHistogramArray,
)
from delfly_ssl_msgs.srv import LoadModel, SaveModel

pytestmark = pytest.mark.integration

PEER = Path(__file__).with_name('ros_peer.py')


def header(sec: int) -> Header:
    return Header(stamp=Time(sec=sec, nanosec=123_456_789), frame_id='camera')


def sample_messages() -> dict[str, list]:
    """Messages with every field set to something other than its default.

    float32 scalars are given values that float32 holds exactly, so that what arrives can be
    compared for equality with what was sent.
    """
    bins = [1 / 24] * 24
    return {
        'TextonHistogram': [TextonHistogram(region='front', num_patches=35, bins=bins)],
        'TextonHistogramArray': [
            TextonHistogramArray(
                header=header(10),
                dictionary_id='sha256:0123abcd',
                histograms=[
                    TextonHistogram(region='full', num_patches=70, bins=bins),
                    TextonHistogram(region='left', num_patches=35, bins=[0.5, 0.25, 0.25]),
                ],
            )
        ],
        'DistanceEstimate': [
            DistanceEstimate(region='left', distance=1.5, distance_filtered=1.25, spread=0.125)
        ],
        'DistanceEstimateArray': [
            DistanceEstimateArray(
                header=header(11),
                learner='knn_clustered',
                training_samples=500,
                estimates=[
                    DistanceEstimate(region='front', distance=2.0, distance_filtered=1.75),
                    DistanceEstimate(
                        region='left', distance=float('nan'), distance_filtered=0.5, spread=0.25
                    ),
                ],
            )
        ],
        'NearCollision': [
            NearCollision(header=header(12), trigger_distance=0.46875, speed=0.5625)
        ],
        'LearnerStatus': [
            LearnerStatus(
                header=header(13),
                learner='knn_fifo',
                dictionary_id='sha256:feed',
                training_samples=321,
                capacity=500,
                near_collisions=17,
                labelled_total=900,
                correlation=0.875,
                correlation_window=60.0,
            )
        ],
    }


@pytest.fixture
def node() -> Iterator:
    context = Context()
    rclpy.init(context=context)
    test_node = rclpy.create_node('cross_process_test', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(test_node)
    test_node.executor_for_test = executor
    yield test_node
    executor.shutdown()
    test_node.destroy_node()
    rclpy.try_shutdown(context=context)


def start_peer(*args: str) -> subprocess.Popen:
    peer = subprocess.Popen(
        [sys.executable, str(PEER), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert peer.stdout.readline().strip() == 'READY', peer.stderr.read()
    return peer


def nan_equal(a: object, b: object) -> bool:
    """Structural equality that treats NaN as equal to NaN (NaN is a contract value)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(nan_equal(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(nan_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@pytest.mark.parametrize('type_name', sorted(sample_messages()))
def test_message_round_trips_to_another_process(node, type_name: str) -> None:
    messages = sample_messages()[type_name]
    message_type = type(messages[0])
    topic = f'cross_process/{type_name.lower()}'
    peer = start_peer('echo', f'delfly_ssl_msgs/msg/{type_name}', topic, str(len(messages)))
    try:
        publisher = node.create_publisher(message_type, topic, 10)
        deadline = time.monotonic() + 20
        while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
            node.executor_for_test.spin_once(timeout_sec=0.05)
        assert publisher.get_subscription_count() == 1, 'the other process never subscribed'
        for message in messages:
            publisher.publish(message)
        out, err = peer.communicate(timeout=20)
    finally:
        peer.kill()
    assert peer.returncode == 0, err
    received = [json.loads(line) for line in out.splitlines()]
    expected = [json.loads(json.dumps(message_to_dict(m))) for m in messages]
    assert len(received) == len(expected)
    for got, want in zip(received, expected, strict=True):
        assert nan_equal(got, want), (got, want)


@pytest.mark.parametrize('service_type', [SaveModel, LoadModel], ids=['SaveModel', 'LoadModel'])
def test_service_round_trips_to_another_process(node, service_type: type) -> None:
    name = f'cross_process/{service_type.__name__.lower()}'
    peer = start_peer('serve', f'delfly_ssl_msgs/srv/{service_type.__name__}', name, '1')
    try:
        client = node.create_client(service_type, name)
        deadline = time.monotonic() + 20
        while not client.service_is_ready() and time.monotonic() < deadline:
            node.executor_for_test.spin_once(timeout_sec=0.05)
        assert client.service_is_ready(), 'the other process never offered the service'
        answered = None
        while answered is None and time.monotonic() < deadline:  # the reply path proven
            ping = client.call_async(service_type.Request(path=PING))
            node.executor_for_test.spin_until_future_complete(ping, timeout_sec=2)
            answered = ping.result()
        assert answered is not None, 'the other process never answered a ping'
        future = client.call_async(service_type.Request(path='models/flight 7.model'))
        node.executor_for_test.spin_until_future_complete(future, timeout_sec=20)
        response = future.result()
        peer.communicate(timeout=20)
    finally:
        peer.kill()
    assert response is not None, 'no response from the other process'
    assert response.success is True
    assert response.message == 'served:models/flight 7.model'
    assert peer.returncode == 0
