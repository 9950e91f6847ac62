"""Heading changes from odometry: where one straight approach ends and the next begins.

Retrograde labels assume a straight flight since the last heading change. A heading change
is a yaw rate at or above `rate_threshold` (a commanded turn), or a yaw that has drifted
`yaw_threshold` away from the yaw the current straight segment started with (an instant
turn between two samples, or slow drift that accumulated).

The rate threshold sits well above the yaw-rate noise of straight flight and well below the
slowest commanded turn (the vision turn, 1 rad/s): with the real-flight heading disturbance
of the simulator (a 0.05 rad/√s random walk, 0.16 rad/s of yaw-rate noise per 10 Hz frame) a
0.3 rad/s threshold (under 2 σ) ended "straight" segments so often that only the end of each
approach got labels; 0.6 rad/s is 3.8 σ. What that did to the labels and the correlation is
in docs/results.md ("What was changed, and why").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .errors import ConfigurationError


def yaw_from_quaternion(z: float, w: float, x: float = 0.0, y: float = 0.0) -> float:
    """Yaw (rad) of a quaternion (x, y, z, w); a yaw-only one needs z and w alone."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_of(orientation: Any) -> float:
    """Yaw (rad) of a quaternion message (anything with x, y, z, w: geometry_msgs or a bag's)."""
    q = orientation
    return yaw_from_quaternion(q.z, q.w, q.x, q.y)


def angle_between(a: float, b: float) -> float:
    """Smallest absolute difference of two angles (rad)."""
    return abs(math.atan2(math.sin(a - b), math.cos(a - b)))


@dataclass
class HeadingChangeDetector:
    """Feed (yaw, yaw rate) samples; `update` says whether the heading changed."""

    yaw_threshold: float = 0.2  # rad
    rate_threshold: float = 0.6  # rad/s

    def __post_init__(self) -> None:
        for name in ('yaw_threshold', 'rate_threshold'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigurationError(f'{name} must be > 0, got {value}')
        self.reset()

    def reset(self) -> None:
        """Forget the current segment (the next sample starts one)."""
        self.segment_yaw: float | None = None

    def update(self, yaw: float, yaw_rate: float = 0.0) -> bool:
        """True when this sample ends the current straight segment (and starts a new one)."""
        if not (math.isfinite(yaw) and math.isfinite(yaw_rate)):
            return False
        if self.segment_yaw is None:
            self.segment_yaw = yaw
            return False
        turning = abs(yaw_rate) >= self.rate_threshold
        if turning or angle_between(yaw, self.segment_yaw) >= self.yaw_threshold:
            self.segment_yaw = yaw
            return True
        return False
