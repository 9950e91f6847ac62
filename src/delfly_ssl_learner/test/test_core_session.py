"""The learning session (core.LearningSession) without ROS: the learner node's model lifecycle.

Frames and near collisions in; the dictionary expected (configured, announced, changed in
flight); model files autoloaded, autosaved, switched, refused and kept aside, saved again
after a failure; the save, load and reset services; what diagnostics report. The node only
converts messages into these calls (test_learning_nodes.py keeps what needs rclpy)."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
from delfly_ssl_learner.core.errors import ConfigurationError, ModelFileError
from delfly_ssl_learner.core.heading import HeadingChangeDetector
from delfly_ssl_learner.core.learners import ALL_LEARNER_PARAMETERS, learner_parameters
from delfly_ssl_learner.core.model_file import load_model
from delfly_ssl_learner.core.model_store import DEFAULT_MODEL_FILE, ModelStore
from delfly_ssl_learner.core.online import OnlineConfig, OnlineSelfSupervisedLearner
from delfly_ssl_learner.core.pipeline import (
    GroundTruth,
    HeadingChange,
    HistogramFrame,
    NearCollision,
    Outcome,
    Pipeline,
    Refusal,
)
from delfly_ssl_learner.core.session import (
    ERROR,
    MAX_ANNOUNCEMENT_BYTES,
    MAX_HELD,
    OK,
    SWITCH_FRAMES,
    SWITCH_QUIET_S,
    WARN,
    FilePolicy,
    LearningSession,
    announcement_problem,
    configured_dictionary,
)
from delfly_ssl_learner.core.textons import (
    MAX_PATCH_SIZE,
    MAX_TEXTONS,
    TextonDictionary,
    save_dictionary,
)
from recording_log import RecordingLog

pytestmark = pytest.mark.unit

NUM_BINS = 8


def texton_dictionary(seed: int) -> TextonDictionary:
    """A real dictionary of NUM_BINS textons, so an announcement carries its fingerprint."""
    rng = np.random.default_rng(seed)
    return TextonDictionary(rng.integers(0, 256, (NUM_BINS, 5, 5, 3)).astype(np.float32))


DICTIONARY = texton_dictionary(1).dictionary_id
OTHER_DICTIONARY = texton_dictionary(2).dictionary_id


def scene_bins(distance: float) -> dict[str, np.ndarray]:
    """Region histograms that change smoothly with distance (near <-> far appearance)."""
    share = min(max(distance / 4.0, 0.0), 1.0)
    near = np.linspace(1, 2, NUM_BINS)
    far = np.linspace(2, 1, NUM_BINS)
    front = (1 - share) * near / near.sum() + share * far / far.sum()
    return {'front': front, 'left': np.roll(front, 1)}


class Clock:
    """The session's clock (autosave and retries), moved by the test."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


class Flight:
    """A session as the learner node builds it (from a model directory), flown as the node's
    harness flies it: 10 Hz straight approaches at 0.55 m/s ending in a near collision."""

    def __init__(
        self,
        model_dir: Path,
        *,
        learner: str = 'knn_clustered',
        dictionary_id: str = DICTIONARY,
        dictionary_file: str = '',
        model_file: str = DEFAULT_MODEL_FILE,
        autoload: bool = True,
        autosave: bool = True,
        autosave_period: float = 0.2,
        **learner_parameters: object,
    ) -> None:
        self.clock = Clock()
        self.log = RecordingLog()
        self.files = FilePolicy(autoload, autosave, autosave_period)
        self.session = LearningSession(
            Pipeline(OnlineSelfSupervisedLearner(config(learner, **learner_parameters))),
            ModelStore(model_dir, 'default', model_file),
            self.log,
            configured_dictionary(dictionary_id, dictionary_file),
            self.files,
            self.clock,
        )
        self.data_ns = 0
        self.rejected = 0
        self.session.start()

    @property
    def online(self) -> OnlineSelfSupervisedLearner:
        return self.session.online

    def frame(self, stamp: float, bins: dict, dictionary: str = DICTIONARY) -> Outcome:
        self.data_ns += 1_000_000
        outcome, _ = self.session.frame(HistogramFrame(stamp, bins, dictionary), self.data_ns)
        if outcome.refused is not None:
            self.rejected += 1
        return outcome

    def fly_approach(self, first_stamp: float, frames: int = 30, dictionary=DICTIONARY) -> float:
        stamp = first_stamp
        for index in range(frames):
            stamp = first_stamp + index * 0.1
            distance = 0.5 + 0.55 * (frames - 1 - index) * 0.1
            assert self.frame(stamp, scene_bins(distance), dictionary).estimates is not None
            self.session.feed(GroundTruth(stamp, distance))
        before = self.online.labelled_total
        outcome, samples = self.session.near_collision(NearCollision(stamp, 0.5, 0.55))
        assert outcome.labelled == frames and self.online.labelled_total == before + frames
        assert samples == self.online.status().training_samples
        return stamp + 0.1

    def switch(self, dictionary: str, stamp: float = 100.0) -> None:
        """The histogram node moves to another dictionary: announced, then its histograms
        only (the current one's stopped), then the file thread's next tick switches."""
        assert self.session.announce(dictionary, NUM_BINS) is None
        self.data_ns += int(SWITCH_QUIET_S * 1e9)
        for index in range(SWITCH_FRAMES):
            outcome = self.frame(stamp + 0.1 * index, scene_bins(1.0), dictionary)
            assert outcome.refused is Refusal.WRONG_DICTIONARY
        self.session.switch_if_chosen()  # the file thread, at its next autosave_tick
        assert self.online.dictionary_id == dictionary

    def tick(self) -> None:
        """The node's autosave timer, after more than the autosave period."""
        self.clock.now += self.files.autosave_period + 0.1
        self.session.autosave_tick()

    def model_file(self) -> Path:
        path = self.session.model_path()
        assert path is not None
        return path

    def health(self) -> tuple[int, str, dict]:
        return self.session.health(self.rejected, 0)


