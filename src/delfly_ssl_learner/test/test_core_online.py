"""The online learner the learner node wraps."""

import copy
import math

import numpy as np
import pytest
from delfly_ssl_learner.core import (
    DictionaryMismatchError,
    ModelFileError,
    OnlineConfig,
    OnlineSelfSupervisedLearner,
    Refusal,
)
from delfly_ssl_learner.core.errors import ConfigurationError

pytestmark = pytest.mark.unit

DICT = 'dict-a'
FRONT = LEFT = None


@pytest.fixture(autouse=True)
def _views(make_scene):
    global FRONT, LEFT  # noqa: PLW0603 - the helpers below read the current scenes
    FRONT, LEFT = make_scene(seed=1), make_scene(seed=2)


def frame(distance):
    # The left view looks different from the front view: its own learner, same labels.
    return {'front': FRONT.histogram(distance), 'left': LEFT.histogram(distance)}


def approach(learner, start_stamp, start=3.5, stop=0.5, speed=0.55, rate=10.0, truth=False):
    """Fly straight at a wall from `start` m until `stop` m, then report a near collision."""
    stamp, distance = start_stamp, start
    while distance > stop:
        learner.add_histograms(stamp, frame(distance), DICT)
        if truth:
            learner.ground_truth(stamp, distance)
        stamp += 1.0 / rate
        distance -= speed / rate
    labelled = learned(learner, stamp, distance, speed)
    learner.heading_changed()
    return stamp + 1.0, labelled


def learned(learner, stamp, distance, speed=None):
    """A near collision, learned at once: the frames learned (0 for a refused trigger)."""
    job = learner.near_collision(stamp, distance, speed)
    return 0 if isinstance(job, Refusal) else job.learn()


def trained_learner(flights=6, **config):
    learner = OnlineSelfSupervisedLearner(OnlineConfig(**{'dictionary_id': DICT, **config}))
    stamp = 0.0
    for _ in range(flights):
        stamp, _ = approach(learner, stamp)
    return learner, stamp


def test_learns_each_region_from_retrograde_labels():
    learner = OnlineSelfSupervisedLearner(OnlineConfig(dictionary_id=DICT))
    first = learner.add_histograms(0.0, frame(2.0), DICT)
    assert all(math.isnan(e.distance) for e in first.estimates)
    assert [e.region for e in first.estimates] == ['front', 'left']
    learner.heading_changed()  # that frame was not on the coming approach
    stamp, labelled = approach(learner, 1.0)
    assert labelled == 55  # 3.0 m at 0.055 m per frame
    for _ in range(5):
        stamp, _ = approach(learner, stamp)
    out = learner.add_histograms(stamp, frame(1.5), DICT)
    by_region = {e.region: e for e in out.estimates}
    assert by_region['front'].distance == pytest.approx(1.5, abs=0.2)
    assert by_region['left'].distance == pytest.approx(1.5, abs=0.2)
    assert out.training_samples == 330 and out.learner == 'knn_clustered'
    status = learner.status()
    assert status.near_collisions == 6 and status.labelled_total == 330
    assert status.dictionary_id == DICT and status.capacity == 500


def test_filtered_estimate_is_low_passed():
    learner, stamp = trained_learner(
        learner='knn', filter_time_constant_s=1.0, filter_follows_motion=False
    )
    first = learner.add_histograms(stamp, frame(3.0), DICT).estimates[0]
    second = learner.add_histograms(stamp + 1.0, frame(1.0), DICT).estimates[0]
    # One second later with τ = 1 s: half way from the previous filtered value.
    expected = first.distance_filtered + 0.5 * (second.distance - first.distance_filtered)
    assert second.distance_filtered == pytest.approx(expected)
    learner.time_jumped_back()
    restarted = learner.add_histograms(0.0, frame(3.0), DICT).estimates[0]
    assert restarted.distance_filtered == pytest.approx(restarted.distance)


