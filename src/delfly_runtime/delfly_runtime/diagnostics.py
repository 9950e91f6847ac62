"""The one diagnostics publisher of every node: a DiagnosticStatus on `diagnostics`.

`DiagnosticsReporter` publishes what the node's `provide()` returns on a timer, adds the
node's callback exceptions (counted by the runtime's executor) and turns an OK into a WARN
when there are any, and any level into ERROR when a start-up callback failed
(executor.StartUp), so no node has to remember to.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from .executor import callback_faults
from .native_stderr import active_repeats
from .qos import DIAGNOSTICS

OK = int.from_bytes(DiagnosticStatus.OK, 'little')
WARN = int.from_bytes(DiagnosticStatus.WARN, 'little')
ERROR = int.from_bytes(DiagnosticStatus.ERROR, 'little')


def diagnostic_status(
    name: str,
    level: int,
    message: str,
    values: Mapping[str, Any],
    hardware_id: str = '',
) -> DiagnosticStatus:
    """A DiagnosticStatus with values stringified (floats with 4 significant digits; a str
    is kept as it is, so a node can choose its own format)."""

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

    `provide()` returns (level, message, values); level is OK/WARN/ERROR. The status is
    named after the node (its fully qualified name, then `: label` when given). The node's
    callback exceptions (`callback_errors`, `callback_error_<Type>`) are added, and make an
    OK status WARN.
    """

    def __init__(
        self,
        node: Node,
        provide: Callable[[], tuple[int, str, Mapping[str, Any]]],
        period: float = 1.0,
        topic: str = 'diagnostics',
        label: str = '',
        hardware_id: str = '',
    ) -> None:
        self._node = node
        self._provide = provide
        name = node.get_fully_qualified_name().lstrip('/')
        self._name = f'{name}: {label}' if label else name
        self._hardware_id = hardware_id
        self._publisher = node.create_publisher(DiagnosticArray, topic, DIAGNOSTICS)
        self._timer = node.create_timer(period, self.publish)

    def publish(self) -> None:
        """Publish now (also called by the timer)."""
        level, message, values = self._provide()
        faults = callback_faults(self._node)
        if faults.startup_failure:
            values = {**values, **faults.diagnostic_values()}
            level, message = ERROR, f'start-up failed: {faults.startup_failure}'
        elif faults.total:
            values = {**values, **faults.diagnostic_values()}
            if level == OK:
                level, message = WARN, f'{faults.total} callback errors'
        repeats = active_repeats()
        if repeats:  # e.g. the type support's line for each malformed message
            values = {**values, 'stderr_repeats_left_out': repeats}
        array = DiagnosticArray()
        array.header.stamp = self._node.get_clock().now().to_msg()
        array.status = [diagnostic_status(self._name, level, message, values, self._hardware_id)]
        self._publisher.publish(array)
