"""The dictionary made in flight, without ROS: collecting, learning (inline and on a worker),
freezing, saving, reusing a saved one, histograms."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from delfly_ssl_learner.core import DictionaryError, ImageError, TextonDictionary, run_sequence
from delfly_ssl_learner.core.in_flight import (
    COLLECTING,
    FROZEN,
    LEARNING,
    WORKER,
    InFlightDictionary,
    in_flight_histograms,
    reusable_dictionary,
)
from delfly_ssl_learner.core.model_store import vehicle_name
from delfly_ssl_learner.core.textons import (
    IN_FLIGHT_FILE,
    InFlightPatchCollector,
    InFlightSettings,
    LearningCancelledError,
    dictionary_quality,
    in_flight_dictionary_path,
    learn_kmeans,
    load_dictionary,
    save_dictionary,
    save_in_flight_dictionary,
)
from recording_log import RecordingLog

pytestmark = pytest.mark.unit

SMALL = InFlightSettings(num_textons=6, seconds=1.0, patches_per_frame=40, seed=3)


def frames(count: int = 20, rate: float = 10.0, start: float = 0.0, seed: int = 0):
    """(stamp, rgb image, 'rgb8') of a textured scene, `rate` frames a second."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (4, 5, 3))
    for index in range(count):
        blocks = np.roll(base, index, axis=1).repeat(12, axis=0).repeat(12, axis=1)
        noise = rng.integers(0, 20, blocks.shape)
        image = np.clip(blocks + noise, 0, 255).astype(np.uint8)
        yield start + index / rate, image, 'rgb8'


def learned(settings: InFlightSettings, sequence) -> TextonDictionary:
    stream = InFlightDictionary(settings)
    list(in_flight_histograms(sequence, stream))
    return stream.dictionary


def test_no_histograms_before_the_dictionary_is_frozen_then_every_frame_has_them() -> None:
    stream = InFlightDictionary(SMALL, grid=(4, 3))
    outputs = [stream.add(stamp, image, encoding) for stamp, image, encoding in frames(20)]
    # Stamps 0.0 .. 1.0 s are collected (11 frames); the 11th completes and freezes it.
    assert all(output is None for output in outputs[:11])
    assert stream.frames_before_frozen == 11 and stream.frozen_stamp == pytest.approx(1.0)
    assert all(output is not None for output in outputs[11:])
    assert outputs[11].shape == (3, 6)  # full, front, left × R
    np.testing.assert_allclose(outputs[11].sum(axis=1), 1.0)
    assert stream.dictionary.method == 'kmeans' and stream.dictionary.num_textons == 6
    assert stream.dictionary.parameters['frames'] == 11
    assert stream.dictionary.parameters['patches'] == 11 * 40
    assert stream.learning_seconds is not None


def test_the_offline_function_yields_only_frames_after_the_freeze_with_their_id() -> None:
    stream = InFlightDictionary(SMALL)
    out = list(in_flight_histograms(frames(25), stream))
    assert len(out) == 25 - stream.frames_before_frozen == 14
    assert [stamp for stamp, _, _ in out] == pytest.approx([i / 10 for i in range(11, 25)])
    assert {ident for _, _, ident in out} == {stream.dictionary.dictionary_id}
    assert set(out[0][1]) == {'full', 'front', 'left'}


def test_the_dictionary_is_deterministic_per_seed() -> None:
    first = learned(SMALL, frames(15))
    again = learned(SMALL, frames(15))
    other = learned(InFlightSettings(**{**SMALL.__dict__, 'seed': 4}), frames(15))
    assert first.dictionary_id == again.dictionary_id
    np.testing.assert_array_equal(first.textons, again.textons)
    assert other.dictionary_id != first.dictionary_id


@pytest.mark.parametrize('method', ['kmeans', 'competitive'])
def test_both_methods_learn_a_valid_dictionary(method) -> None:
    dictionary = learned(InFlightSettings(**{**SMALL.__dict__, 'method': method}), frames(15))
    assert dictionary.method == method and dictionary.textons.shape == (6, 5, 5, 3)


def test_time_going_backwards_before_the_freeze_restarts_the_collection() -> None:
    collector = InFlightPatchCollector(SMALL)
    for stamp, image, encoding in frames(6):  # 0.0 .. 0.5 s
        assert not collector.add(stamp, image, encoding)
    assert collector.frames == 6 and collector.seconds_collected == pytest.approx(0.5)
    # A bag that loops, or a simulator restarted: back to 0.2 s.
    image = next(frames(1))[1]
    assert not collector.add(0.2, image)
    assert collector.restarts == 1 and collector.frames == 1
    assert collector.first_stamp == 0.2 and collector.patch_count == SMALL.patches_per_frame
    # It needs its full seconds again from the new start.
    assert not collector.add(1.1, image)
    assert collector.add(1.2, image)


