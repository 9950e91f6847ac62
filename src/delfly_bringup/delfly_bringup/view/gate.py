"""The view's front door: a WebSocket gate in front of foxglove-sdk's server (docs/trust.md).

foxglove-sdk (0.30) serves the Foxglove protocol well, but only under the subprotocol name
foxglove.sdk.v1, checks no Origin or Host, and keeps up to 1024 messages per client with no
way to see what it dropped or to send away a client that never reads. The gate takes every
client first, on the address the operator chose:

- the opening request is checked (access.AccessRules: Host, Origin, token) and refused with
  an HTTP status and one throttled log line; a client offering `foxglove.websocket.v1`
  (Lichtblick, Foxglove Studio 1.x, @foxglove/ws-protocol's default) or `foxglove.sdk.v1` is
  connected to the SDK server (on 127.0.0.1, a port of its own) as `foxglove.sdk.v1`: the
  messages are the same, only the name differs;
- then frames are relayed whole. Towards the client each connection has a bounded queue:
  the oldest message data (the SDK's messageData and time frames) is dropped when the queued
  data passes `queue_bytes`; everything else (advertisements, parameter values, service
  responses) is kept in order, and a client whose writes make no progress for
  `stall_timeout` s, or whose control backlog passes `control_bytes`, is disconnected;
- a closed or dead client ends with a close frame to the SDK (so the SDK never writes into a
  broken pipe) and one log line.

No rclpy: asyncio on a thread of its own, so the node's executor never waits on a socket.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from delfly_bringup.errors import BringupError
from delfly_bringup.view.access import AccessRules
from delfly_bringup.view.ws import (
    CLOSE_GOING_AWAY,
    CLOSE_NORMAL,
    CLOSE_PROTOCOL_ERROR,
    CLOSE_TOO_BIG,
    FOXGLOVE_MESSAGE_DATA,
    FOXGLOVE_TIME,
    OP_BINARY,
    OP_CLOSE,
    UPSTREAM_SUBPROTOCOL,
    FrameHeader,
    HandshakeError,
    choose_subprotocol,
    close_payload,
    encode_frame,
    parse_frame_header,
    parse_request,
    refusal_response,
    upgrade_key,
    upgrade_response,
)

HANDSHAKE_TIMEOUT_S = 10.0
FLUSH_TIMEOUT_S = 2.0  # what a closing connection gets to hand over what is queued
WATCH_PERIOD_S = 0.25


@dataclass(frozen=True)
class GateSettings:
    """Where the gate listens, where the SDK server is, and the per-client bounds."""

    host: str
    port: int
    upstream_port: int
    rules: AccessRules
    queue_bytes: int = 1_000_000
    control_bytes: int = 4_000_000
    stall_timeout: float = 5.0
    max_client_frame: int = 1_000_000
    max_clients: int = 64


@dataclass
class GateCounters:
    """What the gate did, for the view's diagnostics (written on the gate's thread only)."""

    clients: int = 0
    clients_total: int = 0
    refused: dict[str, int] = field(default_factory=dict)
    dropped_frames: int = 0
    dropped_bytes: int = 0
    slow_disconnects: int = 0
    queued_bytes: int = 0  # over every client now
    queued_bytes_peak: int = 0  # of one client, since the start

    def snapshot(self) -> dict[str, int]:
        values = {
            'clients': self.clients,
            'clients_total': self.clients_total,
            'dropped_frames': self.dropped_frames,
            'dropped_bytes': self.dropped_bytes,
            'slow_disconnects': self.slow_disconnects,
            'queued_bytes': self.queued_bytes,
            'queued_bytes_peak': self.queued_bytes_peak,
        }
        values.update({f'refused_{k}': v for k, v in sorted(self.refused.items())})
        return values


class _FrameTooBigError(BringupError):
    """A frame longer than the gate takes from that side."""


async def _read_frame(reader: asyncio.StreamReader, limit: int) -> tuple[FrameHeader, bytes]:
    """One whole frame as it came (header and payload), and its header."""
    head = await reader.readexactly(2)
    extra = {126: 2, 127: 8}.get(head[1] & 0x7F, 0) + (4 if head[1] & 0x80 else 0)
    if extra:
        head += await reader.readexactly(extra)
    header = parse_frame_header(head)
    if header is None:  # cannot happen: exactly the bytes the header needs were read
        raise ValueError('incomplete frame header')
    if header.length > limit:
        raise _FrameTooBigError(f'{header.length} bytes')
    return header, head + await reader.readexactly(header.length)


def _masked_close(code: int) -> bytes:
    return encode_frame(OP_CLOSE, close_payload(code), mask=os.urandom(4))


class _Session:
    """One client behind the gate: three relaying tasks and a watchdog."""

    def __init__(
        self,
        gate: Gate,
        label: str,
        client: tuple[asyncio.StreamReader, asyncio.StreamWriter],
        upstream: tuple[asyncio.StreamReader, asyncio.StreamWriter],
    ) -> None:
        self.gate = gate
        self.label = label
        self.client_reader, self.client_writer = client
        self.up_reader, self.up_writer = upstream
        self.queue: deque[tuple[bytes, bool]] = deque()
        self.data_bytes = 0
        self.control_bytes = 0
        self.wake = asyncio.Event()
        self.upstream_ended = False
        self.client_sent_close = False
        self.server_sent_close = False
        self.blocked_since: float | None = None
        self.sent = 0
        self.dropped = 0
        self.ended: str | None = None  # why the gate ended it (None: a side closed)
        self.stopping = False
        self.behind = False  # sent away for not reading: reset, not closed

    def stop(self) -> None:
        """End the connection because the view stops (the watchdog sees it)."""
        self.stopping = True
        self.ended = self.ended or 'the view stops'

    @property
    def queued(self) -> int:
        return self.data_bytes + self.control_bytes

    def _enqueue(self, frame: bytes, droppable: bool) -> None:
        counters = self.gate.counters
        if droppable:
            self.data_bytes += len(frame)
        else:
            self.control_bytes += len(frame)
        self.queue.append((frame, droppable))
        counters.queued_bytes += len(frame)
        index = 0
        # the oldest data first; the newest frame itself always stays
        while self.data_bytes > self.gate.settings.queue_bytes and index < len(self.queue) - 1:
            old, old_droppable = self.queue[index]
            if not old_droppable:
                index += 1
                continue
            del self.queue[index]
            self.data_bytes -= len(old)
            counters.queued_bytes -= len(old)
            counters.dropped_frames += 1
            counters.dropped_bytes += len(old)
            self.dropped += 1
        counters.queued_bytes_peak = max(counters.queued_bytes_peak, self.queued)
        if self.control_bytes > self.gate.settings.control_bytes:
            self._behind(
                f'over {self.gate.settings.control_bytes} bytes of control messages queued'
            )
        self.wake.set()

    async def _from_upstream(self) -> None:
        try:
            while True:
                header, frame = await _read_frame(self.up_reader, 1 << 31)
                kind = frame[header.size] if header.length else None
                droppable = (
                    header.opcode == OP_BINARY
                    and header.fin
                    and kind in (FOXGLOVE_MESSAGE_DATA, FOXGLOVE_TIME)
                )
                self.server_sent_close |= header.opcode == OP_CLOSE
                self._enqueue(frame, droppable)
        except (asyncio.IncompleteReadError, ConnectionError, ValueError, _FrameTooBigError):
            self.upstream_ended = True  # not on cancellation: then the gate closes it
            self.wake.set()

    async def _to_client(self) -> None:
        while True:
            while self.queue:
                frame, droppable = self.queue.popleft()
                if droppable:
                    self.data_bytes -= len(frame)
                else:
                    self.control_bytes -= len(frame)
                self.gate.counters.queued_bytes -= len(frame)
                self.client_writer.write(frame)
                self.blocked_since = time.monotonic()
                await self.client_writer.drain()
                self.blocked_since = None
                self.sent += 1
            if self.upstream_ended:
                return
            self.wake.clear()
            await self.wake.wait()

    async def _from_client(self) -> None:
        limit = self.gate.settings.max_client_frame
        try:
            while True:
                header, frame = await _read_frame(self.client_reader, limit)
                if header.mask is None:
                    self.ended = 'an unmasked frame from the client (protocol error)'
                    self.client_writer.write(
                        encode_frame(OP_CLOSE, close_payload(CLOSE_PROTOCOL_ERROR))
                    )
                    return
                self.up_writer.write(frame)
                await self.up_writer.drain()
                if header.opcode == OP_CLOSE:
                    self.client_sent_close = True
        except _FrameTooBigError as exc:
            self.ended = f'a client frame of {exc} (limit {limit})'
            self.client_writer.write(encode_frame(OP_CLOSE, close_payload(CLOSE_TOO_BIG)))
        except ValueError as exc:
            self.ended = f'a malformed client frame ({exc})'
            self.client_writer.write(encode_frame(OP_CLOSE, close_payload(CLOSE_PROTOCOL_ERROR)))
        except (asyncio.IncompleteReadError, ConnectionError):
            pass

    async def _watch(self) -> None:
        timeout = self.gate.settings.stall_timeout
        while self.ended is None:
            await asyncio.sleep(WATCH_PERIOD_S)
            since = self.blocked_since
            if since is not None and time.monotonic() - since > timeout:
                self._behind(f'no progress for {timeout:g} s (a client that does not read)')

    def _behind(self, reason: str) -> None:
        """Give up on a client that stays behind (once)."""
        if self.ended is None:
            self.ended = reason
            self.behind = True
            self.gate.counters.slow_disconnects += 1

    async def run(self) -> str:
        """Relay until a side closes or the gate ends it; the reason, for the log line."""
        sending = asyncio.ensure_future(self._to_client())
        receiving = asyncio.ensure_future(self._from_client())
        tasks = {
            sending,
            receiving,
            asyncio.ensure_future(self._from_upstream()),
            asyncio.ensure_future(self._watch()),
        }
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            if self.ended is None and self.upstream_ended and sending not in done:
                # the server closed: hand over what is queued (its close frame is last)
                with contextlib.suppress(TimeoutError, ConnectionError):
                    await asyncio.wait_for(sending, FLUSH_TIMEOUT_S)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        if not self.upstream_ended:
            await self._close_upstream()
        self.up_writer.close()
        if self.stopping:
            with contextlib.suppress(ConnectionError, RuntimeError):
                self.client_writer.write(
                    encode_frame(OP_CLOSE, close_payload(CLOSE_GOING_AWAY, 'the view stops'))
                )
            self.client_writer.close()
        elif self.behind:
            # It does not read: a close would wait behind the unsent bytes for ever (the kernel
            # keeps them for the orphaned socket). A reset ends it now and frees them.
            sock = self.client_writer.get_extra_info('socket')
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack('ii', 1, 0))
            self.client_writer.transport.abort()
        else:
            if self.client_sent_close and not self.server_sent_close:
                # the SDK ends the stream without answering a close: answer it here
                with contextlib.suppress(ConnectionError, RuntimeError):
                    self.client_writer.write(encode_frame(OP_CLOSE, close_payload(CLOSE_NORMAL)))
            self.client_writer.close()
        self.gate.counters.queued_bytes -= self.queued
        self.queue.clear()
        return self._reason(sending)

    async def _close_upstream(self) -> None:
        """The close handshake with the SDK, so it never writes into a broken pipe: a close
        frame (unless the client's own went), then read until its close and end of stream
        (closing with unread bytes would reset the connection)."""
        with contextlib.suppress(ConnectionError, RuntimeError, TimeoutError):
            if not self.client_sent_close:
                self.up_writer.write(_masked_close(CLOSE_GOING_AWAY))

            async def discard() -> None:
                while await self.up_reader.read(1 << 16):
                    pass

            await asyncio.wait_for(discard(), FLUSH_TIMEOUT_S)

    def _reason(self, sending: asyncio.Future[None]) -> str:
        if self.ended is not None:
            return self.ended
        if self.client_sent_close:
            return 'closed by the client'
        if sending.done() and not sending.cancelled() and sending.exception() is not None:
            return 'client gone (connection lost)'
        if self.upstream_ended:
            return 'closed by the server'
        return 'client gone (no close frame)'


class Gate:
    """Listens on settings.host:port (bound here, so a taken port raises OSError at once)
    and serves on its own thread until close()."""

    def __init__(
        self,
        settings: GateSettings,
        log: Callable[[str], None],
        refuse: Callable[[str, str], None],
    ) -> None:
        self.settings = settings
        self.counters = GateCounters()
        self._log = log
        self._refuse = refuse
        family = socket.AF_INET6 if ':' in settings.host else socket.AF_INET
        self._socket = socket.create_server((settings.host, settings.port), family=family)
        self._loop = asyncio.new_event_loop()
        self._tasks: set[asyncio.Task[None]] = set()
        self._sessions: set[_Session] = set()
        self._server = self._loop.run_until_complete(
            asyncio.start_server(self._handle, sock=self._socket)
        )
        self._thread = threading.Thread(
            target=self._loop.run_forever, name='view-gate', daemon=True
        )
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._socket.getsockname()[1])

    def _refused(
        self, writer: asyncio.StreamWriter, label: str, kind: str, status: int, why: str
    ) -> None:
        """Count and log (throttled, with the client's address) and answer with the reason."""
        self.counters.refused[kind] = self.counters.refused.get(kind, 0) + 1
        self._refuse(f'ws_{kind}', f'{label}: {why}')
        with contextlib.suppress(ConnectionError, RuntimeError):
            writer.write(refusal_response(status, why))

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._tasks.add(task)
        peer = writer.get_extra_info('peername')
        label = f'{peer[0]}:{peer[1]}' if isinstance(peer, tuple) else str(peer)
        try:
            await self._serve(reader, writer, label)
        except asyncio.CancelledError:
            pass  # the gate closes: asyncio's own callback must not see the cancellation
        finally:
            writer.close()
            if task is not None:
                self._tasks.discard(task)

    async def _serve(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, label: str
    ) -> None:
        try:
            head = await asyncio.wait_for(reader.readuntil(b'\r\n\r\n'), HANDSHAKE_TIMEOUT_S)
        except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError) as exc:
            why = 'no complete request head' if not isinstance(exc, TimeoutError) else 'too slow'
            self._refused(writer, label, 'handshake', 400, why)
            return
        except ConnectionError:
            return
        try:
            request = parse_request(head[:-4])
            refusal = self.settings.rules.refusal(request)
            if refusal is not None:
                kind = 'token' if refusal[0] == 401 else 'origin_or_host'
                self._refused(writer, label, kind, refusal[0], refusal[1])
                return
            key = upgrade_key(request)
            subprotocol = choose_subprotocol(request)
        except HandshakeError as exc:
            self._refused(writer, label, 'handshake', exc.status, exc.reason)
            return
        if self.counters.clients >= self.settings.max_clients:
            why = f'{self.settings.max_clients} clients are connected (max_clients)'
            self._refused(writer, label, 'busy', 503, why)
            return
        try:
            upstream = await asyncio.open_connection('127.0.0.1', self.settings.upstream_port)
            up_reader, up_writer = upstream
            up_writer.write(
                (
                    f'GET / HTTP/1.1\r\nHost: 127.0.0.1:{self.settings.upstream_port}\r\n'
                    'Upgrade: websocket\r\nConnection: Upgrade\r\n'
                    f'Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n'
                    f'Sec-WebSocket-Protocol: {UPSTREAM_SUBPROTOCOL}\r\n\r\n'
                ).encode('ascii')
            )
            answer = await asyncio.wait_for(up_reader.readuntil(b'\r\n\r\n'), HANDSHAKE_TIMEOUT_S)
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError):
            self._refused(writer, label, 'upstream', 503, 'the view server does not answer')
            return
        if not answer.startswith(b'HTTP/1.1 101'):
            up_writer.close()
            status = answer.split(b'\r\n', 1)[0].decode('latin-1', 'replace')
            self._refused(writer, label, 'upstream', 503, f'the view server said {status}')
            return
        writer.write(upgrade_response(key, subprotocol))
        self.counters.clients += 1
        self.counters.clients_total += 1
        started = time.monotonic()
        session = _Session(self, label, (reader, writer), upstream)
        self._sessions.add(session)
        try:
            reason = await session.run()
        finally:
            self.counters.clients -= 1
            self._sessions.discard(session)
        self._log(
            f'client {label} ({subprotocol}) left after {time.monotonic() - started:.1f} s: '
            f'{reason}; {session.sent} frames sent, {session.dropped} dropped'
        )

    def close(self) -> None:
        """Stop listening, end every connection, stop the thread."""

        async def shut() -> None:
            self._server.close()
            for session in self._sessions:
                session.stop()
            tasks = list(self._tasks)
            if tasks:
                _, pending = await asyncio.wait(tasks, timeout=FLUSH_TIMEOUT_S + 1.0)
                for task in pending:
                    task.cancel()
                await asyncio.gather(*pending, return_exceptions=True)

        if self._loop.is_closed():
            return
        future = asyncio.run_coroutine_threadsafe(shut(), self._loop)
        with contextlib.suppress(TimeoutError, asyncio.CancelledError):
            future.result(timeout=FLUSH_TIMEOUT_S + 3.0)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5.0)
        self._loop.close()
