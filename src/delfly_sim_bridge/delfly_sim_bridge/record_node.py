"""Record topics to a rosbag2 MCAP directory (raw CDR, custom types included).

Which topics: the `topics` list, every topic (`all_topics`, like ros2 bag record -a; hidden
topics are left out), or those whose name matches `regex`;
`exclude_regex` then takes some away. Subscriptions are made with raw=True as soon as a
wanted topic shows up in the graph (its type found by discovery); every message is stored
with the node clock's receive time. Chunks are flushed as they complete, so a SIGKILLed
recording stays readable. `max_bag_size` (bytes) / `max_bag_duration` (s) split the bag
into numbered files as rosbag2 does. When the disk refuses a write (full, over quota) the
recording stops at once: the bag is closed readable (or removed when nothing reached it),
one ERROR line says so, and the process exits with EXIT_WRITE_FAILED.
"""

from __future__ import annotations

import re
import sys
from functools import partial
from typing import Any

from delfly_runtime.entry import run_node
from delfly_runtime.params import ParameterTable, ParamSpec, non_negative
from delfly_runtime.qos import qos_for_topic
from rclpy.node import Node
from rclpy.subscription import Subscription

from delfly_sim_bridge.bag import BagWriteError, BagWriter, make_typestore
from delfly_sim_bridge.bag.writer import BagDiskError
from delfly_sim_bridge.errors import SimBridgeError
from delfly_sim_bridge.replay_node import message_class

# sysexits' EX_IOERR: the disk refused a write and the recording stopped (the bag is closed).
EXIT_WRITE_FAILED = 74

# Every parameter is read at start only.
PARAMS = (
    ParamSpec('output', '', 'new bag directory (must not exist)', None, True),
    ParamSpec(
        'topics', [''], 'topics to record (relative names resolve in namespace)', None, True
    ),
    ParamSpec('all_topics', False, 'record every topic (hidden ones excepted)', None, True),
    ParamSpec('regex', '', 'record the topics whose name matches this regex', None, True),
    ParamSpec('exclude_regex', '', 'leave out the topics whose name matches', None, True),
    ParamSpec('compression', 'zstd', 'chunk compression: zstd, lz4 or none', None, True),
    ParamSpec(
        'max_bag_size', 0, 'split after this many bytes per file (0: never)', non_negative, True
    ),
    ParamSpec('max_bag_duration', 0.0, 'split after this many s (0: never)', non_negative, True),
)


class RecordNode(Node):
    """Writes the configured topics until shut down."""

    def __init__(self, **kwargs: Any) -> None:  # forwarded to rclpy's Node
        super().__init__('delfly_record', **kwargs)

        p = ParameterTable(self, PARAMS)
        output, topics, every = p['output'], p['topics'], p['all_topics']
        regex, exclude, compression = p['regex'], p['exclude_regex'], p['compression']
        max_size, max_duration = p['max_bag_size'], p['max_bag_duration']
        wanted = [t for t in topics if t]
        try:
            self.regex = re.compile(regex) if regex else None
            self.exclude = re.compile(exclude) if exclude else None
        except re.error as exc:
            raise BagWriteError(f'invalid regex: {exc}') from exc
        if not output or not (wanted or every or self.regex):
            raise BagWriteError('parameters output and topics (or all_topics, regex) are required')
        self.every = every
        self.wanted = {self.resolve_topic_name(t) for t in wanted}
        self.subscriptions_by_topic: dict[str, Subscription | None] = {}
        self.received = 0
        self.rejected = 0
        self.failure: str | None = None  # why the disk stopped the recording
        self.writer: BagWriter | None = None
        try:
            self.writer = BagWriter(
                output,
                make_typestore(),
                compression=compression,
                max_bytes=max_size,
                max_duration_ns=int(max_duration * 1e9),
            )
        except BagDiskError as exc:  # a full disk at start: nothing to record into
            self._stop(exc)
            return
        self.create_timer(0.5, self._discover)
        self._discover()
        chosen = [str(sorted(self.wanted))] if self.wanted else []
        if every:
            chosen.append('all topics')
        if self.regex is not None:
            chosen.append(f'topics matching {regex!r}')
        self.get_logger().info(f'recording {" and ".join(chosen)} to {output}')

    def is_wanted(self, topic: str) -> bool:
        """Whether `topic` (absolute name) is to be recorded."""
        if self.exclude is not None and self.exclude.search(topic):
            return False
        if topic in self.wanted:
            return True
        hidden = any(part.startswith('_') for part in topic.split('/'))
        if self.every and not hidden:
            return True
        return self.regex is not None and bool(self.regex.search(topic)) and not hidden

    def stopped(self) -> bool:
        """Whether the disk stopped the recording (the process then ends)."""
        return self.failure is not None

    def _stop(self, exc: BagDiskError) -> None:
        """One ERROR line; nothing more is written (the writer closed what it had)."""
        if self.failure is None:
            self.failure = str(exc)
            self.get_logger().error(self.failure)

    def _discover(self) -> None:
        writer = self.writer
        if writer is None or self.failure is not None:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subscriptions_by_topic or not types or not self.is_wanted(topic):
                continue
            typename = types[0]
            try:
                cls = message_class(typename)
                writer.add_topic(topic, typename)
            except BagDiskError as exc:
                self._stop(exc)
                return
            except SimBridgeError as exc:
                self.get_logger().warning(f'{topic}: cannot record: {exc}')
                self.subscriptions_by_topic[topic] = None
                continue
            qos = qos_for_topic(topic)
            self.subscriptions_by_topic[topic] = self.create_subscription(
                cls, topic, partial(self._on_message, topic), qos, raw=True
            )

    def _on_message(self, topic: str, data: bytes) -> None:
        if self.writer is None or self.failure is not None:
            return  # stopped: the process is ending
        try:
            self.writer.write(topic, self.get_clock().now().nanoseconds, data)
            self.received += 1
        except BagDiskError as exc:
            self._stop(exc)
        except BagWriteError as exc:
            self.rejected += 1
            self.get_logger().warning(f'{topic}: {exc}', throttle_duration_sec=5.0)

    def close(self) -> None:
        """Write the summary and final metadata.yaml."""
        if self.writer is None:
            return
        try:
            self.writer.close()
        except BagDiskError as exc:
            self._stop(exc)


def main(args: list[str] | None = None) -> None:
    """Record until SIGINT/SIGTERM or a full disk; the bag is closed before exit."""
    ended: list[RecordNode] = []

    def finish(node: RecordNode) -> None:
        node.close()
        ended.append(node)

    status = run_node(
        RecordNode,
        args,
        done=RecordNode.stopped,
        before_exit=finish,
        start_errors=(BagWriteError,),
    )
    if status == 0 and any(node.stopped() for node in ended):
        status = EXIT_WRITE_FAILED
    sys.exit(status)
