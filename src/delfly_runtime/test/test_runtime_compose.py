"""Several nodes in one process (entry.run_nodes) and the same-process hand-off (local.py):
each node keeps its own name, parameters and faults; a handed-over message reaches its
subscriber once, directly, while other processes' messages still arrive over DDS."""

import time

import pytest

rclpy = pytest.importorskip('rclpy')
from delfly_runtime.entry import NodeEntry, run_nodes  # noqa: E402
from delfly_runtime.errors import ConfigError  # noqa: E402
from delfly_runtime.executor import IsolatingExecutor, StartUp, callback_faults  # noqa: E402
from delfly_runtime.exit_status import EXIT_CONFIG, EXIT_STARTUP  # noqa: E402
from delfly_runtime.qos import RELIABLE  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.node import Node  # noqa: E402

from delfly_runtime import local  # noqa: E402

pytestmark = pytest.mark.node


def frame(index: int) -> DiagnosticArray:
    """A stamped message (the hand-off recognises a message's DDS copy by its header)."""
    msg = DiagnosticArray()
    msg.header.frame_id = 'cam'
    msg.header.stamp.nanosec = index
    return msg


class Source(Node):
    """Publishes a stamped message every 10 ms through a hand-off publisher."""

    def __init__(self, **kwargs) -> None:
        super().__init__('source', **kwargs)
        self.declare_parameter('gain', 1.0)
        self.sent = 0
        self.publisher = local.hand_off_publisher(self, DiagnosticArray, 'frames', RELIABLE)
        self.create_timer(0.01, self._tick)

    def _tick(self) -> None:
        self.sent += 1
        self.publisher.publish(frame(self.sent))


class Sink(Node):
    """Receives them through a hand-off subscription; raises on every 5th."""

    def __init__(self, **kwargs) -> None:
        super().__init__('sink', **kwargs)
        self.declare_parameter('gain', 1.0)
        self.stamps: list[int] = []
        self.in_publish: list[bool] = []
        local.hand_off_subscription(self, DiagnosticArray, 'frames', self._on_frame, RELIABLE)

    def _on_frame(self, msg: DiagnosticArray) -> None:
        self.stamps.append(msg.header.stamp.nanosec)
        if msg.header.stamp.nanosec % 5 == 0:
            raise ValueError('every fifth frame is refused by a bug')


def test_composed_nodes_keep_their_own_arguments_faults_and_exit():
    made: dict[str, Node] = {}
    exits: list[str] = []

    def keep(cls):
        def factory(**kwargs):
            made[cls.__name__] = cls(**kwargs)
            return made[cls.__name__]

        return factory

    def leaving(node):
        exits.append(node.get_fully_qualified_name())
        exits.append(local.statistics())

    source = NodeEntry(keep(Source), before_exit=leaving)
    sink = NodeEntry(keep(Sink), done=lambda node: len(node.stamps) >= 20, before_exit=leaving)
    status = run_nodes(
        [
            (source, ['--ros-args', '-r', '__ns:=/v1', '-p', 'gain:=2.0']),
            (sink, ['--ros-args', '-r', '__ns:=/v1', '-r', '__node:=drain', '-p', 'gain:=3.0']),
        ],
        ['test'],
    )
    assert status == 0 and not rclpy.ok() and not local.enabled()
    assert exits[0::2] == ['/v1/drain', '/v1/source']  # the last node first, own names
    handed = exits[1]['/v1/frames']['handed_over']
    assert handed >= 20 and exits[1]['/v1/frames']['duplicates_dropped'] >= handed - 2
    sink_node, source_node = made['Sink'], made['Source']
    assert (source_node.get_parameter('gain').value, sink_node.get_parameter('gain').value) == (
        2.0,
        3.0,
    )
    assert sink_node.stamps == list(range(1, len(sink_node.stamps) + 1))  # each once, in order
    faults = callback_faults(sink_node)
    assert faults.counts == {'ValueError': len([s for s in sink_node.stamps if s % 5 == 0])}
    assert callback_faults(source_node).total == 0  # never charged to the publisher


