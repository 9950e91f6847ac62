"""Byte stream → validated MAVLink frames, with resynchronisation and counters.

pymavlink's own parser trusts a frame's length byte: when the CRC fails it drops the whole
claimed length, so a garbage byte that looks like a start marker can swallow the valid frames
behind it. This framer checks the CRC (with the message's CRC_EXTRA) before it consumes a
frame and, on failure, skips one byte only and searches again, so valid frames survive.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, fields

from .dialect import (
    HEADER_LEN_V1,
    HEADER_LEN_V2,
    IFLAG_SIGNED,
    MESSAGE_TYPES,
    PROTOCOL_MARKER_V1,
    PROTOCOL_MARKER_V2,
    SIGNATURE_LEN,
    MAVError,
    MAVLink,
    MAVLinkMessage,
    new_codec,
    x25crc,
)
from .signing import SignatureVerifier, signing_timestamp_now

_START = re.compile(b'[\xfd\xfe]')
# A header that may start a HEARTBEAT (message id 0): v2 magic, length 1..9, incompat 0 or
# signed, 4 bytes (compat, seq, system, component), id 0 0 0; or v1 magic, length 9, id 0.
_HEARTBEAT_HEADER = re.compile(
    b'\xfd[\x01-\x09][\x00\x01].{4}\x00\x00\x00|\xfe\x09.{3}\x00', re.DOTALL
)
# A partial frame can never be longer than this; anything beyond is stale garbage.
_MAX_FRAME = HEADER_LEN_V2 + 255 + 2 + SIGNATURE_LEN
# An unknown-id candidate also waits for the frames after it (a run of unknown frames ends in
# a verifiable one); bounded so memory stays bounded.
_MAX_PENDING = 16 * _MAX_FRAME


@dataclass
class FrameCounters:
    """What the framer saw; every rejected byte or frame lands in exactly one counter."""

    bytes_received: int = 0
    frames_ok: int = 0
    garbage_bytes: int = 0
    bad_crc: int = 0
    bad_header: int = 0
    unknown_messages: int = 0
    decode_errors: int = 0
    unsigned_refused: int = 0
    bad_signature_refused: int = 0
    replay_refused: int = 0
    dropped_messages: int = 0
    shed_bytes: int = 0  # skipped unparsed under overload (feed(heartbeats_only=True))

    def as_dict(self) -> dict[str, int]:
        """Plain mapping for diagnostics."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class Frame:
    """One decoded inbound message with the header facts the link needs."""

    message: MAVLinkMessage
    system_id: int
    component_id: int
    sequence: int
    signed: bool