def config(learner: str = 'knn_clustered', **changed: object) -> OnlineConfig:
    """What the node's parameters (the defaults, but `changed`) make of this learner kind."""
    values = {p.name: p.default for p in ALL_LEARNER_PARAMETERS} | changed
    return OnlineConfig(learner=learner, learner_parameters=learner_parameters(learner, values))


# --- frames and near collisions ---------------------------------------------------------------


def test_a_near_collision_labels_learns_and_counts_a_bad_trigger(tmp_path):
    flight = Flight(tmp_path, autosave=False)
    stamp = flight.fly_approach(1.0)
    assert flight.online.status().training_samples == 30
    refused, _ = flight.session.near_collision(NearCollision(stamp, math.nan, 0.55))
    assert refused.refused is Refusal.BAD_NEAR_COLLISION
    assert flight.online.counters.bad_near_collision == 1
    nothing, samples = flight.session.near_collision(NearCollision(stamp + 1.0, 0.5, 0.55))
    assert nothing.accepted and nothing.labelled == 0 and nothing.near_collision is not None
    assert samples == 30 and flight.online.near_collisions == 2


def test_time_jump_back_clears_buffers_but_keeps_the_model(tmp_path) -> None:
    flight = Flight(tmp_path)
    flight.fly_approach(100.0)
    # A bag loop: frames start again at an earlier stamp.
    for index in range(5):
        flight.frame(1.0 + 0.1 * index, scene_bins(1.5))
    assert flight.online.counters.time_jumps == 1
    assert flight.online.status().training_samples == 30
    # The data clock going back (a restarted simulator) is one too, logged once in 5 s.
    for back in (1, 2):
        flight.session.status(flight.data_ns - back * 500_000_000)
    assert flight.online.counters.time_jumps == 3
    assert len([line for line in flight.log.of('warning') if 'time jumped back' in line]) == 1
    assert flight.online.status().training_samples == 30


# --- the dictionary expected --------------------------------------------------------------------


def test_histograms_before_a_dictionary_is_announced_are_refused_and_said(tmp_path):
    flight = Flight(tmp_path, dictionary_id='')
    for index in range(3):
        assert flight.frame(1.0 + 0.1 * index, scene_bins(2.0)).refused is Refusal.NO_DICTIONARY
    assert flight.online.counters.no_dictionary == 3
    level, message, values = flight.health()
    assert level == WARN and 'no expected texton dictionary yet' in message
    assert values['model_file'] == '' and values['input_no_dictionary'] == 3
    # An announcement whose textons are not the dictionary it names is refused.
    dictionary = texton_dictionary(1)
    textons = dictionary.textons.ravel().tolist()
    forged = announcement_problem(OTHER_DICTIONARY, NUM_BINS, 5, textons)
    assert forged == f'announces {OTHER_DICTIONARY} but its textons are dictionary {DICTIONARY}'
    assert announcement_problem('', NUM_BINS, 5, textons) == 'no dictionary_id'
    assert 'do not make' in announcement_problem(DICTIONARY, NUM_BINS, 5, textons[:-1])
    assert announcement_problem(DICTIONARY, NUM_BINS, 5, textons) is None
    assert flight.session.announce(DICTIONARY, NUM_BINS) is None
    # learner/status shows the expected dictionary before any frame of it arrived.
    assert flight.session.status(flight.data_ns).dictionary_id == DICTIONARY
    flight.fly_approach(2.0)
    assert flight.online.labelled_total == 30
    _, message, values = flight.health()
    assert values['dictionary_source'] == 'textons/dictionary'
    assert '3 histograms refused before the expected dictionary was known' in message


