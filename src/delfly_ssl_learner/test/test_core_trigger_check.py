"""Labels that survive a bad range sensor: a false trigger (a spike out of nothing, a jump no
vehicle can close) labels nothing and is counted; a trigger the trained learner confidently
sees far away is refused; a real approach still teaches; a missed trigger costs only its own
frames."""

import math

import numpy as np
import pytest
from delfly_ssl_learner.core.errors import ConfigurationError
from delfly_ssl_learner.core.online import OnlineConfig, OnlineSelfSupervisedLearner
from delfly_ssl_learner.core.pipeline import (
    DictionaryExpected,
    HistogramFrame,
    NearCollision,
    Odometry,
    Pipeline,
    RangeReading,
    Refusal,
)
from delfly_ssl_learner.core.proximity import TriggerCheck

pytestmark = pytest.mark.unit

DICT = 'd0'
BINS = 8
MAX_RANGE = 0.6


def bins(distance: float) -> dict[str, np.ndarray]:
    """Histograms that change smoothly with distance (a learner can learn them)."""
    centre = min(distance, 4.0) / 4.0 * (BINS - 1)
    row = np.exp(-0.5 * (np.arange(BINS) - centre) ** 2)
    row /= row.sum()
    return {'front': row, 'left': row[::-1].copy()}


def pipeline(**config) -> Pipeline:
    p = Pipeline(OnlineSelfSupervisedLearner(OnlineConfig(**config)))
    p.feed(DictionaryExpected(DICT, BINS))
    return p


def reading(distance: float) -> float:
    """What an IR sensor of MAX_RANGE reads at this distance."""
    return distance if distance <= MAX_RANGE else math.inf


def fly(p: Pipeline, first: float, distances, ranges=None) -> float:
    """One frame, odometry and range reading every 0.1 s; returns the next stamp."""
    stamp = first
    for index, distance in enumerate(distances):
        stamp = first + 0.1 * index
        p.feed(Odometry(stamp, 0.55, 0.0, 0.0))
        p.feed(HistogramFrame(stamp, bins(distance), DICT))
        value = reading(distance) if ranges is None else ranges[index]
        p.feed(RangeReading(stamp, value, 0.02, MAX_RANGE))
    return stamp + 0.1


def approach(start: float = 3.0, end: float = 0.5) -> list[float]:
    count = round((start - end) / 0.055) + 1
    return [end + 0.055 * (count - 1 - i) for i in range(count)]


def test_the_check_passes_an_approach_and_refuses_a_spike_and_a_jump():
    check = TriggerCheck(readings=1, window=0.5, max_closing_speed=2.0)
    assert check.problem(1.0, 0.4) is None  # nothing read yet: no evidence
    for index, value in enumerate((math.inf, math.inf, 0.57, 0.515)):
        check.observe(0.1 * index, value, 0.02, MAX_RANGE)
    assert check.problem(0.4, 0.46) is None  # seen coming
    spike = TriggerCheck()
    for index in range(5):
        spike.observe(0.1 * index, math.inf, 0.02, MAX_RANGE)
    assert spike.problem(0.5, 0.3) == 'no_approach'  # out of nothing
    tof = TriggerCheck()
    for index, value in enumerate((1.85, 1.80, 1.75)):
        tof.observe(0.1 * index, value, 0.02, 2.0)
    assert tof.problem(0.3, 0.3) == 'no_approach'  # 1.45 m in 0.1 s: no vehicle closes so
    assert tof.problem(0.3, 1.70) is None
    # Readings after the trigger, or a long time before it, are no evidence of an approach.
    late = TriggerCheck()
    late.observe(0.0, 0.55, 0.02, MAX_RANGE)
    assert late.problem(1.0, 0.45) == 'no_approach'  # 1 s before: outside the window
    off = TriggerCheck(readings=0)
    off.observe(0.0, math.inf)
    assert off.problem(0.1, 0.3) is None  # a binary sensor: no check
    for bad in ({'readings': -1}, {'window': 0.0}, {'max_closing_speed': math.nan}):
        with pytest.raises(ConfigurationError):
            TriggerCheck(**bad)


