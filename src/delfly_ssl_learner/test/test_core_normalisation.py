"""Patch normalisation (core.textons.normalise_patches): histograms that do not change when
the light does, the same frame by frame and in blocks, recorded in the dictionary file, and
never mixed with another normalisation."""

import json

import numpy as np
import pytest
from delfly_ssl_learner.core import DictionaryError
from delfly_ssl_learner.core._fileio import CHECKSUM_FIELD, write_document_atomically
from delfly_ssl_learner.core.histogram import HistogramExtractor, placeholder_dictionary
from delfly_ssl_learner.core.in_flight import InFlightDictionary
from delfly_ssl_learner.core.textons import (
    NORMALISATIONS,
    ColourGains,
    InFlightPatchCollector,
    InFlightSettings,
    TextonDictionary,
    image_channel_means,
    learn_dictionary,
    load_dictionary,
    normalise_patches,
    save_dictionary,
)

pytestmark = pytest.mark.unit

# Histograms of an image and of the same image times a gain (0.5 .. 1.3, rounded to grey
# levels and clipped as a camera does) differ by at most this total-variation distance (the
# share of patches that match another texton) for every normalisation that claims the gain;
# raw patches move more than half of them.
GAIN_TOLERANCE = 0.05
GAINS = (0.5, 0.7, 1.3)
# Which changes of the light each normalisation is invariant to (all: a global gain).
INVARIANT = {
    'patch_gain': ('gain',),
    'patch_contrast': ('gain', 'offset'),
    'grey_world': ('gain', 'colour'),
    'grey_world_patch_gain': ('gain', 'colour'),
    'white_balance': ('gain', 'colour'),  # once the white balance has seen the new light
    'white_balance_patch_gain': ('gain', 'colour'),
    'frame_gain': ('gain',),
    'frame_gain_balance': ('gain', 'colour'),  # one image: its own colour is the balance
    'running_balance': ('gain', 'colour'),
    'running_balance_patch_gain': ('gain', 'colour'),
}