def test_a_forged_frame_of_another_dictionary_does_not_lock_out_the_genuine_ones(tmp_path):
    flight = Flight(tmp_path, dictionary_id='')
    flight.session.announce(DICTIONARY, NUM_BINS)
    # The forged frame arrives first, with another id, bin count and region set.
    assert flight.frame(0.5, {'full': [1 / 3] * 3}, 'forged-id').refused is (
        Refusal.WRONG_DICTIONARY
    )
    # A forged frame WITH the expected id but the wrong bin count cannot fix the bins
    # either: the announcement said 8 textons.
    assert flight.frame(0.6, {'front': [0.5, 0.5]}).refused is Refusal.WRONG_LENGTH
    for _ in range(3):
        flight.fly_approach(flight.online.labelled_total + 1.0)
    online = flight.online
    assert online.labelled_total == 90 and online.num_bins == NUM_BINS
    assert online.regions == ('front', 'left')
    level, message, _ = flight.health()
    assert level == WARN
    assert f'1 histograms of another dictionary (forged-id) refused, expecting {DICTIONARY}' in (
        message
    )


def test_a_strangers_announcement_is_held_and_never_stops_the_learning(tmp_path):
    """A self-consistent announcement from anyone while histograms of the current dictionary
    arrive: held, counted, logged once in 5 s, said in diagnostics; its own histograms, even
    many of them between the genuine ones, switch nothing (issue 20: estimates fell to 0)."""
    flight = Flight(tmp_path, dictionary_id='')
    session = flight.session
    assert session.announce(DICTIONARY, NUM_BINS) is None  # none in use yet: used at once
    stamp = flight.fly_approach(1.0)
    assert session.announce(OTHER_DICTIONARY, NUM_BINS) is None  # held, not ignored
    assert session.announce(OTHER_DICTIONARY, NUM_BINS) is None
    assert flight.online.dictionary_id == DICTIONARY and session.announcements_held == 2
    held = [line for line in flight.log.of('warning') if 'held' in line]
    assert len(held) == 1 and OTHER_DICTIONARY in held[0], flight.log.lines
    for _ in range(3):  # a flood of the stranger's histograms between the genuine ones
        for _index in range(3 * SWITCH_FRAMES):
            flight.frame(stamp, scene_bins(1.0), OTHER_DICTIONARY)
        flight.data_ns += int(SWITCH_QUIET_S * 1e9)  # much time between the genuine frames
        assert flight.frame(stamp, scene_bins(1.5)).estimates is not None
        session.switch_if_chosen()
        stamp += 0.1
    assert flight.online.dictionary_id == DICTIONARY and session.dictionary_changes == 0
    session.feed(HeadingChange(stamp))  # a turn: the frames above are no approach
    flight.fly_approach(stamp + 1.0)
    assert flight.online.labelled_total == 60  # learning went on
    level, message, values = flight.health()
    assert level == WARN and f'announced dictionaries not used ({OTHER_DICTIONARY})' in message
    assert values['dictionary_announcements_held'] == 2
    assert values['dictionary_held'] == OTHER_DICTIONARY


def test_a_repeated_announcement_of_the_dictionary_in_use_changes_nothing(tmp_path):
    """The histogram node repeats its latched announcement (delfly_runtime.latched): each
    repeat of the dictionary in use is a no-op, counted nowhere, and the model stays."""
    flight = Flight(tmp_path, dictionary_id='')
    session = flight.session
    assert session.announce(DICTIONARY, NUM_BINS) is None
    flight.fly_approach(1.0)
    lines = list(flight.log.lines)
    for _ in range(5):
        assert session.announce(DICTIONARY, NUM_BINS) is None
    session.switch_if_chosen()
    assert flight.online.dictionary_id == DICTIONARY and flight.online.labelled_total == 30
    assert session.announcements_held == 0 and session.dictionary_changes == 0
    assert flight.log.lines == lines  # nothing said about a repeat


def test_a_held_dictionary_is_used_once_its_histograms_arrive_and_the_current_ones_stop(
    tmp_path,
):
    flight = Flight(tmp_path, dictionary_id='')
    session = flight.session
    session.announce(DICTIONARY, NUM_BINS)
    flight.fly_approach(1.0)
    session.announce(OTHER_DICTIONARY, NUM_BINS)
    # Frames of the wrong length for the held dictionary are no evidence for it.
    for _index in range(2 * SWITCH_FRAMES):
        flight.frame(5.0, {'front': [0.5, 0.5]}, OTHER_DICTIONARY)
    flight.data_ns += int(SWITCH_QUIET_S * 1e9)
    session.switch_if_chosen()
    assert flight.online.dictionary_id == DICTIONARY
    # One frame short, then the current dictionary's histograms: the count starts again.
    for _index in range(SWITCH_FRAMES - 1):
        flight.frame(5.0, scene_bins(1.0), OTHER_DICTIONARY)
    flight.frame(5.1, scene_bins(1.0))
    flight.data_ns += int(SWITCH_QUIET_S * 1e9)
    flight.frame(5.2, scene_bins(1.0), OTHER_DICTIONARY)
    session.switch_if_chosen()
    assert flight.online.dictionary_id == DICTIONARY
    # Enough of them after the current one's last, which stopped long enough ago: switched.
    for _index in range(SWITCH_FRAMES - 1):
        flight.frame(5.3, scene_bins(1.0), OTHER_DICTIONARY)
    session.switch_if_chosen()
    assert flight.online.dictionary_id == OTHER_DICTIONARY and session.dictionary_changes == 1
    assert any('switching to' in line for line in flight.log.of('info'))
    _, message, values = flight.health()
    assert 'announced dictionaries not used' not in message and values['dictionary_held'] == ''


