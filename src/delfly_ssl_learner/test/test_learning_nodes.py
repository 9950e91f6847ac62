"""Histogram and learner nodes over real DDS in a private context: images in, histograms
out; histograms, announcements and near collisions in, estimates, status, diagnostics and
model files out; services and parameters over their ROS interfaces; bad input on every topic
counted while the nodes keep working. The learner's model lifecycle itself (switches,
autoload, autosave, refused files) is the learning session's: test_core_session.py."""

from __future__ import annotations

import array
import math
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from delfly_runtime.params import ParameterValidationError
from delfly_runtime.qos import DIAGNOSTICS, RELIABLE, SENSOR_DATA, STATUS
from delfly_runtime.qos import DICTIONARY as DICTIONARY_QOS
from delfly_ssl_learner.core.model_file import load_model
from delfly_ssl_learner.core.textons import TextonDictionary as CoreTextonDictionary
from delfly_ssl_learner.histogram_node import HistogramNode
from delfly_ssl_learner.learner_node import LearnerNode
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from node_harness import Harness
from rcl_interfaces.srv import SetParameters
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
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

pytestmark = pytest.mark.node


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
        assert rgb.dictionary_id == node.in_flight.extractor.dictionary.dictionary_id
        assert [h.region for h in rgb.histograms] == ['full', 'front', 'left']
        for histogram in rgb.histograms:
            extractor = node.in_flight.extractor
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
        assert (
            node.in_flight.extractor.patches_per_region
            == 4 * node.get_parameter('grid_rows').value
        )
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
        assert self.spin_until(lambda: self.node.session.started)  # cleaned, autoloaded

    def announce(self, dictionary: CoreTextonDictionary) -> None:
        """Publish the latched dictionary announcement and wait until the learner uses it."""
        self.dictionary.publish(announcement(dictionary))
        expected = dictionary.dictionary_id
        assert self.spin_until(lambda: self.node.session.online.dictionary_id == expected)

    def latest_diagnostics(self) -> DiagnosticStatus:
        """A diagnostics status surely published after this call (the first new one may
        have been on its way already)."""
        count = len(self.diagnostics)
        assert self.spin_until(lambda: len(self.diagnostics) > count + 1)
        return self.diagnostics[-1]

    def model_file(self) -> Path:
        path = self.node.session.model_path()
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
        samples = self.node.session.online.labelled_total
        self.near.publish(collision)
        assert self.spin_until(lambda: self.node.session.online.labelled_total > samples)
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
        assert harness.node.session.online.near_collisions == 4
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
        store = harness.node.session.online.learners['front'].store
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
        online = harness.node.session.online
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
        own = tmp_path / 'default'  # this vehicle's folder: service paths are taken in there
        assert (own / 'flight1.json').exists()
        for bad in ('../x.json', '../delfly2/x.json'):
            escape = harness.call(SaveModel, 'learner/save', SaveModel.Request(path=bad))
            assert not escape.success and 'outside the model directory' in escape.message
        assert not (tmp_path / 'x.json').exists() and not (tmp_path.parent / 'x.json').exists()
        # Issue 20: `x\0y.json` was saved as `x` (the NUL ends the string on its way).
        cut = harness.call(SaveModel, 'learner/save', SaveModel.Request(path='x\0y.json'))
        assert not cut.success and 'ends in .json' in cut.message, cut.message
        assert not (own / 'x').exists() and not (tmp_path / 'x').exists()
        absolute = harness.call(LoadModel, 'learner/load', LoadModel.Request(path='/etc/passwd'))
        assert not absolute.success

        reset = harness.call(Trigger, 'learner/reset', Trigger.Request())
        assert reset.success and harness.node.session.online.labelled_total == 0
        (own / 'forged.json').write_text('{"format": "delfly-ssl-model", "sha256": "00"}')
        forged = harness.call(LoadModel, 'learner/load', LoadModel.Request(path='forged.json'))
        assert not forged.success and 'unchanged' in forged.message
        loaded = harness.call(LoadModel, 'learner/load', LoadModel.Request(path='flight1.json'))
        assert loaded.success, loaded.message
        assert harness.node.session.online.status().training_samples == 30
        assert harness.node.session.online.near_collisions == 1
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
        assert harness.node.session.online.dictionary_id == DICTIONARY
    finally:
        harness.close()