def test_a_restarted_collection_learns_what_a_fresh_one_learns() -> None:
    stream = InFlightDictionary(SMALL)
    before = list(frames(6, start=50.0, seed=9))  # another flight's beginning, later stamps
    list(in_flight_histograms(before + list(frames(15)), stream))
    assert stream.collector.restarts == 1
    assert stream.dictionary.dictionary_id == learned(SMALL, frames(15)).dictionary_id


def test_bgr8_and_mono8_images_give_the_dictionary_of_their_rgb_pixels() -> None:
    rgb = list(frames(15))
    bgr = [(stamp, image[:, :, ::-1].copy(), 'bgr8') for stamp, image, _ in rgb]
    assert learned(SMALL, bgr).dictionary_id == learned(SMALL, rgb).dictionary_id
    grey = [(stamp, image[:, :, 1].copy(), 'mono8') for stamp, image, _ in rgb]
    grey_rgb = [(stamp, np.repeat(g[:, :, None], 3, axis=2), 'rgb8') for stamp, g, _ in grey]
    from_mono = learned(SMALL, grey)
    assert from_mono.dictionary_id == learned(SMALL, grey_rgb).dictionary_id
    # Grey textons: R = G = B in every pixel.
    np.testing.assert_array_equal(from_mono.textons[..., 0], from_mono.textons[..., 2])


def test_a_flight_too_short_for_the_dictionary_gives_no_histograms_and_a_clear_error() -> None:
    stream = InFlightDictionary(SMALL)
    produced = []
    with pytest.raises(DictionaryError, match=r'after 0\.5 s \(6 frames\), before the 1 s'):
        for item in in_flight_histograms(frames(6), stream):
            produced.append(item)
    assert produced == [] and stream.dictionary is None


def test_bad_images_and_settings_are_refused() -> None:
    collector = InFlightPatchCollector(SMALL)
    with pytest.raises(ImageError, match='encoding'):
        collector.add(0.0, np.zeros((20, 20, 3), np.uint8), 'yuv422')
    with pytest.raises(ImageError, match='smaller than'):
        collector.add(0.0, np.zeros((3, 3, 3), np.uint8))
    with pytest.raises(ImageError, match='finite'):
        collector.add(float('nan'), np.zeros((20, 20, 3), np.uint8))
    assert collector.frames == 0 and collector.first_stamp is None  # nothing was taken
    for bad in (
        {'seconds': 0.0},
        {'seconds': float('inf')},
        {'num_textons': 0},
        {'patches_per_frame': 0},
        {'method': 'som'},
        {'seed': -1},
    ):
        with pytest.raises(DictionaryError):
            InFlightSettings(**bad).validate()
    with pytest.raises(Exception, match='grid'):
        InFlightDictionary(SMALL, grid=(0, 3))  # checked at once, not after the seconds


def test_a_given_dictionary_freezes_the_stream_from_the_first_frame() -> None:
    dictionary = learned(SMALL, frames(15))
    stream = InFlightDictionary(SMALL, dictionary=dictionary)
    out = list(in_flight_histograms(frames(5, seed=2), stream))
    assert len(out) == 5 and stream.frames_before_frozen == 0
    assert out[0][2] == dictionary.dictionary_id


def test_learning_can_be_cancelled_between_rounds() -> None:
    collector = InFlightPatchCollector(SMALL)
    for frame in frames(15):
        collector.add(*frame)

    def stop(_: str) -> None:
        raise LearningCancelledError('stop')

    with pytest.raises(LearningCancelledError):
        collector.learn(progress=stop)


def test_kmeans_matches_a_plain_lloyd_reference() -> None:
    """The blocked distances and bincount sums change speed, not the result."""
    rng = np.random.default_rng(5)
    samples = np.concatenate([rng.normal(c, 8.0, (300, 12)) for c in (40, 120, 200)])
    samples = np.clip(samples, 0, 255)
    got = learn_kmeans(samples, 5, iterations=30, rng=np.random.default_rng(1))
    # Reference: the same k-means++ seeding (same generator), then textbook Lloyd's rounds.
    seeded = learn_kmeans(samples, 5, iterations=0, rng=np.random.default_rng(1))
    centres = seeded.copy()
    for _ in range(30):
        dists = ((samples[:, None, :] - centres[None]) ** 2).sum(-1)
        assignment = dists.argmin(1)
        moved = centres.copy()
        for k in range(5):
            if (assignment == k).any():
                moved[k] = samples[assignment == k].mean(0)
        if np.abs(moved - centres).max() < 1e-3:
            centres = moved
            break
        centres = moved
    np.testing.assert_allclose(got, centres, atol=1e-6)


