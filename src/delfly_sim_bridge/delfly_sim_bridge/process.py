"""The process entry point shared by the sim, replay and record nodes.

rclpy's own signal handler shuts the context down as soon as SIGINT arrives, before any
`finally` runs, so a node could not log or close its bag any more. Here rclpy installs no
handler; SIGINT and SIGTERM instead ask the spin loop to stop, and cleanup (`before_exit`,
e.g. closing the bag) runs while the context is still valid. The first signal never
interrupts a callback (a bag write is never cut in half); a second one raises
KeyboardInterrupt, so a node stuck in a callback can still be stopped. Callbacks run in
delfly_sim_bridge.executor's IsolatingExecutor: an exception in one is counted (diagnostics
read `callback_faults(node)`) and logged, and the node goes on.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from types import FrameType
from typing import TypeVar

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from delfly_sim_bridge.executor import ExecutorChoiceError, make_executor

N = TypeVar('N', bound=Node)
# A refused start (bad parameters): sysexits' EX_CONFIG, which the delfly launcher does not
# respawn (the same value as delfly_bringup.errors.EXIT_CONFIG).
EXIT_CONFIG = 78
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
POLL_S = 0.1  # how long one spin waits; bounds the reaction time to a stop signal


class _StopRequest:
    """Signal handler state: the first signal sets `requested`, a second one interrupts."""

    def __init__(self) -> None:
        self.requested: str | None = None

    def __call__(self, signum: int, _frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if self.requested is not None:
            raise KeyboardInterrupt(name)
        self.requested = name


# A parameter given with the wrong type (2 for a double) or a refused value: a reason, no
# traceback.
PARAMETER_ERRORS = (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ExecutorChoiceError,
)


def run_node(
    factory: Callable[[], N],
    args: list[str] | None = None,
    done: Callable[[N], bool] | None = None,
    before_exit: Callable[[N], None] | None = None,
    start_errors: tuple[type[Exception], ...] = (),
    logger_name: str = 'delfly_sim_bridge',
) -> int:
    """Init rclpy, spin `factory()` until a stop signal, `done(node)` or shutdown; clean up.

    Returns the process exit status: 0 for a normal or signalled end, EXIT_CONFIG when the
    factory raises one of `start_errors` (the node's refusal to start, logged with the
    reason).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = _StopRequest()
    previous = {sig: signal.signal(sig, stop) for sig in STOP_SIGNALS}
    logger = rclpy.logging.get_logger(logger_name)
    node = None
    status = 0
    try:
        node = factory()
        executor = make_executor(node)
        executor.add_node(node)
        while stop.requested is None and rclpy.ok() and not (done is not None and done(node)):
            executor.spin_once(timeout_sec=POLL_S)
        if stop.requested is not None:
            node.get_logger().info(f'{stop.requested} received: shutting down')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (*start_errors, *PARAMETER_ERRORS) as exc:
        logger.error(f'cannot start: {exc}')
        status = EXIT_CONFIG
    finally:
        for sig in STOP_SIGNALS:  # cleanup runs to the end even if the user keeps pressing ^C
            signal.signal(sig, signal.SIG_IGN)
        try:
            if node is not None:
                if before_exit is not None:
                    before_exit(node)
                node.destroy_node()
            rclpy.try_shutdown()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return status
