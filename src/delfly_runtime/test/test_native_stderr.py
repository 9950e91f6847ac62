"""native_stderr's rule without file descriptors (RepeatFilter), and the throttle on a pipe
of this process standing in for stderr (StderrThrottle on another descriptor). The node
process itself, flooded with malformed CDR, is test/test_malformed_cdr_graph.py."""

from __future__ import annotations

import os
import threading

import pytest
from delfly_runtime.native_stderr import RepeatFilter, StderrThrottle
from runtime_fakes import ManualClock

pytestmark = pytest.mark.unit

LINE = b'sequence size exceeds remaining buffer\n'


def test_a_repeated_line_passes_once_then_one_summary_with_the_count() -> None:
    clock = ManualClock()
    rule = RepeatFilter(5.0, clock)
    written = b''.join(rule.line(LINE) for _ in range(1605))
    assert written == LINE and rule.repeats == 1604
    assert rule.next_due() == pytest.approx(5.0)
    clock.now = 4.9
    assert rule.due() == b''
    clock.now = 5.0
    summary = rule.due()
    assert summary == (
        b'[delfly_runtime] 1604 more times within 5 s (repeats left out): '
        b'sequence size exceeds remaining buffer\n'
    )
    assert rule.line(LINE) == LINE  # a new window
    assert rule.flush() == b'' and rule.next_due() is None


def test_lines_that_differ_all_pass_in_order_and_the_tracked_lines_are_bounded() -> None:
    clock = ManualClock()
    rule = RepeatFilter(5.0, clock, max_tracked=3)
    logged = [f'[INFO] [{1000 + i}.5] [learner]: frame {i}\n'.encode() for i in range(10)]
    assert b''.join(rule.line(line) for line in logged) == b''.join(logged)
    rule.line(LINE)
    rule.line(LINE)
    out = b''.join(rule.line(line) for line in logged[:4])  # pushes LINE's window out
    summary = b'[delfly_runtime] 1 more times within 5 s (repeats left out): ' + LINE
    assert out == logged[0] + logged[1] + summary + logged[2] + logged[3]


def test_the_throttle_on_a_pipe_keeps_every_line_but_the_repeats(tmp_path) -> None:
    read_end, write_end = os.pipe()  # the "stderr" the throttle sits in front of
    throttle = StderrThrottle(period=60.0, fd=write_end)
    assert throttle.start()
    out: list[bytes] = []
    reader = threading.Thread(target=lambda: out.append(_read_all(read_end)))
    reader.start()
    for index in range(500):
        os.write(write_end, LINE)
        if index % 100 == 0:
            os.write(write_end, f'[WARN] [{index}.1] [learner]: a log line\n'.encode())
    os.write(write_end, b'no newline at the end')
    throttle.stop()
    os.close(write_end)  # the throttle put the original back on it: close it to end reading
    reader.join(timeout=10)
    lines = out[0].split(b'\n')
    assert lines.count(LINE.rstrip(b'\n')) == 1
    assert sum(b'[learner]: a log line' in line for line in lines) == 5
    assert b'[delfly_runtime] 499 more times within 60 s' in out[0]
    assert out[0].rstrip(b'\n').endswith(LINE.rstrip(b'\n')) or b'no newline' in out[0]
    assert b'no newline at the end' in out[0] and throttle.repeats == 499


def _read_all(fd: int) -> bytes:
    parts = []
    while chunk := os.read(fd, 65536):
        parts.append(chunk)
    os.close(fd)
    return b''.join(parts)