def test_a_composed_node_that_refuses_its_configuration_ends_the_process(capfd):
    def refuse(**kwargs):
        raise ConfigError('gain must be > 0')

    members = [(NodeEntry(Source), ['--ros-args']), (NodeEntry(refuse), ['--ros-args'])]
    assert run_nodes(members, ['test']) == EXIT_CONFIG
    assert not rclpy.ok()
    assert 'cannot start: gain must be > 0' in capfd.readouterr().err


class FailingStart(Node):
    """A node whose start-up work (executor.StartUp) raises, as a learner whose model
    folder cannot be read."""

    def __init__(self, **kwargs) -> None:
        super().__init__('failing', **kwargs)
        self.declare_parameter('gain', 1.0)
        self.start = StartUp(self, self._work)

    def _work(self) -> None:
        raise OSError(5, 'Input/output error')


def test_a_composed_node_whose_start_up_fails_ends_the_process_for_a_respawn(capfd):
    ended: list[str] = []
    started = time.monotonic()
    members = [
        (NodeEntry(Source, before_exit=lambda node: ended.append('source')), ['--ros-args']),
        (NodeEntry(FailingStart), ['--ros-args']),
    ]
    assert run_nodes(members, ['test']) == EXIT_STARTUP  # the launcher respawns the whole
    assert time.monotonic() - started < 30.0  # at once, not at a stop signal
    assert ended == ['source']  # the other members still clean up
    err = capfd.readouterr().err
    assert 'start-up failed' in err and f'ending with status {EXIT_STARTUP}' in err
    assert '[failing]' in err and 'Input/output error' in err


def test_executors_of_composed_nodes_must_agree(capfd):
    members = [
        (NodeEntry(Source), ['--ros-args', '-p', 'executor:=single_threaded']),
        (NodeEntry(Sink), ['--ros-args']),
    ]
    assert run_nodes(members, ['test']) == EXIT_CONFIG
    assert "executor 'group_threads' differs from 'single_threaded'" in capfd.readouterr().err


def test_hand_off_serves_local_subscribers_directly_and_drops_their_dds_copies(context):
    local.enable()
    try:
        sink = Sink(context=context)
        source = Node('source', context=context)
        stranger = Node('stranger', context=context)  # as if in another process: plain DDS
        publisher = local.hand_off_publisher(source, DiagnosticArray, 'frames', RELIABLE)
        plain = stranger.create_publisher(DiagnosticArray, 'frames', RELIABLE)
        executor = IsolatingExecutor(context=context)
        for node in (sink, source, stranger):
            executor.add_node(node)
        deadline = time.monotonic() + 10.0
        while sink.count_publishers('frames') < 2 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for index in (1, 2, 3):
            publisher.publish(frame(index))
            assert sink.stamps[-1] == index  # handed over inside publish()
        plain.publish(frame(7))
        deadline = time.monotonic() + 10.0
        while 7 not in sink.stamps and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for _ in range(20):  # time for any duplicate to arrive
            executor.spin_once(timeout_sec=0.02)
        assert sink.stamps == [1, 2, 3, 7]
        stats = local.statistics()['/frames']
        assert stats == {'handed_over': 3, 'duplicates_dropped': 3}
        local.forget(sink)
        publisher.publish(frame(9))
        assert sink.stamps[-1] == 7  # forgotten: no longer handed to
        executor.shutdown()
    finally:
        local.enable(False)
        for node in (sink, source, stranger):
            local.forget(node)


def test_without_the_hand_off_enabled_the_subscription_is_plain_dds(context):
    assert not local.enabled()
    sink = Sink(context=context)
    source = Node('source', context=context)
    publisher = local.hand_off_publisher(source, DiagnosticArray, 'frames', RELIABLE)
    executor = IsolatingExecutor(context=context)
    executor.add_node(sink)
    executor.add_node(source)
    deadline = time.monotonic() + 10.0
    while sink.count_publishers('frames') < 1 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    publisher.publish(frame(1))
    assert sink.stamps == []  # not inside publish()
    while not sink.stamps and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    assert sink.stamps == [1] and '/frames' not in local.statistics()
    executor.shutdown()
