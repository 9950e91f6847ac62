"""Stand-ins the runtime's tests read back: a logger that records, a clock the test sets."""

from __future__ import annotations


class RecordingLogger:
    """Stands in for a node's logger where a test reads what was logged."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def warning(self, text: str) -> None:
        self.lines.append(text)

    def error(self, text: str) -> None:
        self.lines.append(text)


class ManualClock:
    """A clock the test sets (`clock.now = ...`); calling it returns the time."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now
