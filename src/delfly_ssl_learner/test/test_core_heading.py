"""Heading changes from odometry samples."""

import math

import pytest
from delfly_ssl_learner.core.errors import ConfigurationError
from delfly_ssl_learner.core.heading import HeadingChangeDetector, angle_between

pytestmark = pytest.mark.unit


def test_an_instant_turn_between_two_samples_is_a_heading_change():
    detector = HeadingChangeDetector()
    assert [detector.update(yaw) for yaw in (0.0, 0.0, 1.5, 1.5)] == [False, False, True, False]


def test_a_commanded_yaw_rate_is_a_heading_change_at_once():
    detector = HeadingChangeDetector(rate_threshold=0.3)
    detector.update(0.0)
    assert detector.update(0.01, yaw_rate=1.0)


def test_slow_drift_ends_the_segment_once_it_adds_up():
    detector = HeadingChangeDetector(yaw_threshold=0.2)
    changes = [detector.update(0.01 * i, yaw_rate=0.01) for i in range(50)]
    assert changes.index(True) == 20 and sum(changes) == 2


def test_wrapping_at_pi_is_not_a_turn():
    detector = HeadingChangeDetector()
    detector.update(math.pi - 0.01)
    assert not detector.update(-math.pi + 0.01)
    assert angle_between(math.pi - 0.01, -math.pi + 0.01) == pytest.approx(0.02)


def test_non_finite_samples_are_ignored_and_bad_thresholds_refused():
    detector = HeadingChangeDetector()
    detector.update(0.0)
    assert not detector.update(math.nan) and not detector.update(0.0, yaw_rate=math.inf)
    with pytest.raises(ConfigurationError):
        HeadingChangeDetector(yaw_threshold=0.0)


def test_yaw_of_a_quaternion_message_and_of_its_components():
    """One yaw function for the learner node, flight logs and the view (it was written twice)."""
    from types import SimpleNamespace

    from delfly_ssl_learner.core.heading import yaw_from_quaternion, yaw_of

    for yaw in (0.0, 0.7, -2.5, math.pi - 1e-6):
        q = SimpleNamespace(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        assert yaw_of(q) == pytest.approx(yaw)
        assert yaw_from_quaternion(q.z, q.w) == pytest.approx(yaw)
    # Roll does not change the yaw: q = q_yaw(1.0) * q_roll(0.3).
    cr, sr, cy, sy = math.cos(0.15), math.sin(0.15), math.cos(0.5), math.sin(0.5)
    rolled = SimpleNamespace(x=sr * cy, y=sr * sy, z=cr * sy, w=cr * cy)
    assert yaw_of(rolled) == pytest.approx(1.0)
