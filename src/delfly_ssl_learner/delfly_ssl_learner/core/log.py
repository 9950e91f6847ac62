"""Where the core says what it did: a node's logger (rclpy's), or logging.Logger, or a test's
recorder. The core never imports ROS, so it names only the three methods it calls."""

from __future__ import annotations

from typing import Protocol


class Log(Protocol):
    """One line per call, at the level of the method."""

    def info(self, message: str, /) -> object:
        """What happened."""

    def warning(self, message: str, /) -> object:
        """What went wrong but was handled."""

    def error(self, message: str, /) -> object:
        """What failed."""
