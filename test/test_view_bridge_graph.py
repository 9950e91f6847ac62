"""Through the view to the learner (issue 19): the learner and the view as processes over real
DDS, and Foxglove's own client (@foxglove/ws-protocol, tools/web/call.mjs) doing what the
parameter and service-call panels do. The set goes through the learner's own parameter
service, so the learner's validation decides; the value is then read back over DDS, not
through the view. Two processes, no simulator: seconds."""

from __future__ import annotations

import socket

import pytest
from graph_helpers import CONFIG, Probe, RunningGraph
from rclpy.parameter_client import AsyncParameterClient
from web_clients import call, node_client_missing, skip_for

from delfly_ssl_msgs.srv import SaveModel

pytestmark = pytest.mark.integration


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return int(probe.getsockname()[1])


def test_a_parameter_set_and_a_service_call_through_the_view_reach_the_learner(tmp_path) -> None:
    skip_for(node_client_missing())
    port = free_port()
    processes = [
        {
            'name': 'learner',
            'package': 'delfly_ssl_learner',
            'executable': 'learner_node',
            'parameters': [
                f'{CONFIG}/learner.yaml',
                {'model_directory': str(tmp_path / 'models'), 'autoload': False},
            ],
        },
        {
            'name': 'view',
            'package': 'delfly_bringup',
            'executable': 'view_node',
            'parameters': {'port': port, 'http_port': -1, 'sim_node': ''},
        },
    ]
    steps = [
        # the view has discovered the learner (its services are advertised) before the
        # first get, as a panel shows the node before anyone edits its parameters
        {'advertised': '/learner/save'},
        {'get': ['/learner.default_speed']},
        {'set': [{'name': '/learner.default_speed', 'value': 0.7}]},
        {'set': [{'name': '/learner.default_speed', 'value': -1}]},  # the learner refuses it
        {'set': [{'name': '/learner.capacity', 'value': 300}]},  # read at start only
        {'call': '/learner/save', 'request': {'path': 'through_the_view.json'}},
        {'call': '/learner/reset'},
    ]
    probe = Probe('view_bridge_probe')
    try:
        with RunningGraph(processes, tmp_path / 'logs') as graph:
            # both up: the learner answers over DDS (sent again while the first answer may
            # be lost to a reply path not yet matched; saving twice is harmless)
            probe.call(
                SaveModel,
                '/learner/save',
                SaveModel.Request(path='before.json'),
                60,
                resend_after=5.0,
            )
            result = call(f'ws://127.0.0.1:{port}', steps, timeout=60)
            client = AsyncParameterClient(probe.node, '/learner')
            assert probe.spin_until(client.services_are_ready, 30)
            future = client.get_parameters(['default_speed', 'capacity'])
            assert probe.spin_until(future.done, 30)
            held = [v.double_value or v.integer_value for v in future.result().values]
            log = graph.log()
    finally:
        probe.close()
    assert result['status'] == 0, (result, log[-3000:])
    _, got, raised, refused, fixed, saved, reset = result['steps']
    assert got['parameters'] == [
        {'name': '/learner.default_speed', 'value': 0.55, 'type': 'float64'}
    ], result['statuses']
    assert raised['parameters'] == [
        {'name': '/learner.default_speed', 'value': 0.7, 'type': 'float64'}
    ]
    assert refused['parameters'] == raised['parameters']  # the learner kept 0.7
    assert fixed['parameters'] == [{'name': '/learner.capacity', 'value': 500}]
    assert held == [0.7, 500]  # what the learner itself holds, read over DDS
    statuses = [s['message'] for s in result['statuses']]
    assert any(
        '/learner.default_speed' in s and 'default_speed must be a finite number > 0' in s
        for s in statuses
    ), statuses
    assert any('/learner.capacity' in s and 'read-only' in s for s in statuses), statuses
    # the learner's own answer (it has seen no histogram, so nothing is saved), decoded with
    # the response schema the view advertised
    assert saved == {
        'type': 'delfly_ssl_msgs/srv/SaveModel',
        'encoding': 'cdr',
        'response': {
            'success': False,
            'message': 'not saved: nothing to save yet: no histograms received',
        },
    }
    assert reset['response'] == {'success': True, 'message': 'learner reset: no training samples'}
