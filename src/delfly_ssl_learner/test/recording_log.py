"""Shared by the core tests: a log (core.log.Log) that keeps its lines, without rclpy."""

from __future__ import annotations


class RecordingLog:
    """Keeps (level, line) of every call."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def info(self, message: str) -> None:
        self.lines.append(('info', message))

    def warning(self, message: str) -> None:
        self.lines.append(('warning', message))

    def error(self, message: str) -> None:
        self.lines.append(('error', message))

    def of(self, level: str) -> list[str]:
        """The lines of one level."""
        return [line for kind, line in self.lines if kind == level]
