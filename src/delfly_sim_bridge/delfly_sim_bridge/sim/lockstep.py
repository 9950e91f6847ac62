"""The simulator's side of lockstep: the frame awaiting its answer, and what waiting cost.

In lockstep (docs/lockstep.md) the simulator node steps the next frame only once the
controller has answered the last one (a TwistStamped with the frame's stamp) or a timeout
(wall time, monotonic) has passed; this keeps the count of both, and of answers that came
too late to count (for a frame given up on).
"""

from __future__ import annotations

import time
from typing import Any


class LockstepWait:
    """The frame awaiting its answer and what waiting has cost (wall time, monotonic)."""

    def __init__(self) -> None:
        self.frame: int | None = None  # stamp (ns) of the frame awaiting its answer
        self.since = 0.0
        self.answers = 0
        self.timeouts = 0
        self.late_answers = 0  # for a frame given up on, or repeated
        self.waited = 0.0
        self.longest = 0.0

    def start(self, frame: int) -> None:
        self.frame, self.since = frame, time.monotonic()

    def answered(self, stamp: int) -> bool:
        """Whether an answer with this stamp ends the wait (counted either way)."""
        if self.frame is None or stamp < self.frame:
            self.late_answers += 1
            return False
        waited = time.monotonic() - self.since
        self.waited += waited
        self.longest = max(self.longest, waited)
        self.answers += 1
        self.frame = None
        return True

    def timed_out(self, timeout: float) -> bool:
        """Whether the wait has lasted `timeout` s (then it ends, counted)."""
        if self.frame is None or time.monotonic() - self.since < timeout:
            return False
        self.timeouts += 1
        self.frame = None
        return True

    def figures(self) -> dict[str, Any]:
        mean = self.waited / self.answers if self.answers else 0.0
        return {
            'lockstep_answers': self.answers,
            'lockstep_timeouts': self.timeouts,
            'lockstep_late_answers': self.late_answers,
            'lockstep_wait_ms_mean': f'{mean * 1e3:.2f}',
            'lockstep_wait_ms_max': f'{self.longest * 1e3:.2f}',
        }
