"""The WebSocket wire format (RFC 6455) as far as the view's gate needs it: the opening
handshake's request, frame headers, and the two names of the Foxglove protocol.

Plain functions on bytes (no sockets, no asyncio), so the gate (gate.py) and the tests' own
clients frame the same way and both are checked without a server.
"""

from __future__ import annotations

import base64
import hashlib
import struct
from dataclasses import dataclass, field
from urllib.parse import parse_qs, urlsplit

from delfly_bringup.errors import BringupError

OP_CONTINUATION, OP_TEXT, OP_BINARY = 0x0, 0x1, 0x2
OP_CLOSE, OP_PING, OP_PONG = 0x8, 0x9, 0xA
OPCODES = frozenset({OP_CONTINUATION, OP_TEXT, OP_BINARY, OP_CLOSE, OP_PING, OP_PONG})
CLOSE_NORMAL, CLOSE_GOING_AWAY, CLOSE_PROTOCOL_ERROR, CLOSE_TOO_BIG = 1000, 1001, 1002, 1009
_GUID = '258EAFA5-E914-47DA-95CA-C5AB0DC85B11'

# The Foxglove WebSocket protocol under its two names: foxglove-sdk's servers speak it as
# foxglove.sdk.v1 and refuse foxglove.websocket.v1, the name Lichtblick, Foxglove Studio 1.x
# and @foxglove/ws-protocol's client offer. The gate accepts either and speaks
# foxglove.sdk.v1 to the SDK behind it. First in the tuple: preferred when both are offered.
SUBPROTOCOLS = ('foxglove.sdk.v1', 'foxglove.websocket.v1')
UPSTREAM_SUBPROTOCOL = 'foxglove.sdk.v1'

# Server-to-client binary opcodes of the Foxglove protocol (first payload byte) that carry
# data the next message replaces: a slow client may lose them. Everything else (JSON control
# messages, service responses, assets) must arrive, in order.
FOXGLOVE_MESSAGE_DATA, FOXGLOVE_TIME = 0x01, 0x02


class HandshakeError(BringupError):
    """The opening request is no WebSocket upgrade the gate can take (status, reason)."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(reason)
        self.status = status
        self.reason = reason


def accept_key(key: str) -> str:
    """Sec-WebSocket-Accept for a Sec-WebSocket-Key (RFC 6455 §4.2.2)."""
    digest = hashlib.sha1((key + _GUID).encode('ascii')).digest()
    return base64.b64encode(digest).decode('ascii')


@dataclass(frozen=True)
class Request:
    """An HTTP request head: method, target and headers (names lower case, values in order)."""

    method: str
    target: str
    headers: dict[str, list[str]] = field(default_factory=dict)

    def header(self, name: str) -> str | None:
        """The value of a header given once; None when absent. Twice: a HandshakeError
        (two Host or Origin headers are a smuggling trick, not a client)."""
        values = self.headers.get(name.lower())
        if not values:
            return None
        if len(values) > 1:
            raise HandshakeError(400, f'{name} given {len(values)} times')
        return values[0]

    def tokens(self, name: str) -> list[str]:
        """The comma-separated items of a header, every line of it, in order."""
        return [
            item.strip()
            for value in self.headers.get(name.lower(), [])
            for item in value.split(',')
            if item.strip()
        ]

    @property
    def path(self) -> str:
        return urlsplit(self.target).path or '/'

    def query(self, name: str) -> str | None:
        """The first value of a query parameter of the target, or None."""
        values = parse_qs(urlsplit(self.target).query).get(name)
        return values[0] if values else None


MAX_HEAD = 16384


def parse_request(head: bytes) -> Request:
    """The request line and headers of `head` (up to and without the blank line)."""
    if len(head) > MAX_HEAD:
        raise HandshakeError(431, f'request head over {MAX_HEAD} bytes')
    try:
        text = head.decode('latin-1')
    except UnicodeDecodeError as exc:  # latin-1 decodes every byte; kept for clarity
        raise HandshakeError(400, 'undecodable request head') from exc
    lines = text.split('\r\n')
    parts = lines[0].split(' ')
    if len(parts) != 3 or not parts[2].startswith('HTTP/'):
        raise HandshakeError(400, f'not an HTTP request line: {lines[0][:80]!r}')
    headers: dict[str, list[str]] = {}
    for line in lines[1:]:
        if not line:
            continue
        name, colon, value = line.partition(':')
        if not colon or not name or name != name.strip():
            raise HandshakeError(400, f'malformed header line {line[:80]!r}')
        headers.setdefault(name.lower(), []).append(value.strip())
    return Request(parts[0], parts[1], headers)


def upgrade_key(request: Request) -> str:
    """The client's Sec-WebSocket-Key, once the request is checked to be an upgrade."""
    if request.method != 'GET':
        raise HandshakeError(405, f'{request.method}: only GET opens a WebSocket')
    if 'websocket' not in (t.lower() for t in request.tokens('Upgrade')):
        raise HandshakeError(426, 'not a WebSocket upgrade (Upgrade: websocket)')
    if 'upgrade' not in (t.lower() for t in request.tokens('Connection')):
        raise HandshakeError(400, 'no Connection: Upgrade')
    if request.header('Sec-WebSocket-Version') != '13':
        raise HandshakeError(426, 'only WebSocket version 13')
    key = request.header('Sec-WebSocket-Key')
    try:
        valid = key is not None and len(base64.b64decode(key, validate=True)) == 16
    except ValueError:
        valid = False
    if not valid or key is None:
        raise HandshakeError(400, 'missing or malformed Sec-WebSocket-Key')
    return key