def test_a_forged_first_announcement_gives_way_to_the_genuine_histograms(tmp_path):
    """The stranger was first (before the histogram node froze its dictionary): the genuine
    announcement is held, and its histograms take over at once, none of the forged one's
    ever having arrived."""
    flight = Flight(tmp_path, dictionary_id='')
    session = flight.session
    session.announce(OTHER_DICTIONARY, NUM_BINS)
    session.announce(DICTIONARY, NUM_BINS)
    for index in range(SWITCH_FRAMES):
        assert flight.frame(1.0 + 0.1 * index, scene_bins(1.0)).refused is (
            Refusal.WRONG_DICTIONARY
        )
    session.switch_if_chosen()
    assert flight.online.dictionary_id == DICTIONARY
    flight.fly_approach(2.0)
    assert flight.online.labelled_total == 30


def test_held_announcements_are_bounded_and_sizes_refused(tmp_path):
    flight = Flight(tmp_path, dictionary_id='')
    session = flight.session
    session.announce(DICTIONARY, NUM_BINS)
    strangers = [texton_dictionary(10 + index).dictionary_id for index in range(3 * MAX_HELD)]
    for stranger in strangers:
        session.announce(stranger, NUM_BINS)
    _, _, values = flight.health()
    assert values['dictionary_held'].split() == strangers[-MAX_HELD:]
    assert session.announcements_held == len(strangers)
    # One texton (one-bin histograms), 1x1 pixels, or more than the largest dictionary.
    rng = np.random.default_rng(0)
    for count, size in ((1, 5), (8, 1), (MAX_TEXTONS + 1, 5), (8, MAX_PATCH_SIZE + 1)):
        textons = rng.integers(0, 256, (count, size, size, 3)).astype(np.float32)
        real = TextonDictionary(textons).dictionary_id
        problem = announcement_problem(real, count, size, textons.ravel().tolist())
        assert problem is not None and ('textons' in problem), (count, size, problem)
    assert MAX_ANNOUNCEMENT_BYTES < 1_100_000


def test_a_configured_dictionary_file_gives_the_expected_dictionary(tmp_path):
    save_dictionary(texton_dictionary(2), tmp_path / 'textons.json')
    flight = Flight(
        tmp_path / 'models', dictionary_id='', dictionary_file=str(tmp_path / 'textons.json')
    )
    assert flight.online.dictionary_id == OTHER_DICTIONARY
    assert flight.online.expected_num_bins == NUM_BINS
    # An announcement of another dictionary does not override the configuration.
    ignored = flight.session.announce(DICTIONARY, NUM_BINS)
    assert ignored is not None and 'ignored' in ignored and f'{OTHER_DICTIONARY} is' in ignored
    assert flight.session.announcements_ignored == 1
    assert flight.session.announce(OTHER_DICTIONARY, NUM_BINS) is None  # the same: fine
    assert flight.online.dictionary_id == OTHER_DICTIONARY
    flight.fly_approach(1.0, dictionary=OTHER_DICTIONARY)
    assert flight.online.labelled_total == 30


def test_a_configured_dictionary_must_be_readable_and_agree_with_the_id(tmp_path):
    save_dictionary(texton_dictionary(2), tmp_path / 'textons.json')
    with pytest.raises(ConfigurationError, match='contradicts'):
        configured_dictionary(DICTIONARY, str(tmp_path / 'textons.json'))
    with pytest.raises(ConfigurationError, match='missing.json'):
        configured_dictionary('', str(tmp_path / 'missing.json'))
    assert configured_dictionary('', '').dictionary_id is None
    assert configured_dictionary(DICTIONARY, '').source == 'dictionary_id'


