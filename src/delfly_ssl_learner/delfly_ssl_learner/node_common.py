"""Small helpers the learner package's nodes share: parameters, rejections, diagnostics.

- `ParamSpec` + `declare_parameters()`: every parameter declared once from a table, with a
  typed default, a description and a validator; `ParameterTable` checks updates (each value
  and then all values together) and applies them after rclpy has stored them.
- `RejectionCounter`: bad input is counted by reason and logged throttled per reason, so a
  flood of one kind of garbage does not hide another kind, and never stops the node.
- `diagnostic_status()` / `DiagnosticsReporter`: one DiagnosticStatus per node on
  `diagnostics`, published on a timer, with the node's callback exceptions counted by type.
- `run_node()`: the process entry point; callbacks run in delfly_sim_bridge.executor's
  IsolatingExecutor, so an exception in one callback is counted and the node goes on.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import rclpy
from delfly_sim_bridge.executor import ExecutorChoiceError, callback_faults, make_executor
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from .bringup.errors import EXIT_CONFIG
from .core.errors import ConfigurationError, DelflySslError
from .qos import DIAGNOSTICS

Validator = Callable[[Any], 'str | None']  # returns an error text, or None when valid


class ParameterValidationError(DelflySslError, ValueError):
    """A parameter value (at start or in an update) is refused."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, typed default (its type is the parameter's type), why it exists."""

    name: str
    default: Any
    description: str
    validate: Validator | None = None
    read_only: bool = False


# -- validators (each returns an error text or None) --------------------------------------------


def positive(value: Any) -> str | None:
    """Finite and > 0."""
    return None if _finite(value) and value > 0 else f'must be a finite number > 0, got {value}'


def non_negative(value: Any) -> str | None:
    """Finite and >= 0."""
    return None if _finite(value) and value >= 0 else f'must be a finite number >= 0, got {value}'


def at_least(low: float) -> Validator:
    """Finite and >= low."""

    def check(value: Any) -> str | None:
        return None if _finite(value) and value >= low else f'must be >= {low}, got {value}'

    return check


def one_of(*allowed: str) -> Validator:
    """One of the given strings."""

    def check(value: Any) -> str | None:
        return None if value in allowed else f'must be one of {", ".join(allowed)}, got {value!r}'

    return check


def non_empty(value: Any) -> str | None:
    """A non-empty string."""
    return None if isinstance(value, str) and value else 'must not be empty'


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


# -- parameter table ------------------------------------------------------------------------------


class ParameterTable:
    """Declares a node's parameters from specs and validates/apply updates to them.

    `check(values)` validates the whole candidate set (cross-parameter rules, e.g. by building
    the core's config) and returns an error text or None; `apply(values)` runs after rclpy has
    stored accepted values, with the full current set.
    """

    def __init__(
        self,
        node: Node,
        specs: Iterable[ParamSpec],
        check: Callable[[dict[str, Any]], str | None] | None = None,
        apply: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        self._node = node
        self._specs = {spec.name: spec for spec in specs}
        self._check = check
        self._apply = apply
        for spec in self._specs.values():
            node.declare_parameter(
                spec.name,
                spec.default,
                ParameterDescriptor(description=spec.description, read_only=spec.read_only),
            )
        error = self.validate(self.values())
        if error:
            raise ParameterValidationError(error)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._on_post_set)

    def values(self) -> dict[str, Any]:
        """Current values of the table's parameters."""
        return {name: self._node.get_parameter(name).value for name in self._specs}

    def __getitem__(self, name: str) -> Any:
        return self._node.get_parameter(name).value

    def validate(self, values: Mapping[str, Any]) -> str | None:
        """Error text for the first bad value (per parameter, then together), else None."""
        for name, value in values.items():
            spec = self._specs.get(name)
            if spec is not None and spec.validate is not None:
                error = spec.validate(value)
                if error:
                    return f'{name} {error}'
        if self._check is not None:
            return self._check(dict(values))
        return None

    def _on_set(self, params: list) -> SetParametersResult:  # rclpy Parameter list
        candidate = self.values()
        for param in params:
            if param.name in self._specs:
                candidate[param.name] = param.value
        error = self.validate(candidate)
        if error:
            self._node.get_logger().warning(f'parameter update refused: {error}')
            return SetParametersResult(successful=False, reason=error)
        return SetParametersResult(successful=True)

    def _on_post_set(self, params: list) -> None:
        if self._apply is not None and any(p.name in self._specs for p in params):
            self._apply(self.values())


# -- counted rejections ---------------------------------------------------------------------------


