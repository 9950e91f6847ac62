"""The `delfly` verbs' pure parts, without a graph: ros2's output formats (node info, topic
info, param get/describe), echo's --csv and --field checks, topic bw's statistics, the
parameter values `param set` reads, and the discovery daemon's per-domain keys."""

from __future__ import annotations

import pytest
from delfly_bringup.cli.daemon_client import daemon_key, socket_path
from delfly_bringup.cli.graph_source import GraphView, absolute
from delfly_bringup.cli.graph_verbs import (
    BOOL,
    DOUBLE,
    DOUBLE_ARRAY,
    INTEGER,
    NOT_SET,
    RosToolError,
    format_descriptor,
    format_node_info,
    format_value,
    missing_text,
    value_from_text,
)
from delfly_bringup.cli.message_fields import MessageFieldError, check_field_path
from delfly_bringup.cli.rate import BandwidthWindow
from delfly_bringup.cli.topic import format_topic_info, normal_type

pytestmark = pytest.mark.node


def test_node_info_lists_every_section_in_ros2s_order():
    text = format_node_info(
        '/learner',
        {
            'Subscribers': [['/odom', ['nav_msgs/msg/Odometry']], ['/a', ['x/msg/A']]],
            'Service Servers': [['/learner/save', ['delfly_ssl_msgs/srv/SaveModel']]],
        },
    )
    assert text == (
        '/learner\n'
        '  Subscribers:\n'
        '    /a: x/msg/A\n'
        '    /odom: nav_msgs/msg/Odometry\n'
        '  Publishers:\n'
        '  Service Servers:\n'
        '    /learner/save: delfly_ssl_msgs/srv/SaveModel\n'
        '  Service Clients:\n'
        '  Action Servers:\n'
        '  Action Clients:\n'
    )


def test_topic_info_is_ros2s_with_blank_lines_and_endpoint_blocks_when_verbose():
    publisher = {'text': 'Node name: sim\nNode namespace: /'}
    assert format_topic_info(['a/msg/B'], [publisher], [], verbose=False) == (
        'Type: a/msg/B\nPublisher count: 1\nSubscription count: 0\n'
    )
    assert format_topic_info(['a/msg/B'], [publisher], [], verbose=True) == (
        'Type: a/msg/B\n\nPublisher count: 1\n\nNode name: sim\nNode namespace: /\n\n'
        'Subscription count: 0\n\n'
    )
    assert format_topic_info(['a/msg/B', 'c/msg/D'], [], [], False).startswith(
        "Type: ['a/msg/B', 'c/msg/D']\n"
    )


def test_param_values_print_as_ros2_param_get():
    assert format_value(DOUBLE, 0.5) == 'Double value is: 0.5'
    assert format_value(INTEGER, 5) == 'Integer value is: 5'
    assert format_value(BOOL, True) == 'Boolean value is: True'
    assert format_value(DOUBLE_ARRAY, [1.0, 2.0]) == 'Double values are: [1.0, 2.0]'
    assert format_value(DOUBLE, 0.5, hide_type=True) == '0.5'
    assert format_value(NOT_SET, None) == 'Parameter not set.'


def test_describe_prints_type_description_read_only_ranges_and_constraints():
    text = format_descriptor(
        {
            'name': 'k',
            'type': INTEGER,
            'description': 'neighbours',
            'read_only': True,
            'ranges': [[1, 99, 2]],
            'additional_constraints': 'odd',
        }
    )
    assert text == (
        'Parameter name: k\n  Type: integer\n  Description: neighbours\n  Constraints:\n'
        '    Read only: true\n    Min value: 1\n    Max value: 99\n    Step: 2\n'
        '    Additional constraints: odd\n'
    )
    bare = format_descriptor({'name': 'x', 'type': DOUBLE, 'description': ''})
    assert bare == 'Parameter name: x\n  Type: double\n  Constraints:\n'


def test_param_set_reads_values_as_yaml_and_names_a_missing_parameter():
    assert value_from_text('0.5') == 0.5 and value_from_text('3') == 3
    assert value_from_text('true') is True and value_from_text('[1, 2]') == [1, 2]
    assert value_from_text('knn') == 'knn' and value_from_text('{a: 1}') == '{a: 1}'
    with pytest.raises(RosToolError, match='empty list'):
        value_from_text('[]')
    with pytest.raises(RosToolError, match='one type'):
        value_from_text('[1, a]')
    text = missing_text('/learner', 'defualt_speed', ['default_speed', 'k'])
    assert text.startswith("parameter 'defualt_speed' does not exist on /learner")
    assert text.endswith("did you mean 'default_speed'?)")


