"""Histogram and learner nodes over real DDS in a private context: images in, histograms
out; histograms and near collisions in, estimates, status and model files out; bad input on
every topic counted while the nodes keep working."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time
from delfly_ssl_learner.histogram_node import HistogramNode
from delfly_ssl_learner.learner_node import LearnerNode
from delfly_ssl_learner.qos import RELIABLE, SENSOR_DATA, STATUS
from nav_msgs.msg import Odometry
from node_harness import Harness
from rclpy.context import Context
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, Range
from std_srvs.srv import Trigger

from delfly_ssl_msgs.msg import (
    DistanceEstimateArray,
    LearnerStatus,
    NearCollision,
    TextonHistogram,
    TextonHistogramArray,
)
from delfly_ssl_msgs.srv import LoadModel, SaveModel


def textured_image(height: int = 96, width: int = 128, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def image_msg(pixels: np.ndarray, encoding: str = 'rgb8', step: int | None = None) -> Image:
    channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    msg = Image(height=pixels.shape[0], width=pixels.shape[1], encoding=encoding)
    msg.step = step if step is not None else pixels.shape[1] * channels
    msg.data = pixels.tobytes()
    msg.header.stamp = Time(sec=5, nanosec=0)
    msg.header.frame_id = 'camera'
    return msg


FILE_MODE = [Parameter('dictionary_mode', value='file')]  # the shipped dictionary


def test_histogram_node_describes_images_and_survives_bad_ones(context) -> None:
    harness = Harness(context, HistogramNode(context=context, parameter_overrides=FILE_MODE))
    received: list[TextonHistogramArray] = []
    harness.probe.create_subscription(
        TextonHistogramArray, 'textons/histograms', received.append, RELIABLE
    )
    images = harness.probe.create_publisher(Image, 'camera/image_raw', SENSOR_DATA)
    try:
        assert harness.spin_until(lambda: images.get_subscription_count() > 0)
        good = textured_image()
        bad = [
            image_msg(good, encoding='yuv422'),  # unknown encoding
            image_msg(good, step=100),  # step smaller than width × channels
            image_msg(good[:0]),  # empty
        ]
        short = image_msg(good)
        short.data = short.data[: len(short.data) // 2]  # buffer too short for the size
        bad.append(short)
        for msg in bad:
            images.publish(msg)
            harness.spin_for(0.05)
        images.publish(image_msg(good))
        images.publish(image_msg(good[:, :, 0].copy(), encoding='mono8'))
        assert harness.spin_until(lambda: len(received) >= 2)
        harness.spin_for(0.2)
        node = harness.node
        assert node.rejections.counts == {'encoding': 1, 'step': 1, 'empty': 1, 'size': 1}
        assert node.published == 2 and len(received) == 2
        rgb = received[0]
        assert rgb.header.frame_id == 'camera' and rgb.header.stamp.sec == 5
        assert rgb.dictionary_id == node._extractor.dictionary.dictionary_id
        assert [h.region for h in rgb.histograms] == ['full', 'front', 'left']
        for histogram in rgb.histograms:
            extractor = node._extractor
            assert len(histogram.bins) == extractor.dictionary.num_textons
            assert histogram.num_patches == extractor.patches_per_region
            assert math.isclose(sum(histogram.bins), 1.0, abs_tol=1e-5)
    finally:
        harness.close()


def test_histogram_node_refuses_a_bad_parameter_update(context) -> None:
    harness = Harness(context, HistogramNode(context=context, parameter_overrides=FILE_MODE))
    try:
        node = harness.node
        results = node.set_parameters(
            [
                Parameter('front_split', value=1.5),
                Parameter('dictionary_file', value='/nonexistent/textons.json'),
                Parameter('regions', value=['full', 'up']),
            ]
        )
        assert [r.successful for r in results] == [False, False, False]
        assert node.get_parameter('front_split').value == 0.5
        assert node.set_parameters([Parameter('grid_columns', value=4)])[0].successful
        assert node._extractor.patches_per_region == 4 * node.get_parameter('grid_rows').value
    finally:
        harness.close()


# --- learner node ---------------------------------------------------------------------------

DICTIONARY = 'test-dictionary'
NUM_BINS = 8


def histogram_array(stamp: float, bins_by_region: dict, dictionary: str = DICTIONARY):
    msg = TextonHistogramArray(dictionary_id=dictionary)
    msg.header.stamp = Time(sec=int(stamp), nanosec=int(round((stamp % 1) * 1e9)))
    msg.histograms = [
        TextonHistogram(region=region, num_patches=35, bins=[float(b) for b in bins])
        for region, bins in bins_by_region.items()
    ]
    return msg


def scene_bins(distance: float) -> dict:
    """Region histograms that change smoothly with distance (near ↔ far appearance)."""
    share = min(max(distance / 4.0, 0.0), 1.0)
    near = np.linspace(1, 2, NUM_BINS)
    far = np.linspace(2, 1, NUM_BINS)
    front = (1 - share) * near / near.sum() + share * far / far.sum()
    left = np.roll(front, 1)
    return {'front': front, 'left': left}


class LearnerHarness(Harness):
    def __init__(self, ctx: Context, model_dir: Path, **overrides) -> None:
        parameters = [
            Parameter('model_directory', value=str(model_dir)),
            Parameter('autosave_period', value=0.2),
            *(Parameter(name, value=value) for name, value in overrides.items()),
        ]
        super().__init__(ctx, LearnerNode(context=ctx, parameter_overrides=parameters))
        self.estimates: list[DistanceEstimateArray] = []
        self.status: list[LearnerStatus] = []
        self.probe.create_subscription(
            DistanceEstimateArray, 'distance/estimates', self.estimates.append, RELIABLE
        )
        self.probe.create_subscription(LearnerStatus, 'learner/status', self.status.append, STATUS)
        self.histograms = self.probe.create_publisher(
            TextonHistogramArray, 'textons/histograms', RELIABLE
        )
        self.near = self.probe.create_publisher(NearCollision, 'near_collision', RELIABLE)
        self.odom = self.probe.create_publisher(Odometry, 'odom', SENSOR_DATA)
        self.truth = self.probe.create_publisher(Range, 'ground_truth/range', SENSOR_DATA)
        assert self.spin_until(
            lambda: (
                self.histograms.get_subscription_count() > 0
                and self.near.get_subscription_count() > 0
            )
        )

    def fly_approach(self, start: float, first_stamp: float, frames: int = 30) -> float:
        """Frames of a straight approach at 0.55 m/s at 10 Hz, then the near collision."""
        stamp = first_stamp
        for index in range(frames):
            stamp = first_stamp + index * 0.1
            distance = 0.5 + 0.55 * (frames - 1 - index) * 0.1
            count = len(self.estimates)
            self.histograms.publish(histogram_array(stamp, scene_bins(distance)))
            truth = Range(range=float(distance), min_range=0.0, max_range=10.0)
            truth.header.stamp = histogram_array(stamp, {}).header.stamp
            self.truth.publish(truth)
            assert self.spin_until(lambda c=count: len(self.estimates) > c)
        collision = NearCollision(trigger_distance=0.5, speed=0.55)
        collision.header.stamp = histogram_array(stamp, {}).header.stamp
        samples = self.node.online.labelled_total
        self.near.publish(collision)
        assert self.spin_until(lambda: self.node.online.labelled_total > samples)
        return stamp + 0.1


def test_learner_learns_from_near_collisions_and_estimates(context, tmp_path) -> None:
    harness = LearnerHarness(context, tmp_path)
    try:
        stamp = harness.fly_approach(0.0, 1.0)
        first = harness.estimates[0]
        assert first.learner == 'knn_clustered' and first.training_samples == 0
        assert all(math.isnan(e.distance) for e in first.estimates), 'untrained must be NaN'
        for _ in range(3):
            stamp = harness.fly_approach(0.0, stamp + 1.0)
        assert harness.node.online.near_collisions == 4
        # Trained: a far view reads far, a near view reads near.
        near_count = len(harness.estimates)
        harness.histograms.publish(histogram_array(stamp + 1, scene_bins(0.7)))
        harness.histograms.publish(histogram_array(stamp + 1.1, scene_bins(2.0)))
        assert harness.spin_until(lambda: len(harness.estimates) >= near_count + 2)
        near_view, far_view = harness.estimates[near_count : near_count + 2]
        front = {e.region: e for e in near_view.estimates}['front']
        front_far = {e.region: e for e in far_view.estimates}['front']
        assert abs(front.distance - 0.7) < 0.2 and abs(front_far.distance - 2.0) < 0.3
        assert near_view.training_samples == 4 * 30
        assert harness.spin_until(
            lambda: harness.status and harness.status[-1].near_collisions == 4, timeout=3
        )
        status = harness.status[-1]
        assert status.dictionary_id == DICTIONARY and status.capacity == 500
        assert status.correlation > 0.9  # estimates vs ground truth over the approaches
        # Autosave wrote the configured model file.
        assert harness.spin_until(lambda: (tmp_path / 'model.json').exists(), timeout=5)
    finally:
        harness.close()


def test_learner_counts_bad_inputs_and_keeps_working(context, tmp_path) -> None:
    harness = LearnerHarness(context, tmp_path)
    try:
        harness.fly_approach(0.0, 1.0)
        online = harness.node.online
        bad_frames = [
            histogram_array(10.0, {'front': [0.5] * 3, 'left': [0.5] * 3}),  # wrong length
            histogram_array(10.1, scene_bins(1.0), dictionary='another'),  # wrong dictionary
            histogram_array(10.2, {'front': [math.nan] * NUM_BINS, 'left': [0.125] * NUM_BINS}),
            histogram_array(10.3, {'front': [1.0] * NUM_BINS, 'left': [0.125] * NUM_BINS}),
            histogram_array(10.4, {'left': scene_bins(1.0)['left']}),  # a region missing
        ]
        for msg in bad_frames:
            harness.histograms.publish(msg)
        bad_collision = NearCollision(trigger_distance=math.nan, speed=0.55)
        harness.near.publish(bad_collision)
        harness.truth.publish(Range(range=math.nan))
        odom = Odometry()
        odom.twist.twist.linear.x = math.inf  # no usable speed ...
        odom.pose.pose.orientation.w = math.nan  # ... and no usable yaw
        harness.odom.publish(odom)
        assert harness.spin_until(lambda: harness.node.rejections.total >= 8)
        counters = online.counters
        assert counters.wrong_length == 1 and counters.wrong_dictionary == 1
        assert counters.not_finite == 1 and counters.not_normalised == 1
        assert counters.missing_region == 1 and counters.bad_near_collision == 1
        assert online.labelled_total == 30  # nothing learned from the bad inputs
        count = len(harness.estimates)
        harness.histograms.publish(histogram_array(11.0, scene_bins(1.0)))
        assert harness.spin_until(lambda: len(harness.estimates) > count)
    finally:
        harness.close()


def test_save_load_reset_services_and_path_confinement(context, tmp_path) -> None:
    harness = LearnerHarness(context, tmp_path, autosave=False)
    try:
        harness.fly_approach(0.0, 1.0)
        saved = harness.call(SaveModel, 'learner/save', SaveModel.Request(path='flight1.json'))
        assert saved.success, saved.message
        assert (tmp_path / 'flight1.json').exists()
        escape = harness.call(SaveModel, 'learner/save', SaveModel.Request(path='../x.json'))
        assert not escape.success and 'outside the model directory' in escape.message
        assert not (tmp_path.parent / 'x.json').exists()
        absolute = harness.call(LoadModel, 'learner/load', LoadModel.Request(path='/etc/passwd'))
        assert not absolute.success

        reset = harness.call(Trigger, 'learner/reset', Trigger.Request())
        assert reset.success and harness.node.online.labelled_total == 0
        (tmp_path / 'forged.json').write_text('{"format": "delfly-ssl-model", "sha256": "00"}')
        forged = harness.call(LoadModel, 'learner/load', LoadModel.Request(path='forged.json'))
        assert not forged.success and 'unchanged' in forged.message
        loaded = harness.call(LoadModel, 'learner/load', LoadModel.Request(path='flight1.json'))
        assert loaded.success, loaded.message
        assert harness.node.online.status().training_samples == 30
        assert harness.node.online.near_collisions == 1
    finally:
        harness.close()


def test_learner_restarts_from_its_autosave(context, tmp_path) -> None:
    first = LearnerHarness(context, tmp_path)
    try:
        first.fly_approach(0.0, 1.0)
        assert first.spin_until(lambda: (tmp_path / 'model.json').exists(), timeout=5)
    finally:
        first.close()
    second = LearnerHarness(context, tmp_path)
    try:
        assert second.node.online.status().training_samples == 30
        assert second.node.online.near_collisions == 1
    finally:
        second.close()


def test_time_jump_back_clears_buffers_but_keeps_the_model(context, tmp_path) -> None:
    harness = LearnerHarness(context, tmp_path)
    try:
        harness.fly_approach(0.0, 100.0)
        # A bag loop: frames start again at an earlier stamp.
        for index in range(5):
            harness.histograms.publish(histogram_array(1.0 + 0.1 * index, scene_bins(1.5)))
        assert harness.spin_until(lambda: harness.node.online.counters.time_jumps == 1)
        assert harness.node.online.status().training_samples == 30
    finally:
        harness.close()


def test_a_refused_model_file_is_kept_not_overwritten_by_the_next_autosave(context, tmp_path):
    """Starting with another learner kind must not destroy the trained model on disk."""
    first = LearnerHarness(context, tmp_path, learner='knn')
    try:
        first.fly_approach(0.0, 1.0)
        assert first.spin_until(lambda: (tmp_path / 'model.json').exists(), timeout=5)
    finally:
        first.close()
    trained = (tmp_path / 'model.json').read_bytes()
    second = LearnerHarness(context, tmp_path)  # knn_clustered: refuses the knn model
    try:
        kept = list(tmp_path.glob('model.json.refused-*'))
        assert len(kept) == 1 and kept[0].read_bytes() == trained
        second.fly_approach(0.0, 1.0)
        assert second.spin_until(lambda: (tmp_path / 'model.json').exists(), timeout=5)
        assert kept[0].read_bytes() == trained
    finally:
        second.close()
