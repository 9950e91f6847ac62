"""The learning pipeline (core.pipeline): typed events in, estimates, labels and a reason
for every refusal out; event order, time jumps and heading restarts."""

import math

import numpy as np
import pytest
from delfly_ssl_learner.core.heading import HeadingChangeDetector
from delfly_ssl_learner.core.online import OnlineConfig, OnlineSelfSupervisedLearner
from delfly_ssl_learner.core.pipeline import (
    DictionaryExpected,
    GroundTruth,
    HeadingChange,
    HistogramFrame,
    ImageFrame,
    NearCollision,
    Odometry,
    Pipeline,
    RangeReading,
    Refusal,
    TimeJump,
    heading_changes,
    merge_events,
)

pytestmark = pytest.mark.unit

DICT = 'dict-a'
BINS = 6


def bins(distance: float) -> dict[str, np.ndarray]:
    share = min(max(distance / 4.0, 0.0), 1.0)
    near, far = np.linspace(1, 2, BINS), np.linspace(2, 1, BINS)
    front = (1 - share) * near / near.sum() + share * far / far.sum()
    return {'front': front, 'left': np.roll(front, 1)}


def pipeline(**config) -> Pipeline:
    online = OnlineSelfSupervisedLearner(OnlineConfig(**{'dictionary_id': DICT, **config}))
    return Pipeline(online)


def approach(p: Pipeline, first: float, frames: int = 20, truth: bool = False) -> float:
    """Frames of a straight approach at 0.55 m/s, 10 Hz; returns the last frame's stamp."""
    stamp = first
    for index in range(frames):
        stamp = first + 0.1 * index
        distance = 0.5 + 0.055 * (frames - 1 - index)
        assert p.feed(HistogramFrame(stamp, bins(distance), DICT)).accepted
        if truth:
            p.feed(GroundTruth(stamp, distance))
    return stamp


def test_an_accepted_frame_gives_estimates_and_a_refused_one_its_reason():
    p = pipeline()
    out = p.feed(HistogramFrame(1.0, bins(2.0), DICT))
    assert out.refused is None and out.accepted
    assert [e.region for e in out.estimates.estimates] == ['front', 'left']
    refused = {
        Refusal.WRONG_DICTIONARY: HistogramFrame(1.1, bins(2.0), 'other'),
        Refusal.WRONG_LENGTH: HistogramFrame(1.2, {'front': [0.5, 0.5], 'left': [0.5, 0.5]}, DICT),
        Refusal.NOT_FINITE: HistogramFrame(1.3, {**bins(2.0), 'front': [math.nan] * BINS}, DICT),
        Refusal.NOT_NORMALISED: HistogramFrame(1.4, {**bins(2.0), 'left': [1.0] * BINS}, DICT),
        Refusal.MISSING_REGION: HistogramFrame(1.5, {'front': bins(2.0)['front']}, DICT),
        Refusal.BAD_NEAR_COLLISION: NearCollision(1.6, math.nan),
        Refusal.BAD_RANGE: RangeReading(1.7, -0.3),
        Refusal.BAD_GROUND_TRUTH: GroundTruth(1.8, math.nan),
        Refusal.BAD_ODOMETRY: Odometry(1.9),  # neither speed nor yaw
        Refusal.BAD_SPEED: Odometry(2.0, speed=-1.0),
    }
    for reason, event in refused.items():
        out = p.feed(event)
        assert out.refused is reason, (event, out)
        assert out.estimates is None and out.near_collision is None
    counters = p.online.counters.as_dict()
    for reason in refused:
        if reason.value in counters:
            assert counters[reason.value] == 1, reason  # counted once, under its own name
    assert p.online.counters.frames == 1
    assert p.detector.counters.negative == 1  # the trigger saw (and refused) it as well
    assert all(r.is_frame for r in list(refused)[:5]) and not Refusal.BAD_RANGE.is_frame


def test_frames_before_a_dictionary_is_expected_are_refused_until_it_is():
    p = Pipeline(OnlineSelfSupervisedLearner(OnlineConfig()))
    assert p.feed(HistogramFrame(0.0, bins(2.0), DICT)).refused is Refusal.NO_DICTIONARY
    assert p.feed(DictionaryExpected(DICT, BINS)).dictionary_changed
    assert not p.feed(DictionaryExpected(DICT)).dictionary_changed
    assert p.feed(HistogramFrame(0.1, bins(2.0), DICT)).accepted
    assert p.online.counters.no_dictionary == 1


