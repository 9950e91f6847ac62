"""node_common: parameter table validation, throttled rejection counting, diagnostics."""

import os

import pytest

os.environ['ROS_DOMAIN_ID'] = str(100 + os.getpid() % 100)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import rclpy  # noqa: E402
from delfly_ssl_learner.node_common import (  # noqa: E402
    WARN,
    DiagnosticsReporter,
    ParameterTable,
    ParameterValidationError,
    ParamSpec,
    RejectionCounter,
    at_least,
    diagnostic_status,
    non_empty,
    non_negative,
    one_of,
    positive,
)
from delfly_ssl_learner.qos import DIAGNOSTICS  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402


class FakeLogger:
    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(text)


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_validators():
    assert positive(1.0) is None and positive(0.0) and positive(float('nan')) and positive(True)
    assert non_negative(0.0) is None and non_negative(-0.1)
    assert at_least(1)(1) is None and at_least(1)(0)
    assert one_of('a', 'b')('a') is None and 'a, b' in one_of('a', 'b')('c')
    assert non_empty('x') is None and non_empty('')


def test_rejections_are_counted_per_reason_and_logged_throttled_per_reason():
    logger, clock = FakeLogger(), FakeClock()
    counter = RejectionCounter(logger, throttle=5.0, monotonic=clock)
    for _ in range(10):
        counter.reject('nan', 'a NaN')
    counter.reject('negative')
    assert counter.counts == {'nan': 10, 'negative': 1}
    assert counter.total == 11
    assert len(logger.lines) == 2  # one per reason, not one per input
    clock.now = 5.0
    counter.reject('nan')
    assert len(logger.lines) == 3 and '11 so far' in logger.lines[-1]


def test_diagnostic_status_stringifies_values():
    status = diagnostic_status('n', WARN, 'm', {'flag': True, 'x': 0.123456, 'k': 3})
    assert status.level == bytes([WARN])
    assert {kv.key: kv.value for kv in status.values} == {'flag': 'true', 'x': '0.1235', 'k': '3'}


@pytest.fixture
def ros():
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


SPECS = (
    ParamSpec('gain', 1.0, 'a gain', positive),
    ParamSpec('low', 0.0, 'lower bound', non_negative),
    ParamSpec('high', 2.0, 'upper bound', non_negative),
    ParamSpec('fixed', 'x', 'read only', None, True),
)


def check_order(values):
    return None if values['low'] <= values['high'] else 'low must not exceed high'


def test_parameter_table_declares_validates_and_applies(ros):
    node = rclpy.create_node('table', context=ros)
    applied = []
    try:
        table = ParameterTable(node, SPECS, check=check_order, apply=applied.append)
        assert table.values() == {'gain': 1.0, 'low': 0.0, 'high': 2.0, 'fixed': 'x'}
        descriptor = node.describe_parameter('gain')
        assert descriptor.description == 'a gain'
        result = node.set_parameters([Parameter('gain', value=-1.0)])[0]
        assert not result.successful and 'gain' in result.reason
        result = node.set_parameters([Parameter('low', value=3.0)])[0]
        assert not result.successful and 'low must not exceed high' in result.reason
        assert applied == []
        result = node.set_parameters_atomically(
            [Parameter('low', value=3.0), Parameter('high', value=4.0)]
        )
        assert result.successful
        assert applied[-1]['low'] == 3.0 and table['high'] == 4.0
        assert not node.set_parameters([Parameter('fixed', value='y')])[0].successful
    finally:
        node.destroy_node()


def test_parameter_table_refuses_bad_initial_values(ros):
    node = rclpy.create_node(
        'table_bad', context=ros, parameter_overrides=[Parameter('gain', value=0.0)]
    )
    try:
        with pytest.raises(ParameterValidationError, match='gain'):
            ParameterTable(node, SPECS)
    finally:
        node.destroy_node()


def test_diagnostics_reporter_publishes(ros):
    node = rclpy.create_node('reporter', context=ros)
    probe = rclpy.create_node('probe', context=ros)
    received = []
    probe.create_subscription(DiagnosticArray, 'diagnostics', received.append, DIAGNOSTICS)
    DiagnosticsReporter(node, lambda: (WARN, 'hello', {'count': 3}), period=0.05)
    executor = SingleThreadedExecutor(context=ros)
    executor.add_node(node)
    executor.add_node(probe)
    try:
        import time

        deadline = time.monotonic() + 10.0
        while not received and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert received
        status = received[0].status[0]
        assert status.name == 'reporter' and status.message == 'hello'
        assert status.level == bytes([WARN])
        assert status.values[0].key == 'count' and status.values[0].value == '3'
    finally:
        executor.shutdown()
        node.destroy_node()
        probe.destroy_node()


def test_diagnostics_count_callback_exceptions_by_type(ros):
    """A raising callback under the runtime's executor shows in the node's diagnostics."""
    import time

    from delfly_sim_bridge.executor import IsolatingExecutor
    from delfly_ssl_learner.node_common import OK

    node = rclpy.create_node('faulty_reporter', context=ros)
    probe = rclpy.create_node('probe', context=ros)
    received = []
    probe.create_subscription(DiagnosticArray, 'diagnostics', received.append, DIAGNOSTICS)
    DiagnosticsReporter(node, lambda: (OK, 'ok', {'count': 3}), period=0.05)

    def bad_timer():
        raise ZeroDivisionError('tick')

    node.create_timer(0.01, bad_timer)
    executor = IsolatingExecutor(context=ros)
    executor.add_node(node)
    executor.add_node(probe)

    def latest():
        return {kv.key: kv.value for kv in received[-1].status[0].values} if received else {}

    try:
        deadline = time.monotonic() + 10.0
        while int(latest().get('callback_error_ZeroDivisionError', 0)) < 3:
            assert time.monotonic() < deadline, latest()
            executor.spin_once(timeout_sec=0.05)
        status = received[-1].status[0]
        assert status.level == bytes([WARN]) and 'callback errors' in status.message
        assert latest()['count'] == '3'  # the node's own values are still there
    finally:
        executor.shutdown()
        node.destroy_node()
        probe.destroy_node()
