"""Byte transports for the link: UDP (in/out), TCP client and serial, all with read timeouts.

No call blocks the link's I/O thread for longer than the read timeout it is given: the TCP
connect is non-blocking (finished by later reads), so heartbeat supervision keeps running
while a transport is down or reconnecting.

Serial uses termios directly (POSIX), so no pyserial is needed; it also works on a pty,
which is how it is tested.

Receive-side drops, what each transport can tell (`receive_drops`):

- UDP: the kernel drops datagrams when the socket buffer is full; Linux counts them per
  socket and hands the count over with every datagram (SO_RXQ_OVFL ancillary data).
- TCP: nothing is dropped on the receiving side; a slow reader makes the kernel stop the
  sender (flow control), so a backlog shows as delay, not loss. None.
- serial: a UART overrun loses bytes without telling the reader; some drivers count them
  (TIOCGICOUNT), a pty does not. None; lost bytes show as CRC errors and sequence gaps.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import termios
import time
import tty
from abc import ABC, abstractmethod
from dataclasses import dataclass

from ..errors import HwBridgeError

_UDP_MAX = 65535
# Linux: setsockopt(SOL_SOCKET, SO_RXQ_OVFL, 1) makes recvmsg report the socket's drop count.
SO_RXQ_OVFL = getattr(socket, 'SO_RXQ_OVFL', 40)
_OVFL_ANCILLARY = socket.CMSG_SPACE(4)


class TransportError(HwBridgeError):
    """The transport could not be opened, or failed while in use (the link reconnects)."""


class LinkUrlError(HwBridgeError, ValueError):
    """A link description that cannot be parsed."""


@dataclass(frozen=True)
class LinkUrl:
    """Parsed link description.

    Forms: ``udpin:HOST:PORT`` (bind, reply to whoever sent last), ``udpout:HOST:PORT``
    (bind an ephemeral port, send to HOST:PORT), ``udp:LHOST:LPORT:RHOST:RPORT`` (both fixed),
    ``tcp:HOST:PORT`` (client), ``serial:DEVICE:BAUD``.
    """

    kind: str
    local_host: str = ''
    local_port: int = 0
    remote_host: str = ''
    remote_port: int = 0
    device: str = ''
    baud: int = 0


def parse_link_url(url: str) -> LinkUrl:
    """Parse a link description; raises LinkUrlError with the expected forms otherwise."""
    kind, _, rest = url.strip().partition(':')
    parts = rest.split(':') if rest else []
    try:
        if kind == 'udpin' and len(parts) == 2:
            return LinkUrl('udpin', local_host=parts[0], local_port=_port(parts[1]))
        if kind == 'udpout' and len(parts) == 2:
            return LinkUrl(
                'udpout', local_host='0.0.0.0', remote_host=parts[0], remote_port=_port(parts[1])
            )
        if kind == 'udp' and len(parts) == 4:
            return LinkUrl(
                'udp',
                local_host=parts[0],
                local_port=_port(parts[1]),
                remote_host=parts[2],
                remote_port=_port(parts[3]),
            )
        if kind == 'tcp' and len(parts) == 2:
            return LinkUrl('tcp', remote_host=parts[0], remote_port=_port(parts[1]))
        if kind == 'serial' and len(parts) == 2:
            baud = int(parts[1])
            if baud not in _BAUD_RATES:
                raise LinkUrlError(f'unsupported baud rate {baud}')
            return LinkUrl('serial', device=parts[0], baud=baud)
    except ValueError as exc:
        raise LinkUrlError(f'bad link {url!r}: {exc}') from exc
    raise LinkUrlError(
        f'bad link {url!r}; expected udpin:HOST:PORT, udpout:HOST:PORT, '
        'udp:LHOST:LPORT:RHOST:RPORT, tcp:HOST:PORT or serial:DEVICE:BAUD'
    )


def _port(text: str) -> int:
    port = int(text)
    if not 0 <= port <= 65535:
        raise ValueError(f'port {port} out of range')
    return port


class Transport(ABC):
    """A reopenable byte pipe: read() gives b'' on timeout, raises TransportError on failure."""

    @abstractmethod
    def open(self) -> None:
        """Open or re-open (re-bind, re-connect) the underlying device or socket."""

    @abstractmethod
    def close(self) -> None:
        """Release the device or socket; safe to call twice."""

    @abstractmethod
    def read(self, timeout: float) -> bytes:
        """Wait at most timeout seconds for data."""

    @abstractmethod
    def write(self, data: bytes) -> None:
        """Send bytes; a transport with no known peer yet silently drops them."""

    @property
    def is_open(self) -> bool:
        """Whether open() succeeded and close() was not called since."""
        return False

    @property
    def connecting(self) -> bool:
        """An open() still under way (a TCP connect); read() finishes or fails it."""
        return False

    @property
    def receive_drops(self) -> int | None:
        """Data the OS dropped on reception since creation, None where it cannot tell."""
        return None

    def read_batch(self, timeout: float, max_bytes: int, max_reads: int) -> list[bytes]:
        """Wait at most timeout for data, then take what is already waiting (bounded).

        Draining the OS buffer in one go keeps it from overflowing under a flood; the
        bounds keep one batch from growing without limit.
        """
        chunks: list[bytes] = []
        total = 0
        data = self.read(timeout)
        while data:
            chunks.append(data)
            total += len(data)
            if total >= max_bytes or len(chunks) >= max_reads:
                break
            try:
                data = self.read(0.0)
            except TransportError:
                break  # keep what was read; the failure shows again on the next read
        return chunks


class _SocketTransport(Transport):
    """What the UDP and TCP transports share: one socket, opened, waited on and closed."""

    _kind = 'socket'
    _sock: socket.socket | None = None

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _require(self) -> socket.socket:
        if self._sock is None:
            raise TransportError(f'{self._kind} transport is not open')
        return self._sock

    def _wait_readable(self, timeout: float) -> socket.socket | None:
        """The socket once it has data, None after `timeout` seconds without."""
        sock = self._require()
        ready, _, _ = select.select([sock], [], [], timeout)
        return sock if ready else None


class UdpTransport(_SocketTransport):
    """UDP socket; re-binds the same port on reopen so the peer keeps reaching us."""

    _kind = 'UDP'

    def __init__(self, url: LinkUrl, receive_buffer: int = 0) -> None:
        """receive_buffer: SO_RCVBUF to ask for, bytes (0: the OS default)."""
        self._url = url
        self._receive_buffer = receive_buffer
        self._sock: socket.socket | None = None
        self._bound_port = url.local_port
        self._peer: tuple[str, int] | None = (
            (url.remote_host, url.remote_port) if url.remote_host else None
        )
        self._drops_closed = 0  # drops counted by sockets closed since (re-binds)
        self._drops_socket: int | None = None  # this socket's SO_RXQ_OVFL count
        self._ancillary: (
            list[tuple[int, int, bytes]] | tuple[()]
        ) = ()  # of the latest datagram, not parsed yet

    @property
    def receive_drops(self) -> int | None:
        if self._drops_socket is None:
            return None
        self._take_drop_count()
        return self._drops_closed + self._drops_socket

    def _take_drop_count(self) -> None:
        """The socket's drop count as of the latest datagram (each one carries it)."""
        ancillary, self._ancillary = self._ancillary, ()
        for level, kind, value in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(value) >= 4:
                # The count only grows; max() keeps it so if two threads race here.
                count = struct.unpack('=I', value[:4])[0]
                self._drops_socket = max(self._drops_socket or 0, count)

    @property
    def receive_buffer(self) -> int:
        """SO_RCVBUF as the kernel granted it (capped by net.core.rmem_max), 0 when closed."""
        if self._sock is None:
            return 0
        return self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)

    @property
    def local_port(self) -> int:
        """The bound port (the OS-chosen one when 0 was asked for)."""
        return self._bound_port

    def open(self) -> None:
        self.close()
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if self._receive_buffer > 0:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._receive_buffer)
            sock.bind((self._url.local_host or '0.0.0.0', self._bound_port))
        except OSError as exc:
            raise TransportError(
                f'cannot bind UDP {self._url.local_host}:{self._bound_port}'
            ) from exc
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            self._drops_socket = 0 if self._drops_socket is None else self._drops_socket
        except OSError:
            pass  # not Linux: the drop count stays unknown (None)
        sock.setblocking(False)
        self._bound_port = sock.getsockname()[1]
        self._sock = sock

    def close(self) -> None:
        if self._drops_socket is not None:
            self._take_drop_count()
            self._drops_closed += self._drops_socket
            self._drops_socket = 0
        super().close()

    def read(self, timeout: float) -> bytes:
        try:
            sock = self._wait_readable(timeout) if timeout > 0 else self._require()
            if sock is None:
                return b''
            data, ancillary, _, sender = sock.recvmsg(_UDP_MAX, _OVFL_ANCILLARY)
        except (BlockingIOError, ConnectionRefusedError):
            # Nothing waiting, or ICMP port unreachable from an earlier send (no peer yet).
            return b''
        except OSError as exc:
            raise TransportError('UDP receive failed') from exc
        if ancillary:
            self._ancillary = ancillary  # parsed when asked for: this is the hot path
        if self._url.kind == 'udpin':
            self._peer = sender
        return data

    def write(self, data: bytes) -> None:
        sock = self._require()
        if self._peer is None:
            return
        try:
            sock.sendto(data, self._peer)
        except (ConnectionRefusedError, BlockingIOError):
            return
        except OSError as exc:
            raise TransportError('UDP send failed') from exc


