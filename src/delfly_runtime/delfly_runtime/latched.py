"""A latched announcement that is also repeated, because a latched sample alone can be lost.

`textons/dictionary` is transient local (DESIGN section 4): a learner that starts later gets
the dictionary from the publisher's history. Fast DDS does not always deliver that history to
a late-joining reader (eProsima/Fast-DDS issue 3822, open: intermittent, more often under
load); a learner that was respawned after a crash then waited for a dictionary that had been
announced, refusing every histogram as `no_dictionary` (the node-kills integration test saw
it once in a loaded CI run). So the announcement is published once at once, latched as
before, and then again every `period` seconds: a reader that missed the history has it
within one period. A learner takes a repeat of the dictionary it already uses as a no-op.
"""

from __future__ import annotations

import threading
from typing import Any

from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.node import Node
from rclpy.publisher import Publisher

# How often an announcement is repeated by default, s of wall time: a dictionary message is a
# few kilobytes, so one a few seconds costs nothing, and a learner that missed the latched
# copy waits at most this long.
DEFAULT_REPEAT_PERIOD_S = 5.0
REPEAT_DESCRIPTION = (
    'seconds between repeats of the latched textons/dictionary announcement, for a learner '
    'whose DDS missed the latched copy (0: announced once only)'
)


class RepeatedAnnouncement:
    """Publishes the latest announcement on `publisher` (a transient-local one) at once, then
    every `period` seconds of steady time until another replaces it. The timer runs in
    `callback_group` (the node's default when None); `publish` may be called from any thread
    (a dictionary learned on a worker thread announces itself)."""

    def __init__(
        self, node: Node, publisher: Publisher, period: float, callback_group: Any = None
    ) -> None:
        self._publisher = publisher
        self._lock = threading.Lock()
        self._message: Any = None
        self.repeats = 0
        if period > 0:
            node.create_timer(
                period,
                self._repeat,
                callback_group=callback_group,
                clock=Clock(clock_type=ClockType.STEADY_TIME),
            )

    def publish(self, message: Any) -> None:
        """Announce `message` now and repeat it from here on."""
        with self._lock:
            self._message = message
        self._publisher.publish(message)

    def _repeat(self) -> None:
        with self._lock:
            message = self._message
        if message is not None:
            self._publisher.publish(message)
            self.repeats += 1
