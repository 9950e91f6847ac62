"""The benchmarks' own node: when stamped messages arrive in this process (monotonic ns).

`ArrivalProbe` owns a private rclpy context, a node and a single-threaded executor spun on a
thread of its own; a benchmark adds its subscriptions (`keeper(arrivals, key)` records the
first arrival per header stamp) and calls `start()`, then `close()`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any


def nanoseconds(stamp: Any) -> int:
    """A builtin_interfaces/Time as integer nanoseconds (a key exact for equal stamps)."""
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


class ArrivalProbe:
    """A node in a private context whose callbacks record arrival times."""

    def __init__(self, name: str) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)

    def start(self) -> None:
        """Spin from now on (after the subscriptions are made)."""
        self._thread.start()

    @staticmethod
    def keeper(
        arrivals: dict[int, int], key: Callable[[Any], int] = nanoseconds
    ) -> Callable[[Any], None]:
        """A callback keeping each message's first arrival under key(its header stamp)."""

        def keep(msg: Any) -> None:
            arrivals.setdefault(key(msg.header.stamp), time.monotonic_ns())

        return keep

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        import rclpy

        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
