"""`delfly topic list|echo|hz|info|pub`: topics with rclpy (ros2cli is not installable).

There is no ros2 daemon, so each call waits for discovery (cli/ros_tool.py). Types come
from the graph (get_topic_names_and_types) unless --type is given, and are imported with
importlib. The subscription QoS adapts to the publishers by default: reliable only when
every publisher is reliable, transient local only when every publisher offers it (so a
latched learner/status arrives), best effort + volatile otherwise, which matches every
publisher.
"""

from __future__ import annotations

import argparse
import sys
import time

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.topic_endpoint_info import TopicEndpointInfo

from delfly_bringup.cli.message_fields import (
    MessageFieldError,
    parse_values,
    set_message_fields,
)
from delfly_bringup.cli.message_text import format_message
from delfly_bringup.cli.rate import RateWindow
from delfly_bringup.cli.ros_tool import RosTool, RosToolError, interface_class, run_tool


class TopicToolError(RosToolError):
    """A topic command cannot do its job (unknown topic or type, timeout)."""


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
    """Type and endpoint counts of one topic (-v: each endpoint with its QoS).

    Uses the shared discovery wait: the topic must show up and the graph (endpoint counts
    included) stop changing, so a just-started graph is not reported half discovered."""
    topic = tool.resolve(args.topic)
    tool.settle(lambda: bool(tool.topics().get(topic)))
    types = tool.topics().get(topic)
    if not types:
        raise TopicToolError(f'unknown topic {topic} (after {tool.spin_time:g} s of discovery)')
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


def _print_endpoints(endpoints: list[TopicEndpointInfo]) -> None:
    for info in endpoints:
        qos = info.qos_profile
        name = f'{info.node_namespace.rstrip("/")}/{info.node_name}'
        print(
            f'  {name}: {info.topic_type}, {qos.reliability.name.lower()}, '
            f'{qos.durability.name.lower()}'
        )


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
    topic = tool.resolve(args.topic)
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


COMMANDS = {'list': cmd_list, 'echo': cmd_echo, 'hz': cmd_hz, 'info': cmd_info, 'pub': cmd_pub}


def run_topic_command(args: argparse.Namespace) -> int:
    """Run one `delfly topic` verb; errors are one line on stderr and status 1."""
    return run_tool(
        f'topic {args.verb}',
        args.spin_time,
        lambda tool: COMMANDS[args.verb](tool, args),
        tool_class=TopicTool,
    )