def test_a_dictionary_change_in_flight_saves_and_switches_models(tmp_path):
    flight = Flight(tmp_path, dictionary_id='', autosave_period=60.0)
    session = flight.session
    session.announce(DICTIONARY, NUM_BINS)
    flight.fly_approach(1.0)
    model_a = flight.model_file()
    assert not model_a.exists()  # the autosave period has not passed
    flight.switch(OTHER_DICTIONARY)  # the histogram node learned a new one
    assert session.dictionary_changes == 1 and model_a.exists()  # saved at the switch
    assert flight.online.status().training_samples == 0 and session.model_state == 'fresh'
    assert flight.model_file().name == f'knn_clustered-{OTHER_DICTIONARY}.json'
    assert flight.frame(9.0, scene_bins(1.0)).refused is Refusal.WRONG_DICTIONARY  # an old one
    flight.fly_approach(10.0, dictionary=OTHER_DICTIONARY)
    flight.fly_approach(20.0, dictionary=OTHER_DICTIONARY)
    assert flight.online.labelled_total == 60
    assert session.status(flight.data_ns).dictionary_id == OTHER_DICTIONARY
    # Back to the first dictionary: its model is autoloaded, the second one saved.
    flight.switch(DICTIONARY, 30.0)
    assert session.dictionary_changes == 2 and session.model_state == 'loaded'
    assert flight.online.status().training_samples == 30
    assert (model_a.parent / f'knn_clustered-{OTHER_DICTIONARY}.json').exists()
    level, _, values = flight.health()
    assert values['dictionary_changes'] == 2 and level == WARN  # the old-dictionary frame
    changes = [line for line in flight.log.of('warning') if 'changed in flight' in line]
    assert len(changes) == 2, flight.log.lines
    assert f'from {DICTIONARY} to {OTHER_DICTIONARY}' in changes[0]


# --- model files --------------------------------------------------------------------------------


def test_the_learner_restarts_from_its_autosave(tmp_path) -> None:
    first = Flight(tmp_path)
    first.fly_approach(1.0)
    model = tmp_path / 'default' / f'knn_clustered-{DICTIONARY}.json'
    assert first.model_file() == model and not model.exists()
    first.session.autosave_tick()  # not due yet
    assert not model.exists()
    first.tick()
    assert model.exists() and first.session.saves == 1
    second = Flight(tmp_path)
    assert second.session.model_state == 'loaded'
    assert second.online.status().training_samples == 30
    assert second.online.near_collisions == 1


def test_unsaved_learning_is_saved_at_shutdown_unless_autosave_is_off(tmp_path) -> None:
    flight = Flight(tmp_path, autosave_period=60.0)
    flight.fly_approach(1.0)
    flight.session.shutdown_save()
    assert flight.model_file().exists()
    assert any('at shutdown' in line for line in flight.log.of('info'))
    other = Flight(tmp_path / 'off', autosave=False)
    other.fly_approach(1.0)
    other.tick()
    other.session.shutdown_save()
    assert not other.model_file().exists()


def test_a_refused_model_file_is_kept_not_overwritten_by_the_next_autosave(tmp_path):
    """Starting with another learner kind must not destroy the trained model on disk (one
    explicit model_file for both kinds: the default paths would keep them apart)."""
    first = Flight(tmp_path, learner='knn', model_file='model.json')
    first.fly_approach(1.0)
    first.tick()
    trained = (tmp_path / 'model.json').read_bytes()
    second = Flight(tmp_path, model_file='model.json')  # knn_clustered: refuses the knn model
    kept = list(tmp_path.glob('model.json.refused-*'))
    assert len(kept) == 1 and kept[0].read_bytes() == trained
    second.fly_approach(1.0)
    second.tick()
    assert (tmp_path / 'model.json').exists() and kept[0].read_bytes() == trained


def test_a_model_of_another_dictionary_is_kept_aside_and_a_fresh_one_learns(tmp_path):
    model = tmp_path / 'model.json'  # one explicit file: the only way two dictionaries meet
    first = Flight(tmp_path, model_file='model.json')
    first.fly_approach(1.0)
    first.tick()
    trained = model.read_bytes()
    second = Flight(tmp_path, model_file='model.json', dictionary_id=OTHER_DICTIONARY)
    session = second.session
    assert session.model_state == 'refused' and second.online.status().training_samples == 0
    (kept,) = tmp_path.glob('model.json.refused-*')
    assert kept.read_bytes() == trained
    level, message, values = second.health()
    assert level == ERROR and values['model_state'] == 'refused'
    assert f'texton dictionary {DICTIONARY}' in message  # what the file was
    assert f'a knn_clustered model of texton dictionary {OTHER_DICTIONARY}' in message
    assert kept.name in message and second.log.of('error') == [session.model_problem]
    second.fly_approach(1.0, dictionary=OTHER_DICTIONARY)
    assert second.online.labelled_total == 30 and second.online.counters.wrong_dictionary == 0
    second.tick()
    assert model.exists() and kept.read_bytes() == trained


@pytest.mark.parametrize('damage', ['truncated', 'deeply nested', 'fifo', 'forged checksum'])
def test_a_damaged_model_file_never_stops_the_learner(tmp_path, damage):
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
    flight = Flight(tmp_path)
    assert flight.session.model_state == 'refused'
    (kept,) = path.parent.glob('*.refused-*')
    assert not path.exists()
    level, message, _ = flight.health()
    assert level == ERROR and 'refused' in message
    flight.fly_approach(1.0)
    assert flight.online.labelled_total == 30
    flight.tick()
    assert path.is_file() and kept.exists()  # the fresh model, autosaved


