"""`delfly topic echo|hz|bw|pub`: the topic verbs that are in the graph themselves, each with
a node of its own (rclpy; ros2cli is not installable).

The type comes from the command line (`echo TOPIC TYPE`, or --type), else from the graph:
the daemon's, which knows it at once (and the publishers' QoS), or this node's discovery
(--no-daemon, or while no publisher is known yet). Types are imported with importlib. The
subscription QoS adapts to the publishers by default: reliable only when every publisher is
reliable, transient local only when every publisher offers it (so a latched learner/status
arrives), best effort + volatile otherwise, which matches every publisher.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from delfly_bringup.cli.daemon_client import DaemonError
from delfly_bringup.cli.graph_source import DaemonSource, absolute
from delfly_bringup.cli.message_fields import (
    MessageFieldError,
    check_field_path,
    parse_values,
    set_message_fields,
)
from delfly_bringup.cli.message_text import format_message, message_csv
from delfly_bringup.cli.rate import BandwidthWindow, RateWindow
from delfly_bringup.cli.ros_tool import RosTool, interface_class, run_tool
from delfly_bringup.cli.topic import TopicToolError


def message_class(type_name: str) -> type:
    """`pkg/msg/Type` (or `pkg/Type`) to its Python class."""
    return interface_class(type_name, 'msg')


class TopicTool(RosTool):
    """The shared CLI node, with what the topic verbs need on top."""

    def resolve(self, topic: str) -> str:
        """Absolute topic name (relative names resolve against /)."""
        return self.node.resolve_topic_name(topic)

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

    def publishers(self, topic: str) -> list[dict[str, str]]:
        """The reliability and durability of the topic's publishers, as this node sees them."""
        return [
            {
                'reliability': p.qos_profile.reliability.name,
                'durability': p.qos_profile.durability.name,
            }
            for p in self.node.get_publishers_info_by_topic(topic)
        ]


def choose_qos(publishers: list[dict[str, Any]], reliability: str, durability: str) -> QoSProfile:
    """A subscription profile compatible with the topic's publishers (see the module doc)."""
    if reliability == 'auto':
        reliable = publishers and all(p['reliability'] == 'RELIABLE' for p in publishers)
        reliability = 'reliable' if reliable else 'best_effort'
    if durability == 'auto':
        latched = publishers and all(p['durability'] == 'TRANSIENT_LOCAL' for p in publishers)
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


def _from_daemon(topic: str, args: argparse.Namespace) -> tuple[list[str], list[dict[str, Any]]]:
    """(types, publishers) of a topic from the daemon, at once when it knows a publisher;
    ([], []) without a daemon (--no-daemon, or none can be had) or a publisher."""
    if getattr(args, 'no_daemon', False):
        return [], []
    try:
        view = DaemonSource(args.spin_time).view(
            topic=topic,
            done=lambda v: bool(v.topic_info and v.topic_info['publishers']),
            quick=True,
        )
    except DaemonError:
        return [], []
    publishers = view.topic_info['publishers'] if view.topic_info else []
    return (view.topics.get(topic, []), publishers) if publishers else ([], [])


def _subscribe_setup(tool: TopicTool, args: argparse.Namespace) -> tuple[str, type, QoSProfile]:
    topic = absolute(args.topic)
    given = getattr(args, 'message_type', None) or getattr(args, 'type', None)
    types, publishers = _from_daemon(topic, args)
    if given:
        cls = message_class(given)
    elif types:
        if len(types) > 1:
            print(f'{topic} has several types {types}: using {types[0]}', file=sys.stderr)
        cls = message_class(types[0])
    else:
        cls = message_class(tool.wait_for_type(topic, args.timeout))
    if not publishers and (args.qos_reliability == 'auto' or args.qos_durability == 'auto'):
        if given:
            tool.spin_for(min(tool.spin_time, 0.5))  # let publishers' QoS be discovered
        publishers = tool.publishers(topic)
    return topic, cls, choose_qos(publishers, args.qos_reliability, args.qos_durability)


