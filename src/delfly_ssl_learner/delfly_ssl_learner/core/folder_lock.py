"""One learner per model folder: a lock that a second learner, in any graph on any ROS domain
of this machine, finds held.

Two learners writing one vehicle's model folder mix their models: each autoloads what the
other saved and saves back over it (a replay on another domain once loaded a live graph's
model and saved into it at shutdown). The default folders are per graph purpose
(graphs/*.yaml `model_directory:=`), so different graphs never meet; this lock catches the
rest, the same graph started twice with the same namespace. The learner takes it at start,
without waiting, and a learner that finds it held refuses to start, naming the holder (its
node, graph, ROS domain and process), so the graph stops with one line instead of mixing
models. flock(2) locks belong to the open file: the kernel drops the lock of a process that
dies, so a respawned learner takes it again at once; nothing stale is left to clean.
No ROS in here.
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .errors import ConfigurationError

LOCK_NAME = '.learner.lock'
_MAX_RECORD = 4096


class FolderInUseError(ConfigurationError):
    """Another running learner holds this model folder."""


class FolderLock:
    """The lock of one model folder, held from `acquire` until `release` (or the process's
    end); the file holds who holds it, for the message of the one refused."""

    def __init__(self, folder: str | os.PathLike[str], holder: Mapping[str, Any]) -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.holder = dict(holder)
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        """Whether this process holds the lock."""
        return self._fd is not None

    def acquire(self) -> None:
        """Take the lock now or raise FolderInUseError naming its holder (OSError when the
        folder cannot be made or the file opened)."""
        if self._fd is not None:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = _record(fd)
            os.close(fd)
            raise FolderInUseError(
                f'model folder {self.folder} is in use by another learner ({describe(other)}): '
                'two learners must not share a model folder, they would load and overwrite '
                "each other's models; give this graph its own model_directory:=DIR (or "
                'namespace:=NAME), or stop the other one'
            ) from None
        except OSError:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({**self.holder, 'pid': os.getpid()}).encode())
        self._fd = fd

    def release(self) -> None:
        """Give the lock back (the file stays: another learner may be opening it)."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)


def _record(fd: int) -> dict[str, Any]:
    """The holder's record in the lock file ({} when unreadable)."""
    try:
        data = json.loads(os.pread(fd, _MAX_RECORD, 0).decode() or '{}')
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def describe(record: Mapping[str, Any]) -> str:
    """`node /learner of graph sim_learning, ROS domain 3, pid 1234` from a holder record."""
    parts = []
    if record.get('node'):
        graph = f' of graph {record["graph"]}' if record.get('graph') else ''
        parts.append(f'node {record["node"]}{graph}')
    if record.get('ros_domain') not in (None, ''):
        parts.append(f'ROS domain {record["ros_domain"]}')
    if record.get('host'):
        parts.append(f'host {record["host"]}')
    if record.get('pid'):
        parts.append(f'pid {record["pid"]}')
    return ', '.join(parts) or 'holder unknown'
