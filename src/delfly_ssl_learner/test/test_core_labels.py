"""Retrograde labels from a constructed flight."""

import numpy as np
import pytest
from delfly_ssl_learner.core import RetrogradeLabeller
from delfly_ssl_learner.core.errors import LearnerError

pytestmark = pytest.mark.unit


def fly(labeller, stamps, speeds=None):
    for index, stamp in enumerate(stamps):
        speed = None if speeds is None else speeds[index]
        labeller.add(stamp, np.array([index, 1.0]), speed)


def test_constant_speed_labels_follow_the_formula():
    labeller = RetrogradeLabeller(buffer_size=64, default_speed=0.55)
    stamps = np.arange(0, 3.0, 0.1)
    fly(labeller, stamps)
    batch = labeller.label(trigger_stamp=3.0, trigger_distance=0.5)
    np.testing.assert_allclose(batch.labels, 0.5 + 0.55 * (3.0 - stamps))
    np.testing.assert_array_equal(batch.features[:, 0], np.arange(len(stamps)))
    assert len(labeller) == 0  # emptied: the vehicle turns after a near collision


def test_speed_given_at_the_collision_overrides_the_default():
    labeller = RetrogradeLabeller(default_speed=0.55, use_frame_speeds=False)
    fly(labeller, [0.0, 1.0, 2.0])
    np.testing.assert_allclose(labeller.label(2.0, 0.4, speed=1.0).labels, [2.4, 1.4, 0.4])


def test_buffer_keeps_the_newest_64_frames_only():
    labeller = RetrogradeLabeller(buffer_size=64)
    fly(labeller, np.arange(100) * 0.1)
    batch = labeller.label(10.0, 0.5)
    assert len(batch) == 64
    assert batch.features[0, 0] == 36  # frames 36..99 survive


def test_heading_change_empties_the_buffer():
    labeller = RetrogradeLabeller()
    fly(labeller, [0.0, 0.1, 0.2])
    labeller.clear()
    fly(labeller, [0.3, 0.4])
    np.testing.assert_allclose(labeller.label(0.5, 0.5).stamps, [0.3, 0.4])


def test_frames_after_the_trigger_and_too_far_labels_are_dropped():
    labeller = RetrogradeLabeller(max_label_distance=2.0, default_speed=1.0)
    fly(labeller, [0.0, 1.0, 2.0, 3.0, 3.5])
    batch = labeller.label(3.0, 0.5)
    np.testing.assert_allclose(batch.stamps, [2.0, 3.0])  # 3.5 is after; 0.0, 1.0 too far
    np.testing.assert_allclose(batch.labels, [1.5, 0.5])


def test_odometry_speeds_are_integrated_backwards():
    labeller = RetrogradeLabeller(default_speed=0.55)
    # 1 m/s for the first two seconds, then 0.5 m/s.
    stamps = [0.0, 1.0, 2.0, 3.0]
    fly(labeller, stamps, speeds=[1.0, 1.0, 0.5, 0.5])
    batch = labeller.label(4.0, 0.5)
    # From the trigger back: 3→4 at 0.5, 2→3 at 0.5, 1→2 trapezoid 0.75, 0→1 at 1.0.
    np.testing.assert_allclose(
        batch.labels, [0.5 + 0.5 + 0.5 + 0.75 + 1.0, 0.5 + 0.5 + 0.5 + 0.75, 1.5, 1.0]
    )


def test_missing_odometry_falls_back_to_constant_speed():
    labeller = RetrogradeLabeller(default_speed=0.5)
    fly(labeller, [0.0, 1.0], speeds=[1.0, None])
    np.testing.assert_allclose(labeller.label(1.0, 0.5).labels, [1.0, 0.5])


def test_time_going_back_restarts_and_bad_triggers_are_refused():
    labeller = RetrogradeLabeller()
    fly(labeller, [5.0, 5.1])
    labeller.add(1.0, np.array([9.0, 1.0]))
    assert len(labeller) == 1
    with pytest.raises(LearnerError):
        labeller.label(2.0, float('nan'))
    with pytest.raises(LearnerError):
        labeller.add(1.1, np.array([1.0, 2.0, 3.0]))


def test_a_turn_reported_before_its_near_collision_keeps_the_approach():
    """Odometry reporting the turn can arrive before the near collision that caused it."""
    labeller = RetrogradeLabeller()
    fly(labeller, np.arange(0, 3.0, 0.1))  # the approach, frames 0..29
    labeller.heading_changed(3.05)  # the turn after the trigger, reported first
    labeller.add(3.1, np.array([99, 1.0]))  # a frame after the turn
    batch = labeller.label(trigger_stamp=2.95, trigger_distance=0.5)
    assert len(batch) == 30
    np.testing.assert_array_equal(batch.features[:, 0], np.arange(30))


def test_a_stamped_turn_cuts_off_earlier_frames_for_later_triggers():
    labeller = RetrogradeLabeller()
    fly(labeller, np.arange(0, 2.0, 0.1))  # frames 0..19 on the old heading
    labeller.heading_changed(2.0)
    for index, stamp in enumerate(np.arange(2.0, 3.0, 0.1)):
        labeller.add(stamp, np.array([100 + index, 1.0]))
    batch = labeller.label(trigger_stamp=3.0, trigger_distance=0.5)
    np.testing.assert_array_equal(batch.features[:, 0], 100 + np.arange(10))
    np.testing.assert_allclose(batch.labels, 0.5 + 0.55 * (3.0 - np.arange(2.0, 3.0, 0.1)))
