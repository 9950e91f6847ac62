"""Near-collision detection on REP-117 range readings."""

import math

import pytest
from delfly_ssl_learner.core import NearCollisionDetector
from delfly_ssl_learner.core.errors import ConfigurationError

pytestmark = pytest.mark.unit

INF = math.inf


def feed_all(detector, ranges, start=0.0, dt=0.1):
    events = []
    for index, value in enumerate(ranges):
        event = detector.feed(start + index * dt, value, 0.05, 1.0)
        if event is not None:
            events.append(event)
    return events


def test_fires_once_after_debounce_with_the_first_stamp_of_the_run():
    detector = NearCollisionDetector(trigger_distance=0.5, debounce=3)
    events = feed_all(detector, [INF, 0.8, 0.45, 0.4, 0.35, 0.3, 0.2, 0.3])
    assert len(events) == 1
    assert events[0].stamp == pytest.approx(0.2) and events[0].distance == pytest.approx(0.45)


def test_a_single_spike_is_debounced_away():
    detector = NearCollisionDetector(debounce=2)
    assert feed_all(detector, [INF, 0.3, INF, 0.9, 0.2, 0.8]) == []


def test_rearms_only_after_staying_beyond_hysteresis():
    detector = NearCollisionDetector(debounce=1, hysteresis=0.1, rearm_samples=3)
    # Dithering around the threshold (0.55 is within the hysteresis) must not re-fire.
    events = feed_all(detector, [0.4, 0.55, 0.45, 0.58, 0.4, INF, INF, INF, 0.4])
    assert [round(e.stamp, 3) for e in events] == [0.0, 0.8]
    assert detector.counters.events == 2


def test_rep117_special_values():
    detector = NearCollisionDetector(debounce=2)
    events = feed_all(detector, [-INF, -INF])  # too close to measure: at min_range
    assert len(events) == 1 and events[0].distance == pytest.approx(0.05)
    assert detector.counters.too_close == 2
    feed_all(detector, [INF, 2.0], start=1.0)  # nothing in range / beyond max_range
    assert detector.counters.out_of_range == 2


def test_invalid_readings_are_counted_and_ignored():
    detector = NearCollisionDetector(debounce=2)
    events = feed_all(detector, [0.3, math.nan, -0.2, 0.3])
    assert len(events) == 1  # NaN and negative did not break the run
    assert detector.counters.nan == 1 and detector.counters.negative == 1
    assert detector.counters.accepted == 2


def test_time_going_backwards_restarts_the_run():
    detector = NearCollisionDetector(debounce=2)
    assert detector.feed(10.0, 0.3) is None
    assert detector.feed(1.0, 0.3) is None  # bag loop: the earlier reading is forgotten
    assert detector.counters.time_backwards == 1
    assert detector.feed(1.1, 0.3) is not None


def test_bad_configuration_is_refused():
    with pytest.raises(ConfigurationError):
        NearCollisionDetector(trigger_distance=0)
    with pytest.raises(ConfigurationError):
        NearCollisionDetector(debounce=0)


def test_default_fires_on_the_first_reading_like_a_vehicle_that_turns_at_once():
    detector = NearCollisionDetector()
    events = feed_all(detector, [0.57, 0.515, 0.46, INF])  # the simulator turns after 0.46
    assert len(events) == 1 and events[0].distance == pytest.approx(0.46)


def test_an_obstacle_that_stays_within_the_trigger_fires_again_every_repeat_interval():
    """A turn that did not get clear (pinned in a corner) must not silence the sensor."""
    detector = NearCollisionDetector(repeat_interval=1.0)
    events = [detector.feed(t / 10, 0.3, 0.02, 0.6) for t in range(35)]  # 3.5 s at 0.3 m
    fired = [round(e.stamp, 1) for e in events if e is not None]
    assert fired == [0.0, 1.0, 2.0, 3.0]
    assert detector.counters.events == 4 and detector.counters.repeats == 3


def test_repeats_can_be_switched_off():
    detector = NearCollisionDetector(repeat_interval=0.0)
    events = [detector.feed(t / 10, 0.3, 0.02, 0.6) for t in range(35)]
    assert sum(e is not None for e in events) == 1
    with pytest.raises(ConfigurationError):
        NearCollisionDetector(repeat_interval=-1.0)


def test_one_rep117_check_for_the_detector_the_proximity_node_and_ground_truth():
    """+inf and -inf are readings, NaN and negative finite values are not (REP-117)."""
    from delfly_ssl_learner.core.proximity import range_reading_problem

    assert range_reading_problem(math.nan) == 'nan'
    assert range_reading_problem(-0.01) == 'negative'
    assert range_reading_problem(-1e30) == 'negative'
    for reading in (0.0, 0.49, 4.0, math.inf, -math.inf):
        assert range_reading_problem(reading) is None, reading
