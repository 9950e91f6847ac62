"""The view node's front door over real sockets (issues 19 and 20, docs/trust.md): both names
of the Foxglove protocol, Host/Origin/token checks, bounded queues for clients that never
read, one log line for a dead client; and the graph's parameters, services and client
publishing through it, with Foxglove's own client (tools/web/call.mjs) where it matters."""

import os
import struct
import time

import pytest
from delfly_bringup.view.ws import OP_BINARY, OP_CLOSE, close_payload
from delfly_runtime.qos import RELIABLE
from geometry_msgs.msg import Twist
from rcl_interfaces.msg import SetParametersResult
from rclpy.serialization import deserialize_message, serialize_message
from std_srvs.srv import Trigger
from view_harness import Harness, estimates, image
from web_clients import call, node_client_missing, probe, skip_for
from ws_peer import PeerError, RawPeer

from delfly_ssl_msgs.srv import SaveModel

pytestmark = pytest.mark.node

FRAME = 128 * 96 * 3  # bytes of one camera image's pixels


def publish_until(harness: Harness, condition, timeout: float, period: float = 0.05) -> bool:
    """Camera frames and estimates every `period` s (the executor spins in the background)
    until `condition()`."""
    deadline = time.monotonic() + timeout
    index = 0
    while time.monotonic() < deadline:
        if condition():
            return True
        harness.camera.publish(image(index))
        harness.estimates.publish(estimates(1.5, 0.8))
        index += 1
        time.sleep(period)
    return bool(condition())


def connected(port: int, **kwargs) -> RawPeer:
    peer = RawPeer(port, **kwargs)
    assert peer.status == 101, (peer.status, peer.body)
    peer.read_json('advertise')
    return peer


# -- the protocol's two names ------------------------------------------------------------------


@pytest.mark.parametrize('name', ['foxglove.websocket.v1', 'foxglove.sdk.v1'])
def test_a_client_offering_one_name_of_the_protocol_is_served(context, tmp_path, name) -> None:
    """Lichtblick and Foxglove Studio 1.x offer only foxglove.websocket.v1 (HTTP 400 before)."""
    harness = Harness(context, tmp_path)
    try:
        with harness.background():
            peer = RawPeer(harness.port, (name,))
            assert peer.status == 101, (peer.status, peer.body)
            assert peer.headers['sec-websocket-protocol'] == name
            peer.read_json('advertise')
            assert '/camera/image_raw' in peer.channels
            ids = peer.subscribe(['/camera/image_raw'])
            got: list = []
            assert publish_until(harness, lambda: got.extend(peer.messages_for(0.05)) or got, 10)
            assert got[0][0] in ids and len(got[0][1]) > FRAME
            peer.send(OP_CLOSE, close_payload(1000))  # a clean close is answered
            opcode, payload = peer.read_frame()
            while opcode != OP_CLOSE:
                opcode, payload = peer.read_frame()
            assert payload[:2] == b'\x03\xe8'
            peer.sock.close()
    finally:
        harness.close()


@pytest.mark.parametrize('subprotocol', ['default', 'foxglove.sdk.v1'])
def test_foxgloves_client_decodes_under_either_name(context, tmp_path, subprotocol) -> None:
    """@foxglove/ws-protocol with its own default name (foxglove.websocket.v1) and with the
    SDK's: both decode the camera and the estimates with the advertised schemas."""
    skip_for(node_client_missing())
    harness = Harness(context, tmp_path)
    try:
        with harness.background():
            url = f'ws://127.0.0.1:{harness.port}'
            topics = ['/camera/image_raw', '/distance/estimates']
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(1) as pool:
                running = pool.submit(probe, url, topics, 3, 30.0, subprotocol)
                publish_until(harness, running.done, 40)
                result = running.result()
    finally:
        harness.close()
    assert result['status'] == 0 and result['errors'] == [], result
    expected = 'foxglove.websocket.v1' if subprotocol == 'default' else subprotocol
    assert result['subprotocol'] == expected
    assert {'parameters', 'services'} <= set(result['server']['capabilities'])
    assert 'clientPublish' not in result['server']['capabilities']  # off by default
    frame = result['topics']['/camera/image_raw']['last']
    assert (frame['width'], frame['height'], frame['data']) == (128, 96, {'bytes': FRAME})
    message = result['topics']['/distance/estimates']['last']
    assert [e['region'] for e in message['estimates']] == ['front', 'left']


