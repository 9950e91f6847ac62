"""Talking to the discovery daemon (cli/daemon.py) without rclpy: where it listens, starting
it on first use, one request per connection, stopping it.

As ros2's daemon: a background process that keeps a warm view of the graph so a verb does
not wait for discovery. One daemon per ROS domain *and* discovery settings (the variables
in DISCOVERY_VARIABLES) *and* installed workspace: a daemon never answers for another
domain, discovery range, peer list, RMW, or another workspace's code. It listens on a
Unix socket in a folder only its user can enter ($XDG_RUNTIME_DIR or the temp folder,
`delfly-<uid>/`), logs beside it, stops itself after IDLE_TIMEOUT_S without a request
(DELFLY_DAEMON_IDLE_TIMEOUT overrides it), and on `delfly daemon stop`.

The protocol is one JSON object per line, one request and one answer per connection.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import socket
import sys
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from delfly_bringup.errors import BringupError

PROTOCOL = 1
IDLE_TIMEOUT_S = 2 * 3600.0  # as ros2's daemon
START_TIMEOUT_S = 20.0  # python + rclpy + a DDS participant, on a busy machine
DISCOVERY_VARIABLES = (
    'ROS_DOMAIN_ID',
    'ROS_AUTOMATIC_DISCOVERY_RANGE',
    'ROS_STATIC_PEERS',
    'ROS_LOCALHOST_ONLY',
    'RMW_IMPLEMENTATION',
    'ROS_DISCOVERY_SERVER',
    'ROS_SUPER_CLIENT',
    'FASTRTPS_DEFAULT_PROFILES_FILE',
    'FASTDDS_DEFAULT_PROFILES_FILE',
    'CYCLONEDDS_URI',
    'ROS_SECURITY_ENABLE',
    'ROS_SECURITY_STRATEGY',
    'ROS_SECURITY_KEYSTORE',
    'ROS_SECURITY_ENCLAVE_OVERRIDE',
)


class DaemonError(BringupError):
    """The daemon cannot be reached, started or asked (the verb may fall back)."""


def daemon_key(env: Mapping[str, str] | None = None) -> str:
    """'domain<id>-<digest>': the domain, and a digest of the discovery settings and of
    the workspace whose code the daemon runs."""
    env = os.environ if env is None else env
    domain = env.get('ROS_DOMAIN_ID', '').strip() or '0'
    settings = [f'{name}={env.get(name, "")}' for name in DISCOVERY_VARIABLES]
    settings.append(f'code={Path(__file__).resolve().parent}')
    settings.append(f'protocol={PROTOCOL}')
    digest = hashlib.sha256('\n'.join(settings).encode()).hexdigest()[:12]
    safe = ''.join(c for c in domain if c.isalnum())[:8] or 'x'
    return f'domain{safe}-{digest}'


def runtime_folder() -> Path:
    """The folder of this user's daemon sockets and logs (mode 0700)."""
    base = os.environ.get('XDG_RUNTIME_DIR') or os.environ.get('TMPDIR') or '/tmp'
    folder = Path(base) / f'delfly-{os.getuid()}'
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        owner = folder.stat().st_uid
    except OSError as exc:
        raise DaemonError(f'no folder for the daemon ({exc})') from exc
    if owner != os.getuid():
        raise DaemonError(f'{folder} belongs to another user')
    return folder


def code_stamp() -> str:
    """When the daemon's code was installed: a daemon started before a rebuild
    (tools/setup) is replaced by one that runs the new code."""
    folder = Path(__file__).resolve().parent
    names = ('daemon.py', 'daemon_client.py', 'graph_query.py')
    try:
        return ','.join(str((folder / name).stat().st_mtime_ns) for name in names)
    except OSError:
        return ''


def socket_path(key: str | None = None) -> Path:
    return runtime_folder() / f'daemon-{key or daemon_key()}.sock'


def log_path(key: str | None = None) -> Path:
    return runtime_folder() / f'daemon-{key or daemon_key()}.log'