def test_csv_is_every_field_in_order_with_truncated_arrays():
    sensor_msgs = pytest.importorskip('sensor_msgs.msg')
    from delfly_bringup.cli.message_text import message_csv

    message = sensor_msgs.Range(radiation_type=1, field_of_view=0.5, range=1.25)
    message.header.stamp.sec = 7
    message.header.frame_id = 'ir'
    assert message_csv(message) == '7,0,ir,1,0.5,0.0,0.0,1.25,0.0'
    image = sensor_msgs.Image(width=2, height=1, encoding='rgb8', data=list(range(6)))
    assert message_csv(image, truncate_length=4).endswith(',rgb8,0,0,0,1,2,3,...')
    assert message_csv(image, no_arr=True).endswith(',rgb8,0,0,<sequence type: uint8, length: 6>')


def test_echo_field_paths_are_checked_against_the_type():
    nav_msgs = pytest.importorskip('nav_msgs.msg')
    sensor_msgs = pytest.importorskip('sensor_msgs.msg')
    check_field_path(nav_msgs.Odometry, ['pose', 'pose', 'position', 'x'])
    check_field_path(nav_msgs.Odometry, ['pose', 'covariance'])
    with pytest.raises(MessageFieldError, match=r'pose.nope: no such field \(fields: pose, cov'):
        check_field_path(nav_msgs.Odometry, ['pose', 'nope'])
    with pytest.raises(MessageFieldError, match='is an array'):
        check_field_path(sensor_msgs.Image, ['data', 'x'])
    with pytest.raises(MessageFieldError, match='is no message'):
        check_field_path(sensor_msgs.Range, ['range', 'x'])


def test_bandwidth_is_bytes_over_the_window_in_ros2s_units():
    window = BandwidthWindow(window=3)
    assert window.report(1.0) is None
    for arrival, size in ((0.0, 100), (0.5, 100), (1.0, 400), (1.5, 500)):
        window.add(arrival, size)
    assert window.received == 4
    # the last three: 1000 bytes from 0.5 s to now (2.5 s)
    assert window.report(2.5) == (
        '500 B/s from 3 messages\n\tMessage size mean: 333 B min: 100 B max: 500 B'
    )
    big = BandwidthWindow()
    big.add(0.0, 40_000)
    big.add(0.1, 40_000)
    assert big.report(1.0) == (
        '80.00 KB/s from 2 messages\n\tMessage size mean: 40.00 KB min: 40.00 KB max: 40.00 KB'
    )
    with pytest.raises(ValueError):
        BandwidthWindow(0)


def test_a_daemon_is_never_shared_across_domains_or_discovery_settings():
    base = {'ROS_DOMAIN_ID': '7', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    key = daemon_key(base)
    assert key.startswith('domain7-') and daemon_key(dict(base)) == key
    assert daemon_key({**base, 'ROS_DOMAIN_ID': '8'}) != key
    assert daemon_key({**base, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}) != key
    assert daemon_key({**base, 'ROS_STATIC_PEERS': '192.168.1.20'}) != key
    assert daemon_key({**base, 'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}) != key
    assert daemon_key({}).startswith('domain0-')  # no ROS_DOMAIN_ID: domain 0, as rcl
    assert daemon_key({**base, 'UNRELATED': 'x'}) == key
    path = socket_path(key)
    assert path.name == f'daemon-{key}.sock' and (path.parent.stat().st_mode & 0o777) == 0o700


def test_graph_views_name_nodes_and_resolve_names():
    view = GraphView.from_json(
        {'nodes': [['/', 'learner'], ['/delfly1', 'sim'], ['/', '_delfly_daemon_1']]}
    )
    assert view.node_names() == ['/delfly1/sim', '/learner']
    assert view.node_names(include_hidden=True)[0] == '/_delfly_daemon_1'
    assert view.has_node('/learner') and not view.has_node('/sim')
    assert absolute('learner/status') == '/learner/status' and absolute('/x') == '/x'
    assert normal_type('nav_msgs/Odometry') == 'nav_msgs/msg/Odometry'
    assert normal_type('nav_msgs/msg/Odometry') == 'nav_msgs/msg/Odometry'
