"""Heading-change default vs. the yaw-rate noise of straight flight (docs/results.md)."""

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from delfly_ssl_learner.core.heading import HeadingChangeDetector

pytestmark = pytest.mark.node

FRAME_RATE = 10.0
HEADING_NOISE = 0.05  # rad/sqrt(s), the simulator's real-flight disturbance preset


def noisy_straight_flight(seconds: float, seed: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Yaw and measured yaw rate of a straight flight whose heading random-walks."""
    dt = 1.0 / FRAME_RATE
    steps = np.random.default_rng(seed).normal(0, HEADING_NOISE * math.sqrt(dt), int(seconds / dt))
    return np.cumsum(steps), steps / dt


def breaks(detector: HeadingChangeDetector, yaw: np.ndarray, rate: np.ndarray) -> int:
    return sum(detector.update(float(y), float(r)) for y, r in zip(yaw, rate, strict=True))


def test_yaw_rate_noise_of_straight_flight_rarely_ends_a_segment_by_default():
    yaw, rate = noisy_straight_flight(600.0)
    # Rate alone: compare thresholds with the yaw criterion out of the way.
    by_rate_default = breaks(HeadingChangeDetector(yaw_threshold=100.0), yaw, rate)
    by_rate_old = breaks(HeadingChangeDetector(yaw_threshold=100.0, rate_threshold=0.3), yaw, rate)
    assert by_rate_old > 200  # the old 0.3 rad/s: a break every ~2 s of straight flight
    assert by_rate_default <= 3
    # With the yaw criterion the accumulated drift still ends segments now and then.
    assert breaks(HeadingChangeDetector(), yaw, rate) < by_rate_old / 5


def test_the_slowest_commanded_turn_is_still_a_heading_change_on_its_first_frame():
    detector = HeadingChangeDetector()
    detector.update(0.0, 0.0)
    assert detector.update(0.1, yaw_rate=1.0)  # vision turn rate of the controller


def test_learner_node_and_its_parameter_file_use_the_core_default():
    from delfly_ssl_learner.learner_node import PARAMS

    defaults = {spec.name: spec.default for spec in PARAMS}
    core = HeadingChangeDetector()
    assert defaults['heading_change_rate'] == core.rate_threshold
    assert defaults['heading_change_yaw'] == core.yaw_threshold
    path = Path(__file__).resolve().parents[1] / 'config' / 'learner.yaml'
    listed = yaml.safe_load(path.read_text())['/**/learner']['ros__parameters']
    assert listed['heading_change_rate'] == core.rate_threshold
