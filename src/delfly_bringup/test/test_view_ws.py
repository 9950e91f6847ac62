"""The WebSocket wire format and the view's access rules, without a server: frames both ways,
the handshake's checks, the subprotocol names, and Host, Origin and token (docs/trust.md)."""

import os

import pytest
from delfly_bringup.view.access import AccessRules, host_name
from delfly_bringup.view.ws import (
    OP_BINARY,
    OP_CLOSE,
    OP_TEXT,
    HandshakeError,
    accept_key,
    apply_mask,
    choose_subprotocol,
    close_payload,
    encode_frame,
    parse_frame_header,
    parse_request,
    upgrade_key,
)

pytestmark = pytest.mark.unit

KEY = 'dGhlIHNhbXBsZSBub25jZQ=='  # RFC 6455's example


def request(*lines: str, target: str = '/') -> bytes:
    return '\r\n'.join([f'GET {target} HTTP/1.1', *lines]).encode('latin-1')


UPGRADE = (
    'Host: 127.0.0.1:8765',
    'Upgrade: websocket',
    'Connection: keep-alive, Upgrade',
    f'Sec-WebSocket-Key: {KEY}',
    'Sec-WebSocket-Version: 13',
)


def test_accept_key_is_rfc_6455s_example() -> None:
    assert accept_key(KEY) == 's3pPLMBiTxaQ9kYGzzhZRbK+xOo='


@pytest.mark.parametrize('size', [0, 5, 125, 126, 65535, 65536, 300_000])
@pytest.mark.parametrize('masked', [False, True])
def test_frames_round_trip_at_every_length_form(size: int, masked: bool) -> None:
    payload = os.urandom(size)
    mask = os.urandom(4) if masked else None
    frame = encode_frame(OP_BINARY, payload, mask=mask)
    header = parse_frame_header(frame)
    assert header is not None
    assert (header.fin, header.opcode, header.mask, header.length) == (True, OP_BINARY, mask, size)
    body = frame[header.size :]
    assert len(body) == size
    assert (apply_mask(body, mask) if mask else body) == payload
    for cut in range(header.size):  # a header cut short asks for more bytes
        assert parse_frame_header(frame[:cut]) is None


@pytest.mark.parametrize(
    ('first', 'second', 'error'),
    [
        (0x80 | 0x40 | OP_TEXT, 0, 'reserved bits'),
        (0x80 | 0x3, 0, 'unknown opcode'),
        (OP_CLOSE, 0, 'control frame'),  # fragmented
        (0x80 | OP_CLOSE, 126, 'control frame'),  # over 125 bytes
    ],
)
def test_malformed_frame_headers_are_protocol_errors(first: int, second: int, error: str) -> None:
    with pytest.raises(ValueError, match=error):
        parse_frame_header(bytes([first, second, 0, 200, 0, 0, 0, 0, 0, 0]))


def test_a_close_payload_holds_the_code_and_a_short_reason() -> None:
    payload = close_payload(1001, 'x' * 300)
    assert payload[:2] == b'\x03\xe9' and len(payload) == 125


def test_an_upgrade_request_is_parsed_and_checked() -> None:
    parsed = parse_request(
        request(*UPGRADE, 'Sec-WebSocket-Protocol: foxglove.websocket.v1', target='/?token=ab')
    )
    assert upgrade_key(parsed) == KEY
    assert parsed.query('token') == 'ab' and parsed.path == '/'
    assert choose_subprotocol(parsed) == 'foxglove.websocket.v1'


@pytest.mark.parametrize(
    ('offered', 'chosen'),
    [
        ('foxglove.websocket.v1', 'foxglove.websocket.v1'),  # Lichtblick, Studio 1.x
        ('foxglove.sdk.v1', 'foxglove.sdk.v1'),
        ('foxglove.websocket.v1, foxglove.sdk.v1', 'foxglove.sdk.v1'),
    ],
)
def test_both_names_of_the_protocol_are_taken(offered: str, chosen: str) -> None:
    parsed = parse_request(request(*UPGRADE, f'Sec-WebSocket-Protocol: {offered}'))
    assert choose_subprotocol(parsed) == chosen


@pytest.mark.parametrize('offered', [None, 'chat', 'foxglove.websocket.v2'])
def test_other_subprotocols_are_refused_with_400(offered: str | None) -> None:
    lines = [*UPGRADE] + ([f'Sec-WebSocket-Protocol: {offered}'] if offered else [])
    with pytest.raises(HandshakeError, match='this server speaks') as refused:
        choose_subprotocol(parse_request(request(*lines)))
    assert refused.value.status == 400


@pytest.mark.parametrize(
    ('replace', 'status'),
    [
        ('Upgrade: websocket', 426),
        ('Connection: keep-alive, Upgrade', 400),
        ('Sec-WebSocket-Version: 13', 426),
        (f'Sec-WebSocket-Key: {KEY}', 400),
    ],
)
def test_an_incomplete_upgrade_is_refused(replace: str, status: int) -> None:
    lines = [line for line in UPGRADE if line != replace]
    with pytest.raises(HandshakeError) as refused:
        upgrade_key(parse_request(request(*lines)))
    assert refused.value.status == status


