"""IsolatingExecutor over real DDS: a raising callback is counted and logged, the node goes on."""

import os
import threading
import time

import pytest
import rclpy  # noqa: E402
import rclpy.node  # noqa: E402
from delfly_runtime.executor import (  # noqa: E402
    CallbackFaults,
    ExecutorChoiceError,
    IsolatingExecutor,
    IsolatingMultiThreadedExecutor,
    callback_faults,
    make_executor,
)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from runtime_fakes import ManualClock, RecordingLogger  # noqa: E402
from std_msgs.msg import Int32  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

RELIABLE_DEPTH = 50


def raise_value_error():
    raise ValueError('bad value')


@pytest.mark.node
def test_faults_are_counted_by_type_and_logged_throttled_with_one_traceback_per_type():
    logger, clock = RecordingLogger(), ManualClock()
    faults = CallbackFaults(logger, throttle=5.0, monotonic=clock)
    for _ in range(100):
        try:
            raise_value_error()
        except ValueError as error:
            faults.record(error, 'timer callback t')
    faults.record(KeyError('k'), 'subscription s callback f')
    assert faults.counts == {'ValueError': 100, 'KeyError': 1}
    assert faults.diagnostic_values() == {
        'callback_errors': 101,
        'callback_error_KeyError': 1,
        'callback_error_ValueError': 100,
    }
    assert len(logger.lines) == 2  # one per type, not one per exception
    assert 'Traceback' in logger.lines[0] and 'raise_value_error' in logger.lines[0]
    clock.now = 5.0
    try:
        raise_value_error()
    except ValueError as error:
        faults.record(error, 'timer callback t')
    assert len(logger.lines) == 3
    assert '101 so far' in logger.lines[-1]
    assert 'Traceback' not in logger.lines[-1]  # the traceback once per type


class FaultyNode(rclpy.node.Node):
    """Its subscription, timer and service raise on demand (methods, as in the nodes)."""

    def __init__(self, name, context):
        super().__init__(name, context=context)
        self.received = []
        self.ticks = 0
        self.io_threads = []
        self.create_subscription(Int32, 'numbers', self._on_number, RELIABLE_DEPTH)
        self.create_timer(0.01, self._on_timer)
        io_group = MutuallyExclusiveCallbackGroup()
        self.create_service(Trigger, 'fail', self._on_fail, callback_group=io_group)

    def _on_number(self, msg):
        if msg.data < 0:
            raise ValueError(f'negative {msg.data}')
        self.received.append(msg.data)

    def _on_timer(self):
        self.ticks += 1
        if self.ticks % 10 == 0:
            raise ZeroDivisionError('tick')

    def _on_fail(self, request, response):
        self.io_threads.append(threading.current_thread().name)
        raise RuntimeError('service bug')


class Faulty:
    """The faulty node and a probe node that publishes and calls."""

    def __init__(self, ctx, name):
        self.node = FaultyNode(name, ctx)
        self.probe = rclpy.create_node(f'{name}_probe', context=ctx)
        self.pub = self.probe.create_publisher(Int32, 'numbers', RELIABLE_DEPTH)
        self.client = self.probe.create_client(Trigger, 'fail')

    def close(self):
        self.node.destroy_node()
        self.probe.destroy_node()


def spin_until(executor, condition, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.02)
    return condition()


@pytest.mark.node
def test_rclpy_executor_ends_spinning_on_a_raising_callback(ros_context):
    ctx = ros_context
    """What the nodes ran before: one bad message raises out of spin()."""
    graph = Faulty(ctx, 'stock')
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(graph.node)
    executor.add_node(graph.probe)
    try:
        assert spin_until(executor, lambda: graph.pub.get_subscription_count() > 0)
        graph.pub.publish(Int32(data=-1))
        with pytest.raises((ValueError, ZeroDivisionError)):
            for _ in range(1000):
                executor.spin_once(timeout_sec=0.02)
    finally:
        executor.shutdown()
        graph.close()


