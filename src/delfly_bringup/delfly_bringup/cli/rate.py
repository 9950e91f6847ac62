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


def _size_text(num_bytes: float, unit: str) -> str:
    if unit == 'B':
        return f'{num_bytes:.0f} B'
    if unit == 'KB':
        return f'{num_bytes / 1000:.2f} KB'
    return f'{num_bytes / 1000 / 1000:.2f} MB'


class BandwidthWindow:
    """`delfly topic bw`: the sizes and arrival times of the last `window` messages (ros2's
    default: 100), and the bandwidth over them, in ros2 topic bw's words."""

    def __init__(self, window: int = 100) -> None:
        if window < 1:
            raise ValueError('window must be >= 1')
        self.entries: deque[tuple[float, int]] = deque(maxlen=window)
        self.received = 0

    def add(self, arrival: float, size: int) -> None:
        """One message of `size` bytes arrived (seconds, monotonic)."""
        self.entries.append((arrival, size))
        self.received += 1

    def report(self, now: float) -> str | None:
        """'1.23 KB/s from 50 messages' and the message sizes, or None before two."""
        if len(self.entries) < 2:
            return None
        first = self.entries[0][0]
        if now <= first:
            return None
        sizes = [size for _, size in self.entries]
        rate = sum(sizes) / (now - first)
        unit = 'B' if rate < 1000 else 'KB' if rate < 1_000_000 else 'MB'
        mean = sum(sizes) / len(sizes)
        return (
            f'{_size_text(rate, unit)}/s from {len(sizes)} messages\n'
            f'\tMessage size mean: {_size_text(mean, unit)} min: {_size_text(min(sizes), unit)} '
            f'max: {_size_text(max(sizes), unit)}'
        )
