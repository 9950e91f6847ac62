"""Known-answer texton histograms on constructed images."""

import numpy as np
import pytest
from delfly_ssl_learner.core import (
    HistogramExtractor,
    ImageError,
    RegionSpec,
    TextonDictionary,
    default_regions,
    image_from_buffer,
)
from delfly_ssl_learner.core.errors import ConfigurationError

pytestmark = pytest.mark.unit

RED, GREEN, BLUE, BLACK = (255, 0, 0), (0, 255, 0), (0, 0, 255), (0, 0, 0)


def flat_dictionary(*colours, patch=5):
    textons = np.array([np.full((patch, patch, 3), c, dtype=np.float32) for c in colours])
    return TextonDictionary(textons)


def halves(left, right, width=128, height=96):
    image = np.zeros((height, width, 3), dtype=np.uint8)
    image[:, : width // 2] = left
    image[:, width // 2 :] = right
    return image


def test_halves_known_answer_regions_follow_camera_yaw():
    dictionary = flat_dictionary(RED, GREEN, BLUE, BLACK)
    extractor = HistogramExtractor(dictionary)
    hist = extractor.compute(halves(RED, GREEN), 'rgb8')
    np.testing.assert_allclose(hist['full'].bins, [0.5, 0.5, 0, 0])
    # Flight direction lies in the right half: `front` sees only the right (green) part.
    np.testing.assert_allclose(hist['front'].bins, [0, 1, 0, 0])
    np.testing.assert_allclose(hist['left'].bins, [1, 0, 0, 0])
    assert all(h.num_patches == 280 for h in hist.values())  # 20 × 14, the default off board


def test_bgr_and_mono_inputs_are_matched_in_rgb():
    dictionary = flat_dictionary(RED, BLUE, (128, 128, 128), (255, 255, 255))
    extractor = HistogramExtractor(dictionary, regions=(RegionSpec('full', 0, 1),))
    bgr_red = np.zeros((96, 128, 3), dtype=np.uint8)
    bgr_red[:, :, 2] = 255  # red in BGR order
    np.testing.assert_allclose(extractor.compute_bins(bgr_red, 'bgr8')[0], [1, 0, 0, 0])
    np.testing.assert_allclose(extractor.compute_bins(bgr_red, 'rgb8')[0], [0, 1, 0, 0])
    grey = np.full((96, 128), 130, dtype=np.uint8)
    np.testing.assert_allclose(extractor.compute_bins(grey, 'mono8')[0], [0, 0, 1, 0])
    np.testing.assert_allclose(extractor.compute_bins(grey[:, :, None], 'mono8')[0], [0, 0, 1, 0])


def test_frequencies_count_patches_by_grid_position():
    # Ten columns of patches (the camera board's 10 × 7); paint the first three blue.
    dictionary = flat_dictionary(RED, BLUE)
    extractor = HistogramExtractor(dictionary, regions=(RegionSpec('full', 0, 1),), grid=(10, 7))
    _, xs = extractor.patch_origins(96, 128)[0]
    image = np.zeros((96, 128, 3), dtype=np.uint8)
    image[:] = RED
    blue_columns = sorted(set(xs.tolist()))[:3]
    for x in blue_columns:
        image[:, x : x + 5] = BLUE
    np.testing.assert_allclose(extractor.compute_bins(image, 'rgb8')[0], [0.7, 0.3])


def naive_histogram(image, dictionary, origins):
    """Per-patch loop reference (what the vectorised code must equal)."""
    p = dictionary.patch_size
    result = []
    for ys, xs in origins:
        counts = np.zeros(dictionary.num_textons)
        for y, x in zip(ys, xs, strict=True):
            patch = image[y : y + p, x : x + p].astype(np.float64)
            dists = ((dictionary.textons.astype(np.float64) - patch) ** 2).sum(axis=(1, 2, 3))
            counts[int(np.argmin(dists))] += 1
        result.append(counts / len(ys))
    return np.array(result)


@pytest.mark.parametrize('size', [(96, 128), (48, 64), (240, 320), (31, 40)])
def test_vectorised_equals_per_patch_loop_on_random_images(size):
    rng = np.random.default_rng(size[0])
    dictionary = TextonDictionary(np.rint(rng.uniform(0, 255, (24, 5, 5, 3))))
    extractor = HistogramExtractor(dictionary)
    image = rng.integers(0, 256, (*size, 3), dtype=np.uint8)
    expected = naive_histogram(image, dictionary, extractor.patch_origins(*size))
    np.testing.assert_array_equal(extractor.compute_bins(image, 'rgb8'), expected)
    np.testing.assert_allclose(extractor.compute_bins(image, 'rgb8').sum(axis=1), 1.0)


def test_random_sampling_sums_to_one_and_stays_in_region():
    dictionary = flat_dictionary(RED, GREEN)
    extractor = HistogramExtractor(dictionary, sampling='random', seed=3)
    hist = extractor.compute(halves(RED, GREEN), 'rgb8')
    np.testing.assert_allclose(hist['front'].bins, [0, 1])  # never samples the red half
    np.testing.assert_allclose(hist['left'].bins, [1, 0])
    assert hist['full'].bins.sum() == pytest.approx(1.0)
    assert 0 < hist['full'].bins[0] < 1


def test_split_fraction_is_a_parameter():
    regions = default_regions(front_split=0.75)
    extractor = HistogramExtractor(flat_dictionary(RED, GREEN), regions=regions)
    hist = extractor.compute(halves(RED, GREEN), 'rgb8')
    np.testing.assert_allclose(hist['left'].bins, [2 / 3, 1 / 3], atol=0.11)
    np.testing.assert_allclose(hist['front'].bins, [0, 1])
    with pytest.raises(ConfigurationError):
        default_regions(1.0)


@pytest.mark.parametrize(
    ('image', 'encoding'),
    [
        (np.zeros((96, 128, 3), dtype=np.uint8), 'rgba8'),
        (np.zeros((96, 128, 3), dtype=np.float32), 'rgb8'),
        (np.zeros((96, 128), dtype=np.uint8), 'rgb8'),
        (np.zeros((96, 128, 3), dtype=np.uint8), 'mono8'),
        (np.zeros((3, 3, 3), dtype=np.uint8), 'rgb8'),  # smaller than a patch
    ],
)
def test_bad_images_are_refused_with_image_error(image, encoding):
    extractor = HistogramExtractor(flat_dictionary(RED, GREEN))
    with pytest.raises(ImageError):
        extractor.compute(image, encoding)


def test_image_from_buffer_honours_step_padding_and_refuses_short_buffers():
    height, width, step = 4, 6, 20  # 18 bytes of pixels + 2 bytes padding per row
    raw = np.arange(height * step, dtype=np.uint8)
    image = image_from_buffer(raw.tobytes(), height, width, step, 'rgb8')
    assert image.shape == (4, 6, 3)
    assert image[1, 0, 0] == 20 and image[3, 5, 2] == 3 * 20 + 17
    with pytest.raises(ImageError):
        image_from_buffer(raw.tobytes()[:-1], height, width, step, 'rgb8')
    with pytest.raises(ImageError):
        image_from_buffer(raw.tobytes(), height, width, 10, 'rgb8')
    with pytest.raises(ImageError):
        image_from_buffer(raw.tobytes(), height, width, step, 'yuv422')


def test_each_kind_of_bad_buffer_has_its_own_error_type_and_reason():
    """Nodes count rejections by `reason`, which the type carries (not the message text)."""
    from delfly_ssl_learner.core import errors

    raw = np.zeros((4, 6, 3), dtype=np.uint8).tobytes()
    cases = [
        ((raw, 4, 6, 18, 'yuv422'), errors.ImageEncodingError, 'encoding'),
        ((raw, 0, 6, 18, 'rgb8'), errors.EmptyImageError, 'empty'),
        ((raw, 4, 6, 10, 'rgb8'), errors.ImageStepError, 'step'),
        ((raw[:-1], 4, 6, 18, 'rgb8'), errors.ImageBufferError, 'size'),
    ]
    for args, error_type, reason in cases:
        with pytest.raises(error_type) as raised:
            image_from_buffer(*args)
        assert raised.value.reason == reason and isinstance(raised.value, ImageError)
    assert ImageError('other').reason == 'image'


def test_image_from_buffer_views_the_message_buffer_without_a_copy():
    # rclpy hands sensor_msgs/Image.data over as an array.array('B'): the pixels the
    # histogram node matches are a view of it, not a copy (bench/README.md, live latency).
    import array

    height, width, step = 3, 4, 16
    raw = array.array('B', range(step * height))
    image = image_from_buffer(raw, height, width, step, 'rgb8')
    assert np.shares_memory(image, np.frombuffer(raw, dtype=np.uint8))
    raw[step + 3] = 200  # row 1, pixel 1, red
    assert image[1, 1, 0] == 200
    mono = image_from_buffer(raw, height, width, step, 'mono8')
    assert np.shares_memory(mono, np.frombuffer(raw, dtype=np.uint8))