def test_tuning_parameters_are_set_over_the_parameter_service_and_describe_says_which(
    context, tmp_path
):
    """`param set /learner k 3` as any participant sends it: k, label_weight and the filter's
    time constant take effect on the model in use; capacity and buffer_size are read-only,
    and their descriptors say so (what `param describe` shows)."""
    from rcl_interfaces.srv import DescribeParameters

    harness = LearnerHarness(context, tmp_path)
    try:
        harness.fly_approach(0.0, 1.0)
        request = SetParameters.Request(
            parameters=[
                Parameter(name, value=value).to_parameter_msg()
                for name, value in (
                    ('k', 3),
                    ('label_weight', 0.4),
                    ('filter_time_constant', 0.8),
                    ('capacity', 100),
                )
            ]
        )
        results = harness.call(SetParameters, 'learner/set_parameters', request).results
        assert [r.successful for r in results] == [True, True, True, False], results
        assert 'read-only' in results[3].reason
        front = harness.node.session.online.learners['front']
        assert front.k == 3 and front.store.label_weight == 0.4
        assert harness.node.session.online._filters['front'].time_constant_s == 0.8
        assert front.capacity == 500
        names = ['k', 'label_weight', 'filter_time_constant', 'capacity', 'buffer_size']
        described = harness.call(
            DescribeParameters,
            'learner/describe_parameters',
            DescribeParameters.Request(names=names),
        ).descriptors
        assert [d.read_only for d in described] == [False, False, False, True, True]
    finally:
        harness.close()


def level(status: DiagnosticStatus) -> int:
    return int.from_bytes(status.level, 'little')


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_announcements_are_checked_and_histograms_before_one_are_refused_and_said(
    context, tmp_path
):
    harness = LearnerHarness(context, tmp_path, dictionary_id='')
    try:
        for index in range(3):
            harness.histograms.publish(histogram_array(1.0 + 0.1 * index, scene_bins(2.0)))
        online = harness.node.session.online
        assert harness.spin_until(lambda: online.counters.no_dictionary == 3)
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
        assert harness.node.session.online.dictionary_id is None
        harness.announce(texton_dictionary(1))
        # learner/status shows the expected dictionary before any frame of it arrived.
        assert harness.spin_until(
            lambda: harness.status and harness.status[-1].dictionary_id == DICTIONARY
        )
        harness.fly_approach(0.0, 2.0)
        assert harness.node.session.online.labelled_total == 30
        status = harness.latest_diagnostics()
        assert values(status)['dictionary_source'] == 'textons/dictionary'
        assert values(status)['estimates_published'] == '30'
        assert '3 histograms refused before the expected dictionary was known' in status.message
    finally:
        harness.close()


def test_a_configured_dictionary_ignores_other_announcements_and_counts_them(context, tmp_path):
    harness = LearnerHarness(context, tmp_path)  # dictionary_id: DICTIONARY
    try:
        harness.dictionary.publish(announcement(texton_dictionary(2)))
        assert harness.spin_until(
            lambda: harness.node.rejections.counts.get('dictionary_announcement') == 1
        )
        assert harness.node.session.announcements_ignored == 1
        assert harness.node.session.online.dictionary_id == DICTIONARY
        harness.fly_approach(0.0, 1.0)
    finally:
        harness.close()


def oversized_announcement(count: int, size: int) -> TextonDictionary:
    """A self-consistent announcement of `count` textons of `size` pixels (any size)."""
    textons = np.random.default_rng(count).integers(0, 256, (count, size, size, 3))
    real = CoreTextonDictionary(textons.astype(np.float32))
    msg = announcement(real)
    msg.textons = array.array('f', real.textons.astype(np.float32).tobytes())
    return msg