def request(message: Mapping[str, Any], timeout: float, path: Path | None = None) -> Any:
    """Send one request, return the answer (DaemonError when there is no daemon or no
    answer in time; an answer with `error` is returned as it is)."""
    path = path or socket_path()
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.settimeout(timeout)
            sock.connect(str(path))
            sock.sendall(json.dumps(message).encode() + b'\n')
            chunks = []
            while True:
                chunk = sock.recv(65536)
                if not chunk:
                    break
                chunks.append(chunk)
                if chunk.endswith(b'\n'):
                    break
    except (FileNotFoundError, ConnectionRefusedError) as exc:
        raise DaemonError('no daemon is running') from exc
    except (TimeoutError, OSError) as exc:
        raise DaemonError(f'the daemon did not answer ({exc})') from exc
    try:
        return json.loads(b''.join(chunks))
    except ValueError as exc:
        raise DaemonError('the daemon gave no readable answer') from exc


def status(path: Path | None = None) -> dict[str, Any] | None:
    """The running daemon's facts (pid, domain, age), or None when none answers."""
    try:
        answer = request({'op': 'ping'}, 2.0, path)
    except DaemonError:
        return None
    if not isinstance(answer, dict) or answer.get('protocol') != PROTOCOL:
        return None
    return answer


@contextlib.contextmanager
def _start_lock(key: str) -> Iterator[None]:
    """Only one process of this user starts a given daemon at a time."""
    with open(runtime_folder() / f'daemon-{key}.lock', 'w', encoding='utf-8') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def idle_timeout() -> float:
    text = os.environ.get('DELFLY_DAEMON_IDLE_TIMEOUT', '')
    try:
        value = float(text) if text else IDLE_TIMEOUT_S
    except ValueError as exc:
        raise DaemonError(f'DELFLY_DAEMON_IDLE_TIMEOUT={text!r} is not a number') from exc
    return value if value > 0 else IDLE_TIMEOUT_S


def start() -> tuple[dict[str, Any], bool]:
    """The daemon of this domain and these settings, started if none runs: (its status,
    whether it was started now)."""
    import subprocess  # only to start one (a verb that finds it running does not pay for it)

    key = daemon_key()
    path = socket_path(key)
    with _start_lock(key):
        found = status(path)
        if found is not None and found.get('code') == code_stamp():
            return found, False
        if found is not None:  # the code was rebuilt since it started: replace it
            _stop(path)
        with contextlib.suppress(FileNotFoundError):
            path.unlink()  # a daemon that died without cleaning up
        with open(log_path(key), 'wb') as log:  # one log per start: bounded
            process = subprocess.Popen(
                [
                    sys.executable,
                    '-m',
                    'delfly_bringup.cli.daemon',
                    '--socket',
                    str(path),
                    '--idle-timeout',
                    str(idle_timeout()),
                ],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # not stopped by the terminal's Ctrl-C
                close_fds=True,
            )
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            found = status(path)
            if found is not None:
                return found, True
            if process.poll() is not None:
                tail = log_path(key).read_text(errors='replace').strip().splitlines()[-3:]
                raise DaemonError(
                    f'the daemon exited at start (status {process.returncode}): '
                    + ' / '.join(tail)
                )
            time.sleep(0.05)
        process.terminate()
        raise DaemonError(f'the daemon did not come up within {START_TIMEOUT_S:g} s')


def stop() -> dict[str, Any] | None:
    """Stop this domain's daemon; its status before, or None when none was running."""
    path = socket_path()
    found = status(path)
    if found is not None:
        _stop(path)
    return found


def _stop(path: Path) -> None:
    with contextlib.suppress(DaemonError):
        request({'op': 'stop'}, 5.0, path)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and status(path) is not None:
        time.sleep(0.05)


def ask(message: Mapping[str, Any], timeout: float) -> dict[str, Any]:
    """A request to the daemon, started first when none runs (DaemonError: none can be
    had); an answer that is an error is raised as DaemonError too."""
    path = socket_path()
    try:
        answer = request(message, timeout, path)
    except DaemonError:
        start()
        answer = request(message, timeout, path)
    if not isinstance(answer, dict):
        raise DaemonError('the daemon gave no readable answer')
    if 'error' in answer and answer.get('kind') == 'daemon':
        raise DaemonError(str(answer['error']))
    return answer
