"""The process entry point of every delfly-ssl node: `main()` is `run_node(NodeClass, args)`.

rclpy's own signal handler shuts the context down as soon as SIGINT arrives, before any
`finally` runs, so a node could not log, save its model or close its bag any more. Here rclpy
installs no handler. The executor (executor.make_executor: the node's `executor`
parameter) spins on its own thread at full speed; a callback's exception is counted and
logged there, never ends the node. The main thread only waits for SIGINT/SIGTERM (Python runs
signal handlers there, even when no message arrives), the node's `done()` or an external
shutdown, then stops the executor while the context is still valid, so `before_exit` (the
learner's last save, the recorder's bag summary) still runs and logs. A second signal while
stopping interrupts the wait for a callback that does not end; cleanup itself is never cut.

A start-up callback that raised (executor.StartUp: work a node does once after its
constructor) ends the process too, after one ERROR with the traceback, with EXIT_STARTUP,
which the launcher respawns: a node that half started (its model folder unreadable, say)
must not stay up doing nothing.

Lines that C code writes to stderr itself (rosidl's type support prints one for every
malformed message) go through native_stderr's throttle: the same line repeated within 5 s
is written once, then counted in one line.

A configuration error (refused start parameters, an unknown executor, any other
`errors.ConfigError`: every package derives its configuration errors from it; `start_errors`
of the factory; a parameter of the wrong type) ends the process with one line on stderr and status
EXIT_CONFIG, which the launcher does not respawn; a params file rcl cannot read, with
EXIT_USAGE. The line is logged under the node's own name (its logger), or, when the node
did not get as far as having one, the name the command line gives it (`__node:=`).

`--help` (or `-h`) before any `--ros-args` starts nothing: it prints the node's parameters
(its module's PARAMS table, the one it declares from, and the runtime's `executor`) with
their types, defaults, descriptions and read-only flags, and exits 0.
"""

from __future__ import annotations

import inspect
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import FrameType
from typing import Any, TypeVar

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import try_shutdown

from .errors import ConfigError
from .executor import (
    ExecutorChoiceError,
    callback_faults,
    declare_executor_parameter,
    make_executor,
)
from .exit_status import EXIT_CONFIG, EXIT_STARTUP, EXIT_USAGE
from .native_stderr import end_stderr_throttle, throttle_stderr
from .params import ParamSpec, constraint_text

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
POLL_S = 0.1  # how often the main thread looks at done(); bounds the reaction time to it
STOP_TIMEOUT_S = 5.0  # how long a stop waits for a running callback to end

__all__ = [
    'EXIT_CONFIG',
    'EXIT_STARTUP',
    'EXIT_USAGE',
    'START_ERRORS',
    'NodeEntry',
    'run_node',
    'run_nodes',
]

