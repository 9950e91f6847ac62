"""A topic's messages handed straight to the subscribers in the same process, beside DDS.

rclpy has no intra-process communication: two nodes of one process (a composed vehicle,
`delfly launch --compose`) exchange a message through DDS as two processes do: the
publisher serializes it, the middleware delivers it to the local reader, the executor wakes
up, takes and deserializes it (bench/bench_in_process.py measures that round trip). On the
hot path (image -> histogram -> estimate -> command) `HandOffPublisher.publish` also calls,
in the publisher's own callback, the callback of every same-process subscriber of the same
resolved topic (`hand_off_subscription`), with the message object itself.

The topic contract is unchanged: every message is still published on DDS, so other processes
(a probe, the recorder, the live view) see the same topic, and a subscriber still hears other
processes' publishers over DDS. The DDS copy of a message that was already handed over is
recognised by its header (stamp and frame_id, registered before it is published) and
dropped without a callback, so a subscriber sees each message once.

Only where it is safe, else DDS as before:
- the hand-off is enabled for the process (`enable()`: the composed container does, after
  choosing an executor that runs every node's default callback group on one thread, so the
  direct call keeps each node's callbacks one after the other);
- the subscriber's callback is in its node's default callback group;
- the message has a header (the dropped duplicate is recognised by it).

A subscriber's exception in a handed-over message is counted for the subscriber's node
(executor.callback_faults), as the executor does, never charged to the publisher.
Subscribers must not modify the message: every subscriber and the DDS publish share it.
"""

from __future__ import annotations

import collections
import functools
import threading
from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription

from .executor import callback_faults, describe

_REMEMBERED = 256  # handed-over message keys kept per topic until their DDS copy arrives

_lock = threading.Lock()
_enabled = False
_subscribers: dict[str, list[_LocalSubscriber]] = {}


def enable(on: bool = True) -> None:
    """Hand messages over in this process from now on (the composed container)."""
    global _enabled
    _enabled = on


def enabled() -> bool:
    """Whether hand-offs are on in this process."""
    return _enabled


def _key(msg: Any) -> tuple[int, int, str] | None:
    header = getattr(msg, 'header', None)
    if header is None:
        return None
    return (header.stamp.sec, header.stamp.nanosec, header.frame_id)


class _LocalSubscriber:
    """One same-process subscriber: its node, its callback, the keys of what it was handed."""

    def __init__(self, node: Node, callback: Callable[[Any], None]) -> None:
        self.node = node
        self.callback = callback
        self.subscription: Subscription | None = None
        self.handed: collections.OrderedDict[tuple[int, int, str], None] = (
            collections.OrderedDict()
        )
        self.handed_over = 0
        self.duplicates_dropped = 0
        self._lock = threading.Lock()

    def expect(self, key: tuple[int, int, str]) -> None:
        with self._lock:
            self.handed[key] = None
            while len(self.handed) > _REMEMBERED:
                self.handed.popitem(last=False)

    def deliver(self, msg: Any) -> None:
        self.handed_over += 1
        try:
            self.callback(msg)
        except Exception as error:  # the subscriber's fault, counted for its node
            where = describe(self.subscription) if self.subscription else 'hand-off'
            callback_faults(self.node).record(error, f'{where} (handed over)')

    def dds_callback(self) -> Callable[[Any], None]:
        """The DDS subscription's callback (named as the node's own, for the executor's
        logs): a copy of a handed-over message is dropped, others go to the callback."""

        def from_dds(msg: Any) -> None:
            self.from_dds(msg)

        return functools.update_wrapper(from_dds, self.callback)

    def from_dds(self, msg: Any) -> None:
        """A message from DDS: dropped when it is the copy of a handed-over one."""
        key = _key(msg)
        if key is not None:
            with self._lock:
                if key in self.handed:
                    del self.handed[key]
                    self.duplicates_dropped += 1
                    return
        self.callback(msg)


class HandOffPublisher:
    """A publisher whose messages also go straight to same-process subscribers."""

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: QoSProfile) -> None:
        self.publisher = node.create_publisher(msg_type, topic, qos)
        self.topic_name = self.publisher.topic_name

    def publish(self, msg: Any) -> None:
        """Publish on DDS, and hand the message to every local subscriber of the topic."""
        local = _subscribers.get(self.topic_name) if _enabled else None
        key = _key(msg) if local else None
        if local and key is not None:
            for subscriber in local:
                subscriber.expect(key)  # before DDS can deliver its copy
        self.publisher.publish(msg)
        if local and key is not None:
            for subscriber in local:
                subscriber.deliver(msg)


def hand_off_publisher(node: Node, msg_type: Any, topic: str, qos: QoSProfile) -> HandOffPublisher:
    """`node.create_publisher`, with same-process subscribers served directly (module doc)."""
    return HandOffPublisher(node, msg_type, topic, qos)


def hand_off_subscription(
    node: Node, msg_type: Any, topic: str, callback: Callable[[Any], None], qos: QoSProfile
) -> Subscription:
    """`node.create_subscription` in the node's default callback group, which same-process
    HandOffPublishers of the topic call directly once hand-offs are enabled (module doc)."""
    if not _enabled:
        return node.create_subscription(msg_type, topic, callback, qos)
    local = _LocalSubscriber(node, callback)
    subscription = node.create_subscription(msg_type, topic, local.dds_callback(), qos)
    local.subscription = subscription
    with _lock:
        _subscribers.setdefault(subscription.topic_name, []).append(local)
    return subscription


def statistics() -> dict[str, dict[str, int]]:
    """Per resolved topic: messages handed over and DDS duplicates dropped (for tests and
    the benchmark)."""
    with _lock:
        return {
            topic: {
                'handed_over': sum(s.handed_over for s in subscribers),
                'duplicates_dropped': sum(s.duplicates_dropped for s in subscribers),
            }
            for topic, subscribers in _subscribers.items()
        }


def forget(node: Node) -> None:
    """Stop handing messages to a node's subscriptions (before it is destroyed)."""
    with _lock:
        for topic, subscribers in list(_subscribers.items()):
            kept = [s for s in subscribers if s.node is not node]
            if kept:
                _subscribers[topic] = kept
            else:
                del _subscribers[topic]
