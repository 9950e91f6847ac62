"""Where a graph verb gets the graph from: the discovery daemon (the default: warm, answers at
once) or, with `--no-daemon` or when no daemon can be had, a node of its own that discovers
the graph afresh (cli/ros_tool.py). Both give a GraphView and answer parameter requests
with the same plain data (cli/graph_query.py). No rclpy import here, so a verb answered by
the daemon starts in a fraction of a second.

Settling: a verb that looks too early sees half a graph (a node without its endpoints, a
topic without its subscriptions). A daemon that has been up for `spin_time` and whose graph
has not changed for SETTLE_TIME is settled, and answers at once; otherwise the verb polls it
until it is, at most 3 x spin_time. A verb that needs one thing (a node, a topic) and finds
it in a settled graph goes on at once, and says it is not there when a settled graph does
not have it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from delfly_bringup.cli import daemon_client
from delfly_bringup.cli.daemon_client import DaemonError
from delfly_bringup.errors import BringupError

SETTLE_TIME = 1.0  # s without news after which discovery counts as settled
DEFAULT_SPIN_TIME = 3.5  # s, see cli/ros_tool.py
POLL_S = 0.1
EXIT_FAILED = 1


class RosToolError(BringupError):
    """A verb cannot do its job (unknown node, topic, service or type, timeout, refusal)."""


def absolute(name: str) -> str:
    """A topic, service or node name resolved against the root namespace."""
    return name if name.startswith('/') else '/' + name


def node_display_name(namespace: str, name: str) -> str:
    """'/ns' + 'learner' -> '/ns/learner' (no double slash in the root namespace)."""
    return f'{namespace.rstrip("/")}/{name}'


@dataclass
class GraphView:
    """The graph as discovered: nodes (hidden ones too), topics and services with their
    types; `node_info` / `topic_info` when they were asked for."""

    nodes: list[tuple[str, str]]
    topics: dict[str, list[str]]
    services: dict[str, list[str]]
    node_info: dict[str, list[list[Any]]] | None = None
    topic_info: dict[str, list[dict[str, Any]]] | None = None
    settled: bool = True

    @classmethod
    def from_json(cls, data: dict[str, Any], settled: bool = True) -> GraphView:
        return cls(
            nodes=[(str(ns), str(name)) for ns, name in data.get('nodes', [])],
            topics={str(k): list(v) for k, v in data.get('topics', {}).items()},
            services={str(k): list(v) for k, v in data.get('services', {}).items()},
            node_info=data.get('node_info'),
            topic_info=data.get('topic_info'),
            settled=settled,
        )

    def node_names(self, include_hidden: bool = False) -> list[str]:
        """Full names of the nodes, sorted (hidden ones, `_...`, only on request)."""
        return sorted(
            {
                node_display_name(ns, name)
                for ns, name in self.nodes
                if include_hidden or not name.startswith('_')
            }
        )

    def has_node(self, fqn: str) -> bool:
        return fqn in self.node_names(include_hidden=True)


Done = Callable[[GraphView], bool]


class GraphSource:
    """What a verb asks; `DaemonSource` and ros_tool's `LocalSource` answer it."""

    spin_time: float

    def view(
        self,
        node: str | None = None,
        topic: str | None = None,
        done: Done | None = None,
        quick: bool = False,
    ) -> GraphView:
        """The settled graph (see the module doc); with `done`, as soon as done(view) holds
        once settled (`quick`: even before), at the latest after 3 x spin_time."""
        raise NotImplementedError

    def param(
        self, node: str, call: str, request: dict[str, Any], timeout: float
    ) -> dict[str, Any]:
        """A parameter request (graph_query.ParameterCall) to the node `node` (full name)."""
        raise NotImplementedError

    def close(self) -> None:
        """Release what the source holds."""

    def find_node(self, name: str, quick: bool = True) -> str:
        """The full name of a node given as '/ns/name' or 'name', once it is seen."""
        wanted = absolute(name)
        view = self.view(done=lambda v: v.has_node(wanted), quick=quick)
        if not view.has_node(wanted):
            raise RosToolError(
                f'node {wanted} not found (after {self.waited(view)}; see delfly node list)'
            )
        return wanted

    def waited(self, view: GraphView) -> str:
        """How long discovery was given, for an error text."""
        return 'discovery by the daemon' if view.settled else f'{3 * self.spin_time:g} s'


class DaemonSource(GraphSource):
    """The graph and parameter calls from the daemon of this domain (started if needed)."""

    def __init__(self, spin_time: float) -> None:
        self.spin_time = spin_time

    def view(
        self,
        node: str | None = None,
        topic: str | None = None,
        done: Done | None = None,
        quick: bool = False,
    ) -> GraphView:
        deadline = time.monotonic() + 3 * self.spin_time
        message = {'op': 'graph', 'node': node, 'topic': topic}
        while True:
            answer = daemon_client.ask(message, 10.0)
            settled = (
                float(answer.get('age', 0.0)) >= self.spin_time
                and float(answer.get('stable_for', 0.0)) >= SETTLE_TIME
            )
            view = GraphView.from_json(answer, settled)
            found = done is not None and done(view)
            if found and (quick or settled):
                return view
            if settled and (done is None or not found):
                return view
            if time.monotonic() >= deadline:
                view.settled = False
                return view
            time.sleep(POLL_S)

    def param(
        self, node: str, call: str, request: dict[str, Any], timeout: float
    ) -> dict[str, Any]:
        message = {'op': 'param', 'node': node, 'call': call, 'request': request}
        return daemon_client.ask({**message, 'timeout': timeout}, timeout + 10.0)


def open_source(args: argparse.Namespace) -> GraphSource:
    """The daemon's view unless --no-daemon (or none can be started: then the verb's own
    node, with a note on stderr)."""
    spin_time = float(getattr(args, 'spin_time', DEFAULT_SPIN_TIME))
    if not getattr(args, 'no_daemon', False):
        try:
            daemon_client.start()
            return DaemonSource(spin_time)
        except DaemonError as exc:
            print(f'delfly: no daemon ({exc}); discovering the graph here', file=sys.stderr)
    from delfly_bringup.cli.ros_tool import LocalSource  # rclpy only here

    return LocalSource(spin_time)


def run_verb(command: str, args: argparse.Namespace, action: Callable[[GraphSource], int]) -> int:
    """Run one verb on a GraphSource; errors are one line on stderr and status 1, Ctrl-C
    is 0, a closed stdout (`| head`) ends it quietly."""
    source: GraphSource | None = None
    try:
        source = open_source(args)
        return action(source)
    except (RosToolError, DaemonError) as exc:
        print(f'delfly {command}: {exc}', file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        if source is not None:
            source.close()