@pytest.mark.parametrize('target', ['outside', 'inside', 'dangling'])
def test_a_symlinked_model_file_is_refused_like_any_bad_file(tmp_path, target):
    """Issue 20: a model file that is a symlink to outside the folder raised out of the
    learner's start-up (0 estimates, the file left in place). A model is a regular file in
    its vehicle folder: a link is moved aside (the link, never its target), one ERROR, and
    the learner starts fresh."""
    models = tmp_path / 'models'
    trained = Flight(tmp_path / 'elsewhere')
    trained.fly_approach(1.0)
    trained.tick()
    real = trained.model_file()  # a valid model of this very learner and dictionary
    before = real.read_bytes()
    path = models / 'default' / real.name
    path.parent.mkdir(parents=True)
    if target == 'inside':
        inside = models / 'default' / 'copy.json'
        inside.write_bytes(before)
        path.symlink_to(inside)
    else:
        path.symlink_to(real if target == 'outside' else tmp_path / 'missing.json')
    flight = Flight(models)  # no exception out of start()
    session = flight.session
    assert session.model_state == 'refused' and flight.online.status().training_samples == 0
    (kept,) = path.parent.glob(f'{path.name}.refused-*')
    assert kept.is_symlink() and not path.exists() and not path.is_symlink()
    assert real.read_bytes() == before  # the target is neither read into use nor touched
    [error] = flight.log.of('error')
    assert 'symbolic link' in error and kept.name in error
    level, message, _ = flight.health()
    assert level == ERROR and 'symbolic link' in message
    flight.fly_approach(1.0)
    flight.tick()
    assert path.is_file() and not path.is_symlink()  # the fresh model, a file of its own


def test_two_learner_kinds_in_one_directory_keep_two_files_and_switch(tmp_path):
    first = Flight(tmp_path, learner='knn')
    first.fly_approach(1.0)
    first.tick()
    knn_model = first.model_file()
    assert knn_model.exists()
    second = Flight(tmp_path)  # knn_clustered
    session = second.session
    assert session.model_state == 'fresh' and not list(tmp_path.rglob('*.refused-*'))
    assert second.health()[0] == OK, second.health()[1]
    second.fly_approach(1.0)
    second.fly_approach(5.0)
    second.tick()
    clustered_model = second.model_file()
    assert clustered_model.exists() and clustered_model != knn_model and knn_model.exists()
    # Switching kind at run time saves this model and loads the other kind's, on the tick.
    session.configure(config('knn'), HeadingChangeDetector(), second.files)
    assert second.online.config.learner == 'knn_clustered'  # not on the data thread
    session.autosave_tick()
    assert second.online.config.learner == 'knn'
    assert second.online.status().training_samples == 30 and session.model_state == 'loaded'
    assert sorted(p.name for p in (tmp_path / 'default').iterdir()) == sorted(
        [knn_model.name, clustered_model.name]
    )
    assert second.health()[0] == OK
    assert 'learner changed from knn_clustered to knn' in second.log.of('info')


def test_configure_sets_the_default_speed_headings_and_file_policy_at_once(tmp_path):
    flight = Flight(tmp_path, autosave_period=60.0)
    headings = HeadingChangeDetector(0.3, 0.9)
    changed = OnlineConfig(**{**config().__dict__, 'default_speed': 0.7})
    flight.session.configure(changed, headings, FilePolicy(autosave=False))
    assert flight.online.config.default_speed == 0.7
    assert flight.session.pipeline.headings is headings
    flight.fly_approach(1.0)
    flight.clock.now += 100.0
    flight.session.autosave_tick()
    assert not flight.model_file().exists()  # autosave is off now


def test_the_learner_cleans_interrupted_saves_and_caps_refused_files(tmp_path):
    folder = tmp_path / 'default'
    folder.mkdir()
    stale = [folder / f'.knn_clustered-{DICTIONARY}.json.ab{i}cd_ef.tmp' for i in range(3)]
    refused = [folder / f'model.json.refused-2026010{i}T000000000000Z' for i in range(7)]
    past = time.time() - 3600
    for path in stale + refused:
        path.write_text('left over')
        os.utime(path, (past, past))
    flight = Flight(tmp_path)
    assert not any(path.exists() for path in stale)
    assert [path.exists() for path in refused] == [False, False] + [True] * 5
    _, _, values = flight.health()
    assert values['temp_files_removed'] == 3 and values['refused_files_removed'] == 2
    assert any('model directory cleaned' in line for line in flight.log.of('info'))
    flight.session.start()  # once only
    assert flight.session.temp_files_removed == 3