@pytest.mark.node
@pytest.mark.parametrize(
    'make',
    [
        lambda ctx: IsolatingExecutor(context=ctx),
        lambda ctx: IsolatingExecutor(context=ctx, group_threads=False),
        lambda ctx: IsolatingMultiThreadedExecutor(2, context=ctx),
    ],
    ids=['group_threads', 'single_threaded', 'multi_threaded'],
)
def test_a_raising_callback_is_counted_and_the_node_goes_on(ros_context, make):
    ctx = ros_context
    graph = Faulty(ctx, 'faulty')
    executor = make(ros_context)
    executor.add_node(graph.node)
    executor.add_node(graph.probe)
    try:
        assert spin_until(executor, lambda: graph.pub.get_subscription_count() > 0)
        for value in (1, -1, 2, -2, 3):
            graph.pub.publish(Int32(data=value))
        assert spin_until(executor, lambda: len(graph.node.received) == 3), graph.node.received
        assert graph.node.received == [1, 2, 3]  # the good messages after each bad one arrived
        ticks = graph.node.ticks
        assert spin_until(executor, lambda: graph.node.ticks > ticks + 20)  # the timer goes on
        faults = callback_faults(graph.node)
        assert faults.counts['ValueError'] == 2
        assert faults.total >= 4  # 2 ValueError, 2 or more ZeroDivisionError (timer)
        assert spin_until(executor, graph.client.service_is_ready)
        future = graph.client.call_async(Trigger.Request())
        assert spin_until(executor, future.done)
        # answered, with the default (unsuccessful) response
        assert future.result().success is False
        assert faults.counts['RuntimeError'] == 1
        if isinstance(executor, IsolatingExecutor) and executor._group_threads:
            assert graph.node.io_threads[0].startswith('callbacks-')  # its group's own thread
    finally:
        executor.shutdown()
        graph.close()


@pytest.mark.node
def test_make_executor_follows_the_executor_parameter(ros_context):
    ctx = ros_context
    for choice, kind in (
        ('group_threads', IsolatingExecutor),
        ('single_threaded', IsolatingExecutor),
        ('multi_threaded', IsolatingMultiThreadedExecutor),
    ):
        node = rclpy.create_node(
            f'choice_{choice}',
            context=ctx,
            parameter_overrides=[Parameter('executor', value=choice)],
        )
        try:
            executor = make_executor(node, context=ctx)
            assert isinstance(executor, kind)
            assert node.describe_parameter('executor').read_only
            executor.shutdown()
        finally:
            node.destroy_node()
    node = rclpy.create_node(
        'choice_bad', context=ctx, parameter_overrides=[Parameter('executor', value='fast')]
    )
    try:
        with pytest.raises(ExecutorChoiceError, match='group_threads'):
            make_executor(node, context=ctx)
    finally:
        node.destroy_node()


# -- the node runtime, as a process ------------------------------------------------------------

FAULTY_PROCESS = """
import sys
from rclpy.node import Node
from delfly_runtime.entry import run_node


class Faulty(Node):
    def __init__(self):
        super().__init__('faulty_process')
        self.ticks = 0
        self.create_timer(0.01, self.tick)

    def tick(self):
        self.ticks += 1
        if self.ticks % 100 == 0:
            print('alive', self.ticks, flush=True)
        raise KeyError('every tick')


sys.exit(run_node(Faulty))
"""


@pytest.mark.integration
def test_a_node_process_survives_its_raising_callbacks(tmp_path):
    import signal
    import subprocess
    import sys

    log = tmp_path / 'node.log'
    env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_LOGGING_BUFFERED_STREAM='0')
    with log.open('w') as out:
        process = subprocess.Popen(
            [sys.executable, '-c', FAULTY_PROCESS],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
        )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and log.read_text().count('alive') < 3:
            time.sleep(0.1)
        text = log.read_text()
        assert text.count('alive') >= 3 and process.poll() is None, text  # 300+ exceptions
        assert text.count('Traceback') == 1, text  # the traceback once per type
        assert text.count('raised KeyError') <= 2, text  # throttled: once per 5 s
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=20) == 0, log.read_text()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


@pytest.mark.node
def test_a_stop_lets_a_group_callback_in_flight_finish_without_invalid_handles(context):
    """rclpy's shutdown destroys the guard condition that a callback's task triggers when it
    begins; the executor ends its group threads first and drops what is still queued on them,
    so a stop that catches a callback in flight, with another one queued behind it on the same
    group thread, ends cleanly (seen as an InvalidHandle traceback from a learner stopped
    while its file group was busy)."""
    node = rclpy.node.Node('slow_at_the_stop', context=context)
    group = MutuallyExclusiveCallbackGroup()
    slow_runs, errors = [], []
    in_flight = threading.Event()

    def slow() -> None:
        slow_runs.append(time.monotonic())
        in_flight.set()
        time.sleep(0.2)

    node.create_timer(0.01, slow, callback_group=group)
    node.create_timer(0.01, lambda: None, callback_group=group)  # queued behind `slow`
    executor = IsolatingExecutor(context=context)
    executor.add_node(node)

    def spin() -> None:
        try:
            executor.spin()
        except Exception as exc:  # noqa: BLE001 - what the test looks for
            errors.append(exc)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        while len(slow_runs) < 3:  # both timers ready at each wake-up: the second queued
            assert in_flight.wait(10)
            in_flight.clear()
        time.sleep(0.05)  # inside `slow`, the other timer's task waiting behind it
        executor.shutdown(timeout_sec=2.0)
        spinner.join(5)
        time.sleep(0.3)  # anything left on the group thread would have run by now
        assert errors == []
        assert callback_faults(node).counts == {}  # no InvalidHandle out of a queued task
    finally:
        node.destroy_node()
