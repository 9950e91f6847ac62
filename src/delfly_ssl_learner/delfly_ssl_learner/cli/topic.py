"""`delfly topic list|echo|hz|info`: topic inspection with rclpy (ros2cli is not installable).

There is no ros2 daemon, so each call waits `--spin-time` seconds for discovery. Types come
from the graph (get_topic_names_and_types) unless --type is given, and are imported with
importlib. The subscription QoS adapts to the publishers by default: reliable only when
every publisher is reliable, transient local only when every publisher offers it (so a
latched learner/status arrives), best effort + volatile otherwise, which matches every
publisher.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from delfly_ssl_learner.cli.message_text import format_message
from delfly_ssl_learner.cli.rate import RateWindow

EXIT_FAILED = 1
SETTLE_TIME = 0.5  # s without news after which discovery counts as settled


class TopicToolError(Exception):
    """A topic command cannot do its job (unknown topic or type, timeout)."""


def message_class(type_name: str) -> type:
    """`pkg/msg/Type` (or `pkg/Type`) to its Python class."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise TopicToolError(f'{type_name!r} is not a message type (pkg/msg/Type)')
    try:
        module = importlib.import_module(f'{parts[0]}.{parts[1]}')
        return getattr(module, parts[2])
    except (ImportError, AttributeError) as exc:
        raise TopicToolError(
            f'cannot import {type_name} ({exc}); is its package built and sourced?'
        ) from exc


class TopicTool:
    """One short-lived node in a private context that answers one command."""

    def __init__(self, spin_time: float) -> None:
        self.context = Context()
        rclpy.init(context=self.context, args=[])
        self.node = Node(
            f'delfly_topic_{os.getpid()}',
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
        rclpy.try_shutdown(context=self.context)

    def spin_for(self, seconds: float) -> None:
        """Process callbacks (and discovery) for `seconds`."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))

    def settle(self) -> None:
        """Wait spin_time for discovery, longer while new topics keep appearing (at most
        three times spin_time): without a daemon, a busy machine discovers slowly."""
        deadline = time.monotonic() + 3 * self.spin_time
        self.spin_for(self.spin_time)
        known = set(self.topics())
        while time.monotonic() < deadline:
            self.spin_for(SETTLE_TIME)
            now = set(self.topics())
            if now == known:
                return
            known = now

    def resolve(self, topic: str) -> str:
        """Absolute topic name (relative names resolve against /)."""
        return self.node.resolve_topic_name(topic)

    def topics(self) -> dict[str, list[str]]:
        """Topic name -> types, as discovered now."""
        return dict(self.node.get_topic_names_and_types())

    def wait_for_type(self, topic: str, timeout: float | None) -> str:
        """The type of `topic` once it has a publisher, waiting for discovery."""
        start = time.monotonic()
        warned = False
        while True:
            types = self.topics().get(topic)
            if types and self.node.count_publishers(topic):
                if len(types) > 1:
                    print(f'{topic} has several types {types}: using {types[0]}', file=sys.stderr)
                return types[0]
            waited = time.monotonic() - start
            if timeout is not None and waited >= timeout:
                raise TopicToolError(f'no publisher of {topic} within {timeout:g} s')
            if not warned and waited >= self.spin_time:
                print(f'waiting for a publisher of {topic} ...', file=sys.stderr)
                warned = True
            self.spin_for(0.1)

    def qos(self, topic: str, reliability: str, durability: str) -> QoSProfile:
        """A subscription profile compatible with the topic's publishers (see module doc)."""
        publishers = self.node.get_publishers_info_by_topic(topic)
        if reliability == 'auto':
            reliable = publishers and all(
                p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers
            )
            reliability = 'reliable' if reliable else 'best_effort'
        if durability == 'auto':
            latched = publishers and all(
                p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers
            )
            durability = 'transient_local' if latched else 'volatile'
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=10,
            reliability=ReliabilityPolicy.RELIABLE
            if reliability == 'reliable'
            else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL
            if durability == 'transient_local'
            else DurabilityPolicy.VOLATILE,
        )


def _subscribe_setup(tool: TopicTool, args: argparse.Namespace) -> tuple[str, type, QoSProfile]:
    topic = tool.resolve(args.topic)
    if args.type:
        cls = message_class(args.type)
        if args.qos_reliability == 'auto' or args.qos_durability == 'auto':
            tool.spin_for(min(tool.spin_time, 0.5))  # let publishers' QoS be discovered
    else:
        cls = message_class(tool.wait_for_type(topic, args.timeout))
    return topic, cls, tool.qos(topic, args.qos_reliability, args.qos_durability)