def test_a_failed_save_at_a_dictionary_change_loses_no_model(tmp_path):
    """The old dictionary's model cannot be written at the switch (its path is a folder):
    it stays in memory, comes back with its dictionary, and is written once it can be."""
    flight = Flight(tmp_path, dictionary_id='', autosave_period=0.3)
    session = flight.session
    session.announce(DICTIONARY, NUM_BINS)
    flight.fly_approach(1.0)
    model_a = flight.model_file()
    flight.tick()
    assert model_a.exists()
    flight.fly_approach(5.0)  # 60 samples, not autosaved yet ...
    model_a.unlink()
    model_a.mkdir()  # ... and its file cannot be replaced now
    flight.switch(OTHER_DICTIONARY)
    assert session.save_failures == 1 and len(session.store.unsaved) == 1
    level, message, values = flight.health()
    assert level == WARN and values['unsaved_models'] == 1
    assert 'not saved yet' in message
    # Its dictionary returns before the file could be written: the newest model is used.
    flight.switch(DICTIONARY, 110.0)
    assert flight.online.status().training_samples == 60 and not session.store.unsaved
    model_a.rmdir()
    flight.tick()
    assert model_a.is_file()  # written by autosave now
    # Kept in memory while on another dictionary: written once the path is writable.
    flight.switch(OTHER_DICTIONARY, 120.0)
    model_b = flight.model_file()
    model_b.mkdir()
    flight.fly_approach(10.0, dictionary=OTHER_DICTIONARY)
    flight.switch(DICTIONARY, 130.0)  # the save of the OTHER model fails again
    assert session.store.unsaved and model_b.is_dir()
    assert flight.online.status().training_samples == 60
    flight.tick()  # the retry fails again: counted, still kept
    assert session.store.unsaved and session.save_failures == 3
    model_b.rmdir()
    flight.tick()
    assert not session.store.unsaved
    assert load_model(model_b, OTHER_DICTIONARY).learners['front'].training_samples == 30
    assert any('its save at the switch had failed' in line for line in flight.log.of('info'))


# --- services -----------------------------------------------------------------------------------


def test_save_load_reset_and_path_confinement(tmp_path) -> None:
    flight = Flight(tmp_path, autosave=False)
    session = flight.session
    with pytest.raises(ModelFileError, match='nothing to save'):
        session.save_as('early.json')
    flight.fly_approach(1.0)
    own = tmp_path / 'default'  # the vehicle's folder: service paths are taken in there
    assert session.save_as('flight1.json') == own / 'flight1.json'
    assert (own / 'flight1.json').exists() and session.saves == 1
    for bad in ('../x.json', '../delfly2/x.json', '../../x.json'):
        with pytest.raises(ModelFileError, match='outside the model directory'):
            session.save_as(bad)
    assert not (tmp_path / 'x.json').exists() and not (tmp_path.parent / 'x.json').exists()
    with pytest.raises(ModelFileError):
        session.load_from('/etc/passwd')
    session.reset()
    assert flight.online.labelled_total == 0 and session.model_state == 'fresh'
    (own / 'forged.json').write_text('{"format": "delfly-ssl-model", "sha256": "00"}')
    with pytest.raises(ModelFileError):
        session.load_from('forged.json')
    assert flight.online.status().training_samples == 0  # unchanged
    path, samples = session.load_from('flight1.json')
    assert path == own / 'flight1.json' and samples == 30
    assert flight.online.near_collisions == 1 and session.model_state == 'loaded'
    assert session.save_as('') == flight.model_file()  # empty: the model's own file


def test_a_failed_autosave_is_counted_said_and_tried_again(tmp_path) -> None:
    flight = Flight(tmp_path)
    flight.fly_approach(1.0)
    flight.model_file().mkdir(parents=True)  # cannot be replaced by a file
    flight.tick()
    level, message, values = flight.health()
    assert level == WARN and values['save_failures'] == 1 and '1 saves failed' in message
    assert flight.log.of('error') and 'autosave' in flight.log.of('error')[0]
    flight.model_file().rmdir()
    flight.tick()  # still marked as changed: written now
    assert flight.model_file().is_file() and flight.session.saves == 1


def test_an_autoloaded_model_keeps_its_learner_parameters_and_says_which_differ(tmp_path):
    """The model's values win (its stored points were made with them), with one WARN naming
    each configured value it overrides; a fresh model takes the configured ones."""
    first = Flight(tmp_path, k=3, capacity=200)
    first.fly_approach(1.0)
    first.tick()
    same = Flight(tmp_path, k=3, capacity=200)
    assert same.session.model_state == 'loaded' and same.log.of('warning') == []
    second = Flight(tmp_path, k=5, capacity=200)  # configured k=5, the file's k=3
    assert second.session.model_state == 'loaded'
    assert (
        second.online.learners['front'].k == 3 and second.online.learners['front'].capacity == 200
    )
    (warning,) = second.log.of('warning')
    assert 'k 3 (configured 5)' in warning and 'capacity' not in warning
    assert str(first.model_file()) in warning and 'learner/reset' in warning
    second.session.reset()
    second.fly_approach(1.0)
    assert second.online.learners['front'].k == 5  # a fresh model: the configuration's
    # The load service says the same.
    third = Flight(tmp_path, k=7, autoload=False)
    assert third.online.status().training_samples == 0
    third.session.load_from(first.model_file().name)  # in this vehicle's folder
    (warning,) = third.log.of('warning')
    assert 'k 3 (configured 7)' in warning and 'capacity 200 (configured 500)' in warning


