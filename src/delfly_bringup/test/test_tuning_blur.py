"""Pre-smoothing before texton matching (HistogramExtractor blur_sigma, histogram node)."""

from pathlib import Path

import numpy as np
import pytest
from delfly_ssl_learner.core import HistogramExtractor, RegionSpec, TextonDictionary
from delfly_ssl_learner.core.errors import ConfigurationError
from delfly_ssl_learner.core.histogram import gaussian_kernel, smooth_image

pytestmark = pytest.mark.node


def grey_dictionary(*levels, patch=5):
    textons = np.array([np.full((patch, patch, 3), v, dtype=np.float32) for v in levels])
    return TextonDictionary(textons)


def test_kernel_is_normalised_symmetric_and_widens_with_sigma():
    narrow, wide = gaussian_kernel(0.5), gaussian_kernel(2.0)
    assert narrow.sum() == pytest.approx(1.0) and wide.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(wide, wide[::-1])
    assert len(narrow) == 5 and len(wide) == 11
    assert wide.argmax() == len(wide) // 2


def test_smoothing_keeps_flat_images_and_averages_a_single_bright_pixel():
    flat = np.full((20, 30, 3), 77, dtype=np.uint8)
    np.testing.assert_array_equal(smooth_image(flat, 1.0), flat)
    spot = np.zeros((21, 21), dtype=np.uint8)
    spot[10, 10] = 255
    blurred = smooth_image(spot, 1.0)
    assert blurred.dtype == np.uint8 and blurred.shape == spot.shape
    taps = gaussian_kernel(1.0)
    assert blurred[10, 10] == round(255 * taps[len(taps) // 2] ** 2)
    assert blurred[10, 11] == blurred[11, 10] == blurred[10, 9] > 0
    assert blurred[0, 0] == 0


def test_blur_makes_texton_assignment_robust_to_pixel_noise():
    # Flat textons at 100 and 130 grey levels; the wall is at 105 with noise of 40 levels.
    # A raw 5x5 patch mean wanders past the 115 decision level now and then; smoothing
    # averages over more pixels, so (almost) every patch matches the texton of the wall.
    dictionary = grey_dictionary(100, 130)
    rng = np.random.default_rng(3)
    image = np.clip(105 + rng.normal(0, 40, (96, 128, 3)), 0, 255).astype(np.uint8)
    region = (RegionSpec('full', 0, 1),)
    raw = HistogramExtractor(dictionary, regions=region, grid=(40, 30))
    smooth = HistogramExtractor(dictionary, regions=region, grid=(40, 30), blur_sigma=1.0)
    wrong_raw = raw.compute_bins(image, 'rgb8')[0][1]
    wrong_smoothed = smooth.compute_bins(image, 'rgb8')[0][1]
    assert wrong_raw > 0.005
    assert wrong_smoothed < 0.5 * wrong_raw


def test_zero_blur_is_the_raw_image_and_bad_sigma_is_refused():
    dictionary = grey_dictionary(0, 128, 255)
    image = np.random.default_rng(0).integers(0, 256, (48, 64, 3)).astype(np.uint8)
    plain = HistogramExtractor(dictionary).compute_bins(image, 'rgb8')
    explicit = HistogramExtractor(dictionary, blur_sigma=0.0).compute_bins(image, 'rgb8')
    np.testing.assert_array_equal(plain, explicit)
    for bad in (-0.5, float('nan'), float('inf')):
        with pytest.raises(ConfigurationError, match='blur_sigma'):
            HistogramExtractor(dictionary, blur_sigma=bad)
    with pytest.raises(ConfigurationError, match='sigma'):
        gaussian_kernel(0.0)


def test_blur_works_on_mono8_and_bgr8_alike():
    dictionary = grey_dictionary(0, 128, 255)
    grey = np.random.default_rng(1).integers(0, 256, (48, 64)).astype(np.uint8)
    extractor = HistogramExtractor(dictionary, blur_sigma=1.5)
    colour = np.repeat(grey[..., None], 3, axis=2)
    np.testing.assert_array_equal(
        extractor.compute_bins(grey, 'mono8'), extractor.compute_bins(colour, 'bgr8')
    )


def test_histogram_node_passes_blur_sigma_to_its_extractor():
    from delfly_ssl_learner.histogram_node import PARAMS, make_extractor

    values = {spec.name: spec.default for spec in PARAMS}
    values['dictionary_mode'] = 'file'
    values['dictionary_file'] = str(
        Path(__file__).resolve().parents[2] / 'delfly_ssl_learner/config/textons_default.json'
    )
    assert isinstance(values['blur_sigma'], float)
    values['blur_sigma'] = 0.8
    assert make_extractor(values).blur_sigma == 0.8
    spec = next(spec for spec in PARAMS if spec.name == 'blur_sigma')
    assert spec.validate(-1.0) is not None and spec.validate(0.0) is None


def test_defaults_are_the_measured_ones_and_the_paper_is_a_preset():
    """Core, node and config file default to the measured settings (docs/defaults.md): 48
    textons learned in flight, 20 × 14 patches, no blur; the paper's R = 24 and 10 × 7 stay
    a preset (experiments/operating_point.py) and the camera board's dictionary file."""
    import yaml
    from delfly_bringup.experiments.operating_point import (
        PAPER_DICTIONARY,
        SIM_ROOM_DICTIONARY,
        paper_parameters,
    )
    from delfly_ssl_learner.core.histogram import DEFAULT_GRID, DENSE_GRID, ON_BOARD_GRID
    from delfly_ssl_learner.core.textons import DEFAULT_NORMALISATION, load_dictionary
    from delfly_ssl_learner.histogram_node import PARAMS

    config = Path(__file__).resolve().parents[2] / 'delfly_ssl_learner/config'
    shipped = load_dictionary(config / 'textons_default.json')
    assert shipped.num_textons == 48 and shipped.normalisation == DEFAULT_NORMALISATION
    paper = load_dictionary(config / PAPER_DICTIONARY)
    assert paper.num_textons == 24 and paper.normalisation == 'none'
    assert load_dictionary(config / SIM_ROOM_DICTIONARY).num_textons == 48
    assert DEFAULT_GRID == DENSE_GRID == (20, 14) and ON_BOARD_GRID == (10, 7)
    defaults = {spec.name: spec.default for spec in PARAMS}
    listed = yaml.safe_load((config / 'histogram.yaml').read_text())['/**/histogram']
    for name in ('grid_columns', 'grid_rows', 'blur_sigma', 'in_flight_textons', 'normalisation'):
        assert listed['ros__parameters'][name] == defaults[name]
    assert (defaults['grid_columns'], defaults['grid_rows']) == DEFAULT_GRID
    assert defaults['in_flight_textons'] == 48 and defaults['dictionary_mode'] == 'in_flight'
    preset = paper_parameters()['histogram']
    assert (preset['grid_columns'], preset['grid_rows']) == ON_BOARD_GRID
    assert preset['in_flight_textons'] == 24
    assert 'dictionary_file' not in preset  # no hand-made file: the room makes its own
