"""Counted rejections of bad input, and the stamp check every node's callbacks use.

Bad input is counted by reason and logged throttled per reason, so a flood of one kind of
garbage does not hide another kind, and never stops the node.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


class RejectionCounter:
    """Counts rejected inputs by reason; logs each reason at most once per `throttle` s."""

    def __init__(
        self,
        logger: Any,  # an rclpy logger (anything with .warning(str))
        throttle: float = 5.0,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self._logger = logger
        self._throttle = throttle
        self._monotonic = monotonic
        self._last_logged: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def reject(self, reason: str, detail: str = '') -> None:
        """Count one rejected input of this reason and log it unless logged recently."""
        self.counts[reason] = self.counts.get(reason, 0) + 1
        now = self._monotonic()
        last = self._last_logged.get(reason)
        if last is None or now - last >= self._throttle:
            self._last_logged[reason] = now
            text = f'rejected input ({reason}, {self.counts[reason]} so far)'
            self._logger.warning(f'{text}: {detail}' if detail else text)

    @property
    def total(self) -> int:
        """All rejections of every reason."""
        return sum(self.counts.values())


NANOSECONDS_PER_SECOND = 1_000_000_000


def stamp_seconds(stamp: Any) -> float | None:
    """builtin_interfaces/Time in seconds, or None when it is no time at all.

    `sec` is a signed int32 and `nanosec` an unsigned one on the wire: a negative `sec` (which
    rclpy's Time.from_msg refuses with a ValueError) or `nanosec` of a second or more is
    garbage, to be counted and dropped by the caller, never to end the callback.
    """
    sec: int = stamp.sec
    nanosec: int = stamp.nanosec
    if sec < 0 or not 0 <= nanosec < NANOSECONDS_PER_SECOND:
        return None
    return sec + nanosec * 1e-9


def checked_stamp(stamp: Any, rejections: RejectionCounter) -> float | None:
    """`stamp_seconds(stamp)`; a stamp that is no time is counted as `bad_stamp` (None)."""
    seconds = stamp_seconds(stamp)
    if seconds is None:
        rejections.reject('bad_stamp', f'stamp {stamp.sec} s {stamp.nanosec} ns')
    return seconds