def test_filtered_estimate_follows_the_approach_and_restarts_at_a_turn():
    learner, stamp = trained_learner(learner='knn', filter_time_constant_s=1.0)
    learner.odometry_speed(stamp, 0.5)
    first = learner.add_histograms(stamp, frame(3.0), DICT).estimates[0]
    learner.odometry_speed(stamp + 1.0, 0.5)
    second = learner.add_histograms(stamp + 1.0, frame(2.5), DICT).estimates[0]
    # Moved along the approach by speed × 1 s first, then half way to the new estimate.
    predicted = first.distance_filtered - 0.5
    expected = predicted + 0.5 * (second.distance - predicted)
    assert second.distance_filtered == pytest.approx(expected)
    # A turn (reported before or after the frame's own stamp) restarts the filter at the
    # first frame from the turn on: the distance ahead jumps to the next wall there.
    learner.heading_changed(stamp + 1.5)
    before_turn = learner.add_histograms(stamp + 1.4, frame(2.4), DICT).estimates[0]
    assert before_turn.distance_filtered != pytest.approx(before_turn.distance)
    after_turn = learner.add_histograms(stamp + 1.6, frame(3.5), DICT).estimates[0]
    assert after_turn.distance_filtered == pytest.approx(after_turn.distance)


def test_the_motion_following_filter_never_goes_below_zero_near_a_wall():
    # The cause of the negative distances avoidance refused in multi_vehicle: between frames
    # the filter moves at minus the speed, so against a constant raw estimate it settles
    # tau x speed below it (here 2 s x 0.55 m/s, more than the labels near the wall say).
    from delfly_ssl_learner.core.evaluation import LowPassFilter

    plain = LowPassFilter(2.0)
    for step in range(60):
        unclamped = plain.update(step * 0.1, 0.5, -0.55)
    assert unclamped < 0  # what the learner published before the clamp
    learner, stamp = trained_learner(learner='knn', filter_time_constant_s=2.0)
    before = learner.counters.clamped_estimates
    filtered = []
    for step in range(60):  # pinned against the wall, odometry still says 0.55 m/s
        learner.odometry_speed(stamp + step * 0.1, 0.55)
        estimates = learner.add_histograms(stamp + step * 0.1, frame(0.5), DICT).estimates
        filtered += [e.distance_filtered for e in estimates]
        assert all(e.distance >= 0 for e in estimates)
    assert min(filtered) == 0.0  # held at the bound, and counted
    assert learner.counters.clamped_estimates > before
    assert learner.counters.as_dict()['clamped_estimates'] == learner.counters.clamped_estimates


def test_estimates_are_clamped_to_the_labels_range_and_counted():
    learner = OnlineSelfSupervisedLearner(OnlineConfig(dictionary_id=DICT, max_label_distance=4.0))
    assert learner.clamp_estimate(-0.3) == 0.0  # a Widrow-Hoff extrapolation, say
    assert learner.clamp_estimate(7.5) == 4.0  # beyond any label
    assert learner.clamp_estimate(2.0) == 2.0
    assert math.isnan(learner.clamp_estimate(math.nan))  # untrained: no estimate, not 0
    assert learner.counters.clamped_estimates == 2


def test_running_correlation_against_ground_truth():
    learner, stamp = trained_learner()
    assert math.isnan(learner.status().correlation)
    for _ in range(2):
        stamp, _ = approach(learner, stamp, truth=True)
    assert learner.status().correlation > 0.95
    assert learner.status().correlation_window == 60.0


def test_rejected_inputs_are_counted_not_raised():
    learner, stamp = trained_learner(flights=1)
    good = frame(2.0)
    assert learner.add_histograms(stamp, good, 'other-dictionary') is None
    assert (
        learner.add_histograms(stamp, {'front': good['front'][:10], 'left': good['left']}, DICT)
        is None
    )
    assert (
        learner.add_histograms(stamp, {'front': np.ones(24), 'left': good['left']}, DICT) is None
    )
    nan = good['front'].copy()
    nan[0] = np.nan
    assert learner.add_histograms(stamp, {'front': nan, 'left': good['left']}, DICT) is None
    assert learner.add_histograms(stamp, {'front': good['front']}, DICT) is None
    assert learner.add_histograms(stamp, {'front': 'abc', 'left': good['left']}, DICT) is None
    learner.ground_truth(stamp, math.nan)
    assert learner.near_collision(math.nan, 0.5) is Refusal.BAD_NEAR_COLLISION
    learner.odometry_speed(stamp, -1.0)
    c = learner.counters
    assert (
        c.wrong_dictionary,
        c.wrong_length,
        c.not_normalised,
        c.not_finite,
        c.missing_region,
    ) == (1, 2, 1, 1, 1)
    assert c.bad_ground_truth == 1 and c.bad_near_collision == 1 and c.bad_speed == 1
    assert c.rejected_frames == 6
    assert learner.add_histograms(stamp, good, DICT) is not None