def test_a_range_reading_fires_the_trigger_and_labels_the_approach_with_odometry_speed():
    p = pipeline()
    p.feed(Odometry(0.0, speed=0.5))
    last = approach(p, 0.0)
    assert p.feed(RangeReading(last - 0.05, math.inf, 0.02, 1.0)).near_collision is None
    # The obstacle is seen coming (a reading above the trigger), then the trigger fires.
    assert p.feed(RangeReading(last, 0.52, 0.02, 1.0)).near_collision is None
    out = p.feed(RangeReading(last + 0.05, 0.45, 0.02, 1.0))
    assert out.near_collision is not None and out.near_collision.distance == 0.45
    assert out.labelled == 20 and p.online.labelled_total == 20
    # Debounced: the obstacle still in range soon after is no second near collision.
    assert p.feed(RangeReading(last + 0.1, 0.45)).near_collision is None
    given = p.feed(NearCollision(last + 5.0, 0.5, speed=0.55))
    assert given.near_collision is not None and given.labelled == 0  # nothing buffered


def test_simultaneous_events_merge_in_event_order():
    # One stamp, every kind: odometry (a turn) first, the range reading last.
    stamp = 3.0
    streams = [
        [RangeReading(stamp, 0.4)],
        [HistogramFrame(stamp, bins(0.5), DICT)],
        [GroundTruth(stamp, 0.5)],
        [Odometry(stamp, 0.55, 1.0, 2.0)],
    ]
    kinds = [type(event) for event in merge_events(*streams)]
    assert kinds == [Odometry, GroundTruth, HistogramFrame, RangeReading]
    p = pipeline()
    p.feed(Odometry(2.0, 0.55, 0.0, 0.0))  # the straight segment starts
    approach(p, 1.0, frames=10)  # 1.0 .. 1.9
    outcomes = [p.feed(event) for event in merge_events(*streams)]
    assert outcomes[0].heading_changed  # the turn at 3.0 ends the approach of 1.0 .. 1.9 ...
    assert outcomes[1].paired is None and outcomes[2].truth == 0.5  # truth before the frame
    assert outcomes[3].labelled == 1  # ... and the frame at the trigger instant is labelled


def test_a_heading_change_restarts_the_filter_and_cuts_off_the_approach():
    p = pipeline(filter_time_constant_s=5.0)
    p.feed(Odometry(0.0, 0.55, 0.0, 0.0))
    last = approach(p, 0.0)
    p.feed(NearCollision(last, 0.5, 0.55))  # trained: estimates are finite now
    last = approach(p, 10.0)
    before = p.feed(HistogramFrame(last + 0.1, bins(3.0), DICT)).estimates.estimates[0]
    assert before.distance_filtered != pytest.approx(before.distance, abs=1e-3)  # lagging
    turned = p.feed(Odometry(last + 0.15, 0.55, 0.0, 1.0))  # a commanded turn
    assert turned.heading_changed and turned.refused is None
    after = p.feed(HistogramFrame(last + 0.2, bins(3.0), DICT)).estimates.estimates[0]
    assert after.distance_filtered == after.distance  # the filter started again
    assert p.feed(NearCollision(last + 0.3, 0.5)).labelled == 1  # the frame after the turn
    # Commanded turns arrive as HeadingChange events, with the same effect on the buffer.
    approach(p, 20.0, frames=5)
    assert p.feed(HeadingChange(20.45)).heading_changed
    assert p.feed(NearCollision(20.5, 0.5)).labelled == 0


def test_a_time_jump_clears_buffers_and_the_heading_segment_but_keeps_the_model():
    p = pipeline()
    p.feed(Odometry(50.0, 0.55, 0.0, 0.0))
    last = approach(p, 50.0, truth=True)
    p.feed(NearCollision(last, 0.5, 0.55))
    approach(p, 60.0, frames=5)
    samples = p.online.status().training_samples
    assert p.feed(TimeJump(1.0)).accepted
    assert p.online.counters.time_jumps == 1
    assert p.online.status().training_samples == samples  # the model stays
    assert p.feed(NearCollision(62.0, 0.5)).labelled == 0  # the buffered frames went
    # The heading segment went too: this yaw starts a new one instead of ending the old.
    assert not p.feed(Odometry(1.0, 0.55, 0.5, 0.0)).heading_changed
    assert p.latest_speed == 0.55
    # The frame-truth pairing restarted: an old reading does not pair with new frames.
    assert math.isnan(p.feed(HistogramFrame(1.1, bins(2.0), DICT)).truth)