class RejectionCounter:
    """Counts rejected inputs by reason; logs each reason at most once per `throttle` s."""

    def __init__(
        self,
        logger: Any,  # an rclpy logger (anything with .warning(str))
        throttle: float = 5.0,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self._logger = logger
        self._throttle = throttle
        self._monotonic = monotonic
        self._last_logged: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def reject(self, reason: str, detail: str = '') -> None:
        """Count one rejected input of this reason and log it unless logged recently."""
        self.counts[reason] = self.counts.get(reason, 0) + 1
        now = self._monotonic()
        last = self._last_logged.get(reason)
        if last is None or now - last >= self._throttle:
            self._last_logged[reason] = now
            text = f'rejected input ({reason}, {self.counts[reason]} so far)'
            self._logger.warning(f'{text}: {detail}' if detail else text)

    @property
    def total(self) -> int:
        """All rejections of every reason."""
        return sum(self.counts.values())


# -- message fields -------------------------------------------------------------------------------

NANOSECONDS_PER_SECOND = 1_000_000_000


def stamp_seconds(stamp: Any) -> float | None:
    """builtin_interfaces/Time in seconds, or None when it is no time at all.

    `sec` is a signed int32 and `nanosec` an unsigned one on the wire: a negative `sec` (which
    rclpy's Time.from_msg refuses with a ValueError) or `nanosec` of a second or more is
    garbage, to be counted and dropped by the caller, never to end the callback.
    """
    sec, nanosec = stamp.sec, stamp.nanosec
    if sec < 0 or not 0 <= nanosec < NANOSECONDS_PER_SECOND:
        return None
    return sec + nanosec * 1e-9


def checked_stamp(stamp: Any, rejections: RejectionCounter) -> float | None:
    """`stamp_seconds(stamp)`; a stamp that is no time is counted as `bad_stamp` (None)."""
    seconds = stamp_seconds(stamp)
    if seconds is None:
        rejections.reject('bad_stamp', f'stamp {stamp.sec} s {stamp.nanosec} ns')
    return seconds


# -- diagnostics ----------------------------------------------------------------------------------


def diagnostic_status(
    name: str,
    level: int,
    message: str,
    values: Mapping[str, Any],
    hardware_id: str = '',
) -> DiagnosticStatus:
    """A DiagnosticStatus with values stringified (floats with 4 significant digits)."""

    def text(value: Any) -> str:
        if isinstance(value, bool):
            return 'true' if value else 'false'
        if isinstance(value, float):
            return f'{value:.4g}'
        return str(value)

    return DiagnosticStatus(
        level=bytes([level]) if isinstance(level, int) else level,
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=str(key), value=text(value)) for key, value in values.items()],
    )


class DiagnosticsReporter:
    """Publishes `provide()` as one DiagnosticStatus on `diagnostics` every `period` s.

    `provide()` returns (level, message, values); level is DiagnosticStatus.OK/WARN/ERROR.
    The node's callback exceptions (`callback_errors`, `callback_error_<Type>`) are added,
    and make an OK status WARN.
    """

    def __init__(
        self,
        node: Node,
        provide: Callable[[], tuple[int, str, Mapping[str, Any]]],
        period: float = 1.0,
        topic: str = 'diagnostics',
    ) -> None:
        self._node = node
        self._provide = provide
        self._name = f'{node.get_fully_qualified_name().lstrip("/")}'
        self._publisher = node.create_publisher(DiagnosticArray, topic, DIAGNOSTICS)
        self._timer = node.create_timer(period, self.publish)

    def publish(self) -> None:
        """Publish now (also called by the timer)."""
        level, message, values = self._provide()
        faults = callback_faults(self._node)
        if faults.total:
            values = {**values, **faults.diagnostic_values()}
            if level == OK:
                level, message = WARN, f'{faults.total} callback errors'
        array = DiagnosticArray()
        array.header.stamp = self._node.get_clock().now().to_msg()
        array.status = [diagnostic_status(self._name, level, message, values)]
        self._publisher.publish(array)


OK = int.from_bytes(DiagnosticStatus.OK, 'little')
WARN = int.from_bytes(DiagnosticStatus.WARN, 'little')
ERROR = int.from_bytes(DiagnosticStatus.ERROR, 'little')


# -- process entry point --------------------------------------------------------------------------


START_ERRORS = (
    ParameterValidationError,
    ConfigurationError,
    ExecutorChoiceError,
    InvalidParameterTypeException,  # 2 for a double
    InvalidParameterValueException,
)


def run_node(
    factory: Callable[[], Node],
    args: list[str] | None = None,
    threads: int = 2,
    before_shutdown: Callable[[Any], None] | None = None,
    start_errors: tuple[type[Exception], ...] = (),
) -> int:
    """The `main()` of every node: init, spin until Ctrl-C/SIGTERM/shutdown, clean up.

    The executor (delfly_sim_bridge.executor.make_executor: the node's `executor` parameter;
    `threads` is the pool size of `multi_threaded`) spins on its own thread at full speed; a
    callback's exception is counted and logged there, never ends the node. The main thread
    only waits for SIGINT/SIGTERM (Python runs signal handlers there, even when no message
    arrives), then stops the executor while the context is still valid, so `before_shutdown`
    (e.g. the learner's last save) can still log. Refused start parameters, `start_errors`
    of the factory, or a params file rcl cannot read, end the process with a one-line reason
    and status EXIT_CONFIG (78) or 2, which the launcher does not respawn.
    """
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:  # e.g. a --params-file that does not exist or does not parse
        print(f'cannot start: {exc}'.splitlines()[0], file=sys.stderr)
        return 2
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    node = None
    status = 0
    failure: list[BaseException] = []
    try:
        node = factory()
        executor = make_executor(node, threads)
        executor.add_node(node)

        def spin() -> None:
            try:
                if not stop.is_set():  # a stop asked for during start-up: nothing to spin
                    executor.spin()
            except ExternalShutdownException:
                pass
            except Exception as exc:  # the executor itself failed: end, report it below
                if not stop.is_set():  # not the executor torn down under a requested stop
                    failure.append(exc)
            finally:
                stop.set()

        spinner = threading.Thread(target=spin, name='executor', daemon=True)
        spinner.start()
        while not stop.wait(0.1):
            pass
        executor.shutdown(timeout_sec=5.0)
        spinner.join(timeout=5.0)
        if failure:
            raise failure[0]
    except (*START_ERRORS, *start_errors) as exc:
        rclpy.logging.get_logger('delfly_ssl_learner').error(f'cannot start: {exc}')
        status = EXIT_CONFIG  # the launcher does not respawn it
    finally:
        if node is not None:
            if before_shutdown is not None:
                before_shutdown(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return status
