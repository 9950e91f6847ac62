"""A Foxglove WebSocket client made of a plain socket, for the tests and benches that must do
what no well-behaved client does: send any Origin, Host or subprotocol, subscribe and then
never read, close without a close frame. Frames with the view's own ws module (RFC 6455).

Well-behaved clients in the tests are @foxglove/ws-protocol's (tools/web/probe.mjs)."""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time
from typing import Any

from delfly_bringup.view.ws import (
    OP_BINARY,
    OP_CLOSE,
    OP_TEXT,
    close_payload,
    encode_frame,
    parse_frame_header,
)

TCP_ESTABLISHED = 1  # tcpi_state of Linux's struct tcp_info


class PeerError(Exception):
    """The server answered something the test did not expect."""


class RawPeer:
    """One connection: the handshake on construction; `status` is the server's HTTP status."""

    def __init__(
        self,
        port: int,
        subprotocols: tuple[str, ...] = ('foxglove.websocket.v1',),
        headers: dict[str, str] | None = None,
        host: str = '127.0.0.1',
        path: str = '/',
        receive_buffer: int | None = None,
        timeout: float = 10.0,
    ) -> None:
        self.sock = socket.socket()
        if receive_buffer is not None:  # before connecting: the window the server sees
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
        self.sock.settimeout(timeout)
        self.sock.connect((host, port))
        self.buffer = b''
        key = base64.b64encode(os.urandom(16)).decode()
        fields = {
            'Host': f'{host}:{port}',
            'Upgrade': 'websocket',
            'Connection': 'Upgrade',
            'Sec-WebSocket-Key': key,
            'Sec-WebSocket-Version': '13',
            **({'Sec-WebSocket-Protocol': ', '.join(subprotocols)} if subprotocols else {}),
            **(headers or {}),
        }
        head = f'GET {path} HTTP/1.1\r\n' + ''.join(
            f'{k}: {v}\r\n' for k, v in fields.items() if v is not None
        )
        self.sock.sendall((head + '\r\n').encode('latin-1'))
        while b'\r\n\r\n' not in self.buffer:
            chunk = self.sock.recv(65536)
            if not chunk:
                break
            self.buffer += chunk
        response, _, self.buffer = self.buffer.partition(b'\r\n\r\n')
        lines = response.decode('latin-1').split('\r\n')
        self.status = int(lines[0].split(' ')[1]) if lines[0].startswith('HTTP/') else 0
        self.headers = {
            k.strip().lower(): v.strip() for k, _, v in (line.partition(':') for line in lines[1:])
        }
        self.body = self.buffer if self.status != 101 else b''
        self.channels: dict[str, dict[str, Any]] = {}
        self.server_info: dict[str, Any] | None = None

    def send(self, opcode: int, payload: bytes) -> None:
        self.sock.sendall(encode_frame(opcode, payload, mask=os.urandom(4)))

    def send_json(self, message: dict[str, Any]) -> None:
        self.send(OP_TEXT, json.dumps(message).encode())

    def read_frame(self, timeout: float = 10.0) -> tuple[int, bytes]:
        """The next whole frame (opcode, payload); PeerError on EOF or timeout."""
        deadline = time.monotonic() + timeout
        while True:
            header = parse_frame_header(self.buffer)
            if header is not None and len(self.buffer) >= header.size + header.length:
                payload = self.buffer[header.size : header.size + header.length]
                self.buffer = self.buffer[header.size + header.length :]
                return header.opcode, payload
            left = deadline - time.monotonic()
            if left <= 0:
                raise PeerError('no frame within the timeout')
            self.sock.settimeout(left)
            try:
                chunk = self.sock.recv(1 << 20)
            except TimeoutError as exc:
                raise PeerError('no frame within the timeout') from exc
            except ConnectionResetError as exc:
                raise PeerError('the server reset the connection') from exc
            if not chunk:
                raise PeerError('the server closed the connection')
            self.buffer += chunk

    def read_json(self, op: str, timeout: float = 10.0) -> dict[str, Any]:
        """The next JSON message with this `op` (others are kept: serverInfo, advertise)."""
        deadline = time.monotonic() + timeout
        while True:
            opcode, payload = self.read_frame(max(deadline - time.monotonic(), 0.01))
            if opcode != OP_TEXT:
                continue
            message = json.loads(payload)
            if message.get('op') == 'serverInfo':
                self.server_info = message
            elif message.get('op') == 'advertise':
                self.channels.update({c['topic']: c for c in message['channels']})
            if message.get('op') == op:
                return message

    def read_messages(self, count: int, timeout: float = 10.0) -> list[tuple[int, bytes]]:
        """`count` messageData frames: (subscription id, payload)."""
        found = []
        deadline = time.monotonic() + timeout
        while len(found) < count:
            opcode, payload = self.read_frame(max(deadline - time.monotonic(), 0.01))
            if opcode == OP_BINARY and payload[:1] == b'\x01':
                subscription = struct.unpack_from('<I', payload, 1)[0]
                found.append((subscription, payload[13:]))
            elif opcode == OP_TEXT:
                message = json.loads(payload)
                if message.get('op') == 'advertise':
                    self.channels.update({c['topic']: c for c in message['channels']})
        return found

    def messages_for(self, seconds: float) -> list[tuple[int, bytes]]:
        """Every messageData frame that arrives within `seconds`: (subscription id, payload)."""
        found: list[tuple[int, bytes]] = []
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                found += self.read_messages(1, timeout=left)
            except PeerError:
                if self.is_closed():
                    raise
        return found

    def receive_for(self, seconds: float) -> dict[int, int]:
        """Read everything for `seconds`: messageData frames counted per subscription id."""
        counts: dict[int, int] = {}
        for subscription, _ in self.messages_for(seconds):
            counts[subscription] = counts.get(subscription, 0) + 1
        return counts

    def subscribe(self, topics: list[str] | None = None, first_id: int = 1) -> dict[int, str]:
        """Subscribe to these advertised topics (None: all); subscription id -> topic."""
        chosen = [c for t, c in sorted(self.channels.items()) if topics is None or t in topics]
        ids = {first_id + i: c['topic'] for i, c in enumerate(chosen)}
        self.send_json(
            {
                'op': 'subscribe',
                'subscriptions': [
                    {'id': first_id + i, 'channelId': c['id']} for i, c in enumerate(chosen)
                ],
            }
        )
        return ids

    def is_closed(self) -> bool:
        """Whether the connection is no longer established (the server closed or reset it),
        from the kernel's TCP state: nothing is read, so a client that never reads stays
        one."""
        try:
            state = self.sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_INFO, 1)[0]
        except OSError:
            return True
        return state != TCP_ESTABLISHED

    def close(self, clean: bool = True) -> None:
        try:
            if clean:
                self.send(OP_CLOSE, close_payload(1000))
            self.sock.close()
        except OSError:
            self.sock.close()