START_ERRORS: tuple[type[Exception], ...] = (
    ConfigError,  # refused parameters, an unknown executor, every package's own config errors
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
    one line with the reason), EXIT_STARTUP when a start-up callback raised, EXIT_USAGE when
    rcl cannot read the command line. `threads` is the pool size of the `multi_threaded`
    executor; `before_exit(node)` runs after the executor stopped, before the node is
    destroyed.
    """
    if _wants_help(sys.argv[1:] if args is None else args):
        print(parameter_help(factory), end='')
        return 0
    throttle_stderr()  # C code's lines, e.g. one per malformed message: repeats left out
    try:
        return _run_node(factory, args, threads, done, before_exit, start_errors)
    finally:
        end_stderr_throttle()


def _run_node(
    factory: Callable[[], N],
    args: list[str] | None,
    threads: int,
    done: Callable[[N], bool] | None,
    before_exit: Callable[[N], None] | None,
    start_errors: tuple[type[Exception], ...],
) -> int:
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
        finished = node
        _spin(
            [node], make_executor(node, threads), stop, (lambda: done(finished)) if done else None
        )
        if _startup_failed([node]):
            status = EXIT_STARTUP
        elif stop.requested is not None:
            node.get_logger().info(f'{stop.requested} received: shutting down')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (*START_ERRORS, *start_errors) as exc:
        _one_line_error(f'cannot start: {exc}', _node_logger_name(node, exc, args))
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


def _startup_failed(nodes: list[Node]) -> bool:
    """Whether a start-up callback of any of the nodes raised (each one's ERROR line says
    the process ends for the launcher to respawn)."""
    failed = False
    for node in nodes:
        failure = callback_faults(node).startup_failure
        if failure:
            node.get_logger().error(
                f'start-up failed ({failure}): ending with status {EXIT_STARTUP} for the '
                'launcher to respawn'
            )
            failed = True
    return failed


def _spin(
    nodes: list[Node], executor: Executor, stop: _StopRequest, done: Callable[[], bool] | None
) -> None:
    """Spin the executor on its own thread until stop, done(), a start-up callback's
    failure (of any of the nodes) or an external shutdown.

    An exception of the executor itself (not of a callback: those are counted) is re-raised
    here, unless it is the executor torn down under a requested stop.
    """
    failure: list[BaseException] = []
    finished = threading.Event()
    for node in nodes:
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
    faults = [callback_faults(node) for node in nodes]
    try:
        while not stop.event.wait(POLL_S):
            if (done is not None and done()) or any(f.startup_failure for f in faults):
                break
    finally:
        executor.shutdown(timeout_sec=STOP_TIMEOUT_S)
        spinner.join(timeout=STOP_TIMEOUT_S)
    if failure:
        raise failure[0]


@dataclass(frozen=True)
class NodeEntry:
    """A node as its process runs it: its class (or factory, which takes rclpy Node keyword
    arguments) and run_node's options. A node module's `ENTRY`; its `main()` runs it alone
    (`ENTRY.run(args)`), the composed container (`run_nodes`) with others."""

    factory: Callable[..., Node]
    threads: int = 2
    done: Callable[[Any], bool] | None = None
    before_exit: Callable[[Any], None] | None = None
    start_errors: tuple[type[Exception], ...] = ()

    def run(self, args: list[str] | None = None) -> int:
        """The node alone in this process (run_node); the exit status."""
        return run_node(
            self.factory,
            args,
            threads=self.threads,
            done=self.done,
            before_exit=self.before_exit,
            start_errors=self.start_errors,
        )


def run_nodes(
    members: Sequence[tuple[NodeEntry, list[str]]], args: list[str] | None = None
) -> int:
    """Several nodes in one process, on one executor: what run_node does for one.

    Each member is a NodeEntry and that node's own command line (`--ros-args ...`: its
    name, namespace, params files, remappings; no global arguments apply to it), so every
    node has the topics, parameters, services and diagnostics it has alone. One executor
    (the first node's `executor` parameter; every node declares it, and they must agree)
    runs them all, each callback's exception counted for its own node; with an executor
    that runs every default callback group on one thread (group_threads, single_threaded),
    same-process subscribers are served directly (local.py). The process ends on a stop
    signal, an external shutdown or any member's `done`; then each member's `before_exit`
    runs, last node first. A member that refuses its configuration ends the process with
    EXIT_CONFIG, its one line under its own name; a member's start-up callback that
    raised, with EXIT_STARTUP (the launcher respawns the whole process).
    """
    throttle_stderr()  # C code's lines, as for one node
    try:
        return _run_nodes(members, args)
    finally:
        end_stderr_throttle()


def _run_nodes(members: Sequence[tuple[NodeEntry, list[str]]], args: list[str] | None) -> int:
    from . import local

    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:
        print(f'cannot start: {exc}'.splitlines()[0], file=sys.stderr)
        return EXIT_USAGE
    stop = _StopRequest()
    previous = {sig: signal.signal(sig, stop) for sig in STOP_SIGNALS}
    started: list[tuple[NodeEntry, Node]] = []
    status = 0
    current: list[str] = []  # the command line of the node being made
    blame: Node | None = None  # the node a configuration error is one of
    errors = tuple(error for entry, _ in members for error in entry.start_errors)
    try:
        local.enable()
        for entry, node_args in members:
            current = node_args
            started.append((entry, entry.factory(cli_args=node_args, use_global_arguments=False)))
        current = []
        nodes = [node for _, node in started]
        blame = nodes[0]
        executor = make_executor(nodes[0], max(entry.threads for entry, _ in members))
        choice = nodes[0].get_parameter('executor').value
        for node in nodes[1:]:
            blame = node
            other = declare_executor_parameter(node)
            if other != choice:
                raise ExecutorChoiceError(
                    f'executor {other!r} differs from {choice!r} of '
                    f'{nodes[0].get_fully_qualified_name()}: one executor runs every '
                    'node of the process'
                )
        if choice == 'multi_threaded':  # default groups on several threads: DDS only
            local.enable(False)
        waiting = [(entry.done, node) for entry, node in started if entry.done is not None]
        _spin(nodes, executor, stop, (lambda: any(d(n) for d, n in waiting)) if waiting else None)
        if _startup_failed(nodes):
            status = EXIT_STARTUP
        elif stop.requested is not None:
            nodes[0].get_logger().info(f'{stop.requested} received: shutting down')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (*START_ERRORS, *errors) as exc:
        _one_line_error(f'cannot start: {exc}', _node_logger_name(blame, exc, current))
        status = EXIT_CONFIG
    finally:
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)
        try:
            for entry, node in reversed(started):
                try:
                    if entry.before_exit is not None:
                        entry.before_exit(node)
                finally:
                    local.forget(node)
                    node.destroy_node()
            try_shutdown()
        finally:
            local.enable(False)
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return status


def _one_line_error(text: str, logger: str) -> None:
    """The reason a node does not start: one line on stderr, through the node's logger."""
    rclpy.logging.get_logger(logger).error(text.replace('\n', ' '))


def _node_logger_name(node: Node | None, error: BaseException, args: list[str] | None) -> str:
    """The logger name of the node that refused to start: the node's own (also when its
    constructor raised after rclpy's Node.__init__, found as `self` in the traceback), else
    the `__node:=` remapping of the command line, else the executable's name."""
    found: Node | None = node
    tb = error.__traceback__
    while found is None and tb is not None:
        owner = tb.tb_frame.f_locals.get('self')
        if isinstance(owner, Node):
            found = owner
        tb = tb.tb_next
    if found is not None:
        try:
            return str(found.get_logger().name)
        except Exception:  # noqa: BLE001 - a half-made node without a handle: fall back
            pass
    words = sys.argv if args is None else args
    for word in words:
        if word.startswith('__node:='):
            return word.partition(':=')[2]
    return os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else 'delfly_runtime'


def _wants_help(words: list[str]) -> bool:
    """-h/--help among the node's own words (before --ros-args, which rcl owns)."""
    own = words[: words.index('--ros-args')] if '--ros-args' in words else words
    return any(word in ('-h', '--help') for word in own)


_TYPE_WORDS = {bool: 'boolean', int: 'integer', float: 'double', str: 'string'}


def _type_word(default: object) -> str:
    if isinstance(default, (list, tuple)):
        inner = _TYPE_WORDS.get(type(default[0]), 'string') if default else 'string'
        return f'{inner} array'
    return _TYPE_WORDS.get(type(default), type(default).__name__)


def _default_text(default: object) -> str:
    if isinstance(default, bool):
        return 'true' if default else 'false'
    if isinstance(default, str):
        return repr(default)
    return str(list(default) if isinstance(default, tuple) else default)


def parameter_help(factory: Callable[[], Node]) -> str:
    """The text of `NODE --help`: every parameter of the node's table (its module's PARAMS)."""
    from .executor import EXECUTOR_DESCRIPTION, EXECUTORS

    module = inspect.getmodule(factory)
    specs: tuple[ParamSpec, ...] = tuple(getattr(module, 'PARAMS', ()))
    executor = ParamSpec('executor', EXECUTORS[0], EXECUTOR_DESCRIPTION, read_only=True)
    program = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else 'node'
    lines = [
        f'usage: {program} [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] '
        '[-r __ns:=/NS] [-r __node:=NAME]]',
        '',
        f'A delfly-ssl node ({getattr(module, "__name__", "?")}). Its parameters, as '
        '`--ros-args -p NAME:=VALUE` or a params file take them',
        '(a double needs a decimal point: 2.0; `delfly param describe NODE NAME` on a running '
        'node):',
        '',
    ]
    if not specs:
        lines += ['  (this node has no parameter table)', '']
    for spec in (*specs, executor):
        flags = ', read-only' if spec.read_only else ''
        lines.append(
            f'  {spec.name} ({_type_word(spec.default)}, default: '
            f'{_default_text(spec.default)}{flags})'
        )
        lines.append(f'      {spec.description}')
        constraint = spec.constraints or constraint_text(spec.validate)
        if constraint:
            lines.append(f'      accepts: {constraint}')
    return '\n'.join(lines) + '\n'
