"""The fault matrix at node level: each class of bad input x each node that reads it.

Every case runs the real node in a private context over real DDS with rclpy's plain
SingleThreadedExecutor, so an exception in a callback fails the test (the node's own checks
must refuse the input, not the runtime's safety net). The node must go on (its timers keep
publishing diagnostics) and the rejection must be counted by reason and show in the node's
`diagnostics`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pytest
import rclpy
from delfly_runtime.executor import callback_faults
from delfly_runtime.qos import DIAGNOSTICS, RELIABLE, SENSOR_DATA
from delfly_ssl_learner.avoidance_node import AvoidanceNode
from delfly_ssl_learner.learner_node import LearnerNode
from delfly_ssl_learner.proximity_node import ProximityNode
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import Range

from delfly_ssl_msgs.msg import (
    DistanceEstimate,
    DistanceEstimateArray,
    NearCollision,
    TextonHistogram,
    TextonHistogramArray,
)

pytestmark = pytest.mark.node


def reading(value: float = 1.0, low: float = 0.05, high: float = 2.0, **fields: Any) -> Range:
    msg = Range(range=value, min_range=low, max_range=high, radiation_type=Range.INFRARED)
    msg.header.stamp.sec = 100
    for name, field in fields.items():
        setattr(msg, name, field)
    return msg


def stamped(msg: Any, sec: int = -1, nanosec: int = 0) -> Any:
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    return msg


def odom(speed: float = 0.5, sec: int = 100) -> Odometry:
    msg = Odometry()
    msg.header.stamp.sec = sec
    msg.pose.pose.orientation.w = 1.0
    msg.twist.twist.linear.x = speed
    return msg


def estimates(value: float, samples: int = 5) -> DistanceEstimateArray:
    msg = DistanceEstimateArray(training_samples=samples)
    msg.estimates = [
        DistanceEstimate(region=r, distance=value, distance_filtered=value, spread=math.nan)
        for r in ('front', 'left')
    ]
    return msg


def histograms(sec: int = 100) -> TextonHistogramArray:
    msg = TextonHistogramArray(dictionary_id='d')
    msg.header.stamp.sec = sec
    msg.histograms = [TextonHistogram(region='front', bins=[0.5, 0.5])]
    return msg


@dataclass(frozen=True)
class Case:
    node: str  # proximity | avoidance | learner
    topic: str
    kind: type
    qos: Any
    bad: Callable[[], Any]
    reason: str  # counted as rejections.counts[reason]


CASES = {
    # proximity_node: sensor_msgs/Range (REP-117) and odom
    'range_negative_stamp': Case(
        'proximity', 'proximity', Range, SENSOR_DATA, lambda: stamped(reading()), 'bad_stamp'
    ),
    'range_nanosec_overflow': Case(
        'proximity',
        'proximity',
        Range,
        SENSOR_DATA,
        lambda: stamped(reading(), 5, 2_000_000_000),
        'bad_stamp',
    ),
    'range_nan': Case(
        'proximity', 'proximity', Range, SENSOR_DATA, lambda: reading(math.nan), 'nan'
    ),
    'range_min_above_max': Case(
        'proximity', 'proximity', Range, SENSOR_DATA, lambda: reading(1.0, 3.0, 2.0), 'bad_limits'
    ),
    'range_1e38': Case(
        'proximity',
        'proximity',
        Range,
        SENSOR_DATA,
        lambda: reading(1e38, 0.05, 1e38),
        'implausible_limits',
    ),
    'range_radiation_type_7': Case(
        'proximity',
        'proximity',
        Range,
        SENSOR_DATA,
        lambda: reading(radiation_type=7),
        'radiation_type',
    ),
    'range_fov_nan': Case(
        'proximity',
        'proximity',
        Range,
        SENSOR_DATA,
        lambda: reading(field_of_view=math.nan),
        'field_of_view',
    ),
    'range_fov_negative': Case(
        'proximity',
        'proximity',
        Range,
        SENSOR_DATA,
        lambda: reading(field_of_view=-0.1),
        'field_of_view',
    ),
    'odom_nan_speed_proximity': Case(
        'proximity', 'odom', Odometry, SENSOR_DATA, lambda: odom(math.nan), 'odom_nonfinite'
    ),
    'odom_1e38_speed_proximity': Case(
        'proximity', 'odom', Odometry, SENSOR_DATA, lambda: odom(1e38), 'odom_implausible'
    ),
    # avoidance_node: estimates
    'estimates_only_nan': Case(
        'avoidance',
        'distance/estimates',
        DistanceEstimateArray,
        RELIABLE,
        lambda: estimates(math.nan),
        'no_distance',
    ),
    'estimates_negative': Case(
        'avoidance',
        'distance/estimates',
        DistanceEstimateArray,
        RELIABLE,
        lambda: estimates(-1.0),
        'negative_estimate',
    ),
    # learner_node: the stamp of every stamped input
    'histograms_negative_stamp': Case(
        'learner',
        'textons/histograms',
        TextonHistogramArray,
        RELIABLE,
        lambda: histograms(-1),
        'bad_stamp',
    ),
    'near_collision_negative_stamp': Case(
        'learner',
        'near_collision',
        NearCollision,
        RELIABLE,
        lambda: stamped(NearCollision(trigger_distance=0.5, speed=0.5)),
        'bad_stamp',
    ),
    'odom_negative_stamp_learner': Case(
        'learner', 'odom', Odometry, SENSOR_DATA, lambda: odom(0.5, -1), 'bad_stamp'
    ),
    'ground_truth_negative_stamp': Case(
        'learner',
        'ground_truth/range',
        Range,
        SENSOR_DATA,
        lambda: stamped(reading()),
        'bad_stamp',
    ),
}


def make_node(name: str, ctx: Any, tmp_path: Any) -> rclpy.node.Node:
    fast = Parameter('diagnostics_period', value=0.1)
    if name == 'proximity':
        return ProximityNode(context=ctx, parameter_overrides=[fast])
    if name == 'avoidance':
        overrides = [fast, Parameter('vision_start_time', value=0.0)]
        return AvoidanceNode(context=ctx, parameter_overrides=overrides)
    overrides = [
        fast,
        Parameter('model_directory', value=str(tmp_path / 'models')),
        Parameter('autoload', value=False),
        Parameter('autosave', value=False),
    ]
    return LearnerNode(context=ctx, parameter_overrides=overrides)


def rejected_in_diagnostics(arrays: list, reason: str) -> int:
    """The count the node's diagnostics show for this reason (learner: its total)."""
    for array in reversed(arrays):
        values = {kv.key: kv.value for kv in array.status[0].values}
        for key in (f'rejected_{reason}', 'rejected'):
            if key in values:
                return int(values[key])
    return 0