class TcpTransport(_SocketTransport):
    """TCP client (e.g. SITL or a WiFi bridge); reconnects on reopen.

    open() only starts the connect (non-blocking); read() completes it, so an unreachable
    peer never holds the I/O thread for the connect timeout.
    """

    _kind = 'TCP'

    def __init__(self, url: LinkUrl, connect_timeout: float = 2.0) -> None:
        self._url = url
        self._timeout = connect_timeout
        self._sock: socket.socket | None = None
        self._pending: socket.socket | None = None
        self._connect_deadline = 0.0

    @property
    def connecting(self) -> bool:
        return self._pending is not None

    def open(self) -> None:
        self.close()
        address = (self._url.remote_host, self._url.remote_port)
        try:
            infos = socket.getaddrinfo(*address, type=socket.SOCK_STREAM)
            family, kind, proto, _, target = infos[0]
            sock = socket.socket(family, kind, proto)
        except OSError as exc:
            raise TransportError(f'cannot connect TCP {address[0]}:{address[1]}') from exc
        sock.setblocking(False)
        code = sock.connect_ex(target)
        if code not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            sock.close()
            raise TransportError(
                f'cannot connect TCP {address[0]}:{address[1]}: {os.strerror(code)}'
            )
        self._pending = sock
        self._connect_deadline = time.monotonic() + self._timeout
        if code == 0:
            self._established()

    def close(self) -> None:
        if self._pending is not None:
            self._pending.close()
            self._pending = None
        super().close()

    def _established(self) -> None:
        sock, self._pending = self._pending, None
        assert sock is not None, 'called only while a connect is pending'
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock

    def _finish_connect(self, timeout: float) -> None:
        """Wait (at most timeout) for the pending connect; raise TransportError if it failed."""
        sock = self._pending
        assert sock is not None, 'called only while a connect is pending'
        _, ready, _ = select.select([], [sock], [], timeout)
        if ready:
            code = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if code == 0:
                self._established()
                return
            self.close()
            raise TransportError(
                f'cannot connect TCP {self._url.remote_host}:{self._url.remote_port}: '
                f'{os.strerror(code)}'
            )
        if time.monotonic() >= self._connect_deadline:
            self.close()
            raise TransportError(
                f'TCP connect to {self._url.remote_host}:{self._url.remote_port} timed out'
            )

    def read(self, timeout: float) -> bytes:
        if self._pending is not None:
            self._finish_connect(timeout)
            return b''
        try:
            sock = self._wait_readable(timeout)
            if sock is None:
                return b''
            data = sock.recv(4096)  # small reads: the backlog bound works per read
        except BlockingIOError:
            return b''
        except OSError as exc:
            raise TransportError('TCP receive failed') from exc
        if not data:
            raise TransportError('TCP peer closed the connection')
        return data

    def write(self, data: bytes) -> None:
        sock = self._require()
        view = memoryview(data)
        try:
            while view:
                view = view[sock.send(view) :]
        except BlockingIOError:
            # Send buffer full (the peer stopped reading): dropping beats blocking the thread.
            return
        except OSError as exc:
            raise TransportError('TCP send failed') from exc


