"""Raw vehicle peers over real UDP and TCP sockets on loopback and a real pty (serial).

Used by the link tests and by bench/bench_link_loss.py. A peer is the vehicle's end of the
link (system 1, component 1) without any of the link code under test: it sends heartbeats
while `beating`, records every frame it receives, can go silent (the channel stays), vanish
(the channel goes away: TCP connection and listener closed, pty master closed) and, for
UDP and TCP, come back on the same port.
"""

from __future__ import annotations

import os
import queue
import select
import socket
import threading
import time
import tty
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from delfly_hw_bridge.mavlink.framing import Frame, FrameEncoder, FrameParser

if TYPE_CHECKING:
    from delfly_hw_bridge.mavlink.supervision import LinkEvent, LinkState


def first_wanted(
    items: queue.Queue,
    wanted: Callable[[Any], bool],
    timeout: float,
    poll: float,
    before_each: Callable[[], None] | None = None,
) -> tuple[Any, float] | None:
    """The first item taken from `items` within timeout that is `wanted`, and the
    time.monotonic() it was taken at; None when none came. before_each runs before each get."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if before_each is not None:
            before_each()
        try:
            item = items.get(timeout=poll)
        except queue.Empty:
            continue
        if wanted(item):
            return item, time.monotonic()
    return None


class Peer:
    """The thread that beats and listens; subclasses own the channel."""

    kind = 'peer'
    url = ''

    def __init__(self, period: float = 0.2) -> None:
        self.period = period
        self.encoder = FrameEncoder(1, 1)
        self.parser = FrameParser(datagrams=self.kind == 'udp')
        self.frames: list[tuple[float, Frame]] = []
        self.beating = False
        self.last_heartbeat: float | None = None
        self.heartbeats_sent = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f'{self.kind}-peer', daemon=True)

    def start(self) -> Peer:
        """Start listening (and beating once `beating` is set)."""
        self._thread.start()
        return self

    def silent(self) -> float:
        """Stop the heartbeats; returns the time of the last one sent."""
        with self._lock:
            self.beating = False
            return self.last_heartbeat

    def beat(self) -> None:
        """Send heartbeats every `period` from now on."""
        with self._lock:
            self.beating = True

    def vanish(self) -> float:
        """Silent, and the channel goes away; returns the time of the last heartbeat."""
        with self._lock:
            self.beating = False
            self._close_channel()
            return self.last_heartbeat

    def come_back(self) -> None:
        """The channel returns (same port) and heartbeats resume."""
        with self._lock:
            self._open_channel()
            self.beating = True

    def close(self) -> None:
        """Stop the thread and release everything."""
        self._stop.set()
        self._thread.join(2.0)
        with self._lock:
            self._close_channel()

    def received(self, msg_type: str) -> list[tuple[float, Frame]]:
        """(arrival time, frame) of every frame of this type received so far."""
        with self._lock:
            return [(t, f) for t, f in self.frames if f.message.get_type() == msg_type]

    def heartbeat_bytes(self) -> bytes:
        """One HEARTBEAT of a flapping-wing vehicle, as on the wire."""
        return self.encoder.pack(self.encoder.codec.heartbeat_encode(16, 0, 0, 0, 4))

    def _run(self) -> None:
        next_beat = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                now = time.monotonic()
                if self.beating and now >= next_beat:
                    if self._send(self.heartbeat_bytes()):
                        self.last_heartbeat = now
                        self.heartbeats_sent += 1
                    next_beat = max(next_beat + self.period, now)
                readable = self._readable()
            if not readable:
                self._stop.wait(0.005)
                continue
            ready, _, _ = select.select(readable, [], [], 0.005)
            with self._lock:
                for item in ready:
                    if item not in self._readable():
                        continue  # closed by vanish() meanwhile
                    data = self._read(item)
                    now = time.monotonic()
                    for frame in self.parser.feed(data) if data else ():
                        self.frames.append((now, frame))

    # -- channel, called with the lock held ---------------------------------------------------

    def _open_channel(self) -> None:
        raise NotImplementedError

    def _close_channel(self) -> None:
        raise NotImplementedError

    def _readable(self) -> list:
        raise NotImplementedError

    def _read(self, item: Any) -> bytes:
        raise NotImplementedError

    def _send(self, data: bytes) -> bool:
        raise NotImplementedError


class UdpPeer(Peer):
    """Bound on 127.0.0.1; the link is `udpout` to it, replies go to whoever sent last."""

    kind = 'udp'

    def __init__(self, period: float = 0.2) -> None:
        super().__init__(period)
        self.sock: socket.socket | None = None
        self.port = 0
        self.link_address: tuple[str, int] | None = None
        self._open_channel()
        self.url = f'udpout:127.0.0.1:{self.port}'

    def _open_channel(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(('127.0.0.1', self.port))
        self.port = sock.getsockname()[1]
        self.sock = sock

    def _close_channel(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def _readable(self) -> list:
        return [self.sock] if self.sock is not None else []

    def _read(self, item: Any) -> bytes:
        try:
            data, self.link_address = item.recvfrom(65535)
        except OSError:
            return b''
        return data

    def _send(self, data: bytes) -> bool:
        if self.sock is None or self.link_address is None:
            return False  # the link's first heartbeat tells us where it is
        try:
            self.sock.sendto(data, self.link_address)
        except OSError:
            return False
        return True


class TcpPeer(Peer):
    """A TCP server on 127.0.0.1 (the vehicle or a WiFi bridge); the link is its client."""

    kind = 'tcp'

    def __init__(self, period: float = 0.2) -> None:
        super().__init__(period)
        self.listener: socket.socket | None = None
        self.conn: socket.socket | None = None
        self.port = 0
        self.accepted = 0
        self._open_channel()
        self.url = f'tcp:127.0.0.1:{self.port}'

    def _open_channel(self) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(('127.0.0.1', self.port))
        listener.listen(4)
        self.port = listener.getsockname()[1]
        self.listener = listener

    def _close_channel(self) -> None:
        for sock in (self.conn, self.listener):
            if sock is not None:
                sock.close()
        self.conn = self.listener = None

    def _readable(self) -> list:
        return [s for s in (self.listener, self.conn) if s is not None]

    def _read(self, item: Any) -> bytes:
        if item is self.listener:
            if self.conn is not None:
                self.conn.close()  # one client at a time: the newest wins
                self.conn = None
            try:
                self.conn, _ = item.accept()
            except OSError:
                return b''
            self.accepted += 1
            return b''
        try:
            data = item.recv(65536)
        except OSError:
            data = b''
        if not data and item is self.conn:
            self.conn.close()
            self.conn = None
        return data

    def _send(self, data: bytes) -> bool:
        if self.conn is None:
            return False
        try:
            self.conn.sendall(data)
        except OSError:
            return False
        return True


class SerialPeer(Peer):
    """The master side of a pty; the link opens the slave as `serial:/dev/pts/N:57600`.

    vanish() closes the master: the slave device disappears, as when a USB radio is pulled.
    """

    kind = 'serial'

    def __init__(self, period: float = 0.2) -> None:
        super().__init__(period)
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo or line editing before the link configures it
        self.url = f'serial:{os.ttyname(self._slave)}:57600'
        os.set_blocking(self.master, False)

    def _open_channel(self) -> None:
        raise NotImplementedError('a pty does not come back under the same name')

    def _close_channel(self) -> None:
        # The slave end we held (so the master never reads EIO) goes too.
        for fd in (self.master, self._slave):
            if fd is not None:
                os.close(fd)
        self.master = self._slave = None

    def _readable(self) -> list:
        return [self.master] if self.master is not None else []

    def _read(self, item: Any) -> bytes:
        try:
            return os.read(item, 65536)
        except OSError:  # EIO while no one holds the slave open
            return b''

    def _send(self, data: bytes) -> bool:
        if self.master is None:
            return False
        try:
            os.write(self.master, data)
        except OSError:
            return False
        return True


PEERS = {'udp': UdpPeer, 'tcp': TcpPeer, 'serial': SerialPeer}


class LossRun:
    """One link-loss measurement: a GCS link (default 2 s timeout) watching a peer go away."""

    def __init__(self, kind: str, how: str, **config: float) -> None:
        # Imported here so the module stays importable for anything that only needs peers.
        import queue

        from delfly_hw_bridge.mavlink.link import LinkConfig, MavlinkLink

        self.kind, self.how = kind, how
        self.peer = PEERS[kind]().start()
        self.events = queue.Queue()
        self.link = MavlinkLink(
            LinkConfig(self.peer.url, target_system=1, heartbeat_component=1, **config),
            lambda frame: None,
            self.events.put,
        )
        self.samples: list[tuple[float, str, str, float | None]] = []
        self.last_heartbeat = 0.0
        self.cut = 0.0
        self.lost_event = None
        self.lost_seen = None

    def wait(self, state: LinkState, timeout: float) -> tuple[LinkEvent | None, float | None]:
        """The first event of `state` within timeout and when it was seen, else (None, None)."""
        found = first_wanted(self.events, lambda e: e.state is state, timeout, 0.02, self.sample)
        return (None, None) if found is None else found

    def sample(self) -> None:
        """What diagnostics would say right now."""
        stats = self.link.stats()
        self.samples.append(
            (time.monotonic(), stats.summary, stats.transport_state, stats.since_heartbeat)
        )

    def run(self, settle: float = 0.6, timeout: float = 4.0) -> float | None:
        """Connect, let heartbeats flow, cut them; seconds from the last heartbeat to LOST."""
        from delfly_hw_bridge.mavlink.supervision import LinkState

        self.link.start()
        self.peer.beat()
        connected, _ = self.wait(LinkState.CONNECTED, 5.0)
        if connected is None:
            raise AssertionError(f'{self.kind}: the link never connected')
        time.sleep(settle)
        self.last_heartbeat = self.peer.vanish() if self.how == 'vanish' else self.peer.silent()
        self.cut = time.monotonic()
        self.samples.clear()
        self.lost_event, self.lost_seen = self.wait(LinkState.LOST, timeout)
        if self.lost_seen is None:
            return None
        return self.lost_seen - self.last_heartbeat

    def close(self) -> None:
        """Stop the link and the peer."""
        self.link.stop()
        self.peer.close()
