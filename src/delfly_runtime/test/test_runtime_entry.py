"""delfly_runtime.entry.run_node in this process: every way a node ends (done(), an external
shutdown, a stop signal, a refused configuration) runs before_exit and destroys the node, and
gives the status the launcher expects. (test_node_entry.py and the sim bridge's
test_process_signals.py run the installed executables.)"""

import os
import signal
import time

import pytest

rclpy = pytest.importorskip('rclpy')
from delfly_runtime.entry import run_node  # noqa: E402
from delfly_runtime.errors import ConfigError  # noqa: E402
from delfly_runtime.executor import StartUp, callback_faults  # noqa: E402
from delfly_runtime.exit_status import EXIT_CONFIG, EXIT_STARTUP  # noqa: E402
from rclpy.node import Node  # noqa: E402

pytestmark = pytest.mark.node


class Ticker(Node):
    """Counts timer ticks; `on_tick(self)` may end the process some way."""

    def __init__(self, on_tick=None) -> None:
        super().__init__('ticker')
        self.ticks = 0
        self.exited = False
        self._on_tick = on_tick
        self.create_timer(0.01, self._tick)

    def _tick(self) -> None:
        self.ticks += 1
        if self._on_tick is not None:
            self._on_tick(self)


def run(on_tick=None, **options):
    nodes = []

    def factory():
        nodes.append(Ticker(on_tick))
        return nodes[-1]

    def before_exit(node):
        node.exited = True

    status = run_node(factory, [], before_exit=before_exit, **options)
    assert not rclpy.ok()  # the process's context is shut down afterwards
    return status, nodes[0]


def test_done_ends_the_node_after_its_work():
    status, node = run(done=lambda node: node.ticks >= 5)
    assert status == 0 and node.ticks >= 5 and node.exited


def test_an_external_shutdown_ends_the_node_cleanly():
    def shutdown(node):
        if node.ticks == 3:
            rclpy.shutdown()

    status, node = run(shutdown)
    assert status == 0 and node.exited


def test_a_stop_signal_ends_the_node_cleanly_and_the_handlers_are_restored():
    before = signal.getsignal(signal.SIGTERM)

    def terminate(node):
        if node.ticks == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    status, node = run(terminate)
    assert status == 0 and node.exited and 3 <= node.ticks < 1000
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_callback_that_raises_does_not_end_the_node():
    def fail(node):
        raise ValueError('a bug in a callback')

    status, node = run(fail, done=lambda node: node.ticks >= 20)
    assert status == 0 and node.ticks >= 20 and node.exited


def test_a_refused_configuration_is_one_line_and_the_configuration_status(capfd):
    def refuse():
        raise ConfigError('gain must be > 0')

    assert run_node(refuse, []) == EXIT_CONFIG
    assert not rclpy.ok()
    lines = capfd.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and 'cannot start: gain must be > 0' in lines[0], lines


def test_a_node_specific_start_error_is_the_configuration_status():
    class BagMissingError(OSError):
        pass

    def refuse():
        raise BagMissingError('no bag')

    assert run_node(refuse, [], start_errors=(BagMissingError,)) == EXIT_CONFIG


def test_an_unexpected_error_at_start_is_not_hidden():
    def broken():
        raise RuntimeError('a bug in a constructor')

    with pytest.raises(RuntimeError, match='a bug'):
        run_node(broken, [])
    assert not rclpy.ok()


def test_a_start_up_callback_that_raises_ends_the_node_for_the_launcher_to_respawn(capfd):
    """Issue 20: an error out of the learner's start-up callback left it up with 0
    estimates, counted as one more callback error. Now: one ERROR with the traceback and
    EXIT_STARTUP (the launcher respawns it); before_exit still runs."""
    deadline = time.monotonic() + 10.0
    runs: list[int] = []

    def work() -> None:
        runs.append(1)
        raise OSError(5, 'Input/output error')

    def starting(node):
        if node.ticks == 1:
            node.start = StartUp(node, work)
        if node.ticks == 2:
            node.start()  # the node calls it again (a message that needs it): nothing

    status, node = run(starting, done=lambda node: time.monotonic() > deadline)
    assert status == EXIT_STARTUP and node.exited and node.start.failed and runs == [1]
    assert time.monotonic() < deadline  # it ended at once, not when the test gave up
    err = capfd.readouterr().err
    assert err.count('start-up failed') == 2  # the failure with its traceback, the exit
    assert 'Traceback' in err and f'ending with status {EXIT_STARTUP}' in err
    assert 'raised OSError: [Errno 5] Input/output error' in callback_faults(node).startup_failure


def test_start_up_work_that_succeeds_runs_once_and_the_node_goes_on():
    runs: list[int] = []

    def starting(node):
        if node.ticks == 1:
            node.start = StartUp(node, lambda: runs.append(1))
        if node.ticks == 5:
            node.start()

    status, node = run(starting, done=lambda node: node.ticks >= 20)
    assert status == 0 and runs == [1] and node.start.done and not node.start.failed