def test_a_stream_with_a_false_trigger_does_not_add_its_labels():
    p = pipeline()
    # 3 s of straight flight far from any wall (2.5 .. 4 m), the sensor reads nothing ...
    far = [4.0 - 0.055 * i for i in range(25)]
    ranges = [math.inf] * len(far)
    ranges[20] = 0.31  # ... but fires at a reflection: a spike
    stamp = fly(p, 0.0, far, ranges)
    online = p.online
    assert online.labelled_total == 0 and online.near_collisions == 0
    assert online.counters.no_approach == 1
    assert online.status().rejected_near_collisions == 1
    assert p.detector.counters.events == 1  # the trigger fired; the learner refused it
    # The real approach that follows teaches, with labels of the true distances.
    p.feed(Odometry(stamp, 0.55, 1.5, 3.0))  # the vehicle turned at the false trigger
    wall = approach(3.0, 0.5)
    fly(p, stamp + 0.1, wall)
    assert online.near_collisions == 1 and 0 < online.labelled_total <= 64
    assert online.status().rejected_near_collisions == 1


def test_a_trained_learner_that_confidently_sees_far_refuses_the_trigger():
    config = {
        'trigger_doubt_distance': 2.0,
        'trigger_doubt_spread': 0.5,
        'trigger_doubt_samples': 30,
    }
    p = pipeline(**config, trigger_approach_readings=0)  # the estimates alone decide
    stamp = 0.0
    for _ in range(3):  # three approaches: the learner knows what near and far look like
        stamp = fly(p, stamp, approach(3.5, 0.5))
        p.feed(Odometry(stamp, 0.55, stamp, 3.0))  # the turn
        stamp += 0.5
    learned = p.online.labelled_total
    assert learned >= 30 and p.online.counters.seen_far == 0
    # Far from the wall (3 m) a near collision arrives from elsewhere (another node).
    fly(p, stamp, [3.2 - 0.055 * i for i in range(6)], [math.inf] * 6)
    out = p.feed(NearCollision(stamp + 0.5, 0.4))
    assert out.refused is Refusal.SEEN_FAR and out.labelled == 0
    assert p.online.labelled_total == learned
    assert p.online.status().rejected_near_collisions == 1
    # An untrained learner has no say: the same trigger (no range evidence) is learned.
    fresh = pipeline(**config, trigger_approach_readings=0)
    fly(fresh, 0.0, [3.2 - 0.055 * i for i in range(6)], [math.inf] * 6)
    assert fresh.feed(NearCollision(0.6, 0.4)).labelled > 0


def test_a_missed_trigger_costs_only_its_own_frames():
    p = pipeline()
    first = approach(2.0, 0.1)  # the sensor misses this wall: it reads nothing ...
    stamp = fly(p, 0.0, first, [math.inf] * len(first))
    p.feed(Odometry(stamp, 0.55, 1.5, 3.0))  # ... and the vehicle turns at the wall
    second = approach(2.5, 0.5)
    fly(p, stamp + 0.1, second)
    online = p.online
    assert online.near_collisions == 1
    # Only the second approach's frames (the distances it covered) are labelled.
    assert online.labelled_total == len(second)
    assert online.counters.rejected_near_collisions == 0


def test_the_settings_are_checked():
    for bad in (
        {'trigger_approach_readings': -1},
        {'trigger_approach_window_s': 0.0},
        {'trigger_max_closing_speed': -1.0},
        {'trigger_doubt_distance': math.nan},
        {'trigger_doubt_spread': -0.1},
        {'trigger_doubt_samples': -5},
    ):
        with pytest.raises(ConfigurationError):
            OnlineSelfSupervisedLearner(OnlineConfig(**bad))
