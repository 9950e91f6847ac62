"""The process entry point of every delfly-ssl node: `main()` is `run_node(NodeClass, args)`.

rclpy's own signal handler shuts the context down as soon as SIGINT arrives, before any
`finally` runs, so a node could not log, save its model or close its bag any more. Here rclpy
installs no handler. The executor (runtime.executor.make_executor: the node's `executor`
parameter) spins on its own thread at full speed; a callback's exception is counted and
logged there, never ends the node. The main thread only waits for SIGINT/SIGTERM (Python runs
signal handlers there, even when no message arrives), the node's `done()` or an external
shutdown, then stops the executor while the context is still valid, so `before_exit` (the
learner's last save, the recorder's bag summary) still runs and logs. A second signal while
stopping interrupts the wait for a callback that does not end; cleanup itself is never cut.

A configuration error (refused start parameters, `start_errors` of the factory, an unknown
executor, a parameter of the wrong type) ends the process with one line on stderr and status
EXIT_CONFIG, which the launcher does not respawn; a params file rcl cannot read, with
EXIT_USAGE.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType
from typing import TypeVar

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import try_shutdown

from ..core.errors import ConfigurationError
from .executor import ExecutorChoiceError, make_executor
from .exit_status import EXIT_CONFIG, EXIT_USAGE
from .params import ParameterValidationError

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
POLL_S = 0.1  # how often the main thread looks at done(); bounds the reaction time to it
STOP_TIMEOUT_S = 5.0  # how long a stop waits for a running callback to end

__all__ = ['EXIT_CONFIG', 'EXIT_USAGE', 'START_ERRORS', 'run_node']

START_ERRORS: tuple[type[Exception], ...] = (
    ParameterValidationError,
    ConfigurationError,
    ExecutorChoiceError,
    InvalidParameterTypeException,  # 2 for a double
    InvalidParameterValueException,
)

N = TypeVar('N', bound=Node)


class _StopRequest:
    """Signal handler state: the first signal sets `requested`, a second one interrupts."""

    def __init__(self) -> None:
        self.requested: str | None = None
        self.event = threading.Event()

    def __call__(self, signum: int, _frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if self.requested is not None:
            raise KeyboardInterrupt(name)
        self.requested = name
        self.event.set()


def run_node(
    factory: Callable[[], N],
    args: list[str] | None = None,
    *,
    threads: int = 2,
    done: Callable[[N], bool] | None = None,
    before_exit: Callable[[N], None] | None = None,
    start_errors: tuple[type[Exception], ...] = (),
) -> int:
    """Init rclpy, spin `factory()` until a stop signal, `done(node)` or shutdown; clean up.

    Returns the process exit status: 0 for a normal or signalled end, EXIT_CONFIG when the
    node refuses its configuration (START_ERRORS or the factory's `start_errors`, logged as
    one line with the reason), EXIT_USAGE when rcl cannot read the command line. `threads`
    is the pool size of the `multi_threaded` executor; `before_exit(node)` runs after the
    executor stopped, before the node is destroyed.
    """
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:  # e.g. a --params-file that does not exist or does not parse
        print(f'cannot start: {exc}'.splitlines()[0], file=sys.stderr)
        return EXIT_USAGE
    stop = _StopRequest()
    previous = {sig: signal.signal(sig, stop) for sig in STOP_SIGNALS}
    node: N | None = None
    status = 0
    try:
        node = factory()
        _spin(node, make_executor(node, threads), stop, done)
        if stop.requested is not None:
            node.get_logger().info(f'{stop.requested} received: shutting down')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (*START_ERRORS, *start_errors) as exc:
        _one_line_error(f'cannot start: {exc}')
        status = EXIT_CONFIG
    finally:
        for sig in STOP_SIGNALS:  # cleanup runs to the end even if the user keeps pressing ^C
            signal.signal(sig, signal.SIG_IGN)
        try:
            if node is not None:
                if before_exit is not None:
                    before_exit(node)
                node.destroy_node()
            try_shutdown()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return status


def _spin(
    node: N, executor: Executor, stop: _StopRequest, done: Callable[[N], bool] | None
) -> None:
    """Spin the executor on its own thread until stop, done(node) or an external shutdown.

    An exception of the executor itself (not of a callback: those are counted) is re-raised
    here, unless it is the executor torn down under a requested stop.
    """
    failure: list[BaseException] = []
    finished = threading.Event()
    executor.add_node(node)

    def spin() -> None:
        try:
            if not stop.event.is_set():  # a stop asked for during start-up: nothing to spin
                executor.spin()
        except ExternalShutdownException:
            pass
        except Exception as exc:  # the executor itself failed: end, report it below
            if not stop.event.is_set():
                failure.append(exc)
        finally:
            finished.set()
            stop.event.set()

    spinner = threading.Thread(target=spin, name='executor', daemon=True)
    spinner.start()
    try:
        while not stop.event.wait(POLL_S):
            if done is not None and done(node):
                break
    finally:
        executor.shutdown(timeout_sec=STOP_TIMEOUT_S)
        spinner.join(timeout=STOP_TIMEOUT_S)
    if failure:
        raise failure[0]


def _one_line_error(text: str) -> None:
    """The reason a node does not start: one line on stderr, through the ROS logger."""
    rclpy.logging.get_logger('delfly_runtime').error(text.replace('\n', ' '))
