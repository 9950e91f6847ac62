"""Record selected topics to a rosbag2 MCAP directory (raw CDR, custom types included).

Subscriptions are made with raw=True as soon as a wanted topic shows up in the graph (its
type found by discovery); every message is stored with the node clock's receive time.
Chunks are flushed as they complete, so a SIGKILLed recording stays readable.
"""

from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from delfly_sim_bridge.bag import BagWriteError, BagWriter, make_typestore
from delfly_sim_bridge.process import run_node
from delfly_sim_bridge.qos import SENSOR_QOS, qos_for_topic
from delfly_sim_bridge.replay_node import MessageTypeError, message_class


class RecordNode(Node):
    """Writes the configured topics until shut down."""

    def __init__(self, **kwargs) -> None:
        super().__init__('delfly_record', **kwargs)

        def param(name, default, text):
            return self.declare_parameter(  # read at start only
                name, default, ParameterDescriptor(description=text, read_only=True)
            ).value

        output = param('output', '', 'new bag directory (must not exist)')
        topics = param('topics', [''], 'topics to record (relative names resolve in namespace)')
        compression = param('compression', 'zstd', 'chunk compression: zstd, lz4 or none')
        wanted = [t for t in topics if t]
        if not output or not wanted:
            raise BagWriteError('parameters output and topics are required')
        self.wanted = {self.resolve_topic_name(t) for t in wanted}
        self.writer = BagWriter(output, make_typestore(), compression=compression)
        self.subscriptions_by_topic = {}
        self.received = 0
        self.rejected = 0
        self.create_timer(0.5, self._discover)
        self._discover()
        self.get_logger().info(f'recording {sorted(self.wanted)} to {output}')

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic not in self.wanted or topic in self.subscriptions_by_topic or not types:
                continue
            typename = types[0]
            try:
                cls = message_class(typename)
                self.writer.add_topic(topic, typename)
            except (MessageTypeError, BagWriteError) as exc:
                self.get_logger().warning(f'{topic}: cannot record: {exc}')
                self.subscriptions_by_topic[topic] = None
                continue
            qos = SENSOR_QOS if qos_for_topic(topic) is SENSOR_QOS else qos_for_topic(topic)
            self.subscriptions_by_topic[topic] = self.create_subscription(
                cls, topic, lambda data, t=topic: self._on_message(t, data), qos, raw=True
            )

    def _on_message(self, topic: str, data: bytes) -> None:
        try:
            self.writer.write(topic, self.get_clock().now().nanoseconds, data)
            self.received += 1
        except BagWriteError as exc:
            self.rejected += 1
            self.get_logger().warning(f'{topic}: {exc}', throttle_duration_sec=5.0)

    def close(self) -> None:
        """Write the summary and final metadata.yaml."""
        self.writer.close()


def main(args: list[str] | None = None) -> int:
    """Record until SIGINT/SIGTERM; the bag is closed (summary, metadata) before exit."""
    return run_node(RecordNode, args, before_exit=RecordNode.close, start_errors=(BagWriteError,))
