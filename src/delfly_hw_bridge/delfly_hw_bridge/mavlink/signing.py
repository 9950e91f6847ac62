"""MAVLink 2 signing: the key comes from a file (never from a logged parameter).

Inbound signatures are verified here rather than by pymavlink's decoder, because pymavlink
records a stream's timestamp *before* it checks the signature, so one forged frame with a
large timestamp would make every later genuine frame of that stream look like a replay.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct
import time
from dataclasses import dataclass, field

from ..errors import HwBridgeError
from .dialect import SIGNATURE_LEN

KEY_LEN = 32
# Signing timestamps count 10 microsecond units since 2015-01-01 00:00:00 UTC.
_EPOCH_2015 = 1420070400
# A stream seen for the first time may lag our clock by at most one minute (the spec's value).
NEW_STREAM_WINDOW = 60 * 100_000


class SigningKeyError(HwBridgeError):
    """The signing key file is missing, unreadable or not a 32-byte key."""


def load_signing_key(path: str) -> bytes:
    """Read a 32-byte key: raw binary, or 64 hexadecimal characters (whitespace ignored)."""
    try:
        with open(path, 'rb') as key_file:
            raw = key_file.read(4096)
    except OSError as exc:
        raise SigningKeyError(f'cannot read signing key file {path!r}: {exc.strerror}') from exc
    if len(raw) == KEY_LEN:
        return raw
    text = raw.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode('ascii'))
        except (UnicodeDecodeError, ValueError) as exc:
            raise SigningKeyError(f'signing key file {path!r} is not valid hex') from exc
    raise SigningKeyError(
        f'signing key file {path!r} must hold 32 raw bytes or 64 hex characters, '
        f'found {len(raw)} bytes'
    )


def key_is_private(path: str) -> bool:
    """True when group and others cannot read the key file (worth a warning otherwise)."""
    try:
        return not (os.stat(path).st_mode & (stat.S_IRWXG | stat.S_IRWXO))
    except OSError:
        return False


def signing_timestamp_now() -> int:
    """Wall-clock signing timestamp; wall time is what the protocol defines, not a timeout."""
    return int((time.time() - _EPOCH_2015) * 100_000)


def signature_of(key: bytes, signed_part: bytes) -> bytes:
    """The 6-byte signature over header, payload, CRC, link id and timestamp."""
    return hashlib.sha256(key + signed_part).digest()[:6]


@dataclass
class SignatureVerifier:
    """Checks inbound signed frames: signature first, then per-stream timestamp order."""

    key: bytes
    local_timestamp: int = field(default_factory=signing_timestamp_now)
    _streams: dict[tuple[int, int, int], int] = field(default_factory=dict)

    def verify(self, frame: bytes, system_id: int, component_id: int) -> str | None:
        """Return None when the frame is authentic and fresh, else the reason it is refused."""
        if len(frame) < SIGNATURE_LEN + 12:
            return 'short'
        link_id = frame[-SIGNATURE_LEN]
        timestamp = int.from_bytes(frame[-12:-6], 'little')
        if not hmac.compare_digest(signature_of(self.key, frame[:-6]), frame[-6:]):
            return 'bad_signature'
        stream = (link_id, system_id, component_id)
        last = self._streams.get(stream)
        if last is not None and timestamp <= last:
            return 'replay'
        if last is None and timestamp + NEW_STREAM_WINDOW < self.local_timestamp:
            return 'stale'
        self._streams[stream] = timestamp
        self.local_timestamp = max(self.local_timestamp, timestamp)
        return None


def signing_block(link_id: int, timestamp: int) -> bytes:
    """Link id and 48-bit timestamp, as they precede the signature (used by tests to forge)."""
    return struct.pack('<BQ', link_id, timestamp)[:7]