def test_announcements_are_bounded_and_a_strangers_is_held_while_estimates_flow(context, tmp_path):
    """Issue 20: a 2,000,000-texton (96 MB) or one-texton announcement was accepted, and any
    later announcement switched the learner away from the histograms that arrive."""
    harness = LearnerHarness(context, tmp_path, dictionary_id='')
    try:
        harness.announce(texton_dictionary(1))
        stamp = harness.fly_approach(0.0, 1.0)
        counts = harness.node.rejections.counts
        too_large = oversized_announcement(300, 16)  # 3.7 MB of texton values
        harness.dictionary.publish(too_large)
        assert harness.spin_until(lambda: counts.get('dictionary_announcement') == 1)
        harness.dictionary.publish(oversized_announcement(1, 5))  # one-bin histograms
        assert harness.spin_until(lambda: counts.get('dictionary_announcement') == 2)
        session = harness.node.session
        assert session.announcements_held == 0
        # Undecodable CDR of the right type: counted, nothing else.
        raw = harness.probe.create_publisher(
            TextonDictionary, 'textons/dictionary', DICTIONARY_QOS
        )
        raw.publish(serialize_message(announcement(texton_dictionary(3)))[:40])
        assert harness.spin_until(lambda: counts.get('dictionary_announcement') == 3)
        # A valid stranger's announcement: held; the genuine frames are still estimated.
        harness.dictionary.publish(announcement(texton_dictionary(2)))
        assert harness.spin_until(lambda: session.announcements_held == 1)
        harness.fly_approach(0.0, stamp + 1.0)
        assert session.online.dictionary_id == DICTIONARY
        assert len(harness.estimates) == 60 and session.online.labelled_total == 60
        status = harness.latest_diagnostics()
        assert values(status)['dictionary_announcements_held'] == '1'
        assert f'announced dictionaries not used ({OTHER_DICTIONARY})' in status.message
    finally:
        harness.close()


def test_the_learner_kind_changes_at_run_time_through_its_parameter(context, tmp_path):
    harness = LearnerHarness(context, tmp_path)  # knn_clustered
    try:
        harness.fly_approach(0.0, 1.0)
        clustered = harness.model_file()
        node = harness.node
        assert not node.set_parameters([Parameter('learner', value='svm')])[0].successful
        assert node.set_parameters([Parameter('learner', value='knn')])[0].successful
        # Switched on the I/O group: the clustered model saved, the knn one started fresh.
        assert harness.spin_until(lambda: node.session.online.config.learner == 'knn')
        assert clustered.exists() and node.session.model_state == 'fresh'
        assert harness.model_file().name == f'knn-{DICTIONARY}.json'
        harness.fly_approach(0.0, 5.0)
        assert harness.spin_until(
            lambda: harness.status and harness.status[-1].learner == 'knn', timeout=3
        )
        assert harness.estimates[-1].learner == 'knn'
    finally:
        harness.close()


def test_a_learner_whose_start_fails_ends_for_the_launcher_to_respawn(monkeypatch, tmp_path):
    """Issue 20: an error out of the start-up callback left the learner up with 0
    estimates. Any error there (here the model folder cannot be listed) ends the process
    with EXIT_STARTUP, which the launcher respawns."""
    import time

    from delfly_runtime.entry import run_node
    from delfly_runtime.exit_status import EXIT_STARTUP
    from delfly_ssl_learner.core.model_store import ModelStore

    def unreadable(self):
        raise OSError(5, 'Input/output error', str(self.directory))

    monkeypatch.setattr(ModelStore, 'clean_at_start', unreadable)
    deadline = time.monotonic() + 20.0
    nodes: list[LearnerNode] = []

    def factory() -> LearnerNode:
        nodes.append(
            LearnerNode(parameter_overrides=[Parameter('model_directory', value=str(tmp_path))])
        )
        return nodes[-1]

    status = run_node(factory, [], done=lambda node: time.monotonic() > deadline)
    assert status == EXIT_STARTUP and time.monotonic() < deadline
    assert nodes[0]._start.failed
