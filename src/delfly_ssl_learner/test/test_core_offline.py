"""Offline replay of a constructed corridor flight through all four learners."""

import math

import numpy as np
import pytest
from delfly_ssl_learner.core import (
    LEARNER_KINDS,
    HistogramExtractor,
    RegionSpec,
    TextonDictionary,
    run_sequence,
)
from delfly_ssl_learner.core.pipeline import HistogramFrame, heading_changes

pytestmark = pytest.mark.unit

DICT = 'corridor'


def corridor_flight(make_scene, duration_s=150.0, speed=0.55, rate=10.0):
    """Fly to a wall, turn at the proximity trigger, fly back, ... (the paper's pattern)."""
    front, left = make_scene(seed=11), make_scene(seed=12)
    frames, ranges, truths, turns = [], [], [], []
    distance, stamp = 3.5, 0.0
    while stamp < duration_s:
        frames.append(
            (
                stamp,
                {'front': front.histogram(distance), 'left': left.histogram(distance * 0.5 + 1.0)},
            )
        )
        truths.append((stamp, distance))
        ranges.append((stamp, distance if distance <= 1.0 else math.inf, 0.02, 1.0))
        stamp += 1.0 / rate
        distance -= speed / rate
        if distance < 0.4:  # two readings at <= 0.5 m fired the trigger: turn round
            turns.append(stamp)
            distance = 3.5
    return frames, ranges, truths, turns


def test_all_learners_replay_and_learn(make_scene):
    frames, ranges, truths, turns = corridor_flight(make_scene)
    runs = run_sequence(
        frames,
        proximity=ranges,
        ground_truth=truths,
        heading_changes=turns,
        dictionary_id=DICT,
        curve_window_s=30.0,
        curve_step_s=5.0,
    )
    assert set(runs) == set(LEARNER_KINDS)
    for kind, run in runs.items():
        assert run.stamps.size == len(frames)
        assert set(run.estimates) == {'front', 'left'}
        assert run.near_collisions == len(turns)
        np.testing.assert_allclose(run.ground_truth, [t[1] for t in truths])
        late = run.correlation[run.correlation_times > 100]
        threshold = 0.6 if kind == 'widrow_hoff' else 0.9
        assert late.size and np.all(late > threshold), (kind, late)
        # Nothing is learned before the first near collision.
        first_trigger = ranges[next(i for i, r in enumerate(ranges) if r[1] <= 0.5)][0]
        assert np.all(np.isnan(run.estimates['front'][run.stamps < first_trigger]))
    assert runs['knn_clustered'].online.status().training_samples == 500
    assert runs['knn'].online.status().training_samples > 500


def test_image_frames_go_through_the_extractor():
    dictionary = TextonDictionary(
        np.array([np.full((5, 5, 3), c, dtype=np.float32) for c in ((255, 0, 0), (0, 0, 255))])
    )
    extractor = HistogramExtractor(dictionary, regions=(RegionSpec('full', 0, 1),))
    frames, truths, ranges = [], [], []
    for index in range(40):
        stamp = index * 0.1
        distance = 2.7 - index * 0.055
        image = np.zeros((48, 64, 3), dtype=np.uint8)
        image[:, : int(64 * min(distance / 3, 1))] = (255, 0, 0)  # more red further away
        image[:, int(64 * min(distance / 3, 1)) :] = (0, 0, 255)
        frames.append((stamp, image, 'rgb8'))
        truths.append((stamp, distance))
        ranges.append((stamp, distance if distance < 0.6 else math.inf))
    runs = run_sequence(
        frames, proximity=ranges, ground_truth=truths, extractor=extractor, learners=('knn',)
    )
    run = runs['knn']
    assert run.near_collisions == 0  # never came within 0.5 m
    ranges.append((4.0, 0.4))
    ranges.append((4.1, 0.4))
    runs = run_sequence(
        frames, proximity=ranges, ground_truth=truths, extractor=extractor, learners=('knn',)
    )
    assert runs['knn'].labelled_total == 40
    assert runs['knn'].online.dictionary_id == dictionary.dictionary_id


def test_histogram_frames_need_a_dictionary_id():
    with pytest.raises(Exception, match='dictionary_id'):
        run_sequence([(0.0, {'full': np.ones(3) / 3})])


def test_odometry_rows_give_the_runs_of_their_speeds_and_heading_changes(make_scene):
    frames, ranges, truths, turns = corridor_flight(make_scene, duration_s=60.0)
    # Odometry of the flight: a yaw that turns round where the corridor flight turns.
    yaw, odometry = 0.0, []
    for stamp, _ in truths:
        if turns and any(abs(stamp - t) < 1e-9 for t in turns):
            yaw += math.pi
        odometry.append((stamp, 0.55, yaw, 0.0))
    detected = heading_changes(odometry)
    assert detected.size == len(turns)
    common = {'proximity': ranges, 'ground_truth': truths, 'dictionary_id': DICT}
    common['learners'] = ('knn', 'widrow_hoff')
    by_rows = run_sequence(frames, odometry=odometry, **common)
    by_series = run_sequence(
        frames,
        speeds=[row[:2] for row in odometry],
        heading_changes=detected,
        **common,
    )
    for kind in common['learners']:
        assert by_rows[kind].labelled_total == by_series[kind].labelled_total > 0
        for region in ('front', 'left'):
            np.testing.assert_array_equal(
                by_rows[kind].estimates[region], by_series[kind].estimates[region]
            )


def test_typed_frame_events_replay_like_the_tuples_they_replace(make_scene):
    frames, ranges, truths, turns = corridor_flight(make_scene, duration_s=40.0)
    common = {'proximity': ranges, 'ground_truth': truths, 'heading_changes': turns}
    common['learners'] = ('knn',)
    by_tuples = run_sequence(frames, dictionary_id=DICT, **common)['knn']
    events = [HistogramFrame(stamp, bins, DICT) for stamp, bins in frames]
    by_events = run_sequence(events, **common)['knn']
    assert by_events.labelled_total == by_tuples.labelled_total > 0
    np.testing.assert_array_equal(by_events.estimates['front'], by_tuples.estimates['front'])
    np.testing.assert_array_equal(by_events.ground_truth, by_tuples.ground_truth)
