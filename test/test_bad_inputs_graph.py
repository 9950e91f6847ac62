"""Bad input on every input topic of the learning graph leaves every node running.

Histogram, proximity, learner and avoidance nodes run as separate processes (the project's
launcher); this process plays camera, range sensor, odometry and ground truth. It sends
garbage on each topic first, then good data, and checks that each node still does its job,
that the rejections are counted in `diagnostics`, and that no process died.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from delfly_runtime.qos import DIAGNOSTICS, RELIABLE, SENSOR_DATA
from delfly_ssl_learner.histogram_node import default_dictionary_path
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from graph_helpers import Probe, RunningGraph, diagnostic_values
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image, Range

from delfly_ssl_msgs.msg import (
    DistanceEstimate,
    DistanceEstimateArray,
    NearCollision,
    TextonHistogram,
    TextonHistogramArray,
)

pytestmark = pytest.mark.integration

NODES = ('histogram', 'proximity', 'learner', 'avoidance')


def image(pixels: np.ndarray, encoding: str = 'rgb8', step: int | None = None) -> Image:
    msg = Image(height=pixels.shape[0], width=pixels.shape[1], encoding=encoding)
    msg.step = step if step is not None else pixels.shape[1] * 3
    msg.data = pixels.tobytes()
    return msg


def range_msg(value: float, low: float = 0.02, high: float = 0.6) -> Range:
    return Range(range=value, min_range=low, max_range=high, radiation_type=Range.INFRARED)


def test_garbage_on_every_input_topic_leaves_every_node_running(tmp_path) -> None:
    processes = [
        {'name': name, 'package': 'delfly_ssl_learner', 'executable': f'{name}_node'}
        for name in NODES
    ]
    processes[0]['parameters'] = {'dictionary_mode': 'file'}  # histograms from the first image
    processes[2]['parameters'] = {
        'model_directory': str(tmp_path / 'models'),
        'dictionary_file': default_dictionary_path(),  # what the histogram node uses here
    }
    processes[3]['parameters'] = {'vision_start_time': 0.0, 'diagnostics_period': 0.5}
    probe = Probe()
    publishers = {
        'camera/image_raw': probe.node.create_publisher(Image, 'camera/image_raw', SENSOR_DATA),
        'proximity': probe.node.create_publisher(Range, 'proximity', SENSOR_DATA),
        'odom': probe.node.create_publisher(Odometry, 'odom', SENSOR_DATA),
        'ground_truth/range': probe.node.create_publisher(
            Range, 'ground_truth/range', SENSOR_DATA
        ),
        'textons/histograms': probe.node.create_publisher(
            TextonHistogramArray, 'textons/histograms', RELIABLE
        ),
        'near_collision': probe.node.create_publisher(NearCollision, 'near_collision', RELIABLE),
        'distance/estimates': probe.node.create_publisher(
            DistanceEstimateArray, 'distance/estimates', RELIABLE
        ),
        'cmd_vel': probe.node.create_publisher(Twist, 'cmd_vel_probe', RELIABLE),
    }
    histograms = probe.collect(TextonHistogramArray, 'textons/histograms', RELIABLE)
    collisions = probe.collect(NearCollision, 'near_collision', RELIABLE)
    estimates = probe.collect(DistanceEstimateArray, 'distance/estimates', RELIABLE)
    commands = probe.collect(Twist, 'cmd_vel', RELIABLE)
    diagnostics = probe.collect(DiagnosticArray, 'diagnostics', DIAGNOSTICS)
    cmd_vel_garbage = probe.node.create_publisher(Twist, 'cmd_vel', RELIABLE)
    try:
        with RunningGraph(processes, tmp_path / 'logs') as graph:
            assert probe.spin_until(
                lambda: (
                    publishers['camera/image_raw'].get_subscription_count() > 0
                    and publishers['proximity'].get_subscription_count() > 0
                    and publishers['textons/histograms'].get_subscription_count() > 1
                    and cmd_vel_garbage.get_subscription_count() > 0
                    and publishers['distance/estimates'].get_subscription_count() > 1
                )
            ), graph.log()
            probe.spin_for(1.0)  # both ends of every best-effort link matched
            pixels = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)

            # --- garbage on every input ---------------------------------------------------
            short = image(pixels)
            short.data = short.data[:100]
            for bad in (
                image(pixels, 'yuv422'),
                image(pixels, step=10),
                image(pixels[:0]),
                short,
            ):
                publishers['camera/image_raw'].publish(bad)
                probe.spin_for(0.05)
            for value in (math.nan, -1.0, 0.3):  # 0.3 with inverted limits below
                publishers['proximity'].publish(
                    range_msg(value, 0.02, 0.6 if value != 0.3 else -1)
                )
            # issue 10: a negative stamp (Time.from_msg's ValueError used to end the node),
            # radiation types outside REP-117, NaN or negative fields of view, 1e38 limits
            negative_stamp = range_msg(0.3)
            negative_stamp.header.stamp.sec = -1
            fields = (('radiation_type', 7), ('field_of_view', math.nan), ('field_of_view', -1.0))
            unusual = [negative_stamp, range_msg(1e38, 0.02, 1e38)]
            for name, value in fields:
                unusual.append(range_msg(0.3))
                setattr(unusual[-1], name, value)
            for _ in range(3):  # best effort: send each more than once
                for bad in unusual:
                    publishers['proximity'].publish(bad)
                probe.spin_for(0.05)
            odom = Odometry()
            odom.twist.twist.linear.x = math.nan
            publishers['odom'].publish(odom)
            for _ in range(3):  # best effort: send it more than once
                publishers['ground_truth/range'].publish(range_msg(math.nan))
                probe.spin_for(0.05)
            wrong = TextonHistogramArray(dictionary_id='not-the-dictionary')
            wrong.histograms = [TextonHistogram(region='front', bins=[math.nan] * 3)]
            publishers['textons/histograms'].publish(wrong)
            publishers['near_collision'].publish(NearCollision(trigger_distance=math.nan))
            bad_estimates = DistanceEstimateArray(
                estimates=[
                    DistanceEstimate(region='front', distance=-3.0, distance_filtered=-3.0),
                    DistanceEstimate(region='front', distance=1.0, distance_filtered=1.0),
                ]
            )
            publishers['distance/estimates'].publish(bad_estimates)
            only_nan = DistanceEstimateArray(training_samples=5)
            only_nan.estimates = [
                DistanceEstimate(region=r, distance=math.nan, distance_filtered=math.nan)
                for r in ('front', 'left')
            ]
            publishers['distance/estimates'].publish(only_nan)
            bad_stamp = TextonHistogramArray(dictionary_id='not-the-dictionary')
            bad_stamp.header.stamp.sec = -1
            publishers['textons/histograms'].publish(bad_stamp)
            nan_twist = Twist()
            nan_twist.angular.z = math.nan
            cmd_vel_garbage.publish(nan_twist)
            probe.spin_for(1.0)
            assert all(graph.alive(name) for name in NODES), graph.log()

            # --- good data still flows through every node ---------------------------------
            for received in (histograms, collisions, estimates, commands):
                received.clear()  # this process heard its own garbage too
            publishers['camera/image_raw'].publish(image(pixels))
            assert probe.spin_until(lambda: len(histograms) >= 1), graph.log()
            assert probe.spin_until(lambda: len(estimates) >= 1), graph.log()
            for value in (math.inf, 0.55, 0.45):
                publishers['proximity'].publish(range_msg(value))
                probe.spin_for(0.05)
            assert probe.spin_until(lambda: len(collisions) >= 1), graph.log()
            assert collisions[0].trigger_distance == pytest.approx(0.45)
            assert probe.spin_until(lambda: len(commands) >= 5), graph.log()
            assert all(math.isfinite(c.linear.x) and math.isfinite(c.angular.z) for c in commands)

            # --- every rejection was counted where diagnostics can see it ----------------
            def counted() -> dict[str, dict[str, str]]:
                merged: dict[str, dict[str, str]] = {}
                for array in diagnostics:
                    merged.update(diagnostic_values(array))
                return merged

            def rejected(node: str) -> int:
                for name, values in counted().items():
                    if name.split(':')[0].strip('/').endswith(node):
                        return sum(
                            int(v)
                            for k, v in values.items()
                            if k.startswith('rejected') and v.isdigit()
                        )
                return -1

            assert probe.spin_until(lambda: rejected('histogram') >= 4, timeout=10), counted()
            assert probe.spin_until(lambda: rejected('proximity') >= 3, timeout=10), counted()
            # histograms, near_collision and cmd_vel are reliable: each garbage message counts
            assert probe.spin_until(lambda: rejected('learner') >= 3, timeout=10), counted()
            assert probe.spin_until(lambda: rejected('avoidance') >= 1, timeout=10), counted()

            def reason(node: str, key: str) -> int:
                for name, values in counted().items():
                    if name.split(':')[0].strip('/').endswith(node) and key in values:
                        return int(values[key])
                return 0

            for key in (
                'rejected_bad_stamp',
                'rejected_implausible_limits',
                'rejected_radiation_type',
                'rejected_field_of_view',
            ):
                assert probe.spin_until(lambda k=key: reason('proximity', k) >= 1), counted()
            assert reason('avoidance', 'rejected_no_distance') >= 1, counted()
            assert probe.spin_until(lambda: rejected('learner') >= 4, timeout=10), counted()
            assert all(graph.alive(name) for name in NODES), graph.log()
        assert graph.status == 0, graph.log()
    finally:
        probe.close()
