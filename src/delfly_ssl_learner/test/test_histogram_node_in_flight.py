"""The histogram node's in-flight dictionary over real DDS in a private context: nothing is
published until the dictionary is learned and frozen, then histograms carry its id and the
dictionary is latched on textons/dictionary; the file it saves is reused at the next start."""

from __future__ import annotations

import json

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from delfly_runtime.params import ParameterValidationError
from delfly_runtime.qos import DIAGNOSTICS, DICTIONARY, RELIABLE, SENSOR_DATA
from delfly_ssl_learner.core.in_flight import FROZEN, InFlightDictionary, in_flight_histograms
from delfly_ssl_learner.core.textons import IN_FLIGHT_FILE, InFlightSettings, load_dictionary
from delfly_ssl_learner.histogram_node import PARAMS, HistogramNode
from diagnostic_msgs.msg import DiagnosticArray
from node_harness import Harness
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image

from delfly_ssl_msgs.msg import TextonDictionary, TextonHistogramArray

pytestmark = pytest.mark.node

SECONDS = 1.0  # of image stamps to learn from: 11 frames at 10 Hz
TEXTONS = 6


def scene(index: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (4, 5, 3))
    blocks = np.roll(base, index, axis=1).repeat(24, axis=0).repeat(24, axis=1)
    return np.clip(blocks + rng.integers(0, 20, blocks.shape), 0, 255).astype(np.uint8)


ENCODINGS = ('rgb8', 'bgr8', 'mono8')


def frame(index: int, stamp: float | None = None) -> tuple[float, np.ndarray, str]:
    """Frame `index` at 10 Hz, its encoding cycling through rgb8, bgr8 and mono8."""
    encoding = ENCODINGS[index % 3]
    pixels = scene(index)
    if encoding == 'bgr8':
        pixels = pixels[:, :, ::-1].copy()
    elif encoding == 'mono8':
        pixels = pixels[:, :, 1].copy()
    return (index / 10 if stamp is None else stamp), pixels, encoding


def image_msg(stamp: float, pixels: np.ndarray, encoding: str) -> Image:
    msg = Image(height=pixels.shape[0], width=pixels.shape[1], encoding=encoding)
    msg.step = pixels.shape[1] * (1 if pixels.ndim == 2 else 3)
    msg.data = pixels.tobytes()
    msg.header.stamp = Time(sec=int(stamp), nanosec=int(round((stamp % 1) * 1e9)))
    return msg


def in_flight_node(context, directory, namespace: str = '', **overrides) -> HistogramNode:
    values = {
        'dictionary_directory': str(directory),
        'in_flight_seconds': SECONDS,
        'in_flight_textons': TEXTONS,
        'in_flight_patches_per_frame': 30,
        'diagnostics_period': 0.2,
        **overrides,
    }
    return HistogramNode(
        context=context,
        namespace=namespace,
        parameter_overrides=[Parameter(name, value=value) for name, value in values.items()],
    )


class Flight:
    """A harnessed node with a camera, and what it publishes."""

    def __init__(self, harness: Harness) -> None:
        self.harness = harness
        probe = harness.probe
        prefix = harness.node.get_namespace().rstrip('/')  # the probe is at the root
        self.histograms: list[TextonHistogramArray] = []
        self.dictionaries: list[TextonDictionary] = []
        self.diagnostics: list[DiagnosticArray] = []
        probe.create_subscription(
            TextonHistogramArray, f'{prefix}/textons/histograms', self.histograms.append, RELIABLE
        )
        probe.create_subscription(
            TextonDictionary, f'{prefix}/textons/dictionary', self.dictionaries.append, DICTIONARY
        )
        probe.create_subscription(
            DiagnosticArray, f'{prefix}/diagnostics', self.diagnostics.append, DIAGNOSTICS
        )
        self.camera = probe.create_publisher(Image, f'{prefix}/camera/image_raw', SENSOR_DATA)
        assert harness.spin_until(lambda: self.camera.get_subscription_count() > 0)

    def send(self, stamp: float, pixels: np.ndarray, encoding: str) -> None:
        before = self.harness.node.images
        self.camera.publish(image_msg(stamp, pixels, encoding))
        assert self.harness.spin_until(lambda: self.harness.node.images > before)

    def status(self) -> dict[str, str]:
        latest = self.diagnostics[-1].status[0]
        return {'message': latest.message, **{kv.key: kv.value for kv in latest.values}}