@pytest.mark.filterwarnings('ignore:overflow encountered:RuntimeWarning')
def test_non_finite_and_unnormalised_bins_are_told_apart():
    """The frame check reads the least and largest bin: an infinity or NaN anywhere is
    not_finite, finite bins whose sum misses 1 (or overflows) are not_normalised, negative
    bins too."""
    learner, stamp = trained_learner(flights=1)
    good = frame(2.0)
    cases = []
    for value in (np.inf, -np.inf, np.nan):
        bad = good['front'].copy()
        bad[3] = value
        cases.append(({'front': bad, 'left': good['left']}, Refusal.NOT_FINITE))
    plus_minus = good['front'].copy()
    plus_minus[:2] = np.inf, -np.inf  # a NaN sum
    cases.append(({'front': plus_minus, 'left': good['left']}, Refusal.NOT_FINITE))
    huge = good['front'].copy()
    huge[:2] = 1e308  # finite, the sum overflows
    cases.append(({'front': huge, 'left': good['left']}, Refusal.NOT_NORMALISED))
    cases.append(({'front': good['front'] * 2, 'left': good['left']}, Refusal.NOT_NORMALISED))
    negative = good['front'].copy()
    shift = negative[1] + 0.1  # the same sum with a negative bin
    negative[:2] += (shift, -shift)
    assert negative.min() < 0 and abs(negative.sum() - good['front'].sum()) < 1e-9
    cases.append(({'front': negative, 'left': good['left']}, Refusal.NOT_NORMALISED))
    for histograms, reason in cases:
        assert learner.offer_histograms(stamp, histograms, DICT) is reason
    assert learner.offer_histograms(math.inf, good, DICT) is Refusal.NOT_FINITE
    assert learner.offer_histograms(stamp, good, DICT) is not None


def test_time_jump_back_keeps_the_model_and_drops_buffered_frames():
    learner, stamp = trained_learner(flights=2)
    samples = learner.status().training_samples
    for index in range(10):
        learner.add_histograms(stamp + index * 0.1, frame(2.0), DICT)
    learner.time_jumped_back()
    assert learned(learner, 0.5, 0.5) == 0
    assert learner.status().training_samples == samples
    # Automatic detection when a frame's stamp goes backwards.
    for index in range(10):
        learner.add_histograms(5.0 + index * 0.1, frame(2.0), DICT)
    learner.add_histograms(1.0, frame(2.0), DICT)
    assert learner.counters.time_jumps == 2
    assert learned(learner, 1.05, 0.5) == 1


def test_odometry_speed_is_used_for_labels():
    learner = OnlineSelfSupervisedLearner(
        OnlineConfig(learner='knn', regions=('front',), dictionary_id=DICT)
    )
    for index in range(11):
        stamp = index * 0.1
        learner.odometry_speed(stamp, 1.0)
        learner.add_histograms(stamp, {'front': FRONT.histogram(1.0)}, DICT)
    learned(learner, 1.0, 0.5, speed=0.55)
    labels = np.sort(learner.learners['front'].state()['labels'])
    np.testing.assert_allclose(labels, 0.5 + np.arange(11) * 0.1)  # 1 m/s, not 0.55


def test_reset_forgets_the_model():
    learner, stamp = trained_learner(flights=2)
    learner.reset()
    assert learner.status().training_samples == 0 and learner.status().near_collisions == 0
    # The expected dictionary outlives a reset: a frame of another one does not take over.
    assert learner.add_histograms(stamp, frame(2.0), 'new-dictionary') is None
    assert learner.counters.wrong_dictionary == 1 and learner.dictionary_id == DICT
    assert learner.expect_dictionary('new-dictionary')
    out = learner.add_histograms(stamp, frame(2.0), 'new-dictionary')
    assert out is not None and learner.dictionary_id == 'new-dictionary'