# -- who may connect ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    'headers',
    [
        {'Origin': 'http://evil.example.com'},
        {'Host': 'evil.example.com'},  # DNS rebinding
        {'Host': 'evil.example.com:8765', 'Origin': 'http://evil.example.com:8765'},
        {'Origin': 'null'},
    ],
)
def test_a_foreign_page_gets_no_frame(context, tmp_path, headers) -> None:
    """Any web page in the operator's browser could read the camera from 127.0.0.1 before."""
    harness = Harness(context, tmp_path)
    try:
        with harness.background():
            peer = RawPeer(harness.port, headers=headers)
            assert peer.status == 403 and b'not allowed' in peer.body
            assert peer.is_closed() or peer.sock.recv(1) == b''
            good = RawPeer(harness.port, headers={'Origin': 'http://localhost:8080'})
            assert good.status == 101  # the view's own page, any local one
            good.close()
        assert harness.node.rejections.counts == {'ws_origin_or_host': 1}
        assert harness.node.gate.counters.refused == {'origin_or_host': 1}
    finally:
        harness.close()


def test_a_view_with_a_token_serves_only_who_gives_it(context, tmp_path) -> None:
    harness = Harness(context, tmp_path, token='s3cret')
    try:
        with harness.background():
            assert RawPeer(harness.port).status == 401
            assert RawPeer(harness.port, path='/?token=guess').status == 401
            assert RawPeer(harness.port, path='/?token=s3cret').status == 101
            bearer = RawPeer(harness.port, headers={'Authorization': 'Bearer s3cret'})
            assert bearer.status == 101
        assert harness.node.gate.counters.refused == {'token': 2}
    finally:
        harness.close()


# -- clients that do not read, clients that die ------------------------------------------------


def test_clients_that_never_read_are_sent_away_and_their_queues_stay_bounded(
    context, tmp_path
) -> None:
    """Before: every such client kept up to 1024 frames (50 of them: 94 -> 778 MB in 60 s)."""
    queue = 200_000
    harness = Harness(context, tmp_path, client_queue_bytes=queue, slow_client_timeout=1.0)
    try:
        with harness.background():
            slow = []
            for _ in range(8):  # a small window: the kernel holds little for them
                peer = connected(harness.port, receive_buffer=4096)
                peer.subscribe(['/camera/image_raw'])
                slow.append(peer)
            reader = connected(harness.port)
            reader.subscribe(['/camera/image_raw'])
            seen = []

            def all_gone() -> bool:
                seen.append(sum(reader.receive_for(0.0001).values()))
                return all(peer.is_closed() for peer in slow)

            # 40 frames a second: the kernel's buffers for the slow ones fill in seconds
            assert publish_until(harness, all_gone, 30, 0.025), 'a client that never reads stayed'
            later: dict = {}
            publish_until(harness, lambda: later.update(reader.receive_for(0.2)) or bool(later), 5)
            counters = harness.node.gate.counters.snapshot()
    finally:
        harness.close()
    assert counters['slow_disconnects'] == 8 and counters['dropped_frames'] > 0
    # one client's queue, at its fullest: the data bound and a few small control messages
    assert queue - FRAME < counters['queued_bytes_peak'] <= queue + 4096
    assert sum(seen) > 10 and sum(later.values()) > 0  # the reading client was served all along


def test_a_dead_client_is_one_log_line_not_hundreds(context, tmp_path, capfd) -> None:
    """Before: hundreds of 'Broken pipe' lines per client that vanished."""
    harness = Harness(context, tmp_path)
    try:
        with harness.background():
            peers = [connected(harness.port) for _ in range(3)]
            for peer in peers:
                peer.subscribe(['/camera/image_raw'])
            assert publish_until(harness, lambda: all(p.receive_for(0.01) for p in peers), 10)
            for peer in peers:
                peer.close(clean=False)  # unread frames behind: the kernel resets
            publish_until(harness, lambda: False, 2.0)  # frames go on being published
            assert harness.node.gate.counters.clients == 0
    finally:
        harness.close()
    err = capfd.readouterr().err
    assert err.count('left after') == 3, err[-3000:]
    assert err.count('client gone') == 3
    for noise in ('Broken pipe', 'Error receiving', 'Error sending', 'Connection reset'):
        assert noise not in err, err[-3000:]


