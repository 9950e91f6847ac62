"""Lines that C code writes straight to the process's stderr, with their repeats throttled.

rosidl's generated C type support (rosidl_typesupport_fastrtps_c) writes `sequence size
exceeds remaining buffer` with a plain fprintf for every malformed message the middleware
hands it, before any Python code sees the message: a flood of malformed CDR to the learner
gave 1,605 such lines, which no logger of ours could throttle (issue 20). `StderrThrottle`
puts a pipe in front of file descriptor 2 for the life of a node process (entry.run_node):
a line that repeats (the very same text) within `period` seconds passes once, its repeats
are counted, and one line says how many there were when the period is over. The ROS
loggers' lines carry a timestamp and never repeat exactly, so every one of them passes, in
order. `RepeatFilter` is the rule, without file descriptors.

If the pipe cannot be made, or its reader thread fails, stderr is left (or put back) as it
was: the throttle never costs a line of output or blocks a writer.
"""

from __future__ import annotations

import os
import select
import sys
import threading
import time
from collections.abc import Callable

PERIOD_S = 5.0
MAX_TRACKED = 64  # distinct lines tracked at once (the oldest window is summed up first)
_PARTIAL_WAIT_S = 0.2  # a line without its newline yet is written after this long
_CHUNK = 1 << 16


class RepeatFilter:
    """Which lines to write: the first of a run of identical lines, then one summary of the
    repeats once `period` seconds have passed since that first one."""

    def __init__(
        self,
        period: float = PERIOD_S,
        clock: Callable[[], float] = time.monotonic,
        max_tracked: int = MAX_TRACKED,
    ) -> None:
        self.period = period
        self._clock = clock
        self._max_tracked = max_tracked
        self._windows: dict[bytes, list[float]] = {}  # line -> [window start, repeats]
        self.repeats = 0  # lines not written, in all

    def line(self, text: bytes) -> bytes:
        """One complete line (with its newline): what to write now."""
        now = self._clock()
        out = self.due(now)
        window = self._windows.get(text)
        if window is not None and now - window[0] < self.period:
            window[1] += 1
            self.repeats += 1
            return out
        if window is not None:
            out += self._summary(text, window)
        self._windows.pop(text, None)
        self._windows[text] = [now, 0]
        while len(self._windows) > self._max_tracked:
            oldest = next(iter(self._windows))
            out += self._summary(oldest, self._windows.pop(oldest))
        return out + text

    def due(self, now: float | None = None) -> bytes:
        """The summaries of windows that are over."""
        now = self._clock() if now is None else now
        out = b''
        for text, window in list(self._windows.items()):
            if now - window[0] >= self.period:
                out += self._summary(text, window)
                del self._windows[text]
        return out

    def next_due(self) -> float | None:
        """Seconds until the next summary is due (None: none is pending)."""
        pending = [start for start, repeats in self._windows.values() if repeats]
        if not pending:
            return None
        return max(0.0, min(pending) + self.period - self._clock())

    def flush(self) -> bytes:
        """Every pending summary (at the end)."""
        out = b''.join(self._summary(text, window) for text, window in self._windows.items())
        self._windows.clear()
        return out

    def _summary(self, text: bytes, window: list[float]) -> bytes:
        repeats = int(window[1])
        if not repeats:
            return b''
        line = text.rstrip(b'\n').decode('utf-8', 'replace')
        return (
            f'[delfly_runtime] {repeats} more times within {self.period:g} s (repeats left '
            f'out): {line}\n'
        ).encode()


class StderrThrottle:
    """The RepeatFilter on file descriptor `fd` (2: stderr) from `start` to `stop`."""

    def __init__(self, period: float = PERIOD_S, fd: int = 2) -> None:
        self.filter = RepeatFilter(period)
        self._fd = fd
        self._saved: int | None = None
        self._read_end: int | None = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    @property
    def repeats(self) -> int:
        """Lines left out so far."""
        return self.filter.repeats

    def start(self) -> bool:
        """Put the pipe in front of the descriptor; False (nothing changed) if it cannot."""
        try:
            saved = os.dup(self._fd)
        except OSError:
            return False
        try:
            read_end, write_end = os.pipe()
        except OSError:
            os.close(saved)
            return False
        _flush_python_streams()
        os.dup2(write_end, self._fd)
        os.close(write_end)
        self._saved, self._read_end = saved, read_end
        self._thread = threading.Thread(target=self._run, name='stderr-throttle', daemon=True)
        self._thread.start()
        return True

    def stop(self, timeout: float = 2.0) -> None:
        """Put the descriptor back and write what is still in the pipe."""
        saved = self._saved
        if saved is None:
            return
        _flush_python_streams()
        self._restore()
        if self._thread is not None:
            self._thread.join(timeout)  # EOF once no one holds the pipe's write end
        if self._read_end is not None and (self._thread is None or not self._thread.is_alive()):
            os.close(self._read_end)
            self._read_end = None
        os.close(saved)
        self._saved = None

    def _restore(self) -> None:
        with self._lock:
            if self._saved is not None:
                os.dup2(self._saved, self._fd)  # closes the pipe's write end we held there

    def _write(self, data: bytes) -> None:
        saved = self._saved
        while data and saved is not None:
            try:
                written = os.write(saved, data)
            except InterruptedError:
                continue
            except OSError:
                return  # stderr itself is gone: nothing to write to
            data = data[written:]

    def _run(self) -> None:
        read_end = self._read_end
        assert read_end is not None
        pending = b''
        try:
            while True:
                waits = [self.filter.next_due(), _PARTIAL_WAIT_S if pending else None]
                timeout = min((w for w in waits if w is not None), default=None)
                ready, _, _ = select.select([read_end], [], [], timeout)
                if not ready:
                    self._write(self.filter.due() + pending)
                    pending = b''
                    continue
                chunk = os.read(read_end, _CHUNK)
                if not chunk:
                    break
                pending += chunk
                lines = pending.split(b'\n')
                pending = lines.pop()
                out = b''.join(self.filter.line(line + b'\n') for line in lines)
                if len(pending) >= _CHUNK:
                    out, pending = out + pending, b''
                self._write(out)
            self._write(pending + self.filter.flush())
        except Exception:  # noqa: BLE001 - never leave writers blocked on a pipe no one reads
            self._restore()
            self._write(pending)
            _drain(read_end, self._write)


def _drain(read_end: int, write: Callable[[bytes], None]) -> None:
    """Pass whatever is still in the pipe through, unfiltered, until its end."""
    try:
        while chunk := os.read(read_end, _CHUNK):
            write(chunk)
    except OSError:
        pass


def _flush_python_streams() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass


_ACTIVE: StderrThrottle | None = None


def active_repeats() -> int:
    """Lines the process's throttle has left out so far (0 without one)."""
    return _ACTIVE.repeats if _ACTIVE is not None else 0


def throttle_stderr(period: float = PERIOD_S) -> StderrThrottle | None:
    """Start the process's throttle (once); None when stderr cannot be piped."""
    global _ACTIVE
    if _ACTIVE is not None:
        return _ACTIVE
    throttle = StderrThrottle(period)
    if not throttle.start():
        return None
    _ACTIVE = throttle
    return throttle


def end_stderr_throttle() -> None:
    """Stop the process's throttle, if one runs."""
    global _ACTIVE
    throttle, _ACTIVE = _ACTIVE, None
    if throttle is not None:
        throttle.stop()
