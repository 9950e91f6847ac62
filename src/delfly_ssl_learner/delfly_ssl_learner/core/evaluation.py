"""Evaluation: Pearson correlation, correlation over time, low-pass filtering, held-out runs.

The paper scores learners by the correlation coefficient between estimates and ground
truth (§V-A), plotted over time, and shows low-pass filtered estimates (Fig. 3).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ConfigurationError
from .learners import Learner


def pearson(estimates: np.ndarray, truths: np.ndarray) -> float:
    """Pearson r of finite pairs; NaN with fewer than 3 pairs or no variation."""
    x = np.asarray(estimates, dtype=np.float64).reshape(-1)
    y = np.asarray(truths, dtype=np.float64).reshape(-1)
    if x.shape != y.shape:
        raise ValueError(f'{x.size} estimates but {y.size} truths')
    finite = np.isfinite(x) & np.isfinite(y)
    x, y = x[finite], y[finite]
    if x.size < 3:
        return math.nan
    x = x - x.mean()
    y = y - y.mean()
    denominator = math.sqrt(float(x @ x) * float(y @ y))
    if denominator <= 1e-12:
        return math.nan
    return float(np.clip((x @ y) / denominator, -1.0, 1.0))


def correlation_over_time(
    stamps: np.ndarray,
    estimates: np.ndarray,
    truths: np.ndarray,
    window_s: float = 60.0,
    step_s: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Pearson r over a sliding window [t − window, t] evaluated every step_s seconds."""
    if window_s <= 0 or step_s <= 0:
        raise ConfigurationError('window_s and step_s must be positive')
    t = np.asarray(stamps, dtype=np.float64).reshape(-1)
    x = np.asarray(estimates, dtype=np.float64).reshape(-1)
    y = np.asarray(truths, dtype=np.float64).reshape(-1)
    if not (t.size == x.size == y.size):
        raise ValueError('stamps, estimates and truths must have the same length')
    if t.size == 0:
        return np.empty(0), np.empty(0)
    order = np.argsort(t, kind='stable')
    t, x, y = t[order], x[order], y[order]
    times = np.arange(t[0] + step_s, t[-1] + step_s * 0.5, step_s)
    if times.size == 0:
        times = np.array([t[-1]])
    ends = np.searchsorted(t, times, side='right')
    starts = np.searchsorted(t, times - window_s, side='left')
    values = np.array([pearson(x[a:b], y[a:b]) for a, b in zip(starts, ends, strict=True)])
    return times, values


class LowPassFilter:
    """First-order low-pass y += a·(x − y), a = dt/(τ + dt) from the stamps.

    Time-based rather than per-sample, so dropped frames do not change the smoothing; NaN
    inputs leave the state as it is, and time going backwards restarts the filter. With a
    known `rate` of change (the distance ahead shrinks at the flight speed) the state is
    first moved along it, so the filter smooths noise without lagging behind the approach.
    """

    def __init__(self, time_constant_s: float = 1.0) -> None:
        if not time_constant_s >= 0:
            raise ConfigurationError(f'time_constant_s must be >= 0, got {time_constant_s}')
        self.time_constant_s = float(time_constant_s)
        self.reset()

    def reset(self) -> None:
        """Forget the filtered value."""
        self.value = math.nan
        self._stamp = math.nan

    def update(self, stamp: float, sample: float, rate: float = 0.0) -> float:
        """Feed one sample; returns the filtered value (NaN until the first finite sample).

        `rate`: how fast the value is known to change (units per second) since the last
        sample, e.g. minus the forward speed for the distance ahead.
        """
        if not math.isfinite(sample):
            return self.value
        if math.isnan(self.value) or not stamp >= self._stamp:
            self.value, self._stamp = float(sample), float(stamp)
            return self.value
        dt = stamp - self._stamp
        if math.isfinite(rate):
            self.value += rate * dt
        if self.time_constant_s == 0.0:
            gain = 1.0
        else:
            gain = dt / (self.time_constant_s + dt)
        self.value += gain * (sample - self.value)
        self._stamp = float(stamp)
        return self.value


class SlidingCorrelation:
    """Running Pearson r of (estimate, truth) pairs of the last window_s seconds."""

    def __init__(self, window_s: float = 60.0) -> None:
        if not window_s > 0:
            raise ConfigurationError(f'window_s must be > 0, got {window_s}')
        self.window_s = float(window_s)
        self._pairs: deque[tuple[float, float, float]] = deque()

    def __len__(self) -> int:
        return len(self._pairs)

    def clear(self) -> None:
        """Forget all pairs (time jump, reset)."""
        self._pairs.clear()

    def add(self, stamp: float, estimate: float, truth: float) -> None:
        """Add a pair; non-finite values are ignored, older pairs fall out of the window."""
        if not (math.isfinite(estimate) and math.isfinite(truth) and math.isfinite(stamp)):
            return
        if self._pairs and stamp < self._pairs[-1][0]:
            self._pairs.clear()
        self._pairs.append((float(stamp), float(estimate), float(truth)))
        horizon = stamp - self.window_s
        while self._pairs and self._pairs[0][0] < horizon:
            self._pairs.popleft()

    def value(self) -> float:
        """Pearson r over the window; NaN without enough pairs."""
        if len(self._pairs) < 3:
            return math.nan
        data = np.array(self._pairs)
        return pearson(data[:, 1], data[:, 2])


class NearestTruth:
    """Pairs estimates with the ground-truth reading nearest in time, within `tolerance_s`.

    Readings and frames come from different sensors in either order: a frame takes the last
    reading when it is close enough, else it waits (the latest frame only) for the next one.
    """

    def __init__(self, tolerance_s: float) -> None:
        self.tolerance_s = float(tolerance_s)
        self._last: tuple[float, float] | None = None
        self._pending: tuple[float, Any] | None = None

    def clear(self) -> None:
        """Forget the last reading and the waiting frame (time jump, reset)."""
        self._last = None
        self._pending = None

    def frame(self, stamp: float, payload: Any) -> float | None:
        """The true range for a frame at `stamp`, or None (then the frame waits with
        `payload` for the next reading)."""
        last = self._last
        if last is not None and abs(last[0] - stamp) <= self.tolerance_s:
            self._pending = None
            return last[1]
        self._pending = (stamp, payload)
        return None

    def reading(self, stamp: float, range_m: float) -> tuple[float, Any] | None:
        """Remember a reading; returns (stamp, payload) of the waiting frame it pairs with."""
        self._last = (stamp, range_m)
        pending = self._pending
        if pending is not None and abs(pending[0] - stamp) <= self.tolerance_s:
            self._pending = None
            return pending
        return None


@dataclass(frozen=True)
class HeldOutResult:
    """How a trained learner does on a sequence it never learned from."""

    correlation: float
    rmse: float
    samples: int
    estimates: np.ndarray


def evaluate_held_out(
    learner: Learner, histograms: np.ndarray, truths: np.ndarray
) -> HeldOutResult:
    """Estimate every histogram of another sequence without learning from it."""
    distances, _ = learner.estimate_many(np.asarray(histograms, dtype=np.float64))
    y = np.asarray(truths, dtype=np.float64).reshape(-1)
    finite = np.isfinite(distances) & np.isfinite(y)
    rmse = (
        float(np.sqrt(np.mean((distances[finite] - y[finite]) ** 2))) if finite.any() else math.nan
    )
    return HeldOutResult(pearson(distances, y), rmse, int(finite.sum()), distances)