def test_run_sequence_takes_frames_carrying_their_own_dictionary_id() -> None:
    stream = InFlightDictionary(SMALL)
    sequence = list(frames(40))
    ranges = [(stamp, 2.0 - stamp * 0.05, 0.02, 0.6) for stamp, _, _ in sequence]
    ranges[-1] = (ranges[-1][0], 0.45, 0.02, 0.6)
    runs = run_sequence(
        in_flight_histograms(sequence, stream), proximity=ranges, learners=('knn',)
    )
    assert runs['knn'].online.dictionary_id == stream.dictionary.dictionary_id
    assert runs['knn'].stamps.size == 40 - stream.frames_before_frozen


def test_saving_keeps_a_different_earlier_dictionary_aside(tmp_path) -> None:
    path = in_flight_dictionary_path(tmp_path, '/delfly1')
    assert path == tmp_path / 'delfly1' / IN_FLIGHT_FILE
    assert vehicle_name('/') == 'default' and vehicle_name('') == 'default'
    assert in_flight_dictionary_path(tmp_path, '/fleet/d2').parent.name == 'fleet.d2'
    first = learned(SMALL, frames(15))
    assert save_in_flight_dictionary(first, path) is None
    assert save_in_flight_dictionary(first, path) is None  # the same one again: nothing kept
    second = learned(InFlightSettings(**{**SMALL.__dict__, 'seed': 8}), frames(15))
    kept = save_in_flight_dictionary(second, path)
    assert kept == path.with_name(f'{IN_FLIGHT_FILE}.{first.dictionary_id}')
    assert load_dictionary(kept).dictionary_id == first.dictionary_id
    assert load_dictionary(path).dictionary_id == second.dictionary_id
    path.write_text('{"damaged')
    refused = save_in_flight_dictionary(first, path)
    assert refused.name.startswith(f'{IN_FLIGHT_FILE}.refused-')
    assert refused.read_text() == '{"damaged'
    assert load_dictionary(path).dictionary_id == first.dictionary_id
    # Refused files are kept as refused models are: never overwritten, the newest 5 of the
    # folder (core._fileio.keep_refused).
    for index in range(6):
        path.write_text(f'{{"damaged {index}')
        save_in_flight_dictionary(first, path)
    kept = sorted(path.parent.glob(f'{IN_FLIGHT_FILE}.refused-*'))
    assert [p.read_text() for p in kept] == [f'{{"damaged {i}' for i in range(1, 6)]


def test_settings_match_a_saved_dictionary_by_shape_and_method(tmp_path) -> None:
    dictionary = learned(SMALL, frames(15))
    save_dictionary(dictionary, tmp_path / 'd.json')
    loaded = load_dictionary(tmp_path / 'd.json')
    assert SMALL.matches(loaded)
    assert not InFlightSettings(num_textons=7).matches(loaded)
    assert not InFlightSettings(num_textons=6, method='competitive').matches(loaded)
    assert InFlightSettings.from_parameters({}) == InFlightSettings()
    assert InFlightSettings.from_parameters(
        {'in_flight_textons': 48, 'in_flight_seconds': 5, 'seed': 2, 'grid_rows': 14}
    ) == InFlightSettings(num_textons=48, seconds=5.0, seed=2)


# --- one state machine: learning inline or on a worker ---------------------------------------


def wait_for(stream: InFlightDictionary) -> None:
    worker = stream._worker
    assert worker is not None
    worker.join(timeout=30)
    assert not worker.is_alive()


def test_a_worker_learns_saves_and_freezes_what_inline_learning_gives(tmp_path) -> None:
    frozen: list[TextonDictionary] = []
    log = RecordingLog()
    path = tmp_path / 'default' / IN_FLIGHT_FILE
    stream = InFlightDictionary(
        SMALL, learning=WORKER, save_to=path, on_frozen=frozen.append, log=log
    )
    for stamp, image, encoding in frames(11):
        assert stream.add(stamp, image, encoding) is None
    wait_for(stream)
    assert stream.state == FROZEN and stream.frames_before_frozen == 11
    assert [d.dictionary_id for d in frozen] == [learned(SMALL, frames(11)).dictionary_id]
    assert load_dictionary(path).dictionary_id == frozen[0].dictionary_id
    assert stream.saved_path == path and stream.save_error == ''
    assert stream.add(*next(frames(1))) is not None
    messages = [line for _, line in log.lines]
    assert any('learning the in-flight dictionary' in line for line in messages)
    assert any(
        f'{frozen[0].dictionary_id}: LEARNED in flight and frozen' in line for line in messages
    )


