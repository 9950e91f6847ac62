"""RecordNode with the delfly_ssl_msgs types through real DDS, read back with rosbags.

Every field of every recorded message is compared with what was published (rclpy message
on one side, rosbags' deserialisation of the bag on the other), so a schema or CDR mismatch
between the custom typestore and the generated Python types shows up here.
"""

import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from delfly_runtime.qos import RELIABLE, SENSOR_DATA, STATUS  # noqa: E402
from delfly_sim_bridge.bag import BagReader, make_typestore  # noqa: E402
from delfly_sim_bridge.record_node import RecordNode  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosbags.rosbag2 import Reader  # noqa: E402
from sensor_msgs.msg import Range  # noqa: E402

from delfly_ssl_msgs.msg import (  # noqa: E402
    DistanceEstimate,
    DistanceEstimateArray,
    LearnerStatus,
    NearCollision,
    TextonHistogram,
    TextonHistogramArray,
)

pytestmark = pytest.mark.node

PER_TOPIC = 3


def spin_until(executor, condition, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.01)
    return condition()


def stamped(msg, i: int, frame: str):
    msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + i, 250 * i
    msg.header.frame_id = frame
    return msg


def make(topic: str, i: int):
    """Message number i of a topic; fields vary with i (NaN and inf included)."""
    if topic == 'textons/histograms':
        bins = np.random.default_rng(i).dirichlet(np.ones(20)).astype(np.float32)
        hists = [
            TextonHistogram(region=r, num_patches=30 + i, bins=bins.tolist())
            for r in ('full', 'front')
        ]
        return stamped(
            TextonHistogramArray(dictionary_id=f'dict{i}', histograms=hists), i, 'camera'
        )
    if topic == 'near_collision':
        return stamped(NearCollision(trigger_distance=0.5, speed=0.55 + i), i, 'ir')
    if topic == 'distance/estimates':
        estimates = [
            DistanceEstimate(region='front', distance=1.5 + i, distance_filtered=1.4, spread=0.2),
            DistanceEstimate(
                region='left', distance=math.nan, distance_filtered=math.nan, spread=math.nan
            ),
        ]
        return stamped(
            DistanceEstimateArray(learner='knn', training_samples=10 * i, estimates=estimates),
            i,
            'camera',
        )
    if topic == 'learner/status':
        return stamped(
            LearnerStatus(
                learner='knn_clustered',
                dictionary_id='dict0',
                training_samples=42,
                capacity=100,
                near_collisions=7,
                labelled_total=420,
                correlation=math.nan,
                correlation_window=30.0,
            ),
            i,
            '',
        )
    msg = stamped(Range(radiation_type=Range.INFRARED, min_range=0.05, max_range=0.6), i, 'ir')
    msg.range = math.inf if i == 1 else 0.1 * (i + 1)  # REP-117 +inf survives
    return msg


TOPICS = {
    'textons/histograms': (TextonHistogramArray, RELIABLE),
    'near_collision': (NearCollision, RELIABLE),
    'distance/estimates': (DistanceEstimateArray, RELIABLE),
    'learner/status': (LearnerStatus, STATUS),
    'proximity': (Range, SENSOR_DATA),
}


def assert_same(sent, stored, path='') -> None:
    """Field by field: an rclpy message against a rosbags one (float32, NaN-aware)."""
    if hasattr(sent, 'get_fields_and_field_types'):
        for name in sent.get_fields_and_field_types():
            assert_same(getattr(sent, name), getattr(stored, name), f'{path}.{name}')
    elif isinstance(sent, list | tuple) or hasattr(sent, 'tolist'):
        sent_items, stored_items = list(sent), list(stored)
        assert len(sent_items) == len(stored_items), path
        for k, (a, b) in enumerate(zip(sent_items, stored_items, strict=True)):
            assert_same(a, b, f'{path}[{k}]')
    elif isinstance(sent, float):
        a, b = np.float32(sent), np.float32(stored)
        assert (np.isnan(a) and np.isnan(b)) or a == b, f'{path}: {sent} != {stored}'
    else:
        assert sent == stored, f'{path}: {sent!r} != {stored!r}'


def test_record_node_records_custom_types_over_dds(context, tmp_path):
    ctx = context
    executor = SingleThreadedExecutor(context=ctx)
    bag = tmp_path / 'custom'
    try:
        source = rclpy.create_node('custom_source', context=ctx)
        pubs = {t: source.create_publisher(cls, t, qos) for t, (cls, qos) in TOPICS.items()}
        executor.add_node(source)
        status = make('learner/status', 0)
        pubs['learner/status'].publish(status)  # before the recorder: transient local
        recorder = RecordNode(
            context=ctx,
            parameter_overrides=[
                Parameter('output', value=str(bag)),
                Parameter('topics', value=list(TOPICS)),
            ],
        )
        executor.add_node(recorder)
        assert spin_until(
            executor, lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
        )
        assert spin_until(executor, lambda: recorder.received >= 1)  # the latched status
        sent = {f'/{t}': [] for t in TOPICS}
        sent['/learner/status'].append(status)
        for i in range(PER_TOPIC):
            for topic, pub in pubs.items():
                if topic != 'learner/status':
                    msg = make(topic, i)
                    pub.publish(msg)
                    sent[f'/{topic}'].append(msg)
            executor.spin_once(timeout_sec=0.01)
        expected = 1 + PER_TOPIC * (len(TOPICS) - 1)
        spin_until(executor, lambda: recorder.received >= expected, timeout=5.0)
        executor.remove_node(recorder)
        recorder.close()
        recorder.destroy_node()
    finally:
        executor.shutdown()

    store = make_typestore()
    stored = {topic: [] for topic in sent}
    with Reader(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for connection, _, raw in reader.messages():
            stored[connection.topic].append(store.deserialize_cdr(raw, connection.msgtype))
    assert types == {
        '/textons/histograms': 'delfly_ssl_msgs/msg/TextonHistogramArray',
        '/near_collision': 'delfly_ssl_msgs/msg/NearCollision',
        '/distance/estimates': 'delfly_ssl_msgs/msg/DistanceEstimateArray',
        '/learner/status': 'delfly_ssl_msgs/msg/LearnerStatus',
        '/proximity': 'sensor_msgs/msg/Range',
    }
    for topic, messages in stored.items():
        # reliable topics: all, in order; best-effort proximity: a subset, matched by stamp
        if topic == '/proximity':
            assert messages, topic
            by_stamp = {m.header.stamp.sec: m for m in sent[topic]}
            pairs = [(by_stamp[m.header.stamp.sec], m) for m in messages]
        else:
            assert len(messages) == len(sent[topic]), topic
            pairs = list(zip(sent[topic], messages, strict=True))
        for want, got in pairs:
            assert_same(want, got, topic)
    assert not BagReader(bag).truncated
