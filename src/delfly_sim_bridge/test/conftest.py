"""Make delfly_sim_bridge importable from the source tree when it is not installed; the
killed-writer helper the bag and repair tests share, and a small filesystem to fill."""

import importlib.util
import os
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
if importlib.util.find_spec('delfly_runtime') is None:  # the sim config's described fields
    sys.path.insert(0, str(SRC.parent / 'delfly_runtime'))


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


class SmallFilesystem:
    """A tmpfs of a few hundred kB, mounted in a mount namespace of its own (a user
    namespace too when not root), so a test fills a real disk without touching the host's.

    Only a process started with `command(script)` sees it: the shell `script` runs with the
    tmpfs mounted at `mountpoint` and copies out what the test is to look at.
    """

    def __init__(self, mountpoint: Path, size: str) -> None:
        self.mountpoint = mountpoint
        self.size = size
        mountpoint.mkdir(parents=True, exist_ok=True)

    def command(self, script: str) -> list[str]:
        unshare = ['unshare', '-m'] if os.geteuid() == 0 else ['unshare', '-r', '-m']
        mount = f'mount -t tmpfs -o size={self.size} tmpfs "{self.mountpoint}"'
        return [*unshare, 'sh', '-c', f'{mount} && {script}']

    def run(self, script: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            self.command(script), capture_output=True, text=True, timeout=timeout
        )


@pytest.fixture
def small_filesystem(tmp_path) -> Callable[[str], SmallFilesystem]:
    """small_filesystem(size): fails (never skips) where no mount namespace can be made."""

    def make(size: str) -> SmallFilesystem:
        made = SmallFilesystem(tmp_path / 'small', size)
        probe = made.run(f'df -k "{made.mountpoint}" | tail -1', timeout=30)
        assert probe.returncode == 0 and 'tmpfs' in probe.stdout, (
            'a test needs a tmpfs in a mount namespace (unshare -m as root, unshare -r -m '
            f'elsewhere: user namespaces enabled): {probe.stderr.strip()}'
        )
        return made

    return make