def test_tuning_parameters_set_at_run_time_apply_to_the_model_in_use(tmp_path):
    """k, label_weight, merge and the filter are settable in flight: they change the model in
    use (and its file at the next autosave), one line says so, and what was learned stays."""
    flight = Flight(tmp_path, autosave_period=0.2)
    stamp = flight.fly_approach(1.0)
    stamp = flight.fly_approach(stamp + 1.0)
    flight.tick()
    samples = flight.online.status().training_samples
    tuned = config(k=2, label_weight=0.5, merge='weighted')
    tuned.filter_time_constant_s = 1.5
    tuned.max_label_distance = 3.0
    flight.session.configure(tuned, HeadingChangeDetector(), flight.files)
    front = flight.online.learners['front']
    assert (
        front.k == 2 and front.store.label_weight == 0.5 and front.store.merge_rule == 'weighted'
    )
    assert flight.online.status().training_samples == samples  # nothing forgotten
    assert flight.online._filters['front'].time_constant_s == 1.5
    assert flight.online._labeller.max_label_distance == 3.0
    (line,) = [m for m in flight.log.of('info') if 'set at run time' in m]
    assert 'k 2' in line and 'label_weight 0.5' in line and 'filter_time_constant_s 1.5' in line
    # The store's neighbours follow the new merge cost: its next insert is as a fresh
    # store's with the same points would make it.
    stamp = flight.fly_approach(stamp + 1.0)
    flight.tick()
    saved = load_model(flight.model_file(), DICTIONARY)
    assert saved.parameters['k'] == 2 and saved.parameters['label_weight'] == 0.5
    # A near collision learned on copies while k changed keeps the new k.
    job = flight.online.near_collision(stamp, 0.5, 0.55, copy=True)
    flight.session.configure(
        config(k=4, label_weight=0.5, merge='weighted'), HeadingChangeDetector(), flight.files
    )
    job.run()
    job.commit()
    assert flight.online.learners['front'].k == 4


def test_an_unrelated_run_time_change_keeps_an_autoloaded_models_own_parameters(tmp_path):
    first = Flight(tmp_path, k=3)
    first.fly_approach(1.0)
    first.tick()
    second = Flight(tmp_path, k=5)  # the file's k=3 wins at the autoload
    assert second.online.learners['front'].k == 3
    slower = config(k=5)
    slower.default_speed = 0.4
    second.session.configure(slower, HeadingChangeDetector(), second.files)
    assert second.online.learners['front'].k == 3  # k was not set: the model's stays
    assert second.online._labeller.default_speed == 0.4
    second.session.configure(config(k=4), HeadingChangeDetector(), second.files)
    assert second.online.learners['front'].k == 4


def test_capacity_cannot_change_while_the_learner_runs(tmp_path):
    flight = Flight(tmp_path)
    flight.fly_approach(1.0)
    with pytest.raises(ConfigurationError, match='capacity'):
        flight.online.retune(config(capacity=100))
    assert flight.online.learners['front'].capacity == 500


def test_a_reused_model_is_announced_with_where_it_came_from(tmp_path):
    """One line: REUSED, the file, its samples, and who saved it when (node, graph, ROS
    domain, host: the session's origin, written into the file's metadata)."""
    origin = {'node': '/learner', 'graph': 'sim_learning', 'ros_domain': '7', 'host': 'gs'}
    first = Flight(tmp_path)
    first.session.origin = origin
    first.fly_approach(1.0)
    first.tick()
    saved = load_model(first.model_file(), DICTIONARY).metadata['saved_by']
    assert {k: saved[k] for k in origin} == origin and saved['time'].endswith('UTC')
    second = Flight(tmp_path)
    (line,) = [m for m in second.log.of('info') if 'REUSED' in m]
    assert str(first.model_file()) in line and '30 samples, 1 near collisions' in line
    assert f'saved {saved["time"]} by /learner of graph sim_learning on ROS domain 7' in line
    assert 'learner/reset, or --fresh at launch, starts from nothing' in line
    # A file of an earlier version, without the record, says so.
    from delfly_ssl_learner.core.model_file import save_model

    contents = load_model(first.model_file(), DICTIONARY)
    metadata = {k: v for k, v in contents.metadata.items() if k != 'saved_by'}
    save_model(first.model_file(), contents.learners, DICTIONARY, metadata=metadata)
    again = Flight(tmp_path)
    (line,) = [m for m in again.log.of('info') if 'REUSED' in m]
    assert 'saved by an earlier version, which did not say where' in line