def choose_subprotocol(request: Request) -> str:
    """The Foxglove protocol name to answer with: the first of SUBPROTOCOLS the client
    offers (HandshakeError 400 when it offers neither, as foxglove-sdk answers)."""
    offered = request.tokens('Sec-WebSocket-Protocol')
    for name in SUBPROTOCOLS:
        if name in offered:
            return name
    shown = ', '.join(offered) or 'none'
    raise HandshakeError(
        400, f'subprotocol: offered {shown}; this server speaks {" or ".join(SUBPROTOCOLS)}'
    )


def upgrade_response(key: str, subprotocol: str) -> bytes:
    """The 101 answer to a checked upgrade request."""
    return (
        'HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n'
        f'Sec-WebSocket-Accept: {accept_key(key)}\r\nSec-WebSocket-Protocol: {subprotocol}\r\n'
        '\r\n'
    ).encode('ascii')


def refusal_response(status: int, reason: str) -> bytes:
    """A short plain-text HTTP error (the reason is the body, ASCII only)."""
    body = (reason.encode('ascii', 'replace') + b'\n')[:512]
    titles = {
        400: 'Bad Request',
        401: 'Unauthorized',
        403: 'Forbidden',
        405: 'Not Allowed',
        426: 'Upgrade Required',
        431: 'Headers Too Large',
        503: 'Unavailable',
    }
    head = (
        f'HTTP/1.1 {status} {titles.get(status, "Refused")}\r\nContent-Type: text/plain\r\n'
        f'Content-Length: {len(body)}\r\nConnection: close\r\n\r\n'
    )
    return head.encode('ascii') + body


@dataclass(frozen=True)
class FrameHeader:
    """One frame's header: FIN bit, opcode, mask (None: unmasked), payload length, and the
    header's own size in bytes."""

    fin: bool
    opcode: int
    mask: bytes | None
    length: int
    size: int


def parse_frame_header(data: bytes | bytearray | memoryview) -> FrameHeader | None:
    """The header at the start of `data`, or None when more bytes are needed. Reserved bits
    (no extension is negotiated) and unknown opcodes are protocol errors (ValueError)."""
    if len(data) < 2:
        return None
    first, second = data[0], data[1]
    if first & 0x70:
        raise ValueError('reserved bits set (no extension was negotiated)')
    opcode = first & 0x0F
    if opcode not in OPCODES:
        raise ValueError(f'unknown opcode {opcode:#x}')
    length = second & 0x7F
    size = 2
    if length == 126:
        if len(data) < 4:
            return None
        length = struct.unpack_from('!H', data, 2)[0]
        size = 4
    elif length == 127:
        if len(data) < 10:
            return None
        length = struct.unpack_from('!Q', data, 2)[0]
        if length >> 63:
            raise ValueError('payload length with the top bit set')
        size = 10
    mask = None
    if second & 0x80:
        if len(data) < size + 4:
            return None
        mask = bytes(data[size : size + 4])
        size += 4
    if opcode >= OP_CLOSE and (length > 125 or not first & 0x80):
        raise ValueError('control frame fragmented or over 125 bytes')
    return FrameHeader(bool(first & 0x80), opcode, mask, length, size)


def apply_mask(payload: bytes, mask: bytes) -> bytes:
    """XOR with the 4-byte mask (masking and unmasking are the same)."""
    if not payload:
        return b''
    repeated = (mask * (len(payload) // 4 + 1))[: len(payload)]
    return (int.from_bytes(payload, 'big') ^ int.from_bytes(repeated, 'big')).to_bytes(
        len(payload), 'big'
    )


def encode_frame(
    opcode: int, payload: bytes, mask: bytes | None = None, fin: bool = True
) -> bytes:
    """A whole frame; a client's frames carry a mask (RFC 6455 §5.3), a server's do not."""
    first = (0x80 if fin else 0) | opcode
    length = len(payload)
    mask_bit = 0x80 if mask is not None else 0
    if length < 126:
        head = struct.pack('!BB', first, mask_bit | length)
    elif length < 1 << 16:
        head = struct.pack('!BBH', first, mask_bit | 126, length)
    else:
        head = struct.pack('!BBQ', first, mask_bit | 127, length)
    if mask is None:
        return head + payload
    return head + mask + apply_mask(payload, mask)


def close_payload(code: int, reason: str = '') -> bytes:
    """The payload of a close frame: the status code and a reason of at most 123 bytes."""
    return struct.pack('!H', code) + reason.encode('utf-8')[:123]