@pytest.mark.parametrize('case', CASES.values(), ids=CASES.keys())
def test_bad_input_is_counted_and_the_node_goes_on(context, tmp_path, case: Case) -> None:
    node = make_node(case.node, context, tmp_path)
    probe = rclpy.create_node('matrix_probe', context=context)
    diagnostics: list = []
    probe.create_subscription(DiagnosticArray, 'diagnostics', diagnostics.append, DIAGNOSTICS)
    publisher = probe.create_publisher(case.kind, case.topic, case.qos)
    executor = SingleThreadedExecutor(context=context)  # a raising callback fails the test
    executor.add_node(node)
    executor.add_node(probe)

    def spin_until(condition: Callable[[], bool], timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not condition():
            executor.spin_once(timeout_sec=0.02)
        return condition()

    try:
        assert spin_until(lambda: publisher.get_subscription_count() > 0)
        for _ in range(3):  # best effort topics: more than once; each one is counted
            publisher.publish(case.bad())
            spin_until(lambda: False, timeout=0.05)
        assert spin_until(lambda: node.rejections.counts.get(case.reason, 0) >= 1), (
            node.rejections.counts
        )
        count = node.rejections.counts[case.reason]
        assert spin_until(lambda: rejected_in_diagnostics(diagnostics, case.reason) >= count)
        assert callback_faults(node).total == 0  # refused by the node's checks
        # the node goes on: it still runs its timers and publishes diagnostics
        diagnostics.clear()
        assert spin_until(lambda: len(diagnostics) >= 2)
    finally:
        executor.shutdown()
        node.destroy_node()
        probe.destroy_node()
