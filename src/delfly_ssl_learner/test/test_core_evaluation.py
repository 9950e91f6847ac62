"""Correlation, correlation over time, low-pass filter, held-out evaluation."""

import math

import numpy as np
import pytest
from delfly_ssl_learner.core import (
    KnnLearner,
    LowPassFilter,
    SlidingCorrelation,
    correlation_over_time,
    evaluate_held_out,
    pearson,
)

pytestmark = pytest.mark.unit


def test_pearson_known_values():
    x = np.arange(10.0)
    assert pearson(x, 2 * x + 1) == pytest.approx(1.0)
    assert pearson(x, -x) == pytest.approx(-1.0)
    assert pearson(np.array([1.0, 2.0, 3.0, 4.0]), np.array([1.0, 3.0, 2.0, 4.0])) == (
        pytest.approx(0.8)
    )
    assert math.isnan(pearson(x, np.ones(10)))
    assert math.isnan(pearson(x[:2], x[:2]))
    assert pearson(np.array([1.0, np.nan, 2.0, 3.0]), np.array([1.0, 5.0, 2.0, 3.0])) == (
        pytest.approx(1.0)
    )


def test_correlation_over_time_uses_a_sliding_window():
    stamps = np.arange(0, 100, 0.1)
    truth = np.sin(stamps)
    # Estimates are pure noise for the first 50 s, then follow the truth.
    rng = np.random.default_rng(0)
    estimates = np.where(stamps < 50, rng.normal(size=stamps.size), truth)
    times, values = correlation_over_time(stamps, estimates, truth, window_s=10, step_s=1)
    assert times[0] == pytest.approx(1.0) and times[-1] == pytest.approx(99.9, abs=1)
    assert np.all(np.abs(values[(times > 15) & (times < 45)]) < 0.4)
    assert np.all(values[times > 61] > 0.99)


def test_low_pass_filter_step_response_and_nan_handling():
    lowpass = LowPassFilter(time_constant_s=1.0)
    assert math.isnan(lowpass.update(0.0, math.nan))
    assert lowpass.update(0.0, 0.0) == 0.0
    assert lowpass.update(1.0, 1.0) == pytest.approx(0.5)  # a = dt/(τ+dt) = 0.5
    assert lowpass.update(1.5, math.nan) == pytest.approx(0.5)
    value = lowpass.update(2.0, 1.0)  # dt = 1 since the last finite sample
    assert value == pytest.approx(0.75)
    assert lowpass.update(0.5, 3.0) == 3.0  # time went back: restart at the sample


def test_sliding_correlation_forgets_old_pairs():
    window = SlidingCorrelation(window_s=5.0)
    for t in range(10):
        window.add(float(t), float(t), float(-t))  # anti-correlated
    for t in range(10, 20):
        window.add(float(t), float(t), float(t))
    assert len(window) == 6  # pairs with t in [14, 19]
    assert window.value() == pytest.approx(1.0)
    window.add(20.0, math.nan, 1.0)
    assert len(window) == 6


def test_held_out_evaluation_does_not_learn(scene):
    rng = np.random.default_rng(1)
    train_d = rng.uniform(0.5, 4, 300)
    learner = KnnLearner(24)
    learner.learn(np.array([scene.histogram(d) for d in train_d]), train_d)
    test_d = rng.uniform(0.5, 4, 100)
    result = evaluate_held_out(learner, np.array([scene.histogram(d) for d in test_d]), test_d)
    assert result.correlation > 0.95 and result.rmse < 0.3 and result.samples == 100
    assert learner.training_samples == 300
