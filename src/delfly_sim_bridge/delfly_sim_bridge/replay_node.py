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
import sys
import time
from typing import Any

from delfly_ssl_learner.runtime.diagnostics import OK, WARN, DiagnosticsReporter
from delfly_ssl_learner.runtime.entry import run_node
from delfly_ssl_learner.runtime.params import ParameterTable, ParamSpec
from delfly_ssl_learner.runtime.qos import CLOCK, qos_for_topic
from rclpy.node import Node
from rclpy.publisher import Publisher
from rosgraph_msgs.msg import Clock

from delfly_sim_bridge.bag import (
    BagReader,
    ReplayConfigError,
    parse_remaps,
    playback_events,
)
from delfly_sim_bridge.errors import SimBridgeError

# Every parameter is read at start only.
PARAMS = (
    ParamSpec('bag', '', 'rosbag2 MCAP directory or .mcap file', None, True),
    ParamSpec('rate', 1.0, 'playback speed factor (> 0)', None, True),
    ParamSpec('loop', False, 'start over at the end (clock jumps back)', None, True),
    ParamSpec('start_offset', 0.0, 'seconds of the bag to skip', None, True),
    ParamSpec('delay', 0.0, 'wall seconds to wait before playing (subscribers match)', None, True),
    ParamSpec('topics', [''], 'recorded topics to play; empty: all', None, True),
    ParamSpec('remap', [''], "'from:=to' topic remappings", None, True),
    ParamSpec('publish_clock', True, 'publish /clock from bag time', None, True),
)

TICK_S = 0.002


class MessageTypeError(SimBridgeError, LookupError):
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
        p = self.params = ParameterTable(self, PARAMS)
        path, rate, loop, offset = p['bag'], p['rate'], p['loop'], p['start_offset']
        delay, topics, remaps = p['delay'], p['topics'], p['remap']
        self.publish_clock = p['publish_clock']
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
        except SimBridgeError as exc:
            raise ReplayConfigError(f'cannot replay {path!r}: {exc}') from exc
        for warning in self.reader.warnings:
            self.get_logger().warning(warning)
        self.publishers_by_topic: dict[str, Publisher | None] = {}
        self.skipped_types: set[str] = set()
        self.pub_clock = self.create_publisher(Clock, '/clock', CLOCK)
        self.published = 0
        self.pending = next(self.events, None)
        self.start = time.monotonic() + max(0.0, delay)
        self.timer = self.create_timer(TICK_S, self._tick)
        self.diagnostics = DiagnosticsReporter(self, self._diagnostics, 1.0, label='replay')
        self.get_logger().info(f'replaying {path} ({sum(self.reader.counts.values())} messages)')

    def finished(self) -> bool:
        """Whether every message is published (never with loop)."""
        return self.pending is None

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

    def _diagnostics(self) -> tuple[int, str, dict[str, Any]]:
        reader = self.reader
        lost = reader.lost_messages
        values = {
            'published': self.published,
            'finished': self.pending is None,
            'skipped_chunks': reader.skipped_chunks,
            'lost_messages': 'unknown' if lost is None else lost,
            'damaged_ranges': len(reader.damage),
        }
        if reader.damage:
            return WARN, f'bag damaged: {reader.skipped_chunks} chunk(s) skipped', values
        return OK, 'bag intact', values


def main(args: list[str] | None = None) -> None:
    """Replay until the bag ends (never with loop) or SIGINT/SIGTERM."""
    errors = (ReplayConfigError,)
    sys.exit(run_node(ReplayNode, args, done=ReplayNode.finished, start_errors=errors))