def test_images_while_a_worker_learns_are_dropped_and_going_back_discards_that_learn() -> None:
    release = threading.Event()
    frozen: list[TextonDictionary] = []

    def slow(_: str) -> None:  # every learning round waits for the test
        release.wait(timeout=30)

    stream = InFlightDictionary(
        SMALL, learning=WORKER, on_frozen=frozen.append, progress=slow, log=RecordingLog()
    )
    for stamp, image, encoding in frames(11, start=50.0):
        stream.collect(stamp, image, encoding)
    assert stream.state == LEARNING
    stream.collect(51.5, next(frames(1))[1])  # later stamp while learning: dropped
    assert stream.state == LEARNING and stream.collector.frames == 11
    stream.collect(0.0, next(frames(1))[1])  # back to 0 s: a new flight's beginning
    assert stream.state == COLLECTING and stream.collector.restarts == 1
    first = stream._worker
    release.set()
    first.join(timeout=30)
    assert stream.state == COLLECTING and frozen == []  # the stale learn was thrown away
    for stamp, image, encoding in list(frames(11))[1:]:
        stream.collect(stamp, image, encoding)
    wait_for(stream)
    assert stream.state == FROZEN and len(frozen) == 1
    assert frozen[0].parameters['frames'] == 11


def test_a_failed_learn_collects_again_on_a_worker_and_is_raised_inline() -> None:
    def failing(_: str) -> None:
        raise DictionaryError('no convergence')

    log = RecordingLog()
    stream = InFlightDictionary(SMALL, learning=WORKER, progress=failing, log=log)
    for frame in frames(11):
        stream.collect(*frame)
    wait_for(stream)
    assert stream.state == COLLECTING and stream.collector.frames == 0
    assert ('error', 'in-flight dictionary could not be learned, collecting again: '
            'no convergence') in log.lines  # fmt: skip
    inline = InFlightDictionary(SMALL, progress=failing)
    with pytest.raises(DictionaryError, match='no convergence'):
        for frame in frames(11):
            inline.add(*frame)
    with pytest.raises(ValueError, match='inline or worker'):
        InFlightDictionary(SMALL, learning='thread')


def test_stop_ends_a_running_learn_without_freezing() -> None:
    started = threading.Event()

    def waiting(_: str) -> None:
        started.set()
        time.sleep(0.05)

    stream = InFlightDictionary(SMALL, learning=WORKER, progress=waiting)
    for frame in frames(11):
        stream.collect(*frame)
    assert started.wait(timeout=30)
    stream.stop()
    assert not stream._worker.is_alive() and stream.state == LEARNING
    assert stream.dictionary is None


def test_other_histogram_options_remake_the_frozen_extractor() -> None:
    dictionary = learned(SMALL, frames(15))
    frozen: list[TextonDictionary] = []
    stream = InFlightDictionary(SMALL, dictionary, on_frozen=frozen.append, grid=(4, 3))
    assert stream.collector is None and stream.state == FROZEN and frozen == [dictionary]
    stream.configure(grid=(2, 2))
    assert stream.extractor.patches_per_region == 4
    with pytest.raises(Exception, match='grid'):
        stream.configure(grid=(0, 2))
    assert stream.extractor.patches_per_region == 4 and stream.extractor_options == {
        'grid': (2, 2)
    }
    assert 'regions' in stream.describe()


def test_a_saved_dictionary_is_reused_when_the_settings_would_learn_one_like_it(tmp_path):
    path = tmp_path / IN_FLIGHT_FILE
    log = RecordingLog()
    assert reusable_dictionary(path, SMALL, False, log)[1].startswith('no in-flight')
    dictionary = learned(SMALL, frames(15))
    save_dictionary(dictionary, path)
    saved, _ = reusable_dictionary(path, SMALL, False, log)
    assert saved is not None and saved.dictionary_id == dictionary.dictionary_id
    assert reusable_dictionary(path, SMALL, True, log) == (None, 'relearn_dictionary is set')
    other = InFlightSettings(**{**SMALL.__dict__, 'num_textons': 7})
    assert 'the settings ask 7 by kmeans' in reusable_dictionary(path, other, False, log)[1]
    assert log.lines == []
    path.write_text('{"damaged')
    assert reusable_dictionary(path, SMALL, False, log) == (None, 'the saved one was refused')
    assert not path.exists() and log.lines[0][0] == 'error'