def test_malformed_frames_end_only_that_client(context, tmp_path) -> None:
    harness = Harness(context, tmp_path)
    try:
        with harness.background():
            unmasked = connected(harness.port)
            unmasked.sock.sendall(b'\x81\x05hello')  # a client's frame must be masked
            big = connected(harness.port)
            big.sock.sendall(b'\x82\xff' + struct.pack('!Q', 1 << 40) + os.urandom(4))
            for peer, code in ((unmasked, 1002), (big, 1009)):
                opcode, payload = peer.read_frame(5.0)
                while opcode != OP_CLOSE:
                    opcode, payload = peer.read_frame(5.0)
                assert struct.unpack('!H', payload[:2])[0] == code  # protocol error, too big
                with pytest.raises(PeerError, match='closed'):
                    peer.read_frame(5.0)
            assert connected(harness.port).status == 101  # the view goes on
    finally:
        harness.close()


# -- parameters, services and client publishing -----------------------------------------------


class Graphlike:
    """What the view serves from the graph: a probe node's parameters (validated: gain > 0)
    and services."""

    def __init__(self, harness: Harness) -> None:
        node = harness.probe
        node.declare_parameter('gain', 1.5)
        node.declare_parameter('mode', 'auto')
        node.declare_parameter('window', 8)

        def validate(params) -> SetParametersResult:
            for param in params:
                if param.name == 'gain' and param.value <= 0:
                    return SetParametersResult(successful=False, reason='gain must be > 0')
            return SetParametersResult(successful=True)

        node.add_on_set_parameters_callback(validate)
        self.saved: list[str] = []

        def poke(request, response):
            response.success, response.message = True, 'poked'
            return response

        def save(request, response):
            self.saved.append(request.path)
            response.success, response.message = True, f'saved {request.path}'
            return response

        node.create_service(Trigger, 'probe/poke', poke)
        node.create_service(SaveModel, 'probe/save', save)


def test_parameters_get_and_set_through_each_nodes_own_services(context, tmp_path) -> None:
    skip_for(node_client_missing())
    harness = Harness(context, tmp_path)
    graph = Graphlike(harness)
    url = f'ws://127.0.0.1:{harness.port}'
    steps = [
        {'get': ['/probe.gain', '/probe.mode']},
        {'watch': ['/probe.window']},
        {'wait': 0.5},  # the view follows /parameter_events from now on
        {'set': [{'name': '/probe.gain', 'value': 2}]},  # a JSON integer for a double
        {'set': [{'name': '/probe.gain', 'value': -1.0}]},  # the node refuses it
        {'set': [{'name': '/probe.window', 'value': 12.0}]},  # a whole double for an integer
        {'set': [{'name': '/probe.mode', 'value': 3}]},  # a number for a string
        {'get': []},
        {'wait': 0.5},
    ]
    try:
        with harness.background():
            result = call(url, steps)
            gain = harness.probe.get_parameter('gain').value
            window = harness.probe.get_parameter('window').value
    finally:
        harness.close()
    assert result['status'] == 0, result
    got, _, _, raised, refused, window_set, mode_set, everything, _ = result['steps']
    assert got['parameters'] == [
        {'name': '/probe.gain', 'value': 1.5, 'type': 'float64'},
        {'name': '/probe.mode', 'value': 'auto'},
    ]
    assert raised['parameters'] == [{'name': '/probe.gain', 'value': 2.0, 'type': 'float64'}]
    assert refused['parameters'] == [{'name': '/probe.gain', 'value': 2.0, 'type': 'float64'}]
    assert window_set['parameters'] == [{'name': '/probe.window', 'value': 12}]
    assert mode_set['parameters'] == [{'name': '/probe.mode', 'value': 'auto'}]
    assert (gain, window) == (2.0, 12) and isinstance(gain, float)
    texts = [s['message'] for s in result['statuses']]
    assert any('/probe.gain' in t and 'gain must be > 0' in t for t in texts), texts
    assert any('/probe.mode' in t and 'declares a string' in t for t in texts), texts
    names = {p['name'] for p in everything['parameters']}
    assert {'/probe.gain', '/probe.mode', '/probe.window', '/probe.use_sim_time'} <= names
    assert not any(n.startswith('/view.') for n in names)  # the view's own are not offered
    assert {'name': '/probe.window', 'value': 12} in result['updates']  # /parameter_events
    assert graph.saved == []