def test_nothing_is_published_until_frozen_then_histograms_carry_the_new_id(
    context, tmp_path
) -> None:
    harness = Harness(context, in_flight_node(context, tmp_path))
    flight = Flight(harness)
    node = harness.node
    try:
        assert harness.spin_until(lambda: flight.diagnostics)
        assert flight.status()['dictionary_state'] == 'collecting'
        for index in range(6):
            flight.send(*frame(index))
        harness.spin_until(
            lambda: (
                'collected_seconds' in flight.status()
                and float(flight.status()['collected_seconds']) >= 0.5
            )
        )
        assert flight.status()['message'].startswith('collecting the in-flight dictionary: 0.5/1')
        for index in range(6, 11):  # 1.0 s after the first: collection complete
            flight.send(*frame(index))
        assert harness.spin_until(lambda: node.in_flight.state == FROZEN, timeout=30)
        assert flight.histograms == [] and node.published == 0
        assert node.in_flight.frames_before_frozen == 11
        for index in range(11, 17):
            flight.send(*frame(index))
        assert harness.spin_until(lambda: len(flight.histograms) == 6)
        assert harness.spin_until(lambda: len(flight.dictionaries) == 1)
        saved = load_dictionary(tmp_path / 'default' / IN_FLIGHT_FILE)  # root namespace
        announced = flight.dictionaries[0]
        assert announced.dictionary_id == saved.dictionary_id
        assert {msg.dictionary_id for msg in flight.histograms} == {saved.dictionary_id}
        assert [
            msg.header.stamp.sec * 10 + msg.header.stamp.nanosec // 100_000_000
            for msg in flight.histograms
        ] == list(range(11, 17))
        assert announced.source == 'in_flight' and announced.method == 'kmeans'
        assert (announced.num_textons, announced.patch_size) == (TEXTONS, 5)
        np.testing.assert_allclose(np.array(announced.textons), saved.textons.ravel())
        assert len(flight.histograms[0].histograms[0].bins) == TEXTONS
        # The same frames offline give the same dictionary: live and offline agree.
        offline = InFlightDictionary(
            InFlightSettings.from_parameters(
                {
                    'in_flight_seconds': SECONDS,
                    'in_flight_textons': TEXTONS,
                    'in_flight_patches_per_frame': 30,
                }
            )
        )
        list(in_flight_histograms((frame(i) for i in range(17)), offline))
        assert offline.dictionary.dictionary_id == saved.dictionary_id
        assert offline.frames_before_frozen == node.in_flight.frames_before_frozen
        # A subscriber that comes later still gets the (latched) dictionary.
        late: list[TextonDictionary] = []
        harness.probe.create_subscription(
            TextonDictionary, 'textons/dictionary', late.append, DICTIONARY
        )
        assert harness.spin_until(lambda: late)
        assert late[0].dictionary_id == saved.dictionary_id
        assert harness.spin_until(lambda: flight.status()['dictionary_state'] == 'frozen')
        status = flight.status()
        assert status['dictionary_id'] == saved.dictionary_id
        assert status['message'] == f'frozen, dictionary {saved.dictionary_id}'
        assert status['dictionary_source'] == 'in_flight, learned in this flight'
        assert float(status['learning_seconds']) > 0
    finally:
        harness.close()


def learn_once(context, directory, namespace: str = '', **overrides) -> str:
    """Start a node, fly it through the collection, return the frozen dictionary id."""
    harness = Harness(context, in_flight_node(context, directory, namespace, **overrides))
    flight = Flight(harness)
    try:
        for index in range(11):
            flight.send(*frame(index))
        assert harness.spin_until(lambda: harness.node.in_flight.state == FROZEN, timeout=30)
        return harness.node.in_flight.extractor.dictionary.dictionary_id
    finally:
        harness.close()


def test_a_second_start_reuses_the_saved_dictionary_and_relearn_replaces_it(
    context, tmp_path
) -> None:
    first = learn_once(context, tmp_path, '/delfly7')
    path = tmp_path / 'delfly7' / IN_FLIGHT_FILE
    assert load_dictionary(path).dictionary_id == first
    # Second start: frozen at once with the saved dictionary, histograms from the first image.
    harness = Harness(context, in_flight_node(context, tmp_path, '/delfly7'))
    flight = Flight(harness)
    try:
        assert harness.node.in_flight.state == FROZEN
        flight.send(*frame(0))
        assert harness.spin_until(lambda: flight.histograms and flight.dictionaries)
        assert flight.histograms[0].dictionary_id == first
        assert flight.dictionaries[0].dictionary_id == first
        assert harness.spin_until(lambda: flight.diagnostics)
        assert flight.status()['dictionary_source'] == f'in_flight, reused from {path}'
    finally:
        harness.close()
    # relearn_dictionary (another seed, so another dictionary): the saved one is kept aside.
    second = learn_once(context, tmp_path, '/delfly7', relearn_dictionary=True, seed=5)
    assert second != first
    assert load_dictionary(path).dictionary_id == second
    assert load_dictionary(path.with_name(f'{IN_FLIGHT_FILE}.{first}')).dictionary_id == first
    # Settings that ask for another dictionary (R = 7) do not reuse the saved one either.
    third = learn_once(context, tmp_path, '/delfly7', in_flight_textons=7)
    assert load_dictionary(path).num_textons == 7 and third not in (first, second)
    assert not (tmp_path / 'default').exists()  # another vehicle's folder was never touched


