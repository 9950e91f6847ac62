"""The node runtime: parameter tables (also from a dataclass), throttled rejection counting,
diagnostics."""

import dataclasses
import time

import pytest
import rclpy  # noqa: E402
from delfly_runtime.diagnostics import (
    ERROR,
    OK,
    WARN,
    DiagnosticsReporter,
    diagnostic_status,
)
from delfly_runtime.params import (
    ParameterTable,
    ParameterValidationError,
    ParamSpec,
    at_least,
    config_specs,
    defaults,
    non_empty,
    non_negative,
    one_of,
    positive,
)
from delfly_runtime.qos import DIAGNOSTICS  # noqa: E402
from delfly_runtime.rejections import RejectionCounter
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from runtime_fakes import ManualClock, RecordingLogger  # noqa: E402

pytestmark = pytest.mark.node


def test_validators():
    assert positive(1.0) is None and positive(0.0) and positive(float('nan')) and positive(True)
    assert non_negative(0.0) is None and non_negative(-0.1)
    assert at_least(1)(1) is None and at_least(1)(0)
    assert one_of('a', 'b')('a') is None and 'a, b' in one_of('a', 'b')('c')
    assert non_empty('x') is None and non_empty('')


def test_rejections_are_counted_per_reason_and_logged_throttled_per_reason():
    logger, clock = RecordingLogger(), ManualClock()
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


SPECS = (
    ParamSpec('gain', 1.0, 'a gain', positive),
    ParamSpec('low', 0.0, 'lower bound', non_negative),
    ParamSpec('high', 2.0, 'upper bound', non_negative),
    ParamSpec('fixed', 'x', 'read only', None, True),
)


def check_order(values):
    return None if values['low'] <= values['high'] else 'low must not exceed high'


def test_parameter_table_declares_validates_and_applies(ros_context):
    node = rclpy.create_node('table', context=ros_context)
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


@pytest.mark.parametrize(
    ('spec', 'given', 'said'),
    [
        (
            ParamSpec('dictionary_id', '', 'a fingerprint'),
            1234567890123456,
            "dictionary_id is a string, but '1234567890123456' was read as an integer; quote "
            """it: -p "dictionary_id:='1234567890123456'" on the command line, """
            "dictionary_id: '1234567890123456' in a params file",
        ),
        (
            ParamSpec('gain', 1.5, 'a gain'),
            2,
            "gain is a double, but '2' was read as an integer; write it with a decimal "
            'point: -p gain:=2.0',
        ),
        (
            ParamSpec('name', 'a', 'a name'),
            True,
            "name is a string, but 'true' was read as a boolean; quote it",
        ),
    ],
)
def test_a_start_value_of_another_type_says_in_one_line_how_to_write_it(
    ros_context, spec, given, said
):
    """Issue 20: `-p dictionary_id:=1234567890123456` is an integer to rcl, and the node
    said only that the types differ."""
    node = rclpy.create_node(
        'typed', context=ros_context, parameter_overrides=[Parameter(spec.name, value=given)]
    )
    try:
        with pytest.raises(ParameterValidationError) as caught:
            ParameterTable(node, (spec,))
        assert str(caught.value).startswith(said) and '\n' not in str(caught.value)
    finally:
        node.destroy_node()


def test_parameter_table_refuses_bad_initial_values(ros_context):
    node = rclpy.create_node(
        'table_bad', context=ros_context, parameter_overrides=[Parameter('gain', value=0.0)]
    )
    try:
        with pytest.raises(ParameterValidationError, match='gain'):
            ParameterTable(node, SPECS)
    finally:
        node.destroy_node()