def test_ground_truth_pairs_with_the_frame_nearest_in_time_in_either_order():
    p = pipeline()
    out = p.feed(HistogramFrame(1.0, bins(2.0), DICT))
    assert math.isnan(out.truth)
    assert p.feed(GroundTruth(1.05, 2.0)).paired == (1.0, 2.0)  # came after the frame
    assert p.feed(HistogramFrame(1.1, bins(2.0), DICT)).truth == 2.0  # came before it
    assert p.feed(GroundTruth(5.0, 1.0)).paired is None  # too far from any frame
    # REP-117 +inf: refused by the learner's correlation, still recorded for the frame.
    assert math.isnan(p.feed(HistogramFrame(6.0, bins(2.0), DICT)).truth)
    inf = p.feed(GroundTruth(6.0, math.inf))
    assert inf.refused is Refusal.BAD_GROUND_TRUTH and inf.paired == (6.0, math.inf)


def test_image_frames_need_a_describer_and_are_refused_until_it_describes_them():
    seen = []

    def describer(stamp, image, encoding):
        seen.append((stamp, image.shape, encoding))
        return None if stamp < 1.0 else HistogramFrame(stamp, bins(float(image.mean())), 'made')

    p = Pipeline(OnlineSelfSupervisedLearner(OnlineConfig()), describer=describer)
    image = np.full((4, 4, 3), 2, dtype=np.uint8)
    assert p.feed(ImageFrame(0.5, image)).refused is Refusal.NOT_DESCRIBED
    out = p.feed(ImageFrame(1.0, image, 'bgr8'))
    assert out.accepted and p.online.dictionary_id == 'made'  # the describer's dictionary
    assert seen == [(0.5, (4, 4, 3), 'rgb8'), (1.0, (4, 4, 3), 'bgr8')]
    with pytest.raises(TypeError, match='describer'):
        pipeline().feed(ImageFrame(0.0, image))
    with pytest.raises(TypeError, match='not a pipeline event'):
        pipeline().feed((0.0, bins(2.0)))


def test_a_replaced_learner_keeps_the_detectors():
    p = pipeline()
    p.headings = HeadingChangeDetector(yaw_threshold=0.1)
    p.feed(Odometry(0.0, 0.55, 0.0, 0.0))
    p.online = OnlineSelfSupervisedLearner(OnlineConfig(learner='knn', dictionary_id=DICT))
    assert p.feed(Odometry(0.1, 0.55, 0.15, 0.0)).heading_changed  # the same segment
    assert p.feed(HistogramFrame(0.2, bins(2.0), DICT)).estimates.learner == 'knn'


def test_heading_changes_of_recorded_odometry_are_the_ones_the_pipeline_sees():
    rng = np.random.default_rng(3)
    yaw = np.cumsum(rng.normal(0, 0.03, 300))
    rate = rng.normal(0, 0.15, 300)
    rate[[50, 120, 121]] = 1.5  # commanded turns
    rate[200] = math.nan  # no rate: the yaw still counts
    yaw[200:] += 0.5  # an instant turn between two samples
    rows = [(0.1 * i, 0.55, yaw[i], rate[i]) for i in range(300)]
    rows[10] = (1.0, 0.55, math.nan, 5.0)  # no yaw: skipped
    p = pipeline()
    seen = [row[0] for row in rows if p.feed(Odometry(*row)).heading_changed]
    np.testing.assert_array_equal(heading_changes(rows), seen)
    assert {5.0, 12.0, 12.1, 20.0} <= set(np.round(seen, 6)) and 1.0 not in seen


def test_a_trigger_the_learner_refuses_is_still_reported_for_the_controller():
    # A spike with no approach before it teaches nothing (NO_APPROACH), but the proximity
    # sensor did fire: the in-process controller turns at it, as the avoidance node does at
    # every near_collision the proximity node publishes.
    p = pipeline()
    last = approach(p, 0.0)
    assert p.feed(RangeReading(last, math.inf, 0.02, 1.0)).near_collision is None  # nothing
    out = p.feed(RangeReading(last + 0.05, 0.45, 0.02, 1.0))  # then at once 0.45 m
    assert out.refused is Refusal.NO_APPROACH and out.labelled == 0
    assert out.near_collision is not None and out.near_collision.distance == 0.45
    assert p.online.labelled_total == 0