def test_a_damaged_saved_dictionary_is_kept_aside_and_a_new_one_learned(context, tmp_path) -> None:
    path = tmp_path / 'default' / IN_FLIGHT_FILE
    path.parent.mkdir(parents=True)
    path.write_text('{"format": "delfly-ssl-textons", "trunc')
    learned = learn_once(context, tmp_path)
    assert load_dictionary(path).dictionary_id == learned
    (kept,) = path.parent.glob(f'{IN_FLIGHT_FILE}.refused-*')  # as refused models are kept
    assert kept.read_text().endswith('"trunc')


def test_time_going_backwards_before_the_freeze_restarts_the_collection(context, tmp_path) -> None:
    harness = Harness(context, in_flight_node(context, tmp_path))
    flight = Flight(harness)
    try:
        for index in range(8):  # 0.0 .. 0.7 s
            flight.send(*frame(index, stamp=100 + index / 10))
        for index in range(8):  # the bag looped: 1.0 s of stamps needed from its new start
            flight.send(*frame(index))
        assert (
            harness.node.in_flight.state != FROZEN
            and harness.node.in_flight.collector.restarts == 1
        )
        for index in range(8, 11):
            flight.send(*frame(index))
        assert harness.spin_until(lambda: harness.node.in_flight.state == FROZEN, timeout=30)
        assert harness.node.in_flight.collector.frames == 11
    finally:
        harness.close()
    # What was learned is the dictionary of the 11 frames after the restart.
    fresh = tmp_path / 'fresh'
    assert (
        learn_once(context, fresh)
        == load_dictionary(tmp_path / 'default' / IN_FLIGHT_FILE).dictionary_id
    )


def test_bad_images_while_collecting_are_counted_and_the_node_keeps_collecting(
    context, tmp_path
) -> None:
    harness = Harness(context, in_flight_node(context, tmp_path))
    flight = Flight(harness)
    try:
        flight.send(0.0, scene(0), 'yuv422')  # unknown encoding
        flight.send(0.05, scene(0)[:3, :3].copy(), 'rgb8')  # smaller than a texton
        assert harness.node.rejections.counts == {'encoding': 1, 'image': 1}
        for index in range(11):
            flight.send(*frame(index))
        assert harness.spin_until(lambda: harness.node.in_flight.state == FROZEN, timeout=30)
    finally:
        harness.close()


def test_bad_dictionary_settings_are_refused(context, tmp_path) -> None:
    for bad in (
        {'dictionary_mode': 'magic'},
        {'in_flight_seconds': -1.0},
        {'in_flight_seconds': float('nan')},
        {'in_flight_textons': 0},
        {'in_flight_method': 'som'},
        {'in_flight_patches_per_frame': 0},
        {'dictionary_file': str(tmp_path / 'room.json')},  # a file, but in_flight mode
        {'dictionary_mode': 'file', 'dictionary_file': str(tmp_path / 'missing.json')},
    ):
        with pytest.raises(ParameterValidationError):
            in_flight_node(context, tmp_path, **bad)
    node = in_flight_node(context, tmp_path)
    try:
        # Fixed at start: changing how the dictionary is made mid-flight is refused.
        for name, value in (('in_flight_seconds', 5.0), ('dictionary_mode', 'file')):
            assert not node.set_parameters([Parameter(name, value=value)])[0].successful
        assert node.set_parameters([Parameter('grid_columns', value=4)])[0].successful
    finally:
        node.destroy_node()
    assert not any(tmp_path.iterdir())  # nothing was written by nodes that never learned


def test_the_announcement_is_repeated_every_announce_period(context, tmp_path) -> None:
    """Latched and repeated (a learner whose DDS missed the latched copy gets a repeat); with
    announce_period 0, once only."""
    for period, wanted in ((0.2, 3), (0.0, 1)):
        node = in_flight_node(context, tmp_path, dictionary_mode='file', announce_period=period)
        harness = Harness(context, node)
        flight = Flight(harness)
        try:
            assert harness.spin_until(lambda f=flight, w=wanted: len(f.dictionaries) >= w)
            harness.spin_for(1.0)
            ids = {msg.dictionary_id for msg in flight.dictionaries}
            assert len(ids) == 1 and (len(flight.dictionaries) == 1) == (period == 0.0)
            assert (node.announcement.repeats == 0) == (period == 0.0)
        finally:
            harness.close()