class Reporting:
    """A node with a DiagnosticsReporter and a probe that collects what it publishes."""

    def __init__(self, context, name, provide, executor) -> None:
        self.node = rclpy.create_node(name, context=context)
        self.probe = rclpy.create_node('probe', context=context)
        self.received = []
        self.probe.create_subscription(
            DiagnosticArray, 'diagnostics', self.received.append, DIAGNOSTICS
        )
        DiagnosticsReporter(self.node, provide, period=0.05)
        self.executor = executor
        executor.add_node(self.node)
        executor.add_node(self.probe)

    def latest(self) -> dict:
        """{key: value} of the latest status received ({} before the first)."""
        return (
            {kv.key: kv.value for kv in self.received[-1].status[0].values}
            if self.received
            else {}
        )

    def spin_until(self, condition, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, self.latest()
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.probe.destroy_node()


def test_diagnostics_reporter_publishes(ros_context):
    executor = SingleThreadedExecutor(context=ros_context)
    graph = Reporting(ros_context, 'reporter', lambda: (WARN, 'hello', {'count': 3}), executor)
    try:
        graph.spin_until(lambda: graph.received)
        status = graph.received[0].status[0]
        assert status.name == 'reporter' and status.message == 'hello'
        assert status.level == bytes([WARN])
        assert status.values[0].key == 'count' and status.values[0].value == '3'
    finally:
        graph.close()


def test_diagnostics_count_callback_exceptions_by_type(ros_context):
    """A raising callback under the runtime's executor shows in the node's diagnostics."""
    from delfly_runtime.executor import IsolatingExecutor

    executor = IsolatingExecutor(context=ros_context)
    graph = Reporting(ros_context, 'faulty_reporter', lambda: (OK, 'ok', {'count': 3}), executor)

    def bad_timer():
        raise ZeroDivisionError('tick')

    graph.node.create_timer(0.01, bad_timer)
    try:
        graph.spin_until(
            lambda: int(graph.latest().get('callback_error_ZeroDivisionError', 0)) >= 3
        )
        status = graph.received[-1].status[0]
        assert status.level == bytes([WARN]) and 'callback errors' in status.message
        assert graph.latest()['count'] == '3'  # the node's own values are still there
    finally:
        graph.close()


def test_diagnostics_say_error_when_a_start_up_callback_failed(ros_context):
    from delfly_runtime.executor import IsolatingExecutor, StartUp

    executor = IsolatingExecutor(context=ros_context)
    graph = Reporting(ros_context, 'starter', lambda: (OK, 'ok', {'count': 3}), executor)

    def start() -> None:
        raise PermissionError(13, 'Permission denied', '/models/default')

    StartUp(graph.node, start)
    try:
        graph.spin_until(lambda: 'startup_failure' in graph.latest())
        status = graph.received[-1].status[0]
        assert status.level == bytes([ERROR])
        assert status.message.startswith('start-up failed: ') and 'Permission denied' in (
            status.message
        )
    finally:
        graph.close()


# -- parameter tables from a core config dataclass ------------------------------------------------


@dataclasses.dataclass
class Settings:
    """A core config as the cores write them: the metadata says what each field is."""

    gain: float = dataclasses.field(default=2, metadata={'description': 'a gain, 1/s'})
    count: int = dataclasses.field(
        default=3, metadata={'description': 'how many', 'validate': at_least(1)}
    )
    name: str = dataclasses.field(
        default='a', metadata={'description': 'a name', 'read_only': True}
    )
    flag: bool = dataclasses.field(default=False, metadata={'description': 'a flag'})
    hidden: float = 0.0  # no description: no parameter
    items: list = dataclasses.field(default_factory=list, metadata={'description': 'no type'})


def test_config_specs_take_default_type_description_and_validator_from_the_fields():
    specs = {spec.name: spec for spec in config_specs(Settings, ['gain', 'count', 'name', 'flag'])}
    assert list(specs) == ['gain', 'count', 'name', 'flag']
    assert specs['gain'].default == 2.0 and type(specs['gain'].default) is float  # a double
    assert specs['gain'].description == 'a gain, 1/s' and specs['gain'].validate is None
    assert specs['count'].default == 3 and type(specs['count'].default) is int
    assert specs['count'].validate(0) and specs['count'].validate(1) is None
    assert specs['name'].read_only and not specs['gain'].read_only
    assert specs['flag'].default is False
    assert defaults(specs.values()) == {'gain': 2.0, 'count': 3, 'name': 'a', 'flag': False}
    assert all(spec.read_only for spec in config_specs(Settings, ['gain'], read_only=True))


def test_config_specs_refuse_a_field_that_cannot_be_a_parameter():
    with pytest.raises(TypeError, match='no description'):
        config_specs(Settings, ['hidden'])
    with pytest.raises(TypeError, match='no parameter type'):
        config_specs(Settings, ['items'])
    with pytest.raises(TypeError, match='no field'):
        config_specs(Settings, ['missing'])
    with pytest.raises(TypeError, match='no description'):
        config_specs(Settings)  # all fields: `hidden` among them


def test_a_table_from_a_dataclass_declares_typed_parameters(ros_context):
    node = rclpy.create_node('from_dataclass', context=ros_context)
    try:
        table = ParameterTable(node, config_specs(Settings, ['gain', 'count']))
        assert table.values() == {'gain': 2.0, 'count': 3}
        assert node.describe_parameter('gain').description == 'a gain, 1/s'
        assert not node.set_parameters([Parameter('gain', value=1)])[0].successful  # int
        assert not node.set_parameters([Parameter('count', value=0)])[0].successful
        assert node.set_parameters([Parameter('count', value=4)])[0].successful
    finally:
        node.destroy_node()


def test_start_only_parameters_are_refused_with_a_reason(ros_context):
    node = rclpy.create_node('start_only', context=ros_context)
    try:
        ParameterTable(node, SPECS, start_only=('gain',))
        result = node.set_parameters([Parameter('gain', value=3.0)])[0]
        assert not result.successful and result.reason == 'gain is read at start only'
        assert node.set_parameters([Parameter('low', value=1.0)])[0].successful
    finally:
        node.destroy_node()


def test_a_status_label_and_a_preformatted_value(ros_context):
    node = rclpy.create_node('labelled', context=ros_context)
    try:
        reporter = DiagnosticsReporter(
            node, lambda: (OK, 'fine', {'t': '12.50', 'x': 0.5}), period=60.0, label='sim'
        )
        assert reporter._name == 'labelled: sim'
        status = diagnostic_status('n', OK, 'm', {'t': '12.50', 'x': 12.5})
        assert {kv.key: kv.value for kv in status.values} == {'t': '12.50', 'x': '12.5'}
    finally:
        node.destroy_node()
