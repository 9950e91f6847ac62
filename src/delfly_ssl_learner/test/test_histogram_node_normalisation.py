"""The histogram node's `normalisation` parameter over real DDS in a private context: the
in-flight dictionary is learned with it and its file records it, a saved dictionary of another
normalisation is not reused, a dictionary file of another normalisation is refused at start,
and the published histograms of an image and of the same image dimmed agree."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from delfly_runtime.params import ParameterValidationError
from delfly_runtime.qos import RELIABLE, SENSOR_DATA
from delfly_ssl_learner.core.textons import (
    DEFAULT_NORMALISATION,
    IN_FLIGHT_FILE,
    learn_dictionary,
    load_dictionary,
    save_dictionary,
)
from delfly_ssl_learner.histogram_node import PARAMS, HistogramNode
from node_harness import Harness
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image

from delfly_ssl_msgs.msg import TextonHistogramArray

pytestmark = pytest.mark.node


def scene(index: int) -> np.ndarray:
    rng = np.random.default_rng(index % 4)
    blocks = rng.integers(40, 200, (8, 10, 3)).repeat(12, axis=0).repeat(13, axis=1)[:96, :128]
    return np.clip(blocks + rng.integers(0, 30, blocks.shape), 0, 255).astype(np.uint8)


def image_msg(stamp: float, pixels: np.ndarray) -> Image:
    msg = Image(height=pixels.shape[0], width=pixels.shape[1], encoding='rgb8')
    msg.step = pixels.shape[1] * 3
    msg.data = pixels.tobytes()
    msg.header.stamp = Time(sec=int(stamp), nanosec=int(round((stamp % 1) * 1e9)))
    return msg


def node(context, directory, **overrides) -> HistogramNode:
    values = {
        'dictionary_directory': str(directory),
        'in_flight_seconds': 1.0,
        'in_flight_textons': 6,
        'in_flight_patches_per_frame': 30,
        **overrides,
    }
    return HistogramNode(
        context=context,
        parameter_overrides=[Parameter(name, value=value) for name, value in values.items()],
    )


class Camera:
    def __init__(self, harness: Harness) -> None:
        self.harness = harness
        self.histograms: list[TextonHistogramArray] = []
        harness.probe.create_subscription(
            TextonHistogramArray, 'textons/histograms', self.histograms.append, RELIABLE
        )
        self.publisher = harness.probe.create_publisher(Image, 'camera/image_raw', SENSOR_DATA)
        assert harness.spin_until(lambda: self.publisher.get_subscription_count() > 0)

    def send(self, stamp: float, pixels: np.ndarray) -> None:
        before = self.harness.node.images
        self.publisher.publish(image_msg(stamp, pixels))
        assert self.harness.spin_until(lambda: self.harness.node.images > before)


def test_the_parameter_is_the_cores_option() -> None:
    (spec,) = [spec for spec in PARAMS if spec.name == 'normalisation']
    from delfly_ssl_learner.core.textons import InFlightSettings

    field = InFlightSettings.__dataclass_fields__['normalisation']
    assert spec.default == field.default and spec.description == field.metadata['description']


def test_in_flight_learning_records_the_normalisation_and_another_is_not_reused(
    context, tmp_path
) -> None:
    harness = Harness(context, node(context, tmp_path, normalisation='patch_gain'))
    camera = Camera(harness)
    path = tmp_path / 'default' / IN_FLIGHT_FILE
    try:
        for index in range(11):
            camera.send(index / 10, scene(index))
        assert harness.spin_until(path.exists, timeout=30)
    finally:
        harness.close()
    saved = load_dictionary(path)
    assert saved.normalisation == 'patch_gain'
    # The next start with raw patches learns anew: no histograms from the first image.
    harness = Harness(context, node(context, tmp_path))
    camera = Camera(harness)
    try:
        camera.send(0.0, scene(0))
        harness.spin_for(0.5)
        assert not camera.histograms
    finally:
        harness.close()
    # With the same normalisation the saved one is reused: histograms from the first image.
    harness = Harness(context, node(context, tmp_path, normalisation='patch_gain'))
    camera = Camera(harness)
    try:
        camera.send(0.0, scene(0))
        assert harness.spin_until(lambda: camera.histograms)
        assert camera.histograms[0].dictionary_id == saved.dictionary_id
    finally:
        harness.close()


def test_a_dictionary_file_of_another_normalisation_is_refused_and_its_own_is_invariant(
    context, tmp_path
) -> None:
    dictionary = learn_dictionary(
        [scene(i) for i in range(4)], 8, method='kmeans', normalisation='patch_gain'
    )
    path = tmp_path / 'room.json'
    save_dictionary(dictionary, path)
    with pytest.raises(
        ParameterValidationError, match=f"normalised 'patch_gain', not '{DEFAULT_NORMALISATION}'"
    ):
        node(context, tmp_path, dictionary_mode='file', dictionary_file=str(path))
    harness = Harness(
        context,
        node(
            context,
            tmp_path,
            dictionary_mode='file',
            dictionary_file=str(path),
            normalisation='patch_gain',
            grid_columns=20,
            grid_rows=14,
        ),
    )
    camera = Camera(harness)
    try:
        # Read-only: the normalisation belongs to the dictionary.
        change = Parameter('normalisation', value='none')
        assert not harness.node.set_parameters([change])[0].successful
        image = scene(1)
        camera.send(0.0, image)
        camera.send(0.1, np.clip(np.rint(image * 0.6), 0, 255).astype(np.uint8))
        assert harness.spin_until(lambda: len(camera.histograms) == 2)
    finally:
        harness.close()
    bright, dim = (
        np.array([h.bins for h in msg.histograms], dtype=np.float64) for msg in camera.histograms
    )
    assert 0.5 * np.abs(bright - dim).sum(axis=1).max() <= 0.05


def test_a_following_balance_gives_the_histograms_live_that_it_gives_offline(
    context, tmp_path
) -> None:
    """frame_gain_balance carries a balance from image to image, from the collection into the
    frozen dictionary's flight: the node publishes, frame for frame, the bins the offline
    path (core.in_flight, as the room suite and `delfly evaluate` use it) computes from the
    same images, while the light's level and colour change under it."""
    from delfly_ssl_learner.core.in_flight import FROZEN, InFlightDictionary, in_flight_histograms
    from delfly_ssl_learner.core.textons import InFlightSettings

    def lit_scene(index: int) -> np.ndarray:
        light = np.array([1.0 + 0.03 * index, 1.0, 1.0 - 0.02 * index]) * (0.6 + 0.05 * index)
        return np.clip(np.rint(scene(index) * light), 0, 255).astype(np.uint8)

    values = {'normalisation': 'frame_gain_balance'}
    harness = Harness(context, node(context, tmp_path, **values))
    camera = Camera(harness)
    try:
        for index in range(11):  # 1.0 s: the collection is complete
            camera.send(index / 10, lit_scene(index))
        assert harness.spin_until(lambda: harness.node.in_flight.state == FROZEN, timeout=30)
        for index in range(11, 17):
            camera.send(index / 10, lit_scene(index))
        assert harness.spin_until(lambda: len(camera.histograms) == 6)
    finally:
        harness.close()
    offline = InFlightDictionary(
        InFlightSettings.from_parameters(
            {
                'in_flight_seconds': 1.0,
                'in_flight_textons': 6,
                'in_flight_patches_per_frame': 30,
                **values,
            }
        )
    )
    frames = ((index / 10, lit_scene(index), 'rgb8') for index in range(17))
    expected = list(in_flight_histograms(frames, offline))
    assert len(expected) == 6
    for message, (_, bins, dictionary_id) in zip(camera.histograms, expected, strict=True):
        assert message.dictionary_id == dictionary_id
        for histogram in message.histograms:
            np.testing.assert_allclose(histogram.bins, bins[histogram.region], atol=1e-6)