def test_services_are_advertised_with_schemas_and_called(context, tmp_path) -> None:
    skip_for(node_client_missing())
    harness = Harness(context, tmp_path)
    graph = Graphlike(harness)
    url = f'ws://127.0.0.1:{harness.port}'
    steps = [
        {'call': '/probe/poke'},
        {'call': '/probe/save', 'request': {'path': 'models/a.json'}},
    ]
    try:
        with harness.background():
            result = call(url, steps)
            peer = connected(harness.port)
            advertised = peer.read_json('advertiseServices')['services']
            save = next(s for s in advertised if s['name'] == '/probe/save')
            # a request that is no SaveModel request: refused, counted, the view goes on
            encoding = b'cdr'
            garbage = b'\x00\x01\x00\x00\xff\xff\xff\x7f'
            peer.send(
                OP_BINARY,
                b'\x02' + struct.pack('<III', save['id'], 7, 3) + encoding + garbage,
            )
            failure = peer.read_json('serviceCallFailure')
            poke = next(s for s in advertised if s['name'] == '/probe/poke')
            peer.send(
                OP_BINARY,
                b'\x02'
                + struct.pack('<III', poke['id'], 8, 3)
                + encoding
                + serialize_message(Trigger.Request()),
            )
            opcode, payload = peer.read_frame()
            while opcode != OP_BINARY or payload[:1] != b'\x03':
                opcode, payload = peer.read_frame()
    finally:
        harness.close()
    assert result['status'] == 0, result
    poked, saved = result['steps']
    assert poked == {
        'type': 'std_srvs/srv/Trigger',
        'encoding': 'cdr',
        'response': {'success': True, 'message': 'poked'},
    }
    assert saved['response'] == {'success': True, 'message': 'saved models/a.json'}
    assert graph.saved == ['models/a.json']
    names = {s['name'] for s in advertised}
    assert {'/probe/poke', '/probe/save'} <= names
    assert not any(
        n.endswith(('parameters', 'parameter_types', 'type_description')) for n in names
    )
    assert save['request']['schemaName'] == 'delfly_ssl_msgs/srv/SaveModel_Request'
    assert save['request']['schema'] == 'string path\n'
    assert (failure['callId'], 'does not decode' in failure['message']) == (7, True)
    call_id, length = struct.unpack_from('<II', payload, 5)
    assert call_id == 8 and payload[13 : 13 + length] == b'cdr'
    reply = deserialize_message(payload[13 + length :], Trigger.Response)
    assert (reply.success, reply.message) == (True, 'poked')


def test_client_publishing_is_off_by_default(context, tmp_path) -> None:
    harness = Harness(context, tmp_path)
    received: list = []
    harness.probe.create_subscription(Twist, 'cmd_vel', received.append, RELIABLE)
    try:
        with harness.background():
            peer = connected(harness.port)
            assert 'clientPublish' not in peer.server_info['capabilities']
            peer.send_json(
                {
                    'op': 'advertise',
                    'channels': [
                        {
                            'id': 1,
                            'topic': '/cmd_vel',
                            'encoding': 'json',
                            'schemaName': 'geometry_msgs/msg/Twist',
                        }
                    ],
                }
            )
            peer.send(OP_BINARY, b'\x01' + struct.pack('<I', 1) + b'{"linear": {"x": 1.0}}')
            time.sleep(1.0)
            assert harness.probe.count_publishers('cmd_vel') == 0
    finally:
        harness.close()
    assert received == []


def test_clients_publish_only_on_the_topics_the_view_names(context, tmp_path) -> None:
    skip_for(node_client_missing())
    harness = Harness(context, tmp_path, client_publish=True, client_topics=['cmd_vel'])
    received: list = []
    harness.probe.create_subscription(Twist, 'cmd_vel', received.append, RELIABLE)
    teleop = {'topic': '/cmd_vel', 'schemaName': 'geometry_msgs/msg/Twist'}
    steps = [
        {'publish': {**teleop, 'messages': [{'linear': {'x': 0.3}, 'angular': {'z': 0.5}}]}},
        {'publish': {'topic': '/odom', 'schemaName': 'nav_msgs/msg/Odometry', 'messages': [{}]}},
        {'publish': {**teleop, 'messages': [{'linear': {'x': 'fast'}}, {'sideways': 1}]}},
        {'wait': 1.0},
    ]
    try:
        with harness.background():
            result = call(f'ws://127.0.0.1:{harness.port}', steps)
            deadline = time.monotonic() + 5
            while not received and time.monotonic() < deadline:
                time.sleep(0.05)
            counts = dict(harness.node.rejections.counts)
    finally:
        harness.close()
    assert result['status'] == 0, result
    assert 'clientPublish' in result['capabilities']
    assert len(received) == 1
    assert (received[0].linear.x, received[0].angular.z) == (0.3, 0.5)
    assert any('/odom is not one of client_topics' in s['message'] for s in result['statuses'])
    assert counts['client_publish'] == 1  # the /odom channel
    assert counts['client_message'] == 3  # its message, and the two that do not fit a Twist
