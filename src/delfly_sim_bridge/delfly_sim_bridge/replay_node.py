"""Replay a rosbag2 MCAP directory or bare .mcap: original timing x rate, /clock, loop.

Publishes the recorded CDR bytes unchanged (types resolved by name with importlib), on
relative topic names (so a namespace applies), after `remap` ('from:=to' strings). A
damaged bag plays every intact chunk: each damaged range is one warning at start, and
`diagnostics` (1 Hz) count the chunks skipped and the messages lost. With `loop`, /clock
jumps back to the first stamp at each pass, which use_sim_time nodes see as time going
backwards.
"""

from __future__ import annotations

import importlib
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.publisher import Publisher
from rosgraph_msgs.msg import Clock

from delfly_sim_bridge.bag import (
    BagReader,
    BagReadError,
    ReplayConfigError,
    parse_remaps,
    playback_events,
)
from delfly_sim_bridge.process import run_node
from delfly_sim_bridge.qos import CLOCK_QOS, RELIABLE_QOS, qos_for_topic

TICK_S = 0.002


class MessageTypeError(LookupError):
    """A recorded type has no importable Python message class."""


def message_class(typename: str) -> type:
    """'sensor_msgs/msg/Image' -> sensor_msgs.msg.Image."""
    package, _, name = typename.rpartition('/')
    module_name = package.replace('/', '.')
    try:
        cls: type = getattr(importlib.import_module(module_name), name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise MessageTypeError(f'no Python message class for {typename!r}') from exc
    return cls


class ReplayNode(Node):
    """Plays one bag once or in a loop."""

    def __init__(self, **kwargs: Any) -> None:  # forwarded to rclpy's Node
        super().__init__('delfly_replay', **kwargs)

        def param(name: str, default: Any, text: str) -> Any:
            return self.declare_parameter(  # read at start only
                name, default, ParameterDescriptor(description=text, read_only=True)
            ).value

        path = param('bag', '', 'rosbag2 MCAP directory or .mcap file')
        rate = param('rate', 1.0, 'playback speed factor (> 0)')
        loop = param('loop', False, 'start over at the end (clock jumps back)')
        offset = param('start_offset', 0.0, 'seconds of the bag to skip')
        delay = param('delay', 0.0, 'wall seconds to wait before playing (subscribers match)')
        topics = param('topics', [''], 'recorded topics to play; empty: all')
        remaps = param('remap', [''], "'from:=to' topic remappings")
        self.publish_clock = param('publish_clock', True, 'publish /clock from bag time')
        try:
            self.reader = BagReader(path)
            self.events = playback_events(
                self.reader,
                rate=rate,
                loop=loop,
                start_offset_s=offset,
                topics=[t for t in topics if t],
                remaps=parse_remaps([r for r in remaps if r]),
            )
        except (BagReadError, ReplayConfigError) as exc:
            raise ReplayConfigError(f'cannot replay {path!r}: {exc}') from exc
        for warning in self.reader.warnings:
            self.get_logger().warning(warning)
        self.publishers_by_topic: dict[str, Publisher | None] = {}
        self.skipped_types: set[str] = set()
        self.pub_clock = self.create_publisher(Clock, '/clock', CLOCK_QOS)
        self.published = 0
        self.pending = next(self.events, None)
        self.start = time.monotonic() + max(0.0, delay)
        self.timer = self.create_timer(TICK_S, self._tick)
        self.pub_diag = self.create_publisher(DiagnosticArray, 'diagnostics', RELIABLE_QOS)
        self.diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(f'replaying {path} ({sum(self.reader.counts.values())} messages)')

    def _publisher(self, topic: str, typename: str) -> Publisher | None:
        if topic not in self.publishers_by_topic:
            try:
                cls = message_class(typename)
            except MessageTypeError as exc:
                self.publishers_by_topic[topic] = None
                self.skipped_types.add(typename)
                self.get_logger().warning(f'{topic}: {exc}; not played')
            else:
                self.publishers_by_topic[topic] = self.create_publisher(
                    cls, topic, qos_for_topic(topic)
                )
        return self.publishers_by_topic[topic]

    def _tick(self) -> None:
        now = time.monotonic() - self.start
        while self.pending is not None and self.pending.due_s <= now:
            event = self.pending
            if self.publish_clock:
                sec, nsec = divmod(event.clock_ns, 10**9)
                clock = Clock()
                clock.clock.sec, clock.clock.nanosec = sec, nsec
                self.pub_clock.publish(clock)
            publisher = self._publisher(event.topic, event.typename)
            if publisher is not None:
                publisher.publish(event.data)
                self.published += 1
            self.pending = next(self.events, None)
        if self.pending is None:
            self.timer.cancel()
            self.get_logger().info(f'replay finished: {self.published} messages published')

    def _publish_diagnostics(self) -> None:
        reader = self.reader
        lost = reader.lost_messages
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if reader.damage else DiagnosticStatus.OK,
            name=f'{self.get_name()}: replay',
            message=(
                f'bag damaged: {reader.skipped_chunks} chunk(s) skipped'
                if reader.damage
                else 'bag intact'
            ),
        )
        status.values = [
            KeyValue(key='published', value=str(self.published)),
            KeyValue(key='finished', value=str(self.pending is None).lower()),
            KeyValue(key='skipped_chunks', value=str(reader.skipped_chunks)),
            KeyValue(key='lost_messages', value='unknown' if lost is None else str(lost)),
            KeyValue(key='damaged_ranges', value=str(len(reader.damage))),
        ]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(msg)


def main(args: list[str] | None = None) -> int:
    """Replay until the bag ends (never with loop) or SIGINT/SIGTERM."""
    return run_node(
        ReplayNode, args, done=lambda node: node.pending is None, start_errors=(ReplayConfigError,)
    )