def texture(seed: int, height: int = 96, width: int = 128) -> np.ndarray:
    """A tinted multi-scale noise texture, grey levels 30..200 (room to brighten)."""
    rng = np.random.default_rng(seed)
    image = np.zeros((height, width, 3))
    for scale in (4, 8, 16, 32):
        small = rng.normal(size=(height // scale + 2, width // scale + 2, 3))
        image += np.kron(small, np.ones((scale, scale, 1)))[:height, :width] * scale**0.5
    image = (image - image.min()) / (image.max() - image.min())
    return np.clip(30 + 170 * image * rng.uniform(0.6, 1.0, 3), 0, 255).astype(np.uint8)


def lit(image: np.ndarray, gain: float = 1.0, colour=(1.0, 1.0, 1.0), offset: float = 0.0):
    values = image.astype(np.float64) * gain * np.asarray(colour) + offset
    return np.clip(np.rint(values), 0, 255).astype(np.uint8)


def distance(a: np.ndarray, b: np.ndarray) -> float:
    """Largest total-variation distance of two (regions, R) histograms over the regions."""
    return float(0.5 * np.abs(a - b).sum(axis=1).max())


@pytest.fixture(scope='module')
def extractors() -> dict[str, HistogramExtractor]:
    training = [texture(seed) for seed in range(6)]
    return {
        mode: HistogramExtractor(
            learn_dictionary(training, 24, method='kmeans', normalisation=mode), grid=(20, 14)
        )
        for mode in NORMALISATIONS
    }


def flight(extractors, mode: str) -> HistogramExtractor:
    """A fresh extractor of the mode's dictionary: one flight (a white balance starts anew)."""
    return HistogramExtractor(extractors[mode].dictionary, grid=(20, 14))


@pytest.mark.parametrize('mode', NORMALISATIONS)
def test_a_gain_leaves_the_histogram_within_the_tolerance(extractors, mode):
    image = texture(99)
    base = flight(extractors, mode).compute_bins(image, 'rgb8')
    moved = [
        distance(base, flight(extractors, mode).compute_bins(lit(image, gain), 'rgb8'))
        for gain in GAINS
    ]
    if mode == 'none':
        assert min(moved) > 0.5  # raw patches: most of them match another texton
    else:
        assert max(moved) <= GAIN_TOLERANCE, moved


@pytest.mark.parametrize('mode', NORMALISATIONS[1:])
def test_each_normalisation_is_invariant_to_what_it_says(extractors, mode):
    image = texture(98)
    base = flight(extractors, mode).compute_bins(image, 'rgb8')
    changes = {
        'gain': lit(image, 0.6),
        'colour': lit(image, colour=(1.1, 0.95, 0.75)),  # a warmer light
        'offset': lit(image, offset=30.0),
    }
    for change, changed in changes.items():
        moved = distance(base, flight(extractors, mode).compute_bins(changed, 'rgb8'))
        if change in INVARIANT[mode]:
            assert moved <= GAIN_TOLERANCE, (change, moved)
        else:
            assert moved > GAIN_TOLERANCE, (change, moved)


@pytest.mark.parametrize('mode', NORMALISATIONS)
@pytest.mark.parametrize('encoding', ['rgb8', 'bgr8', 'mono8'])
def test_frames_in_blocks_equal_frame_by_frame(extractors, mode, encoding):
    images = np.stack([texture(seed) for seed in range(20, 40)])
    if encoding == 'bgr8':
        images = np.ascontiguousarray(images[..., ::-1])
    elif encoding == 'mono8':
        images = np.ascontiguousarray(images[..., 1])
    dictionary = extractors[mode].dictionary

    def fresh() -> HistogramExtractor:  # a white balance runs on: one extractor a flight
        return HistogramExtractor(dictionary, grid=(20, 14))

    one = fresh()
    single = np.stack([one.compute_bins(image, encoding) for image in images])
    np.testing.assert_array_equal(fresh().compute_bins_many(images, encoding), single)
    # bgr8 and mono8 are matched as the RGB image they are.
    rgb = images[..., ::-1] if encoding == 'bgr8' else images
    if encoding == 'mono8':
        rgb = np.repeat(images[..., None], 3, axis=-1)
    np.testing.assert_array_equal(fresh().compute_bins_many(rgb, 'rgb8'), single)


def test_normalised_values_stay_in_the_texton_range():
    rng = np.random.default_rng(1)
    patches = rng.integers(0, 256, (50, 75)).astype(np.float32)
    patches[:5] = 0.0  # black patches: no division by zero
    patches[5:10] = 255.0
    for mode in NORMALISATIONS:
        out = normalise_patches(patches.copy(), mode, np.full(3, 120.0))
        assert np.all(np.isfinite(out)) and out.min() >= 0 and out.max() <= 255
    with pytest.raises(DictionaryError, match='channel gains'):
        normalise_patches(patches.copy(), 'grey_world')
    with pytest.raises(DictionaryError, match='unknown patch normalisation'):
        normalise_patches(patches.copy(), 'histogram_equalised')


def test_the_dictionary_file_records_its_normalisation(tmp_path, extractors):
    dictionary = extractors['patch_gain'].dictionary
    path = tmp_path / 'room.json'
    save_dictionary(dictionary, path)
    assert json.loads(path.read_text())['normalisation'] == 'patch_gain'
    loaded = load_dictionary(path)
    assert loaded.normalisation == 'patch_gain'
    assert loaded.dictionary_id == dictionary.dictionary_id
    # A file written before the normalisation existed holds raw patches.
    document = json.loads(path.read_text())
    del document['normalisation'], document[CHECKSUM_FIELD]
    write_document_atomically(path, document)
    assert load_dictionary(path).normalisation == 'none'
    document['normalisation'] = 'sepia'
    write_document_atomically(path, document)
    with pytest.raises(DictionaryError, match='sepia'):
        load_dictionary(path)
    with pytest.raises(DictionaryError, match='unknown patch normalisation'):
        TextonDictionary(dictionary.textons, normalisation='sepia')


def test_a_dictionary_is_never_matched_with_another_normalisation(extractors):
    raw = extractors['none'].dictionary
    with pytest.raises(DictionaryError, match="normalised 'none', not 'patch_gain'"):
        HistogramExtractor(raw, normalisation='patch_gain')
    assert HistogramExtractor(raw, normalisation='none').normalisation == 'none'
    assert HistogramExtractor(extractors['grey_world'].dictionary).normalisation == 'grey_world'
    with pytest.raises(DictionaryError, match='unknown patch normalisation'):
        HistogramExtractor(raw, normalisation='sepia')


def test_the_in_flight_dictionary_is_learned_with_the_settings_normalisation():
    settings = InFlightSettings(
        num_textons=6, seconds=0.5, patches_per_frame=40, normalisation='patch_gain'
    )
    assert InFlightSettings.from_parameters({'normalisation': 'patch_gain'}).normalisation == (
        'patch_gain'
    )
    with pytest.raises(DictionaryError, match='sepia'):
        InFlightSettings(normalisation='sepia').validate()
    collector = InFlightPatchCollector(settings)
    for index in range(6):
        collector.add(index / 10, texture(index))
    dictionary = collector.learn()
    assert dictionary.normalisation == 'patch_gain'
    assert settings.matches(dictionary)
    assert not InFlightSettings(num_textons=6, seconds=0.5).matches(dictionary)
    # The learned patches are normalised: a dimmed flight learns (nearly) the same textons.
    dim = InFlightPatchCollector(settings)
    for index in range(6):
        dim.add(index / 10, lit(texture(index), 0.6))
    assert np.abs(dim.patches() - collector.patches()).mean() < 2.0
    stream = InFlightDictionary(settings, grid=(10, 7))
    assert stream.extractor is None and placeholder_dictionary(settings).normalisation == (
        'patch_gain'
    )


def test_the_white_balance_follows_the_light_not_one_view():
    """A flight of varied views under a warm, dim light: once the white balance has seen it,
    the histograms are those of the same views under the neutral light; and a view's gains
    depend on the light seen so far, not on that view alone (as grey_world's do)."""
    training = [texture(seed) for seed in range(6)]
    dictionary = learn_dictionary(training, 24, method='kmeans', normalisation='white_balance')
    views = [texture(seed) for seed in range(50, 90)]
    neutral = HistogramExtractor(dictionary, grid=(20, 14)).compute_bins_many(np.stack(views))
    warm = [lit(view, 0.7, colour=(1.2, 0.95, 0.65)) for view in views]
    seen = HistogramExtractor(dictionary, grid=(20, 14)).compute_bins_many(np.stack(warm))
    assert max(distance(a, b) for a, b in zip(neutral[-10:], seen[-10:], strict=True)) <= 0.05
    gains = ColourGains('white_balance')
    for view in views:
        gains.of(image_channel_means(view))
    dark = lit(views[0], 0.4)
    running = gains.of(image_channel_means(dark))
    alone = ColourGains('grey_world').of(image_channel_means(dark))
    assert np.all(alone > 2.0 * running)  # one dark view barely moves the running balance
    gains.reset()
    assert np.allclose(gains.of(image_channel_means(dark)), alone)


def test_the_white_balance_is_set_from_the_first_frames_then_held():
    """The balance is the mean over its first `frames` images, then held: a later change of
    light does not move it (the camera's balance is set once per flight). A new extractor
    (a new flight, as the room suite's held-out flights get) sets its own from its frames."""
    views = [texture(seed) for seed in range(100, 112)]
    gains = ColourGains('white_balance', frames=4)
    for view in views[:4]:
        gains.of(image_channel_means(view))
    assert gains.locked
    held = gains.current()
    expected = ColourGains('grey_world').of(
        np.mean([image_channel_means(view) for view in views[:4]], axis=0)
    )
    np.testing.assert_allclose(held, expected, rtol=1e-5)
    for view in views[4:]:
        np.testing.assert_array_equal(gains.of(image_channel_means(lit(view, 0.4))), held)
    copy = ColourGains('white_balance', frames=4)
    copy.seed(gains)
    assert copy.locked and np.array_equal(copy.current(), held)
    dictionary = learn_dictionary(views[:6], 12, method='kmeans', normalisation='white_balance')
    first = HistogramExtractor(dictionary, grid=(10, 7))
    first.compute_bins_many(np.stack(views))  # a flight under the neutral light
    dim = np.stack([lit(view, 0.5, colour=(1.2, 0.95, 0.65)) for view in views])
    carried = first.compute_bins_many(dim)  # the first flight's balance, held
    own = HistogramExtractor(dictionary, grid=(10, 7)).compute_bins_many(dim)
    neutral = HistogramExtractor(dictionary, grid=(10, 7)).compute_bins_many(np.stack(views))
    own_distance = max(distance(a, b) for a, b in zip(own[-3:], neutral[-3:], strict=True))
    carried_distance = max(distance(a, b) for a, b in zip(carried[-3:], neutral[-3:], strict=True))
    assert own_distance < carried_distance


def extractor_with_balance(dictionary: TextonDictionary, frames: int) -> HistogramExtractor:
    """A fresh extractor (one flight) whose following balance has a time constant of
    `frames` images (the default's is tens of seconds of images)."""
    extractor = HistogramExtractor(dictionary, grid=(20, 14))
    extractor.colour = ColourGains(dictionary.normalisation, frames=frames)
    return extractor


@pytest.mark.parametrize('mode', ['frame_gain', 'frame_gain_balance'])
def test_a_gain_that_steps_mid_flight_is_removed_at_the_frame_it_steps(extractors, mode):
    """One gain per image: a light switched (the gain steps from one frame to the next) or an
    auto-exposure that drifts leaves every frame's histogram as it was, from that frame on
    (the running colour balance is unchanged by a gain: chromaticity does not change)."""
    views = [texture(seed) for seed in range(120, 150)]
    dictionary = extractors[mode].dictionary
    steady = HistogramExtractor(dictionary, grid=(20, 14)).compute_bins_many(np.stack(views))
    gains = [1.0] * 10 + [0.55] * 10 + list(np.linspace(0.6, 1.3, 10))
    stepped = [lit(view, gain) for view, gain in zip(views, gains, strict=True)]
    moved = HistogramExtractor(dictionary, grid=(20, 14)).compute_bins_many(np.stack(stepped))
    worst = max(distance(a, b) for a, b in zip(steady, moved, strict=True))
    assert worst <= GAIN_TOLERANCE, worst
    raw = extractors['none'].dictionary
    steady_raw = HistogramExtractor(raw, grid=(20, 14)).compute_bins_many(np.stack(views[10:20]))
    moved_raw = HistogramExtractor(raw, grid=(20, 14)).compute_bins_many(np.stack(stepped[10:20]))
    assert min(distance(a, b) for a, b in zip(steady_raw, moved_raw, strict=True)) > 0.5


@pytest.mark.parametrize(
    'mode', ['frame_gain_balance', 'running_balance', 'running_balance_patch_gain']
)
def test_the_following_balance_follows_a_step_of_the_lights_colour(extractors, mode):
    """The light turns warm and dim mid-flight (a lamp switched on): right after the step the
    views' histograms have moved, a few time constants later they are those of the same views
    under the first light again; a white balance held from the first frames never comes back.
    """
    frames = 5
    views = [texture(seed) for seed in range(150, 200)]
    warm = (1.25, 0.95, 0.6)
    flight_views = views[:10] + [lit(view, 0.7, colour=warm) for view in views[10:]]
    dictionary = extractors[mode].dictionary
    neutral = extractor_with_balance(dictionary, frames).compute_bins_many(np.stack(views))
    followed = extractor_with_balance(dictionary, frames).compute_bins_many(np.stack(flight_views))

    def worst(first: int, last: int) -> float:
        pairs = zip(neutral[first:last], followed[first:last], strict=True)
        return max(distance(a, b) for a, b in pairs)

    assert worst(0, 10) == 0.0  # the same images, the same balance
    assert worst(10, 11) > GAIN_TOLERANCE  # the step: not yet followed
    assert worst(40, 50) <= GAIN_TOLERANCE  # six time constants later: followed
    # Its gains come back to the first light's times the step's (the balance, not the view).
    gains = ColourGains(mode, frames=frames)
    for view in flight_views:
        gains.of(image_channel_means(view))
    reference = ColourGains(mode, frames=frames)
    for view in views:
        reference.of(image_channel_means(view))
    # frame_gain_balance follows the light's chromaticity alone (its level is each frame's).
    step = (
        np.asarray(warm) * 0.7 if mode.startswith('running') else warm / np.prod(warm) ** (1 / 3)
    )
    np.testing.assert_allclose(gains.current() * step, reference.current(), rtol=0.03)
    held = ColourGains('white_balance', frames=frames)
    for view in flight_views:
        before = held.current()
        held.of(image_channel_means(view))
    np.testing.assert_array_equal(held.current(), before)  # held since the fifth image


@pytest.mark.parametrize('mode', ['frame_gain_balance', 'running_balance'])
def test_the_in_flight_dictionary_is_learned_with_each_images_balance_then_follows(mode):
    """The collected patches are normalised with the balance each image had when it was seen
    (not the balance at the end of the collection), the same however often they are asked
    for; once frozen, the flight's balance goes on from the collection's, not from scratch."""
    settings = InFlightSettings(
        num_textons=6, seconds=0.5, patches_per_frame=40, normalisation=mode
    )
    views = [lit(texture(index), 0.6 + 0.1 * index, colour=(1.1, 1.0, 0.8)) for index in range(6)]
    collector = InFlightPatchCollector(settings)
    for index, view in enumerate(views):
        collector.add(index / 10, view)
    first = collector.patches()
    np.testing.assert_array_equal(collector.patches(), first)
    replay = np.random.default_rng(settings.seed)
    from delfly_ssl_learner.core.textons import sample_patches

    expected = np.concatenate(
        [sample_patches([view], 5, 40, replay) for view in views]
    )  # raw, in the collector's order
    gains = ColourGains(mode)
    for index, view in enumerate(views):
        rows = slice(40 * index, 40 * (index + 1))
        normalise_patches(expected[rows], mode, gains.of(image_channel_means(view)))
    np.testing.assert_allclose(first, expected, rtol=1e-6)
    stream = InFlightDictionary(settings, grid=(10, 7))
    for index, view in enumerate(views):
        stream.add(index / 10, view)
    assert stream.extractor is not None and stream.extractor.colour.count == len(views)
    np.testing.assert_allclose(stream.extractor.colour.current(), collector.colour.current())