@pytest.mark.parametrize(
    'head', [b'GARBAGE', b'GET / HTTP/1.1\r\nno colon here', b'GET / HTTP/1.1\r\n x: y']
)
def test_garbage_heads_are_refused(head: bytes) -> None:
    with pytest.raises(HandshakeError):
        parse_request(head)


def test_host_names_lose_their_port_and_case() -> None:
    assert host_name('Robot.Local:8765') == 'robot.local'
    assert host_name('[::1]:8765') == '::1'
    assert host_name('::1') == '::1'
    assert host_name('127.0.0.1') == '127.0.0.1'


LOCAL = AccessRules.build('127.0.0.1')


def check(rules: AccessRules, *lines: str, target: str = '/') -> tuple[int, str] | None:
    return rules.refusal(parse_request(request(*lines, target=target)))


@pytest.mark.parametrize(
    'host', ['127.0.0.1:8765', 'localhost:8765', '[::1]:8765', 'LOCALHOST', '10.1.2.3:8765']
)
def test_loopback_names_and_addresses_are_allowed_hosts(host: str) -> None:
    assert check(LOCAL, f'Host: {host}') is None


@pytest.mark.parametrize('host', ['evil.example.com', 'evil.example.com:8765', 'localhost.evil'])
def test_a_forged_host_is_refused(host: str) -> None:
    """A DNS-rebinding page reaches 127.0.0.1 under the attacker's name."""
    refused = check(LOCAL, f'Host: {host}')
    assert refused is not None and refused[0] == 403 and 'Host' in refused[1]


def test_no_host_or_two_hosts_are_refused() -> None:
    assert check(LOCAL) == (400, 'no Host header')
    refused = check(LOCAL, 'Host: 127.0.0.1', 'Host: evil.example.com')
    assert refused is not None and refused[0] == 400


def test_names_from_host_and_allowed_hosts_are_allowed() -> None:
    rules = AccessRules.build('robot.local', allowed_hosts=['Ground.Station'])
    assert check(rules, 'Host: robot.local:8765') is None
    assert check(rules, 'Host: ground.station') is None
    assert check(rules, 'Host: other.local') is not None


@pytest.mark.parametrize(
    'origin',
    ['http://localhost:8080', 'http://127.0.0.1:5173', 'https://localhost', 'http://[::1]:80'],
)
def test_local_origins_are_allowed_on_any_port(origin: str) -> None:
    assert check(LOCAL, 'Host: 127.0.0.1:8765', f'Origin: {origin}') is None


@pytest.mark.parametrize(
    'origin',
    [
        'http://evil.example.com',
        'https://evil.example.com:8765',
        'null',  # a sandboxed frame of any page
        'file://',
        'http://10.0.0.66:8080',  # another machine's page
        'chrome-extension://abcdef',
    ],
)
def test_foreign_origins_are_refused(origin: str) -> None:
    refused = check(LOCAL, 'Host: 127.0.0.1:8765', f'Origin: {origin}')
    assert refused is not None and refused[0] == 403 and 'Origin' in refused[1]


def test_the_page_of_the_host_reached_is_allowed_from_another_machine() -> None:
    """Bound to all interfaces and watched from elsewhere: the page came from that host."""
    rules = AccessRules.build('0.0.0.0')
    assert check(rules, 'Host: 10.0.0.5:8765', 'Origin: http://10.0.0.5:8080') is None
    assert check(rules, 'Host: 10.0.0.5:8765', 'Origin: http://10.0.0.66:8080') is not None


def test_listed_origins_are_allowed_exactly() -> None:
    rules = AccessRules.build('127.0.0.1', allowed_origins=['https://app.foxglove.dev/', 'null'])
    assert check(rules, 'Host: 127.0.0.1', 'Origin: https://app.foxglove.dev') is None
    assert check(rules, 'Host: 127.0.0.1', 'Origin: null') is None
    assert check(rules, 'Host: 127.0.0.1', 'Origin: https://app.foxglove.dev.evil') is not None


def test_a_token_is_wanted_in_the_query_or_as_a_bearer() -> None:
    rules = AccessRules.build('0.0.0.0', token='s3cret')
    host = 'Host: 10.0.0.5:8765'
    assert check(rules, host, target='/?token=s3cret') is None
    assert check(rules, host, 'Authorization: Bearer s3cret') is None
    assert check(rules, host) == (401, 'no token (this view wants ?token=...)')
    assert check(rules, host, target='/?token=guess') == (401, 'wrong token')
    assert check(rules, host, 'Authorization: Bearer guess') == (401, 'wrong token')
    # the token does not stand in for the Host and Origin checks
    assert check(rules, 'Host: evil.example.com', target='/?token=s3cret') is not None
