"""A supervised MAVLink link: one I/O thread reads, supervises, reconnects and runs timers.

The owner (a ROS node or the emulator) never touches sockets: it gets decoded frames and link
events through callbacks on the I/O thread, and sends through a thread-safe `send`.

The supervision never sleeps: every turn of the I/O loop checks the heartbeat timeout and
runs the timers, whether the transport is open, connecting or down, and no turn takes much
longer than `poll_interval` + `receive_budget`. A turn drains what the OS has buffered
(bounded) into a backlog, then hands frames on from the oldest for `receive_budget`
seconds; the rest waits for the next turn. The backlog is bounded in bytes: under a flood
its oldest chunks are only searched for heartbeats and otherwise shed, counted
(`shed_reads`, `shed_bytes`). So the receive path cannot fall behind by more than
`max_backlog_bytes`, a heartbeat is never starved, and a short burst on a busy machine is
delayed, never shed.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from .dialect import MAVLink, MAVLinkMessage, mavlink2
from .framing import Frame, FrameEncoder, FrameParser
from .signing import SignatureVerifier
from .supervision import HeartbeatSupervisor, LinkEvent, LinkState
from .transport import (
    Transport,
    TransportError,
    UdpTransport,
    make_transport,
    parse_link_url,
)

_LOG = logging.getLogger('delfly_hw_bridge.link')
HANDLER_LOG_PERIOD_S = 5.0  # a flood of rejected frames logs one line per period
# Errors a frame handler may raise on odd but well-formed input; they are counted, not fatal.
HANDLER_ERRORS = (ValueError, TypeError, KeyError, IndexError, ArithmeticError)


@dataclass
class _Periodic:
    """One task of add_periodic: its period, when it is next due, and what it runs."""

    period: float
    due: float
    callback: Callable[[float], None]


@dataclass
class LinkConfig:
    """Everything that defines one end of a link; the key is kept out of repr and logs."""

    url: str
    system_id: int = 255
    component_id: int = 190
    target_system: int = 1
    heartbeat_component: int = 0  # 0: a heartbeat from any component of the target counts
    heartbeat_timeout: float = 2.0
    reconnect_interval: float = 1.0
    heartbeat_period: float = 1.0
    heartbeat_type: int = mavlink2.MAV_TYPE_GCS
    heartbeat_autopilot: int = mavlink2.MAV_AUTOPILOT_INVALID
    signing_key: bytes | None = field(default=None, repr=False)
    signing_link_id: int = 0
    poll_interval: float = 0.02
    extra_components: tuple[int, ...] = ()  # more senders on this link (e.g. a camera board)
    # Time per I/O turn for handing frames on; what is left waits in the backlog.
    receive_budget: float = 0.01
    # Received bytes waiting to be handed on; beyond this the oldest are shed (heartbeats
    # still found): a fraction of a second of the bridge's handling (docs/results.md).
    max_backlog_bytes: int = 1 << 16
    # UDP SO_RCVBUF asked for (the kernel caps it at net.core.rmem_max); 0: OS default.
    receive_buffer: int = 4 << 20
    # One turn takes at most this much from the OS (the rest waits for the next turn).
    max_batch_bytes: int = 1 << 18
    max_batch_reads: int = 2048

    def validate(self) -> None:
        """Raise ValueError on ids or times that MAVLink or the supervisor cannot use."""
        for name in ('system_id', 'component_id', 'target_system', 'heartbeat_component'):
            value = getattr(self, name)
            if not 0 <= value <= 255:
                raise ValueError(f'{name} must be 0..255, got {value}')
        if self.system_id == 0:
            raise ValueError('system_id 0 is the broadcast id and cannot be ours')
        for name in (
            'heartbeat_timeout',
            'reconnect_interval',
            'heartbeat_period',
            'poll_interval',
            'receive_budget',
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f'{name} must be positive')
        if min(self.max_batch_bytes, self.max_batch_reads, self.max_backlog_bytes) < 1:
            raise ValueError('batch and backlog limits must be positive')
        if self.receive_buffer < 0:
            raise ValueError('receive_buffer must be >= 0')
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError('signing key must be 32 bytes')
        parse_link_url(self.url)


class TransportState:
    """Whether bytes can flow: never opened yet, lost and being re-opened, or open."""

    DISCONNECTED = 'disconnected'
    RECONNECTING = 'reconnecting'
    CONNECTED = 'connected'


@dataclass
class LinkStats:
    """Snapshot for diagnostics."""

    state: LinkState
    transport_state: str
    since_heartbeat: float | None  # seconds since the last heartbeat, None: none yet
    counters: dict[str, int]
    foreign_system: int
    reopens: int
    transport_errors: int
    handler_errors: int
    packets_sent: int
    send_failures: int
    losses: int
    recoveries: int
    last_loss_detection: float | None  # seconds from the last heartbeat to the LOST event
    shed_reads: int  # reads (UDP: datagrams) the backlog bound made us skip but heartbeats
    receive_drops: int | None  # dropped by the OS before we read them; None: cannot tell

    @property
    def summary(self) -> str:
        """One honest word: connected only while heartbeats arrive AND the transport is up."""
        if self.state is LinkState.CONNECTED and self.transport_state != 'connected':
            return 'reconnecting'
        return self.state.value


class MavlinkLink:
    """Owns transport, framer, encoder and supervisor; all I/O runs on its own thread."""

    def __init__(
        self,
        config: LinkConfig,
        on_frame: Callable[[Frame], None],
        on_event: Callable[[LinkEvent], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        transport: Transport | None = None,
    ) -> None:
        config.validate()
        self.config = config
        self._on_frame = on_frame
        self._on_event = on_event
        self._clock = clock
        self._transport = transport or make_transport(
            parse_link_url(config.url), config.receive_buffer
        )
        verifier = SignatureVerifier(config.signing_key) if config.signing_key else None
        self._parser = FrameParser(verifier, datagrams=isinstance(self._transport, UdpTransport))
        self._encoder = FrameEncoder(
            config.system_id, config.component_id, config.signing_key, config.signing_link_id
        )
        self._extra_encoders = {
            component: FrameEncoder(
                config.system_id, component, config.signing_key, config.signing_link_id
            )
            for component in config.extra_components
        }
        self._supervisor = HeartbeatSupervisor(config.heartbeat_timeout)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._periodic: list[_Periodic] = []
        self._foreign = 0
        self._reopens = 0
        self._transport_errors = 0
        self._handler_errors = 0
        self._handler_logged_at = -math.inf
        self._sent = 0
        self._send_failures = 0
        self._last_loss_detection: float | None = None
        self._backlog: collections.deque[bytes] = collections.deque()
        self._backlog_bytes = 0
        self._shed_reads = 0
        self._ever_open = False
        self._next_reopen = 0.0
        self._opened_once = threading.Event()
        self.add_periodic(config.heartbeat_period, self._send_heartbeat)

    # -- public API ---------------------------------------------------------------------------

    def add_periodic(self, period: float, callback: Callable[[float], None]) -> None:
        """Run callback(now) every period seconds on the I/O thread (call before start)."""
        if not period > 0:
            raise ValueError('period must be positive')
        self._periodic.append(_Periodic(period, 0.0, callback))

    def start(self, wait_open: float = 2.0) -> None:
        """Start the I/O thread and wait (bounded) for the first open attempt."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='mavlink-link', daemon=True)
        self._thread.start()
        self._opened_once.wait(wait_open)

    def stop(self, timeout: float = 2.0) -> None:
        """Stop and join the I/O thread, then close the transport."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        with self._lock:
            self._transport.close()

    def send(
        self, build: Callable[[MAVLink], MAVLinkMessage], component_id: int | None = None
    ) -> bool:
        """Encode build(codec) and write it; False (and counted) when the link cannot send.

        component_id picks one of config.extra_components as the sender (default: ours).
        """
        encoder = self._encoder if component_id is None else self._extra_encoders[component_id]
        with self._lock:
            try:
                data = encoder.pack(build(encoder.codec))
                if not self._transport.is_open:
                    self._send_failures += 1
                    return False
                self._transport.write(data)
            except TransportError as exc:
                self._send_failures += 1
                _LOG.debug('send failed: %s', exc)
                return False
            self._sent += 1
            return True

    def send_raw(self, data: bytes) -> bool:
        """Write bytes as they are (tests inject garbage and forged frames this way)."""
        with self._lock:
            try:
                self._transport.write(data)
            except TransportError:
                self._send_failures += 1
                return False
            return True

    @property
    def connected(self) -> bool:
        """True while heartbeats from the target arrive in time."""
        return self._supervisor.connected

    @property
    def state(self) -> LinkState:
        """Current supervision state."""
        return self._supervisor.state

    @property
    def transport(self) -> Transport:
        """The transport (for its bound port in tests and diagnostics)."""
        return self._transport

    @property
    def transport_state(self) -> str:
        """TransportState of the transport right now."""
        if self._transport.is_open:
            return TransportState.CONNECTED
        return TransportState.RECONNECTING if self._ever_open else TransportState.DISCONNECTED

    def stats(self) -> LinkStats:
        """A consistent snapshot of every counter."""
        last = self._supervisor.last_heartbeat
        return LinkStats(
            state=self._supervisor.state,
            transport_state=self.transport_state,
            since_heartbeat=None if last is None else max(0.0, self._clock() - last),
            counters=self._parser.counters.as_dict(),
            foreign_system=self._foreign,
            reopens=self._reopens,
            transport_errors=self._transport_errors,
            handler_errors=self._handler_errors,
            packets_sent=self._sent,
            send_failures=self._send_failures,
            losses=self._supervisor.losses,
            recoveries=self._supervisor.recoveries,
            last_loss_detection=self._last_loss_detection,
            shed_reads=self._shed_reads,
            receive_drops=self._transport.receive_drops,
        )

    # -- I/O thread -----------------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            self._turn()

    def _turn(self) -> None:
        """One turn of the I/O loop; supervision and timers run whatever the transport does."""
        cfg = self.config
        transport = self._transport
        was_open = transport.is_open
        if not (was_open or transport.connecting):
            self._try_open(self._clock())
        if transport.is_open or transport.connecting:
            try:
                chunks = transport.read_batch(
                    0.0 if self._backlog else cfg.poll_interval,
                    cfg.max_batch_bytes,
                    cfg.max_batch_reads,
                )
            except TransportError as exc:
                chunks = []
                self._transport_errors += 1
                _LOG.warning('transport failed, reconnecting: %s', exc)
                with self._lock:
                    transport.close()
                self._end_stream()
            if transport.is_open and not was_open:
                self._ever_open = True
                self._reopens += 1  # opened now, or a pending connect completed
            if transport.is_open or not transport.connecting:
                self._opened_once.set()
            self._receive(chunks)
        else:
            self._opened_once.set()
            self._receive([])  # what arrived before the transport went down
            if not self._backlog:
                wait = min(cfg.poll_interval, max(0.0, self._next_reopen - self._clock()))
                self._stop.wait(wait)
        now = self._clock()
        self._supervise(now)
        self._run_periodic(now)
        self._maintain(now)

    def _receive(self, chunks: list[bytes]) -> None:
        """Queue what was read, shed the oldest beyond the bound, hand on for the budget."""
        for chunk in chunks:
            self._backlog.append(chunk)
            self._backlog_bytes += len(chunk)
        while self._backlog_bytes > self.config.max_backlog_bytes:
            chunk = self._backlog.popleft()
            self._backlog_bytes -= len(chunk)
            self._shed_reads += 1
            for frame in self._parser.feed(chunk, heartbeats_only=True):
                self._dispatch(frame)
        deadline = self._clock() + self.config.receive_budget
        while self._backlog and self._clock() < deadline:
            chunk = self._backlog.popleft()
            self._backlog_bytes -= len(chunk)
            for frame in self._parser.feed(chunk):
                self._dispatch(frame)

    def _end_stream(self) -> None:
        """The connection is gone: parse what it delivered, then settle the parser's rest.

        A stream's last frame cannot be confirmed by a follower, and its partial bytes must
        not be glued to the next connection's first frame.
        """
        while self._backlog:
            chunk = self._backlog.popleft()
            self._backlog_bytes -= len(chunk)
            for frame in self._parser.feed(chunk):
                self._dispatch(frame)
        for frame in self._parser.end_of_stream():
            self._dispatch(frame)

    def _try_open(self, now: float) -> bool:
        if now < self._next_reopen:
            return False
        self._next_reopen = now + self.config.reconnect_interval
        with self._lock:
            try:
                self._transport.open()
            except TransportError as exc:
                self._transport_errors += 1
                _LOG.warning('cannot open link %s: %s', self.config.url, exc)
                return False
        return True

    def _dispatch(self, frame: Frame) -> None:
        if frame.system_id != self.config.target_system:
            self._foreign += 1
            return
        if frame.message.get_msgId() == mavlink2.MAVLINK_MSG_ID_HEARTBEAT and (
            self.config.heartbeat_component in (0, frame.component_id)
        ):
            self._emit(self._supervisor.heartbeat(self._clock()))
        try:
            self._on_frame(frame)
        except HANDLER_ERRORS as exc:
            self._handler_errors += 1
            now = time.monotonic()
            if now - self._handler_logged_at >= HANDLER_LOG_PERIOD_S:  # one line per period
                self._handler_logged_at = now
                _LOG.warning(
                    'frame handler rejected %s: %s (%d rejected so far; counted as '
                    'handler_errors)',
                    frame.message.get_type(),
                    exc,
                    self._handler_errors,
                )

    def _supervise(self, now: float) -> None:
        event = self._supervisor.poll(now)
        if event is not None:
            self._last_loss_detection = event.since_heartbeat
            self._emit(event)

    def _maintain(self, now: float) -> None:
        """While lost, re-open every reconnect_interval (after this turn's timers have sent).

        Serial re-open / socket re-bind: the device may have been unplugged or the address
        may have changed under us. The new transport is opened at once, so a UDP or serial
        link can go on sending the safe stop.
        """
        if (
            self._supervisor.state is LinkState.LOST
            and self._transport.is_open
            and now >= self._next_reopen
        ):
            with self._lock:
                self._transport.close()
            self._try_open(now)
            if self._transport.is_open:
                self._reopens += 1

    def _run_periodic(self, now: float) -> None:
        for task in self._periodic:
            period, due = task.period, task.due
            if now < due:
                continue
            task.due = now + period if now - due > period else due + period
            try:
                task.callback(now)
            except HANDLER_ERRORS as exc:
                self._handler_errors += 1
                _LOG.warning('periodic task failed: %s', exc)

    def _emit(self, event: LinkEvent | None) -> None:
        if event is None:
            return
        if event.state is LinkState.LOST:
            _LOG.warning('link lost: no heartbeat for %.2f s', event.since_heartbeat)
        else:
            _LOG.info('link connected')
        if self._on_event is not None:
            self._on_event(event)

    def _send_heartbeat(self, now: float) -> None:
        del now
        self.send(
            lambda codec: codec.heartbeat_encode(
                self.config.heartbeat_type,
                self.config.heartbeat_autopilot,
                0,
                0,
                mavlink2.MAV_STATE_ACTIVE,
            )
        )
