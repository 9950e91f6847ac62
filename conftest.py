"""Repository-wide pytest set-up: keep every test's DDS traffic to itself, and the test tiers.

Each pytest process gets its own ROS domain id and localhost-only discovery, and the child
processes that integration tests start inherit both, so parallel runs and other ROS graphs
on the machine neither see nor disturb the tests.

Every test is in exactly one tier (a `unit`, `node` or `integration` marker, pyproject.toml):
the tiers each collected test carries are noted here for test/test_test_tiers.py, and a
`unit` test that starts a process fails (it belongs to `integration`).
"""

import _posixsubprocess
import contextlib
import fcntl
import os
import subprocess
import tempfile

import pytest

TIERS = ('unit', 'node', 'integration')
# nodeid -> the tier markers of every collected test (before -m/-k deselect any)
COLLECTED_TIERS = pytest.StashKey[dict[str, list[str]]]()

# A domain of this process's own on the machine: a lock file per domain id, held (flock) as
# long as the process lives, so two test runs at once (another worktree, an xdist worker)
# never share one; the kernel drops the lock when the process ends, however it ends.
_DOMAIN_LOCKS = os.path.join(tempfile.gettempdir(), 'delfly-test-domains')


def _claim_domain() -> str:
    os.makedirs(_DOMAIN_LOCKS, exist_ok=True)
    start = os.getpid() % 200
    for offset in range(200):
        domain = str(1 + (start + offset) % 200)
        handle = open(os.path.join(_DOMAIN_LOCKS, f'{domain}.lock'), 'w')  # noqa: SIM115
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _HELD.append(handle)  # kept open: the lock lasts as long as the process
        return domain
    raise RuntimeError(f'every ROS domain 1-200 is held by another test process ({_DOMAIN_LOCKS})')


_HELD: list = []
os.environ['ROS_DOMAIN_ID'] = _claim_domain()
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
# A `delfly` verb starts the discovery daemon of its domain; one a test leaves behind stops
# itself after two idle minutes (the tests that start one also stop it).
os.environ['DELFLY_DAEMON_IDLE_TIMEOUT'] = '120'


@pytest.fixture
def context():
    """A private, initialised rclpy context for node tests (nothing else in the process
    shares it), shut down afterwards. The one copy for every package's tests."""
    import rclpy

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture
def ros_context(context):
    """`context` under the name the sim bridge's tests use."""
    return context


def _within_seconds(call, seconds: float = 20.0):
    """Run `call` in a thread and return (or raise) its outcome; fail instead of hanging."""
    import threading

    outcome = {}

    def run():
        try:
            outcome['value'] = call()
        except BaseException as exc:  # noqa: BLE001 - handed back to the test
            outcome['error'] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f'no answer within {seconds} s (hangs)'
    if 'error' in outcome:
        raise outcome['error']
    return outcome.get('value')


@pytest.fixture
def within_seconds():
    """`within_seconds(call, seconds)`: a hang (a FIFO read, a deadlock) fails the test."""
    return _within_seconds


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Note each collected test's tier markers (tryfirst: before -m deselects any)."""
    config.stash[COLLECTED_TIERS] = {
        item.nodeid: [mark.name for mark in item.iter_markers() if mark.name in TIERS]
        for item in items
    }


@pytest.fixture
def collected_tiers(request):
    """{nodeid: tier markers} of every test collected in this run (test_test_tiers.py)."""
    return request.config.stash[COLLECTED_TIERS]


# Every way a Python process starts another: subprocess (fork_exec or posix_spawn),
# multiprocessing (fork, or fork_exec for spawn/forkserver), os.system and os.spawn*.
_PROCESS_STARTS = (
    (subprocess, '_fork_exec'),  # subprocess's own name for _posixsubprocess.fork_exec
    (_posixsubprocess, 'fork_exec'),
    (os, 'fork'),
    (os, 'forkpty'),
    (os, 'posix_spawn'),
    (os, 'posix_spawnp'),
    (os, 'system'),
)


@contextlib.contextmanager
def _no_process_started(item):
    """For a `unit` test: starting a process fails the test, naming the tier it belongs to."""
    if item.get_closest_marker('unit') is None:
        yield
        return

    def refuse(*args, **kwargs):
        raise AssertionError(f'{item.nodeid} is marked unit but starts a process: integration')

    saved = [(module, name, getattr(module, name)) for module, name in _PROCESS_STARTS]
    for module, name, _ in saved:
        setattr(module, name, refuse)
    try:
        yield
    finally:
        for module, name, original in saved:
            setattr(module, name, original)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_setup(item):
    """Fixtures of a unit test (also module-scoped ones it is the first to use) start none."""
    with _no_process_started(item):
        yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    with _no_process_started(item):
        yield