def cmd_echo(tool: TopicTool, args: argparse.Namespace) -> int:
    """Print messages (or one field of them, or CSV lines) until --count/--once is reached,
    a timeout, or Ctrl-C."""
    field = [part for part in (args.field or '').split('.') if part]
    if args.field is not None and not field:
        raise TopicToolError(f"Invalid field value '{args.field}'")
    topic, cls, qos = _subscribe_setup(tool, args)
    if field:
        try:
            check_field_path(cls, field)
        except MessageFieldError as exc:
            raise TopicToolError(f"Invalid field '{args.field}': {exc}") from exc
    limit = 1 if args.once else args.count
    items = None if args.full_length else args.max_items  # None: every item
    printed = 0
    last = time.monotonic()

    def on_message(message: object) -> None:
        nonlocal printed, last
        if limit is not None and printed >= limit:
            return
        value: Any = message
        for part in field:
            value = getattr(value, part)
        if not hasattr(type(value), 'get_fields_and_field_types'):  # a field that is no message
            print(value, end='\n---\n', flush=True)
        elif args.csv:
            print(message_csv(value, truncate_length=items, no_arr=args.no_arr), flush=True)
        else:
            shown = 1 << 62 if items is None else items
            print(format_message(value, no_arr=args.no_arr, max_items=shown))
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


def cmd_bw(tool: TopicTool, args: argparse.Namespace) -> int:
    """Print the received bandwidth once a second, as ros2 topic bw (wall clock)."""
    topic, cls, qos = _subscribe_setup(tool, args)
    window = BandwidthWindow(args.window)

    def on_data(data: Any) -> None:  # raw=True: the serialized bytes
        window.add(time.monotonic(), len(data))

    tool.node.create_subscription(cls, topic, on_data, qos, raw=True)
    print(f'Subscribed to [{topic}]', flush=True)
    reports = 0
    last_message = time.monotonic()
    seen = 0
    while args.count is None or reports < args.count:
        tool.spin_for(1.0)
        if window.received != seen:
            seen = window.received
            last_message = time.monotonic()
        elif args.timeout is not None and time.monotonic() - last_message > args.timeout:
            raise TopicToolError(f'no message on {topic} for {args.timeout:g} s')
        text = window.report(time.monotonic())
        if text is not None:
            print(text, flush=True)
            reports += 1
    return 0


def _pub_qos(args: argparse.Namespace) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=args.qos_depth,
        reliability=ReliabilityPolicy.BEST_EFFORT
        if args.qos_reliability == 'best_effort'
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL
        if args.qos_durability == 'transient_local'
        else DurabilityPolicy.VOLATILE,
    )


def cmd_pub(tool: TopicTool, args: argparse.Namespace) -> int:
    """Publish a message made from YAML, like ros2 topic pub (1 Hz by default)."""
    cls = message_class(args.message_type)
    try:
        message = set_message_fields(cls(), parse_values(args.values))
    except MessageFieldError as exc:
        raise TopicToolError(f'{args.message_type}: {exc}') from exc
    topic = absolute(args.topic)
    publisher = tool.node.create_publisher(cls, topic, _pub_qos(args))
    times = 1 if args.once else args.times
    wait = args.wait_matching_subscriptions
    if wait is None:
        wait = 1 if times else 0
    if wait and publisher.get_subscription_count() < wait:
        print(f'Waiting for at least {wait} matching subscription(s)...', flush=True)
        matched = tool.spin_until(
            lambda: publisher.get_subscription_count() >= wait, args.max_wait_time_secs
        )
        if not matched:
            print(
                f'Timed out waiting for {wait} matching subscription(s) on {topic}',
                file=sys.stderr,
            )
    print('publisher: beginning loop', flush=True)
    period = 1.0 / args.rate
    count = 0
    next_at = time.monotonic()
    while times is None or count < times:
        publisher.publish(message)
        count += 1
        if args.print_nth and count % args.print_nth == 0:
            print(f'publishing #{count}: {message!r}\n', flush=True)
        if times is not None and count >= times:
            break
        next_at += period
        tool.spin_for(max(0.0, next_at - time.monotonic()))
    tool.spin_for(args.keep_alive)  # let reliable subscribers take the last message
    return 0


COMMANDS = {'echo': cmd_echo, 'hz': cmd_hz, 'bw': cmd_bw, 'pub': cmd_pub}


def run_stream_command(args: argparse.Namespace) -> int:
    """Run echo, hz, bw or pub; errors are one line on stderr and status 1."""
    return run_tool(
        f'topic {args.verb}',
        args.spin_time,
        lambda tool: COMMANDS[args.verb](tool, args),
        tool_class=TopicTool,
    )