class FrameParser:
    """Feeds bytes in, yields decoded messages; never raises on bad input."""

    def __init__(self, verifier: SignatureVerifier | None = None, datagrams: bool = False) -> None:
        """datagrams=True: each feed() is one whole UDP datagram, so frames never span feeds."""
        self.counters = FrameCounters()
        self._datagrams = datagrams
        self._datagram_end = False
        self._buffer = bytearray()
        self._verifier = verifier
        self._codec = new_codec(0, 0)
        self._last_sequence: dict[tuple[int, int], int] = {}
        self._confirmed: set[int] = set()  # starts of unknown frames a verified run confirmed

    def feed(self, data: bytes, heartbeats_only: bool = False) -> list[Frame]:
        """Append received bytes and return every complete valid frame, in order.

        heartbeats_only: overload mode; only HEARTBEAT frames are checked and decoded, the
        bytes around them are skipped unparsed (counted in shed_bytes). This costs a regex
        scan instead of a CRC per frame, so a flood cannot starve the link supervision.
        """
        self.counters.bytes_received += len(data)
        if (
            heartbeats_only
            and self._datagrams
            and not self._buffer
            and _HEARTBEAT_HEADER.search(data) is None
        ):
            # The overload fast path: a datagram without a heartbeat is skipped whole.
            self.counters.shed_bytes += len(data)
            self._last_sequence.clear()
            return []
        self._buffer += data
        self._datagram_end = self._datagrams
        if heartbeats_only:
            return self._heartbeats_only()
        return self._parse()

    def end_of_stream(self) -> list[Frame]:
        """The byte stream ended (a TCP or serial connection closed): settle what waits.

        A run of unknown frames that ends exactly at the end is counted as unknown, as at the
        end of a datagram; a partial frame is garbage. The next connection starts afresh, so
        no stale bytes of this one are glued to its first frame.
        """
        self._datagram_end = True
        try:
            return self._parse()
        finally:
            self.counters.garbage_bytes += len(self._buffer)
            self._buffer.clear()
            self._last_sequence.clear()
            self._datagram_end = self._datagrams

    def _parse(self) -> list[Frame]:
        """Every complete valid frame in the buffer; what may still become one is kept."""
        out: list[Frame] = []
        buf = self._buffer
        pos = 0
        while True:
            match = _START.search(buf, pos)
            if match is None:
                self.counters.garbage_bytes += len(buf) - pos
                pos = len(buf)
                break
            start = match.start()
            self.counters.garbage_bytes += start - pos
            pos = start
            status, length = self._frame_at(buf, pos)
            if status == 'incomplete' and len(buf) - pos > _MAX_PENDING:
                # Only a run of unknown-id candidates waiting for a verifiable frame gets
                # here; give up on it.
                status = 'bad'
            if status == 'incomplete':
                break
            if status == 'bad':
                self.counters.garbage_bytes += 1
                pos += 1
                continue
            frame_bytes = bytes(buf[pos : pos + length])
            pos += length
            frame = self._decode(frame_bytes)
            if frame is not None:
                out.append(frame)
        del buf[:pos]
        self._confirmed.clear()  # positions in the buffer moved
        return out

    def _heartbeats_only(self) -> list[Frame]:
        buf = self._buffer
        out: list[Frame] = []
        pos = 0
        keep = None  # where an unfinished heartbeat starts (stream transports)
        for match in _HEARTBEAT_HEADER.finditer(buf):
            start = match.start()
            if start < pos:
                continue
            status, length = self._frame_at(buf, start, allow_unknown=False, count=False)
            if status == 'incomplete':
                keep = start
                break
            if status == 'ok':
                frame = self._decode(bytes(buf[start : start + length]), count_gap=False)
                if frame is not None:
                    out.append(frame)
                self.counters.shed_bytes += start - pos
                pos = start + length
        if keep is None:
            # A stream may end inside a header the pattern could not match yet.
            keep = len(buf) if self._datagram_end else max(pos, len(buf) - HEADER_LEN_V2 + 1)
        self.counters.shed_bytes += keep - pos
        del buf[:keep]
        # Sequence numbers jumped over the shed frames: not a loss on the way.
        self._last_sequence.clear()
        return out

    def _frame_at(
        self, buf: bytearray, pos: int, allow_unknown: bool = True, count: bool = True
    ) -> tuple[str, int]:
        """Classify the candidate frame at pos: ('ok', length), ('incomplete', 0) or ('bad', 0)."""
        status, msg_id, length = self._candidate(buf, pos, count)
        if status != 'ok':
            return status, 0
        message_type = MESSAGE_TYPES.get(msg_id)
        if message_type is None:
            # No CRC_EXTRA, so the CRC cannot be checked: trust the boundary only when the run
            # of unknown frames it starts ends in a frame that does pass its CRC (or exactly at
            # the end of a datagram or of the stream); otherwise the marker is garbage.
            if not allow_unknown:
                return 'bad', 0
            status = self._unknown_run(buf, pos, length)
            if status != 'ok':
                return status, 0
            self.counters.unknown_messages += 1
            return 'ok', length
        header_len = HEADER_LEN_V2 if buf[pos] == PROTOCOL_MARKER_V2 else HEADER_LEN_V1
        crc_end = pos + header_len + buf[pos + 1]
        crc = x25crc(bytes(buf[pos + 1 : crc_end]) + bytes([message_type.crc_extra])).crc
        received = buf[crc_end] | (buf[crc_end + 1] << 8)
        if crc != received:
            self.counters.bad_crc += count
            return 'bad', 0
        return 'ok', length

    def _candidate(self, buf: bytearray, pos: int, count: bool) -> tuple[str, int, int]:
        """From the header alone: (status, message id, frame length) of the frame at pos."""
        available = len(buf) - pos
        magic = buf[pos]
        header_len = HEADER_LEN_V2 if magic == PROTOCOL_MARKER_V2 else HEADER_LEN_V1
        if available < header_len:
            return ('bad' if self._datagram_end else 'incomplete'), 0, 0
        payload_len = buf[pos + 1]
        if magic == PROTOCOL_MARKER_V2:
            incompat = buf[pos + 2]
            if incompat & ~IFLAG_SIGNED:
                self.counters.bad_header += count
                return 'bad', 0, 0
            msg_id = buf[pos + 7] | (buf[pos + 8] << 8) | (buf[pos + 9] << 16)
            signed = bool(incompat & IFLAG_SIGNED)
        else:
            msg_id = buf[pos + 5]
            signed = False
        length = header_len + payload_len + 2 + (SIGNATURE_LEN if signed else 0)
        if available < length:
            # In a datagram nothing more will come: a frame cannot continue in the next one.
            return ('bad' if self._datagram_end else 'incomplete'), 0, 0
        return 'ok', msg_id, length

    def _unknown_run(self, buf: bytearray, pos: int, length: int) -> str:
        """Whether the unknown frames from pos on, back to back, end in a verifiable frame.

        The cheap checks come first (a start marker where each frame ends, the follower's
        header and CRC); only a run that passes them is searched for a valid frame inside it.
        A confirmed run is remembered (positions in this buffer), so each of its frames is
        then taken without walking the run again.
        """
        if pos in self._confirmed:
            return 'ok'
        run = []
        at = pos
        while True:
            after = at + length
            run.append((at, after))
            if after >= len(buf):
                if not self._datagram_end:
                    return 'incomplete'  # a stream: whatever follows decides
                break  # ends exactly at the end of the datagram or of the stream
            if buf[after] not in (PROTOCOL_MARKER_V1, PROTOCOL_MARKER_V2):
                return 'bad'
            status, msg_id, length = self._candidate(buf, after, count=False)
            if status != 'ok':
                return status
            if msg_id in MESSAGE_TYPES:
                follower, _ = self._frame_at(buf, after, allow_unknown=False, count=False)
                if follower != 'ok':
                    return follower
                break
            at = after
        if any(self._valid_frame_inside(buf, start + 1, stop) for start, stop in run):
            return 'bad'
        self._confirmed.update(start for start, _ in run)
        return 'ok'

    def _valid_frame_inside(self, buf: bytearray, start: int, end: int) -> bool:
        """Whether a CRC-valid frame of a known message starts within buf[start:end]."""
        for match in _START.finditer(buf, start, end):
            status, _ = self._frame_at(buf, match.start(), allow_unknown=False, count=False)
            if status == 'ok':
                return True
        return False

    def _decode(self, frame: bytes, count_gap: bool = True) -> Frame | None:
        """Check signing and sequence, then let pymavlink unpack the payload."""
        magic = frame[0]
        if magic == PROTOCOL_MARKER_V2:
            signed = bool(frame[2] & IFLAG_SIGNED)
            sequence, system_id, component_id = frame[4], frame[5], frame[6]
            msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        else:
            signed = False
            sequence, system_id, component_id, msg_id = frame[2], frame[3], frame[4], frame[5]
        if msg_id not in MESSAGE_TYPES:
            return None
        if self._verifier is not None:
            if not signed:
                self.counters.unsigned_refused += 1
                return None
            reason = self._verifier.verify(frame, system_id, component_id)
            if reason == 'replay' or reason == 'stale':
                self.counters.replay_refused += 1
                return None
            if reason is not None:
                self.counters.bad_signature_refused += 1
                return None
        try:
            message = self._codec.decode(bytearray(frame))
        except MAVError:
            self.counters.decode_errors += 1
            return None
        if count_gap:
            self._count_gap(system_id, component_id, sequence)
        self.counters.frames_ok += 1
        return Frame(message, system_id, component_id, sequence, signed)

    def _count_gap(self, system_id: int, component_id: int, sequence: int) -> None:
        """Sequence numbers run per sender; a jump means frames were lost on the way."""
        key = (system_id, component_id)
        last = self._last_sequence.get(key)
        if last is not None:
            gap = (sequence - last - 1) % 256
            # A gap near 255 is a duplicate or reordering, not 255 losses.
            if gap < 128:
                self.counters.dropped_messages += gap
        self._last_sequence[key] = sequence


class FrameEncoder:
    """Packs outbound messages with our ids; signs them when a key is configured."""

    def __init__(
        self,
        system_id: int,
        component_id: int,
        key: bytes | None = None,
        link_id: int = 0,
        timestamp: int | None = None,
    ) -> None:
        self._codec = new_codec(system_id, component_id)
        if key is not None:
            self._codec.signing.secret_key = key
            self._codec.signing.link_id = link_id
            self._codec.signing.timestamp = (
                timestamp if timestamp is not None else signing_timestamp_now()
            )
            self._codec.signing.sign_outgoing = True

    @property
    def codec(self) -> MAVLink:
        """pymavlink codec, for its *_encode helpers."""
        return self._codec

    def pack(self, message: MAVLinkMessage) -> bytes:
        """Serialise one message and advance the sequence number (not thread-safe)."""
        data = message.pack(self._codec)
        self._codec.seq = (self._codec.seq + 1) % 256
        return data