def test_save_and_load_round_trip(tmp_path):
    learner, stamp = trained_learner(flights=3)
    path = tmp_path / 'autosave.json'
    learner.save(path)
    fresh = OnlineSelfSupervisedLearner(OnlineConfig(dictionary_id=DICT))
    fresh.load(path)
    assert fresh.status() == learner.status()
    query = frame(1.2)
    mine = learner.add_histograms(stamp, query, DICT).estimates
    theirs = fresh.add_histograms(stamp, query, DICT).estimates
    assert [e.distance for e in mine] == [e.distance for e in theirs]


def test_failed_loads_leave_the_model_in_memory_unchanged(tmp_path):
    learner, _ = trained_learner(flights=2)
    before = learner.status()
    other = OnlineSelfSupervisedLearner(OnlineConfig(dictionary_id='dict-b'))
    other.add_histograms(0.0, frame(2.0), 'dict-b')
    other.save(tmp_path / 'other-dict.json')
    with pytest.raises(DictionaryMismatchError):
        learner.load(tmp_path / 'other-dict.json')
    learner.save(tmp_path / 'good.json')
    data = (tmp_path / 'good.json').read_bytes()
    (tmp_path / 'cut.json').write_bytes(data[: len(data) // 3])
    with pytest.raises(ModelFileError):
        learner.load(tmp_path / 'cut.json')
    widrow, _ = trained_learner(flights=1, learner='widrow_hoff')
    widrow.save(tmp_path / 'widrow.json')
    with pytest.raises(ModelFileError, match='widrow_hoff'):
        learner.load(tmp_path / 'widrow.json')
    single = OnlineSelfSupervisedLearner(OnlineConfig(regions=('front',), dictionary_id=DICT))
    single.add_histograms(0.0, frame(2.0), DICT)
    single.save(tmp_path / 'front-only.json')
    with pytest.raises(ModelFileError, match='regions'):
        learner.load(tmp_path / 'front-only.json')
    assert learner.status() == before
    with pytest.raises(ModelFileError):
        OnlineSelfSupervisedLearner().save(tmp_path / 'empty.json')
    with pytest.raises(ModelFileError, match='no expected texton dictionary'):
        OnlineSelfSupervisedLearner().load(tmp_path / 'good.json')


def test_bad_configuration_is_refused():
    with pytest.raises(ConfigurationError):
        OnlineSelfSupervisedLearner(OnlineConfig(learner='svm'))
    with pytest.raises(ConfigurationError):
        OnlineSelfSupervisedLearner(OnlineConfig(correlation_window_s=0))
    with pytest.raises(ConfigurationError):
        OnlineSelfSupervisedLearner(OnlineConfig(learner_parameters={'capacity': 1}))
    with pytest.raises(ConfigurationError):
        OnlineSelfSupervisedLearner(OnlineConfig(dictionary_id=''))
    with pytest.raises(ConfigurationError):
        OnlineSelfSupervisedLearner().expect_dictionary('')


def test_frames_are_refused_until_a_dictionary_is_expected_never_adopted():
    learner = OnlineSelfSupervisedLearner()
    # No expected dictionary: every frame is refused, whatever it claims.
    for index in range(3):
        assert learner.add_histograms(index * 0.1, frame(2.0), DICT) is None
    assert learner.counters.no_dictionary == 3 and learner.counters.rejected_frames == 3
    assert learner.dictionary_id is None and learner.status().dictionary_id == ''
    assert learner.expect_dictionary(DICT) and not learner.expect_dictionary(DICT)
    # A forged frame of another dictionary, with another bin count and region set, first:
    forged = {'full': np.full(3, 1 / 3)}
    assert learner.add_histograms(1.0, forged, 'forged') is None
    assert learner.counters.wrong_dictionary == 1 and learner.num_bins is None
    # ... the genuine frames still fix bins and regions and are learned from.
    stamp, labelled = approach(learner, 2.0)
    assert labelled == 55 and learner.num_bins == 24 and learner.regions == ('front', 'left')
    assert learner.status().dictionary_id == DICT


def test_an_announced_bin_count_refuses_a_forged_frame_of_the_right_id():
    learner = OnlineSelfSupervisedLearner()
    learner.expect_dictionary(DICT, num_bins=24)
    assert learner.add_histograms(0.0, {'front': np.full(3, 1 / 3)}, DICT) is None
    assert learner.counters.wrong_length == 1
    assert learner.add_histograms(0.1, frame(2.0), DICT) is not None
    assert learner.expected_num_bins == 24 and learner.num_bins == 24


def test_another_dictionary_is_another_model(tmp_path):
    learner, stamp = trained_learner(flights=2)
    learner.save(tmp_path / 'a.json')
    assert learner.expect_dictionary('dict-b')
    status = learner.status()
    assert status.dictionary_id == 'dict-b' and status.training_samples == 0
    assert status.near_collisions == 0 and learner.learners == {}
    assert learner.add_histograms(stamp, frame(2.0), DICT) is None  # the old one is refused
    with pytest.raises(DictionaryMismatchError):
        learner.load(tmp_path / 'a.json')
    assert learner.expect_dictionary(DICT)
    learner.load(tmp_path / 'a.json')
    assert learner.status().training_samples == 110


def _fly_until_collision(learner, stamp, start=3.5, stop=0.5, speed=0.55, rate=10.0):
    """Frames of one approach, without the near collision; returns (stamp, distance)."""
    distance = start
    while distance > stop:
        learner.add_histograms(stamp, frame(distance), DICT)
        stamp += 1.0 / rate
        distance -= speed / rate
    return stamp, distance


def test_learning_on_copies_gives_the_model_near_collision_gives():
    direct, stamp = trained_learner(flights=3, learner='knn_clustered')
    end, distance = _fly_until_collision(direct, stamp)
    split = copy.deepcopy(direct)  # the same model and the same frames buffered
    expected = learned(direct, end, distance, 0.55)
    job = split.near_collision(end, distance, 0.55, copy=True)
    assert not isinstance(job, Refusal)
    assert job.copies is not split.learners  # learned into copies ...
    assert job.run().commit() == expected > 0  # ... put in place by the commit
    assert split.labelled_total == direct.labelled_total
    assert split.near_collisions == direct.near_collisions
    for region in ('front', 'left'):
        ours, theirs = split.learners[region].state(), direct.learners[region].state()
        assert ours.keys() == theirs.keys()
        for name in ours:
            np.testing.assert_array_equal(ours[name], theirs[name])


def test_frames_during_a_learning_job_use_the_store_before_it():
    learner, stamp = trained_learner(flights=2)
    stamp, distance = _fly_until_collision(learner, stamp)
    samples = learner.status().training_samples
    job = learner.near_collision(stamp, distance, 0.55, copy=True)
    job.run()
    during = learner.add_histograms(stamp + 0.1, frame(1.0), DICT)
    assert during.training_samples == samples  # the insert is not in use yet
    assert job.commit() > 0
    after = learner.add_histograms(stamp + 0.2, frame(1.0), DICT)
    assert after.training_samples > samples


def test_a_learning_job_of_a_replaced_model_is_dropped():
    learner, stamp = trained_learner(flights=2)
    stamp, distance = _fly_until_collision(learner, stamp)
    job = learner.near_collision(stamp, distance, 0.55, copy=True)
    job.run()
    learner.reset()  # the learner/reset service while the insert ran
    assert job.commit() == 0
    assert learner.learners == {}
    assert learner.labelled_total == 0


def test_an_unrun_learning_job_changes_nothing():
    learner, stamp = trained_learner(flights=2)
    stamp, distance = _fly_until_collision(learner, stamp)
    samples = learner.status().training_samples
    job = learner.near_collision(stamp, distance, 0.55, copy=True)
    assert job.commit() == 0
    assert learner.status().training_samples == samples


def test_a_bad_trigger_gives_no_learning_job_but_its_counted_reason():
    learner, stamp = trained_learner(flights=1)
    for bad in (math.nan, -0.1, math.inf):
        assert learner.near_collision(stamp, bad, 0.55) is Refusal.BAD_NEAR_COLLISION
    assert learner.near_collision(math.nan, 0.5, 0.55) is Refusal.BAD_NEAR_COLLISION
    assert learner.counters.bad_near_collision == 4