def cmd_list(tool: TopicTool, args: argparse.Namespace) -> int:
    """Print every topic (with its types on -t)."""
    tool.settle()
    for name, types in sorted(tool.topics().items()):
        print(f'{name} [{", ".join(types)}]' if args.show_types else name)
    return 0


def cmd_echo(tool: TopicTool, args: argparse.Namespace) -> int:
    """Print messages until --count/--once is reached, a timeout, or Ctrl-C."""
    topic, cls, qos = _subscribe_setup(tool, args)
    limit = 1 if args.once else args.count
    printed = 0
    last = time.monotonic()

    def on_message(message: object) -> None:
        nonlocal printed, last
        if limit is not None and printed >= limit:
            return
        print(format_message(message, no_arr=args.no_arr, max_items=args.max_items))
        print('---', flush=True)
        printed += 1
        last = time.monotonic()

    tool.node.create_subscription(cls, topic, on_message, qos)
    while limit is None or printed < limit:
        tool.executor.spin_once(timeout_sec=0.05)
        if args.timeout is not None and time.monotonic() - last > args.timeout:
            raise TopicToolError(f'no message on {topic} for {args.timeout:g} s')
    return 0


def cmd_hz(tool: TopicTool, args: argparse.Namespace) -> int:
    """Print the receive rate once a second (wall clock, see cli/rate.py)."""
    topic, cls, qos = _subscribe_setup(tool, args)
    window = RateWindow(args.window)
    tool.node.create_subscription(
        cls, topic, lambda _data: window.add(time.monotonic()), qos, raw=True
    )
    reports = 0
    last_message = time.monotonic()
    seen = 0
    while args.count is None or reports < args.count:
        tool.spin_for(1.0)
        if window.received == seen:
            print('no new messages', flush=True)
            if args.timeout is not None and time.monotonic() - last_message > args.timeout:
                raise TopicToolError(f'no message on {topic} for {args.timeout:g} s')
            continue
        seen = window.received
        last_message = time.monotonic()
        report = window.report()
        if report is not None:
            print(report.text(), flush=True)
            reports += 1
    return 0


def cmd_info(tool: TopicTool, args: argparse.Namespace) -> int:
    """Type and endpoint counts of one topic (-v: each endpoint with its QoS)."""
    topic = tool.resolve(args.topic)
    deadline = time.monotonic() + tool.spin_time
    while not tool.topics().get(topic) and time.monotonic() < deadline:
        tool.spin_for(0.1)
    types = tool.topics().get(topic)
    if not types:
        raise TopicToolError(f'unknown topic {topic} (after {tool.spin_time:g} s of discovery)')
    tool.spin_for(SETTLE_TIME)  # the other endpoints of a just-found topic
    publishers = tool.node.get_publishers_info_by_topic(topic)
    subscriptions = tool.node.get_subscriptions_info_by_topic(topic)
    print(f'Type: {", ".join(types)}')
    print(f'Publisher count: {len(publishers)}')
    if args.verbose:
        _print_endpoints(publishers)
    print(f'Subscription count: {len(subscriptions)}')
    if args.verbose:
        _print_endpoints(subscriptions)
    return 0


def _print_endpoints(endpoints: list) -> None:
    for info in endpoints:
        qos = info.qos_profile
        name = f'{info.node_namespace.rstrip("/")}/{info.node_name}'
        print(
            f'  {name}: {info.topic_type}, {qos.reliability.name.lower()}, '
            f'{qos.durability.name.lower()}'
        )


COMMANDS = {'list': cmd_list, 'echo': cmd_echo, 'hz': cmd_hz, 'info': cmd_info}


def run_topic_command(args: argparse.Namespace) -> int:
    """Run one `delfly topic` verb; errors are one line on stderr and status 1."""
    tool = TopicTool(args.spin_time)
    try:
        return COMMANDS[args.verb](tool, args)
    except TopicToolError as exc:
        print(f'delfly topic {args.verb}: {exc}', file=sys.stderr)
        return EXIT_FAILED
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except BrokenPipeError:  # `delfly topic echo ... | head`: the reader has gone
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        tool.close()