def test_file_mode_announces_its_dictionary_and_publishes_from_the_first_image(
    context, tmp_path
) -> None:
    harness = Harness(context, in_flight_node(context, tmp_path, dictionary_mode='file'))
    flight = Flight(harness)
    try:
        flight.send(*frame(0))
        assert harness.spin_until(lambda: flight.histograms and flight.dictionaries)
        announced = flight.dictionaries[0]
        assert announced.source.endswith('textons_default.json')
        assert announced.num_textons == 48 and announced.method == 'competitive'
        assert flight.histograms[0].dictionary_id == announced.dictionary_id
        assert not any(tmp_path.iterdir())
    finally:
        harness.close()


def test_the_node_defaults_are_the_core_in_flight_defaults() -> None:
    defaults = {spec.name: spec.default for spec in PARAMS}
    assert defaults['dictionary_mode'] == 'in_flight'
    assert InFlightSettings.from_parameters(defaults) == InFlightSettings()
    assert defaults['in_flight_seconds'] == 30.0 and defaults['in_flight_textons'] == 48
    assert defaults['dictionary_directory'] == '~/.local/share/delfly_ssl/models'
    assert json.dumps(defaults)  # every default is a plain typed value


def test_time_going_backwards_while_learning_discards_that_learn(context, tmp_path) -> None:
    # Competitive learning over 30,000 patches takes about a second: time to send an image.
    harness = Harness(
        context,
        in_flight_node(
            context,
            tmp_path,
            in_flight_seconds=0.2,
            in_flight_method='competitive',
            in_flight_patches_per_frame=10_000,
        ),
    )
    flight = Flight(harness)
    node = harness.node
    try:
        for index in range(3):  # 50.0 .. 50.2 s: complete, learning starts
            flight.send(*frame(index, stamp=50 + index / 10))
        assert node.in_flight.state == 'learning'
        flight.send(*frame(0))  # back to 0 s: a new flight's beginning
        assert node.in_flight.state == 'collecting' and node.in_flight.collector.restarts == 1
        harness.spin_for(2.0)  # the stale learn ends and is thrown away
        assert node.in_flight.state == 'collecting' and flight.dictionaries == []
        assert not (tmp_path / 'default' / IN_FLIGHT_FILE).exists()
        for index in range(1, 3):
            flight.send(*frame(index))
        assert harness.spin_until(lambda: node.in_flight.state == FROZEN, timeout=60)
        assert harness.spin_until(lambda: flight.dictionaries)
        saved = load_dictionary(tmp_path / 'default' / IN_FLIGHT_FILE)
        assert flight.dictionaries[0].dictionary_id == saved.dictionary_id
        assert saved.parameters['frames'] == 3 and saved.method == 'competitive'
    finally:
        harness.close()


def test_a_lens_cap_dictionary_is_not_kept_and_diagnostics_say_why(context, tmp_path) -> None:
    """Issue 20: black images for the whole collection made identical textons that were
    saved and reused. The node keeps collecting, publishes nothing, saves nothing, and says
    why; once the view is real its dictionary is learned, saved and used."""
    harness = Harness(context, in_flight_node(context, tmp_path))
    flight = Flight(harness)
    node = harness.node
    try:
        black = np.zeros((96, 120, 3), dtype=np.uint8)
        for index in range(11):
            flight.send(index / 10, black, 'rgb8')
        assert harness.spin_until(lambda: node.in_flight.quality_failures == 1, timeout=30)
        assert harness.spin_until(
            lambda: (
                bool(flight.diagnostics)
                and flight.status().get('dictionary_quality_failures') == '1'
            )
        )
        status = flight.status()
        assert status['dictionary_state'] == 'collecting'
        assert (
            'the last one learned was refused: the images have a contrast of 0.0'
            in (status['message'])
        )
        assert flight.diagnostics[-1].status[0].level == bytes([1])  # WARN
        assert not (tmp_path / 'default' / IN_FLIGHT_FILE).exists()
        assert flight.histograms == [] and flight.dictionaries == []
        for index in range(11, 22):  # the cap comes off
            flight.send(*frame(index, stamp=index / 10))
        assert harness.spin_until(lambda: node.in_flight.state == FROZEN, timeout=30)
        assert harness.spin_until(lambda: len(flight.dictionaries) == 1)
        assert load_dictionary(tmp_path / 'default' / IN_FLIGHT_FILE).dictionary_id == (
            flight.dictionaries[0].dictionary_id
        )
    finally:
        harness.close()
