"""Message rate statistics of `delfly topic hz`, like ros2 topic hz, on the wall clock.

Arrival times are taken with time.monotonic() when the message is received, so the rate is
wall-clock rate (a simulator at real_time_factor 2 shows twice its frame_rate); this avoids
depending on /clock and is what a user watching a live graph wants to know.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class RateReport:
    """Statistics over the periods in the window."""

    rate: float  # messages per second: 1 / mean period
    min_period: float
    max_period: float
    std_period: float
    window: int  # number of periods used

    def text(self) -> str:
        """Two lines in the layout of ros2 topic hz."""
        return (
            f'average rate: {self.rate:.3f}\n'
            f'\tmin: {self.min_period:.3f}s max: {self.max_period:.3f}s '
            f'std dev: {self.std_period:.5f}s window: {self.window}'
        )


class RateWindow:
    """Keeps the last `window` periods between arrivals."""

    def __init__(self, window: int = 10000) -> None:
        if window < 1:
            raise ValueError('window must be >= 1')
        self.periods: deque[float] = deque(maxlen=window)
        self.last: float | None = None
        self.received = 0

    def add(self, arrival: float) -> None:
        """Record one arrival (seconds, monotonic); out-of-order times are ignored."""
        if self.last is not None:
            if arrival < self.last:
                return
            self.periods.append(arrival - self.last)
        self.last = arrival
        self.received += 1

    def report(self) -> RateReport | None:
        """The statistics, or None before two messages arrived."""
        if not self.periods:
            return None
        count = len(self.periods)
        mean = sum(self.periods) / count
        variance = sum((p - mean) ** 2 for p in self.periods) / count
        rate = 1.0 / mean if mean > 0 else math.inf
        return RateReport(rate, min(self.periods), max(self.periods), math.sqrt(variance), count)
