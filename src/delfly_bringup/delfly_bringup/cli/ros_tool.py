"""The node every rclpy-based `delfly` verb uses without the daemon, and the discovery wait.

The verbs that only read the graph ask the daemon by default (cli/graph_source.py); this
node answers them with `--no-daemon` (LocalSource), and serves the verbs that must be in
the graph themselves (echo, hz, bw, pub, call). A node of its own has not watched the graph
for a while, so it discovers it afresh: `settle()` waits `spin_time` seconds, then until the
graph (nodes, topics with their endpoint counts, services) stays the same for SETTLE_TIME,
at most 3 x spin_time: a busy machine discovers slowly, and a verb that looks too early
sees half a graph (the issue: `topic info` right after start found no topic, or 0
subscriptions). The default spin time (DEFAULT_SPIN_TIME) is longer than Fast DDS's
participant announcement period (3 s): a participant whose first announcements were missed
on a busy machine shows up with its next one (how late that was on the development machine:
docs/results.md, "Figures the code points to"). The node is hidden (its name starts with
`_`), as ros2cli's are, so `node list` does not show it.
"""

from __future__ import annotations

import importlib
import os
import sys
import time
from collections.abc import Callable
from typing import Any, TypeVar

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter_client import AsyncParameterClient
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import try_shutdown

from delfly_bringup.cli.graph_query import ParameterCall, snapshot
from delfly_bringup.cli.graph_source import (
    DEFAULT_SPIN_TIME,
    EXIT_FAILED,
    SETTLE_TIME,
    Done,
    GraphSource,
    GraphView,
    RosToolError,
    node_display_name,
)

__all__ = [
    'DEFAULT_SPIN_TIME',
    'EXIT_FAILED',
    'SETTLE_TIME',
    'LocalSource',
    'RosTool',
    'RosToolError',
    'interface_class',
    'node_display_name',
    'run_tool',
]


def interface_class(type_name: str, kind: str = 'msg') -> type:
    """`pkg/msg/Type` (or `pkg/Type`, kind then filled in) to its Python class."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], kind, parts[1]]
    if len(parts) != 3 or not all(parts):
        raise RosToolError(f'{type_name!r} is not a {kind} type (pkg/{kind}/Type)')
    try:
        module = importlib.import_module(f'{parts[0]}.{parts[1]}')
        cls: type = getattr(module, parts[2])
    except (ImportError, AttributeError) as exc:
        raise RosToolError(
            f'cannot import {type_name} ({exc}); is its package built and sourced?'
        ) from exc
    return cls


class RosTool:
    """One short-lived hidden node in a private context that answers one command."""

    def __init__(self, spin_time: float, name: str = '_delfly_cli', signals: bool = True) -> None:
        """`signals`: rclpy's own SIGINT/SIGTERM handling (the daemon installs its own)."""
        self.context = Context()
        options = SignalHandlerOptions.ALL if signals else SignalHandlerOptions.NO
        rclpy.init(context=self.context, args=[], signal_handler_options=options)
        self.node = Node(
            f'{name}_{os.getpid()}',
            context=self.context,
            start_parameter_services=False,
            enable_rosout=False,
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.spin_time = spin_time

    def close(self) -> None:
        """Destroy the node and shut the private context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        try_shutdown(context=self.context)

    def spin_for(self, seconds: float) -> None:
        """Process callbacks (and discovery) for `seconds`."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))

    def spin_until(self, condition: Callable[[], bool], timeout: float | None) -> bool:
        """Spin until `condition()` (True) or `timeout` s (None: forever) pass (False)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not condition():
            if deadline is not None and time.monotonic() >= deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    # -- the graph as discovered now --------------------------------------------------------------

    def topics(self) -> dict[str, list[str]]:
        """Topic name -> types."""
        return dict(self.node.get_topic_names_and_types())

    def services(self) -> dict[str, list[str]]:
        """Service name -> types."""
        return dict(self.node.get_service_names_and_types())

    def nodes(self, include_hidden: bool = False) -> list[tuple[str, str]]:
        """(namespace, name) of every node, hidden ones (name starts with _) only on request."""
        found = self.node.get_node_names_and_namespaces()
        return sorted(
            {(ns, name) for name, ns in found if include_hidden or not name.startswith('_')}
        )

    def fingerprint(self) -> tuple[object, ...]:
        """Everything discovery can still change: nodes, topics with their endpoint counts,
        services; two equal fingerprints SETTLE_TIME apart count as a settled graph."""
        node = self.node
        topics = tuple(
            (name, tuple(types), node.count_publishers(name), node.count_subscribers(name))
            for name, types in sorted(self.topics().items())
        )
        services = tuple(sorted((n, tuple(t)) for n, t in self.services().items()))
        return tuple(self.nodes(include_hidden=True)), topics, services

    def settle(self, done: Callable[[], bool] | None = None) -> None:
        """The shared discovery wait (see the module doc); while `done()` is false (e.g. the
        one topic a verb wants has not shown up) it goes on to the deadline. It never ends
        before spin_time: a topic seen through one endpoint may not show the others yet."""
        deadline = time.monotonic() + 3 * self.spin_time
        self.spin_for(self.spin_time)
        known = self.fingerprint()
        while time.monotonic() < deadline:
            self.spin_for(SETTLE_TIME)
            now = self.fingerprint()
            if now == known and (done is None or done() or time.monotonic() >= deadline):
                return
            known = now


class LocalSource(RosTool, GraphSource):
    """The graph verbs' answers from this process's own node (--no-daemon)."""

    def __init__(self, spin_time: float) -> None:
        RosTool.__init__(self, spin_time)

    def view(
        self,
        node: str | None = None,
        topic: str | None = None,
        done: Done | None = None,
        quick: bool = False,
    ) -> GraphView:
        def current() -> GraphView:
            return GraphView.from_json(snapshot(self.node, node, topic), settled=False)

        if quick and done is not None:
            self.spin_until(lambda: done(current()), 3 * self.spin_time)
        else:
            self.settle(None if done is None else lambda: done(current()))
        return current()

    def param(
        self, node: str, call: str, request: dict[str, Any], timeout: float
    ) -> dict[str, Any]:
        job = ParameterCall(AsyncParameterClient(self.node, node), node, call, request, timeout)
        answer: dict[str, Any] | None = None
        while answer is None:
            self.executor.spin_once(timeout_sec=0.02)
            answer = job.step()
        return answer

    def close(self) -> None:
        RosTool.close(self)


ToolT = TypeVar('ToolT', bound=RosTool)


def run_tool(
    command: str,
    spin_time: float,
    action: Callable[[ToolT], int],
    tool_class: type[ToolT],
) -> int:
    """Run one verb on a `tool_class` (a RosTool); errors are one line on stderr and status
    1, Ctrl-C is 0."""
    from rclpy.executors import ExternalShutdownException

    tool: ToolT | None = None
    try:
        tool = tool_class(spin_time)
        return action(tool)
    except RosToolError as exc:
        print(f'delfly {command}: {exc}', file=sys.stderr)
        return EXIT_FAILED
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except BrokenPipeError:  # `delfly topic echo ... | head`: the reader has gone
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        if tool is not None:
            tool.close()