def blank_frames(value: int, count: int = 11, start: float = 0.0):
    """(stamp, image, 'rgb8') of a lens cap (0), a white-out (255) or a grey wall."""
    for index in range(count):
        yield start + index / 10.0, np.full((36, 60, 3), value, dtype=np.uint8), 'rgb8'


@pytest.mark.parametrize('value', [0, 255, 128])
def test_a_dictionary_of_blank_images_is_never_kept_and_the_collection_goes_on(
    tmp_path, value
) -> None:
    """Issue 20: 30 s of black, white or grey images made 24 identical textons that were
    saved, frozen and reused at every later start."""
    log = RecordingLog()
    path = tmp_path / IN_FLIGHT_FILE
    frozen: list[TextonDictionary] = []
    stream = InFlightDictionary(
        SMALL, learning=WORKER, save_to=path, on_frozen=frozen.append, log=log
    )
    for frame in blank_frames(value):
        stream.collect(*frame)
    wait_for(stream)
    assert stream.state == COLLECTING and stream.dictionary is None and frozen == []
    assert not path.exists() and stream.quality_failures == 1
    assert 'contrast of 0.0 grey levels' in stream.quality_problem
    assert any('not good enough to keep' in line for line in log.of('warning'))
    # The lens cap comes off: the next collection is of the room, and that one is kept.
    for frame in frames(11, start=2.0):
        stream.collect(*frame)
    wait_for(stream)
    assert stream.state == FROZEN and len(frozen) == 1 and path.exists()
    assert stream.quality_problem == '' and stream.quality_failures == 1


def test_inline_learning_collects_again_after_a_dictionary_not_worth_keeping() -> None:
    stream = InFlightDictionary(SMALL)
    for frame in blank_frames(0, 25):
        assert stream.add(*frame) is None
    assert stream.quality_failures == 2 and stream.state == COLLECTING
    outputs = [stream.add(*frame) for frame in frames(11, start=3.0)]
    assert outputs[-1] is not None and stream.state == FROZEN


def test_dictionary_quality_names_what_is_wrong() -> None:
    same = TextonDictionary(np.full((24, 5, 5, 3), 40.0))
    quality = dictionary_quality(same)
    assert quality.distinct_textons == 1 and quality.contrast is None
    assert 'only 1 of its 24 textons are distinct' in quality.problem()
    good = learned(SMALL, frames(15))
    patches = InFlightPatchCollector(SMALL)
    for stamp, image, _ in frames(15):
        patches.add(stamp, image)
    assert dictionary_quality(good, patches.patches()).problem() is None
    # Two kinds of patch only: distinct textons, contrast, but two bins of six in effect.
    two = np.concatenate([np.zeros((500, 75)), np.full((500, 75), 200.0)])
    textons = np.linspace(0, 200, 6)[:, None].repeat(75, axis=1).reshape(6, 5, 5, 3)
    spread = dictionary_quality(TextonDictionary(textons), two)
    assert spread.contrast == pytest.approx(100.0) and spread.distinct_textons == 6
    assert 'fill 2.0 histogram bins in effect, fewer than 3' in spread.problem()
    # Sensor noise on a lens cap: textons of noise, but no contrast.
    noise = np.random.default_rng(0).normal(20, 3, (2000, 75)).clip(0, 255)
    noisy = learn_kmeans(noise, 6, rng=np.random.default_rng(0))
    assert (
        'contrast of 3.0'
        in dictionary_quality(TextonDictionary(noisy.reshape(6, 5, 5, 3)), noise).problem()
    )


def test_a_saved_dictionary_that_fails_the_check_is_never_reused(tmp_path) -> None:
    path = tmp_path / IN_FLIGHT_FILE
    save_dictionary(TextonDictionary(np.zeros((6, 5, 5, 3)), method='kmeans'), path)
    log = RecordingLog()
    assert reusable_dictionary(path, SMALL, False, log) == (None, 'the saved one was refused')
    assert not path.exists() and len(list(tmp_path.glob(f'{IN_FLIGHT_FILE}.refused-*'))) == 1
    [(level, line)] = log.lines
    assert level == 'error' and 'not good enough to reuse' in line and 'distinct' in line
