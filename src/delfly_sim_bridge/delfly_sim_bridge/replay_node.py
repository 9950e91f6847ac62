"""Replay a rosbag2 bag (MCAP or sqlite3, file- or message-compressed) or a bare .mcap or
.db3 file: original timing x rate, /clock, loop.

Publishes the recorded CDR bytes unchanged (types resolved by name with importlib), on
relative topic names (so a namespace applies), after `remap` ('from:=to' strings); a
topic of another serialization format than CDR is not played (one warning). A damaged bag
plays every intact chunk: each damaged range is one warning at start, and
`diagnostics` (1 Hz) count the chunks skipped and the messages lost. With `loop`, /clock
jumps back to the first stamp at each pass, which use_sim_time nodes see as time going
backwards.
"""

from __future__ import annotations

import importlib
import sys
import time
from typing import Any

from delfly_runtime.diagnostics import OK, WARN, DiagnosticsReporter
from delfly_runtime.entry import run_node
from delfly_runtime.params import ParameterTable, ParamSpec
from delfly_runtime.qos import CLOCK, qos_for_topic
from rclpy.node import Node
from rclpy.publisher import Publisher
from rosgraph_msgs.msg import Clock

from delfly_sim_bridge.bag import (
    BagReader,
    ReplayConfigError,
    parse_remaps,
    playback_events,
    select_topics,
    unplayable,
)
from delfly_sim_bridge.bag.replay import normalise_topic
from delfly_sim_bridge.errors import SimBridgeError

# Every parameter is read at start only.
PARAMS = (
    ParamSpec('bag', '', 'rosbag2 bag directory, or a .mcap or .db3 file', None, True),
    ParamSpec('rate', 1.0, 'playback speed factor (> 0)', None, True),
    ParamSpec('loop', False, 'start over at the end (clock jumps back)', None, True),
    ParamSpec('start_offset', 0.0, 'seconds of the bag to skip', None, True),
    ParamSpec('delay', 0.0, 'wall seconds to wait before playing (subscribers match)', None, True),
    ParamSpec('topics', [''], 'recorded topics to play; empty or [all]: all', None, True),
    ParamSpec(
        'required_topics',
        [''],
        'topics the bag must have (a learning graph: its camera and range sensor); a bag '
        'without one is refused at start; empty: none',
        None,
        True,
    ),
    ParamSpec(
        'derived_topics',
        [''],
        "topics the replaying graph's own nodes publish (histograms, near collisions, "
        'estimates, ...): played from the bag too, they would count twice, so each one '
        'played is a WARN; empty: none',
        None,
        True,
    ),
    ParamSpec(
        'wait_for_subscribers',
        [''],
        'play only once each of these topics has a subscriber (a graph that learns from the '
        "replay: its nodes are up, so the flight's first near collisions are not lost), at "
        'most wait_timeout s; empty: play at once (after delay)',
        None,
        True,
    ),
    ParamSpec(
        'wait_timeout',
        30.0,
        'wall s to wait for wait_for_subscribers; then play anyway, with a WARN naming the '
        'topics nobody subscribes to',
        None,
        True,
    ),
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
        remapped: dict[str, str] = {}
        try:
            self.reader = BagReader(path)
            self.selection = select_topics(
                self.reader.counts, topics, p['required_topics'], p['derived_topics']
            )
            if self.selection.missing:
                recorded = ', '.join(sorted(self.reader.counts)) or 'none'
                raise ReplayConfigError(
                    f'it has no {", ".join(self.selection.missing)} to play (required_topics; '
                    f'its topics: {recorded})'
                )
            self.events = playback_events(
                self.reader,
                rate=rate,
                loop=loop,
                start_offset_s=offset,
                topics=self.selection.wanted(),
                remaps=(remapped := parse_remaps([r for r in remaps if r])),
            )
        except SimBridgeError as exc:
            raise ReplayConfigError(f'cannot replay {path!r}: {exc}') from exc
        for warning in self.reader.warnings:
            self.get_logger().warning(warning)
        for topic, fmt in unplayable(self.reader).items():
            self.get_logger().warning(
                f'{topic}: serialization format {fmt!r} is not CDR; not played'
            )
        self._say_topics()
        self.publishers_by_topic: dict[str, Publisher | None] = {}
        self.skipped_types: set[str] = set()
        # Every played topic's publisher now, not at its first message: a publisher made just
        # before it publishes has matched nobody yet, and its first message is lost.
        wanted = self.selection.wanted()
        played = None if wanted is None else {normalise_topic(t) for t in wanted}
        skipped = unplayable(self.reader)
        for topic, typename in sorted(self.reader.topics.items()):
            name = normalise_topic(topic)
            if topic not in skipped and (played is None or name in played):
                self._publisher(remapped.get(name, name), typename)
        self.pub_clock = self.create_publisher(Clock, '/clock', CLOCK)
        self.published = 0
        self.pending = next(self.events, None)
        self.delay = max(0.0, delay)
        self.awaited = [t for t in p['wait_for_subscribers'] if t]
        self.wait_until = time.monotonic() + max(0.0, p['wait_timeout'])
        self.start = time.monotonic() + self.delay
        self.timer = self.create_timer(TICK_S, self._tick)
        self.diagnostics = DiagnosticsReporter(self, self._diagnostics, 1.0, label='replay')
        self.get_logger().info(f'replaying {path} ({sum(self.reader.counts.values())} messages)')

    def _say_topics(self) -> None:
        """One line of what is played and what is left out; a WARN for derived topics played."""
        selection, log = self.selection, self.get_logger()
        if selection.left_out:
            left = ', '.join(f'{name} ({n})' for name, n in sorted(selection.left_out.items()))
            log.info(
                f'playing {", ".join(sorted(selection.played))}; left out: {left} '
                '(topics:=[all] plays every topic)'
            )
        if selection.derived_played:
            log.warning(
                f"the bag's {', '.join(selection.derived_played)} are played too, and this "
                "graph's nodes publish them as well: every near collision would be learned "
                'twice; play only the inputs (topics)'
            )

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

    def _waiting(self) -> bool:
        """Whether the replay still waits for its subscribers (`wait_for_subscribers`)."""
        if not self.awaited:
            return False
        alone = [t for t in self.awaited if self._subscribers(t) == 0]
        if alone and time.monotonic() < self.wait_until:
            return True
        if alone:
            self.get_logger().warning(
                f'nobody subscribes to {", ".join(alone)} after the wait_timeout: playing anyway'
            )
        else:
            self.get_logger().info(f'subscribed: {", ".join(self.awaited)}; playing')
        self.awaited = []
        self.start = time.monotonic() + self.delay
        return False

    def _subscribers(self, topic: str) -> int:
        """Subscribers matched to this replay's publisher of `topic` (played topics), else
        those the graph knows of."""
        publisher = self.publishers_by_topic.get(normalise_topic(topic))
        if publisher is not None:
            return int(publisher.get_subscription_count())
        return int(self.count_subscribers(topic))

    def _tick(self) -> None:
        if self._waiting():
            return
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
