"""Make delfly_sim_bridge importable from the source tree when it is not installed; the
killed-writer helper the bag and repair tests share."""

import importlib.util
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1]
if importlib.util.find_spec('delfly_sim_bridge') is None:
    sys.path.insert(0, str(SRC))


def kill_writer(script: str, bag: Path, linger: float = 0.0) -> Path:
    """Run a writer script (`{src}` and `{path}` filled in) in another Python process until it
    prints 'ready', let it write `linger` seconds more, then SIGKILL it; the bag it leaves."""
    proc = subprocess.Popen(
        [sys.executable, '-c', script.format(src=str(SRC), path=str(bag))],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == 'ready'
        time.sleep(linger)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    return bag


@pytest.fixture(scope='session')
def killed_writer() -> Callable[..., Path]:
    """kill_writer, for tests and module fixtures."""
    return kill_writer
