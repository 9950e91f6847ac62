"""Histogram and learner nodes over real DDS in a private context: images in, histograms
out; histograms and near collisions in, estimates, status and model files out; bad input on
every topic counted while the nodes keep working."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from delfly_ssl_learner.core.model_file import load_model
from delfly_ssl_learner.core.textons import TextonDictionary as CoreTextonDictionary
from delfly_ssl_learner.histogram_node import HistogramNode
from delfly_ssl_learner.learner_node import LearnerNode
from delfly_ssl_learner.runtime.params import ParameterValidationError
from delfly_ssl_learner.runtime.qos import DIAGNOSTICS, RELIABLE, SENSOR_DATA, STATUS
from delfly_ssl_learner.runtime.qos import DICTIONARY as DICTIONARY_QOS
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from node_harness import Harness
from rcl_interfaces.srv import SetParameters
from rclpy.context import Context
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, Range
from std_srvs.srv import Trigger

from delfly_ssl_msgs.msg import (
    DistanceEstimateArray,
    LearnerStatus,
    NearCollision,
    TextonDictionary,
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

NUM_BINS = 8


def texton_dictionary(seed: int) -> CoreTextonDictionary:
    """A real dictionary of NUM_BINS textons, so an announcement carries its fingerprint."""
    rng = np.random.default_rng(seed)
    return CoreTextonDictionary(rng.integers(0, 256, (NUM_BINS, 5, 5, 3)).astype(np.float32))


def announcement(dictionary: CoreTextonDictionary) -> TextonDictionary:
    return TextonDictionary(
        dictionary_id=dictionary.dictionary_id,
        method='kmeans',
        source='test',
        num_textons=dictionary.num_textons,
        patch_size=dictionary.patch_size,
        textons=dictionary.textons.ravel().tolist(),
    )


DICTIONARY = texton_dictionary(1).dictionary_id
OTHER_DICTIONARY = texton_dictionary(2).dictionary_id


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
    """A learner node and a probe. The learner expects DICTIONARY by its dictionary_id
    parameter unless the test sets dictionary_id itself (empty: from textons/dictionary,
    which the probe can publish latched with `announce`)."""

    def __init__(self, ctx: Context, model_dir: Path, **overrides) -> None:
        overrides = {'dictionary_id': DICTIONARY, **overrides}
        parameters = [
            Parameter('model_directory', value=str(model_dir)),
            Parameter('autosave_period', value=0.2),
            Parameter('diagnostics_period', value=0.2),
            *(Parameter(name, value=value) for name, value in overrides.items()),
        ]
        super().__init__(ctx, LearnerNode(context=ctx, parameter_overrides=parameters))
        self.estimates: list[DistanceEstimateArray] = []
        self.status: list[LearnerStatus] = []
        self.diagnostics: list[DiagnosticStatus] = []
        self.probe.create_subscription(
            DistanceEstimateArray, 'distance/estimates', self.estimates.append, RELIABLE
        )
        self.probe.create_subscription(LearnerStatus, 'learner/status', self.status.append, STATUS)
        self.probe.create_subscription(
            DiagnosticArray,
            'diagnostics',
            lambda array: self.diagnostics.extend(array.status),
            DIAGNOSTICS,
        )
        self.dictionary = self.probe.create_publisher(
            TextonDictionary, 'textons/dictionary', DICTIONARY_QOS
        )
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
        assert self.spin_until(lambda: self.node._started)  # cleaned, configured autoload done

    def announce(self, dictionary: CoreTextonDictionary) -> None:
        """Publish the latched dictionary announcement and wait until the learner uses it."""
        self.dictionary.publish(announcement(dictionary))
        expected = dictionary.dictionary_id
        assert self.spin_until(lambda: self.node.online.dictionary_id == expected)

    def latest_diagnostics(self) -> DiagnosticStatus:
        """A diagnostics status surely published after this call (the first new one may
        have been on its way already)."""
        count = len(self.diagnostics)
        assert self.spin_until(lambda: len(self.diagnostics) > count + 1)
        return self.diagnostics[-1]

    def model_file(self) -> Path:
        path = self.node.model_path()
        assert path is not None
        return path

    def fly_approach(
        self, start: float, first_stamp: float, frames: int = 30, dictionary: str = DICTIONARY
    ) -> float:
        """Frames of a straight approach at 0.55 m/s at 10 Hz, then the near collision."""
        stamp = first_stamp
        for index in range(frames):
            stamp = first_stamp + index * 0.1
            distance = 0.5 + 0.55 * (frames - 1 - index) * 0.1
            count = len(self.estimates)
            self.histograms.publish(histogram_array(stamp, scene_bins(distance), dictionary))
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
        # Autosave wrote the model file of this vehicle, learner kind and dictionary.
        model = tmp_path / 'default' / f'knn_clustered-{DICTIONARY}.json'
        assert harness.model_file() == model
        assert harness.spin_until(model.exists, timeout=5)
    finally:
        harness.close()


def test_learner_merge_rule_reaches_the_clustered_store_and_the_model_file(context, tmp_path):
    harness = LearnerHarness(context, tmp_path, merge='plain', label_weight=0.0)
    try:
        stamp = harness.fly_approach(0.0, 1.0)
        harness.fly_approach(0.0, stamp + 1.0)
        store = harness.node.online.learners['front'].store
        assert (store.merge_rule, store.label_weight, store.pairing) == ('plain', 0.0, 'disjoint')
        model = tmp_path / 'default' / f'knn_clustered-{DICTIONARY}.json'
        assert harness.spin_until(model.exists, timeout=5)
        assert load_model(model).parameters['merge'] == 'plain'
    finally:
        harness.close()
    with pytest.raises(ParameterValidationError):
        LearnerNode(context=context, parameter_overrides=[Parameter('merge', value='median')])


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
        assert first.spin_until(first.model_file().exists, timeout=5)
    finally:
        first.close()
    second = LearnerHarness(context, tmp_path)
    try:
        assert second.node._model_state == 'loaded'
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
    """Starting with another learner kind must not destroy the trained model on disk (one
    explicit model_file for both kinds: the default paths would keep them apart)."""
    first = LearnerHarness(context, tmp_path, learner='knn', model_file='model.json')
    try:
        first.fly_approach(0.0, 1.0)
        assert first.spin_until(lambda: (tmp_path / 'model.json').exists(), timeout=5)
    finally:
        first.close()
    trained = (tmp_path / 'model.json').read_bytes()
    # knn_clustered: refuses the knn model
    second = LearnerHarness(context, tmp_path, model_file='model.json')
    try:
        kept = list(tmp_path.glob('model.json.refused-*'))
        assert len(kept) == 1 and kept[0].read_bytes() == trained
        second.fly_approach(0.0, 1.0)
        assert second.spin_until(lambda: (tmp_path / 'model.json').exists(), timeout=5)
        assert kept[0].read_bytes() == trained
    finally:
        second.close()


# --- the model lifecycle ------------------------------------------------------------------------


def level(status: DiagnosticStatus) -> int:
    return int.from_bytes(status.level, 'little')


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_histograms_before_a_dictionary_is_announced_are_refused_and_said(context, tmp_path):
    harness = LearnerHarness(context, tmp_path, dictionary_id='')
    try:
        for index in range(3):
            harness.histograms.publish(histogram_array(1.0 + 0.1 * index, scene_bins(2.0)))
        assert harness.spin_until(lambda: harness.node.online.counters.no_dictionary == 3)
        assert harness.node.rejections.counts['no_dictionary'] == 3 and not harness.estimates
        status = harness.latest_diagnostics()
        assert level(status) == 1 and 'no expected texton dictionary yet' in status.message
        assert values(status)['model_file'] == '' and values(status)['input_no_dictionary'] == '3'
        # An announcement whose textons are not the dictionary it names is refused.
        forged = announcement(texton_dictionary(1))
        forged.dictionary_id = OTHER_DICTIONARY
        harness.dictionary.publish(forged)
        assert harness.spin_until(
            lambda: harness.node.rejections.counts.get('dictionary_announcement') == 1
        )
        assert harness.node.online.dictionary_id is None
        harness.announce(texton_dictionary(1))
        # learner/status shows the expected dictionary before any frame of it arrived.
        assert harness.spin_until(
            lambda: harness.status and harness.status[-1].dictionary_id == DICTIONARY
        )
        harness.fly_approach(0.0, 2.0)
        assert harness.node.online.labelled_total == 30
        assert harness.spin_until(
            lambda: harness.status and harness.status[-1].dictionary_id == DICTIONARY
        )
        status = harness.latest_diagnostics()
        assert values(status)['dictionary_source'] == 'textons/dictionary'
        assert '3 histograms refused before the expected dictionary was known' in status.message
    finally:
        harness.close()


def test_a_forged_frame_of_another_dictionary_does_not_lock_out_the_genuine_ones(
    context, tmp_path
):
    harness = LearnerHarness(context, tmp_path, dictionary_id='')
    try:
        harness.announce(texton_dictionary(1))
        # The forged frame arrives first, with another id, bin count and region set.
        harness.histograms.publish(histogram_array(0.5, {'full': [1 / 3] * 3}, 'forged-id'))
        assert harness.spin_until(lambda: harness.node.online.counters.wrong_dictionary == 1)
        # A forged frame WITH the expected id but the wrong bin count cannot fix the bins
        # either: the announcement said 8 textons.
        harness.histograms.publish(histogram_array(0.6, {'front': [0.5, 0.5]}))
        assert harness.spin_until(lambda: harness.node.online.counters.wrong_length == 1)
        for _ in range(3):
            harness.fly_approach(0.0, harness.node.online.labelled_total + 1.0)
        online = harness.node.online
        assert online.labelled_total == 90 and online.num_bins == NUM_BINS
        assert online.regions == ('front', 'left') and len(harness.estimates) == 90
        status = harness.latest_diagnostics()
        assert level(status) == 1
        assert (
            f'1 histograms of another dictionary (forged-id) refused, expecting {DICTIONARY}'
            in (status.message)
        )
    finally:
        harness.close()


def test_a_model_of_another_dictionary_is_kept_aside_and_a_fresh_one_learns(context, tmp_path):
    model = tmp_path / 'model.json'  # one explicit file: the only way two dictionaries meet
    first = LearnerHarness(context, tmp_path, model_file='model.json')
    try:
        first.fly_approach(0.0, 1.0)
        assert first.spin_until(model.exists, timeout=5)
    finally:
        first.close()
    trained = model.read_bytes()
    second = LearnerHarness(
        context, tmp_path, model_file='model.json', dictionary_id=OTHER_DICTIONARY
    )
    try:
        node = second.node
        assert node._model_state == 'refused' and node.online.status().training_samples == 0
        (kept,) = tmp_path.glob('model.json.refused-*')
        assert kept.read_bytes() == trained
        status = second.latest_diagnostics()
        assert level(status) == 2 and values(status)['model_state'] == 'refused'
        assert f'texton dictionary {DICTIONARY}' in status.message  # what the file was
        assert f'a knn_clustered model of texton dictionary {OTHER_DICTIONARY}' in status.message
        assert kept.name in status.message
        second.fly_approach(0.0, 1.0, dictionary=OTHER_DICTIONARY)
        assert node.online.labelled_total == 30 and node.online.counters.wrong_dictionary == 0
        assert second.spin_until(model.exists, timeout=5)
        assert kept.read_bytes() == trained
    finally:
        second.close()


@pytest.mark.parametrize(
    'damage',
    ['truncated', 'deeply nested', 'fifo', 'forged checksum'],
)
def test_a_damaged_model_file_never_stops_the_learner(context, tmp_path, damage):
    path = tmp_path / 'default' / f'knn_clustered-{DICTIONARY}.json'
    path.parent.mkdir()
    if damage == 'truncated':
        path.write_text('{"format": "delfly-ssl-model", "regions": {"front": ')
    elif damage == 'deeply nested':
        path.write_text('[' * 100_000)
    elif damage == 'fifo':
        os.mkfifo(path)
    else:
        path.write_text('{"format": "delfly-ssl-model", "sha256": "00"}')
    harness = LearnerHarness(context, tmp_path)
    try:
        assert harness.node._model_state == 'refused'
        (kept,) = path.parent.glob('*.refused-*')
        assert not path.exists()
        status = harness.latest_diagnostics()
        assert level(status) == 2 and 'refused' in status.message
        harness.fly_approach(0.0, 1.0)
        assert harness.node.online.labelled_total == 30
        assert harness.spin_until(path.is_file, timeout=5)  # the fresh model, autosaved
        assert kept.exists()
    finally:
        harness.close()


def test_a_dictionary_change_in_flight_saves_and_switches_models(context, tmp_path, capfd):
    harness = LearnerHarness(context, tmp_path, dictionary_id='', autosave_period=60.0)
    first, second = texton_dictionary(1), texton_dictionary(2)
    try:
        harness.announce(first)
        harness.fly_approach(0.0, 1.0)
        model_a = harness.model_file()
        assert not model_a.exists()  # the autosave period has not passed
        harness.announce(second)  # the histogram node learned a new dictionary
        node = harness.node
        assert node.dictionary_changes == 1 and model_a.exists()  # saved at the switch
        assert node.online.status().training_samples == 0 and node._model_state == 'fresh'
        assert harness.model_file().name == f'knn_clustered-{OTHER_DICTIONARY}.json'
        count = node.online.counters.wrong_dictionary
        harness.histograms.publish(histogram_array(9.0, scene_bins(1.0)))  # an old-dictionary
        assert harness.spin_until(lambda: node.online.counters.wrong_dictionary == count + 1)
        harness.fly_approach(0.0, 10.0, dictionary=OTHER_DICTIONARY)
        harness.fly_approach(0.0, 20.0, dictionary=OTHER_DICTIONARY)
        assert node.online.labelled_total == 60
        assert harness.spin_until(
            lambda: harness.status and harness.status[-1].dictionary_id == OTHER_DICTIONARY
        )
        # Back to the first dictionary: its model is autoloaded, the second one saved.
        harness.announce(first)
        assert node.dictionary_changes == 2 and node._model_state == 'loaded'
        assert node.online.status().training_samples == 30
        assert (model_a.parent / f'knn_clustered-{OTHER_DICTIONARY}.json').exists()
        status = harness.latest_diagnostics()
        assert values(status)['dictionary_changes'] == '2' and level(status) == 1
        log = capfd.readouterr().err
        assert log.count('changed in flight') == 2, log
        assert f'from {DICTIONARY} to {OTHER_DICTIONARY}' in log
    finally:
        harness.close()


def test_model_directory_and_model_file_cannot_be_changed_at_run_time(context, tmp_path):
    harness = LearnerHarness(context, tmp_path)
    try:
        harness.fly_approach(0.0, 1.0)
        elsewhere = tmp_path.parent / f'{tmp_path.name}-elsewhere'
        request = SetParameters.Request(
            parameters=[
                Parameter(name, value=value).to_parameter_msg()
                for name, value in (
                    ('model_directory', str(elsewhere)),
                    ('model_file', '../../escape.json'),
                    ('dictionary_id', OTHER_DICTIONARY),
                )
            ]
        )
        # As any participant would: over the parameter service.
        results = harness.call(SetParameters, 'learner/set_parameters', request).results
        assert [r.successful for r in results] == [False, False, False]
        assert all('read-only' in r.reason for r in results), [r.reason for r in results]
        assert harness.node.get_parameter('model_directory').value == str(tmp_path)
        saved = harness.call(SaveModel, 'learner/save', SaveModel.Request(path=''))
        assert saved.success and str(tmp_path / 'default') in saved.message
        assert not elsewhere.exists() and not (tmp_path.parent / 'escape.json').exists()
        assert harness.node.online.dictionary_id == DICTIONARY
    finally:
        harness.close()


def test_two_learner_kinds_in_one_directory_keep_two_files(context, tmp_path):
    first = LearnerHarness(context, tmp_path, learner='knn')
    try:
        first.fly_approach(0.0, 1.0)
        knn_model = first.model_file()
        assert first.spin_until(knn_model.exists, timeout=5)
    finally:
        first.close()
    second = LearnerHarness(context, tmp_path)  # knn_clustered
    try:
        node = second.node
        assert node._model_state == 'fresh' and not list(tmp_path.rglob('*.refused-*'))
        status = second.latest_diagnostics()
        assert level(status) == 0, status.message
        second.fly_approach(0.0, 1.0)
        second.fly_approach(0.0, 5.0)
        clustered_model = second.model_file()
        assert second.spin_until(clustered_model.exists, timeout=5)
        assert clustered_model != knn_model and knn_model.exists()
        # Switching kind at run time saves this model and loads the other kind's.
        assert node.set_parameters([Parameter('learner', value='knn')])[0].successful
        assert second.spin_until(lambda: node.online.config.learner == 'knn')
        assert node.online.status().training_samples == 30 and node._model_state == 'loaded'
        assert sorted(p.name for p in (tmp_path / 'default').iterdir()) == sorted(
            [knn_model.name, clustered_model.name]
        )
        assert level(second.latest_diagnostics()) == 0
    finally:
        second.close()


def test_the_learner_cleans_interrupted_saves_and_caps_refused_files(context, tmp_path):
    folder = tmp_path / 'default'
    folder.mkdir()
    stale = [folder / f'.knn_clustered-{DICTIONARY}.json.ab{i}cd_ef.tmp' for i in range(3)]
    refused = [folder / f'model.json.refused-2026010{i}T000000000000Z' for i in range(7)]
    past = time.time() - 3600
    for path in stale + refused:
        path.write_text('left over')
        os.utime(path, (past, past))
    harness = LearnerHarness(context, tmp_path)
    try:
        assert not any(path.exists() for path in stale)
        assert [path.exists() for path in refused] == [False, False] + [True] * 5
        status = harness.latest_diagnostics()
        assert values(status)['temp_files_removed'] == '3'
        assert values(status)['refused_files_removed'] == '2'
    finally:
        harness.close()


def test_a_configured_dictionary_file_gives_the_expected_dictionary(context, tmp_path):
    from delfly_ssl_learner.core.textons import save_dictionary

    save_dictionary(texton_dictionary(2), tmp_path / 'textons.json')
    harness = LearnerHarness(
        context,
        tmp_path / 'models',
        dictionary_id='',
        dictionary_file=str(tmp_path / 'textons.json'),
    )
    try:
        assert harness.node.online.dictionary_id == OTHER_DICTIONARY
        assert harness.node.online.expected_num_bins == NUM_BINS
        # An announcement of another dictionary does not override the configuration.
        harness.dictionary.publish(announcement(texton_dictionary(1)))
        assert harness.spin_until(lambda: harness.node.announcements_ignored == 1)
        assert harness.node.online.dictionary_id == OTHER_DICTIONARY
        harness.fly_approach(0.0, 1.0, dictionary=OTHER_DICTIONARY)
        assert harness.node.online.labelled_total == 30
    finally:
        harness.close()


def test_a_failed_save_at_a_dictionary_change_loses_no_model(context, tmp_path):
    """The old dictionary's model cannot be written at the switch (its path is a folder):
    it stays in memory, comes back with its dictionary, and is written once it can be."""
    harness = LearnerHarness(context, tmp_path, dictionary_id='', autosave_period=0.3)
    try:
        harness.announce(texton_dictionary(1))
        harness.fly_approach(0.0, 1.0)
        model_a = harness.model_file()
        assert harness.spin_until(model_a.exists, timeout=5)
        harness.fly_approach(0.0, 5.0)  # 60 samples, not autosaved yet ...
        model_a.unlink()
        model_a.mkdir()  # ... and its file cannot be replaced now
        harness.announce(texton_dictionary(2))
        node = harness.node
        assert node.save_failures == 1 and len(node.store.unsaved) == 1
        status = harness.latest_diagnostics()
        assert level(status) == 1 and values(status)['unsaved_models'] == '1'
        assert 'not saved yet' in status.message
        # Its dictionary returns before the file could be written: the newest model is used.
        harness.announce(texton_dictionary(1))
        assert node.online.status().training_samples == 60 and not node.store.unsaved
        model_a.rmdir()
        assert harness.spin_until(model_a.is_file, timeout=5)  # written by autosave now
        # Kept in memory while on another dictionary: written once the path is writable.
        harness.announce(texton_dictionary(2))
        model_b = harness.model_file()
        model_b.mkdir()
        harness.fly_approach(0.0, 10.0, dictionary=OTHER_DICTIONARY)
        harness.announce(texton_dictionary(1))  # the save of the OTHER model fails again
        assert node.store.unsaved and model_b.is_dir()
        assert node.online.status().training_samples == 60
        model_b.rmdir()
        assert harness.spin_until(lambda: not node.store.unsaved, timeout=5)
        saved = load_model(model_b, OTHER_DICTIONARY)
        assert saved.learners['front'].training_samples == 30
    finally:
        harness.close()