_BAUD_RATES = {
    rate: getattr(termios, f'B{rate}')
    for rate in (
        9600,
        19200,
        38400,
        57600,
        115200,
        230400,
        460800,
        500000,
        921600,
        1000000,
        1500000,
        2000000,
        3000000,
    )
    if hasattr(termios, f'B{rate}')
}


class SerialTransport(Transport):
    """Raw 8N1 serial port through termios; re-opens the device after unplugging."""

    def __init__(self, url: LinkUrl) -> None:
        self._url = url
        self._fd: int | None = None

    @property
    def is_open(self) -> bool:
        return self._fd is not None

    def open(self) -> None:
        self.close()
        try:
            fd = os.open(self._url.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise TransportError(f'cannot open serial device {self._url.device!r}') from exc
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = _BAUD_RATES[self._url.baud]
            attrs[4] = speed
            attrs[5] = speed
            attrs[2] |= termios.CLOCAL | termios.CREAD
            attrs[2] &= ~getattr(termios, 'CRTSCTS', 0)
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(fd)
            raise TransportError(f'cannot configure serial device {self._url.device!r}') from exc
        self._fd = fd

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def read(self, timeout: float) -> bytes:
        fd = self._require()
        try:
            ready, _, _ = select.select([fd], [], [], timeout)
            if not ready:
                return b''
            data = os.read(fd, 4096)
        except BlockingIOError:
            return b''
        except OSError as exc:
            raise TransportError('serial read failed') from exc
        if not data:
            raise TransportError('serial device closed')
        return data

    def write(self, data: bytes) -> None:
        fd = self._require()
        view = memoryview(data)
        try:
            while view:
                written = os.write(fd, view)
                view = view[written:]
        except BlockingIOError:
            # Output buffer full: dropping is better than blocking the I/O thread.
            return
        except OSError as exc:
            raise TransportError('serial write failed') from exc

    def _require(self) -> int:
        if self._fd is None:
            raise TransportError('serial transport is not open')
        return self._fd


def make_transport(url: LinkUrl, receive_buffer: int = 0) -> Transport:
    """The transport for a parsed link description (receive_buffer: UDP SO_RCVBUF)."""
    if url.kind in ('udpin', 'udpout', 'udp'):
        return UdpTransport(url, receive_buffer)
    if url.kind == 'tcp':
        return TcpTransport(url)
    return SerialTransport(url)
