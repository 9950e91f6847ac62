"""A damage-tolerant MCAP record scanner: every intact chunk, never a corrupted message.

The mcap library's stream reader stops at the first bad record and neither checks chunk
CRCs nor catches every decompressor's errors. This scanner walks the records itself with
`os.pread` (no mmap: a file cut short under the reader cannot raise SIGBUS) and:

- reads what the specification allows: records longer than their fields (extended by a
  later version, or padded: the extra bytes are ignored), records of unknown or private
  opcodes (0x80 and up) in the data section, in chunks and in the summary (skipped by their
  length), chunks compressed as several zstd or lz4 frames, schemaless channels;
- tells damage apart from extension: a record is accepted when its known fields parse
  inside it and the next record starts where its length says (a valid opcode and a length
  that fits the file), so a damaged length field is not taken for an extension;
- checks each chunk completely before using a byte of it: header fields consistent with the
  record length, known compression, decompressed size as declared (the decompressor is
  bounded by it), CRC-32 of the records, then every inner record parsed strictly. A chunk
  failing any check is refused as a whole and counted; none of its messages is passed on;
- after a refused or unparseable record, goes on at the next position that holds a chunk
  whose header fields agree with each other (a 40+ byte signature: a damaged length field,
  a zeroed range or a truncated chunk loses only what it covers);
- reads the summary (found from the end even with garbage appended, used only if its CRC
  holds) for the schemas and channels, so a damaged first chunk does not orphan the
  messages of the intact ones, and for the chunk and message counts that say what was lost.

Chunks written without a CRC (uncompressed_crc 0, allowed by the format) can only be checked
structurally; the project's writer always writes CRCs.
"""

from __future__ import annotations

import os
import stat
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from delfly_sim_bridge.errors import SimBridgeError

try:  # the stdlib API (3.14) backported; raises backports.zstd.ZstdError
    from backports.zstd import ZstdDecompressor, ZstdError

    _BackportZstd: type[ZstdDecompressor] | None = ZstdDecompressor
    _BackportZstdError: type[ZstdError] | None = ZstdError
except ImportError:  # pragma: no cover - depends on the installed bindings
    _BackportZstd = None
    _BackportZstdError = None
_zstandard: ModuleType | None
try:  # the mcap library's binding; raises zstandard.ZstdError (backend_c.ZstdError)
    import zstandard as _zstandard
except ImportError:  # pragma: no cover
    _zstandard = None
try:
    import lz4.frame as _lz4
except ImportError:  # pragma: no cover
    _lz4 = None

MAGIC = b'\x89MCAP0\r\n'
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = range(1, 9)
STATISTICS, METADATA, DATA_END = 0x0B, 0x0C, 0x0F
COMPRESSIONS = ('', 'lz4', 'zstd')
# No record this project reads is near this; a damaged length cannot make us read gigabytes.
MAX_RECORD_BYTES = 512 * 1024 * 1024
CHUNK_FIXED = 8 + 8 + 8 + 4 + 4 + 8  # start, end, size, crc, compression length, data length
FOOTER_BYTES = 1 + 8 + 20
CHUNK_HEAD = 9 + 32 + 4 + 8  # opcode, length, fixed fields and a compression name of 4
SCAN_BLOCK = 1 << 20

ZSTD_ERRORS: tuple[type[Exception], ...] = tuple(
    error
    for error in (_BackportZstdError, getattr(_zstandard, 'ZstdError', None))
    if error is not None
)
DECOMPRESSION_ERRORS: tuple[type[Exception], ...] = (
    *ZSTD_ERRORS,
    RuntimeError,
    ValueError,
    EOFError,
    OSError,
)


class RecordError(SimBridgeError, ValueError):
    """One record does not parse or does not check out (internal to the scanner)."""


class NotMcapError(SimBridgeError, ValueError):
    """The file is not MCAP at all (no magic, not a regular file, cannot be read)."""


@dataclass(frozen=True)
class SchemaRecord:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRecord:
    id: int
    schema_id: int
    topic: str
    message_encoding: str


@dataclass(frozen=True)
class MessageRecord:
    channel_id: int
    log_time: int
    data: bytes


@dataclass
class DamagedRange:
    """Bytes [offset, end) could not be used; reading went on at `end` (or stopped)."""

    offset: int
    end: int
    error: str
    chunks: int = 0  # chunk records refused in the range (headers destroyed are not seen)
    truncated: bool = False  # the file simply ends here (a killed recorder)


@dataclass
class Summary:
    """What a valid summary section says (CRC checked)."""

    start: int
    schemas: dict[int, SchemaRecord] = field(default_factory=dict)
    channels: dict[int, ChannelRecord] = field(default_factory=dict)
    chunk_offsets: set[int] = field(default_factory=set)
    message_count: int | None = None
    footer_end: int = 0  # where the end magic ends; bytes after it are not MCAP


class _Cursor:
    """Bounds-checked little-endian reads over one record's content."""

    def __init__(self, data: bytes | memoryview) -> None:
        self.data = data
        self.pos = 0

    def take(self, n: int) -> bytes | memoryview:
        if n < 0 or self.pos + n > len(self.data):
            raise RecordError('a field runs past the end of its record')
        value = self.data[self.pos : self.pos + n]
        self.pos += n
        return value

    def uint(self, size: int) -> int:
        return int.from_bytes(self.take(size), 'little')

    def text(self) -> str:
        try:
            return bytes(self.take(self.uint(4))).decode('utf-8')
        except UnicodeDecodeError as exc:
            raise RecordError(f'a string is not UTF-8: {exc.reason}') from exc

    def skip_map(self) -> None:
        self.take(self.uint(4))

    def text_map(self) -> dict[str, str]:
        entries = _Cursor(self.take(self.uint(4)))
        out = {}
        while entries.pos < len(entries.data):
            key = entries.text()
            out[key] = entries.text()
        return out

    # Bytes after the known fields are a later version's fields (or padding): ignored.


def _schema(cursor: _Cursor) -> SchemaRecord:
    record = SchemaRecord(cursor.uint(2), cursor.text(), cursor.text(), b'')
    data = bytes(cursor.take(cursor.uint(4)))
    return SchemaRecord(record.id, record.name, record.encoding, data)


def _channel(cursor: _Cursor) -> ChannelRecord:
    record = ChannelRecord(cursor.uint(2), cursor.uint(2), cursor.text(), cursor.text())
    cursor.skip_map()  # metadata
    return record


def parse_schema(content: bytes | memoryview) -> SchemaRecord:
    return _schema(_Cursor(content))


def parse_channel(content: bytes | memoryview) -> ChannelRecord:
    return _channel(_Cursor(content))


def parse_message(content: bytes | memoryview) -> MessageRecord:
    if len(content) < 22:
        raise RecordError('message record shorter than its fixed fields')
    channel_id, _sequence, log_time, _publish = struct.unpack_from('<HIQQ', content)
    return MessageRecord(channel_id, log_time, bytes(content[22:]))


def _message_index(cursor: _Cursor) -> None:
    cursor.uint(2)
    length = cursor.uint(4)
    if length % 16:
        raise RecordError('message index entries are not 16 bytes each')
    cursor.take(length)


def _records(data: bytes | memoryview, where: str) -> Iterator[tuple[int, memoryview]]:
    """The records of a chunk or of the summary (bounded by its CRC-checked bytes)."""
    view = memoryview(data)
    pos = 0
    while pos < len(view):
        if pos + 9 > len(view):
            raise RecordError(f'a record header runs past the end of the {where}')
        opcode = view[pos]
        if opcode == 0:
            raise RecordError(f'opcode 0x00 (not valid) in the {where}')
        length = int.from_bytes(view[pos + 1 : pos + 9], 'little')
        end = pos + 9 + length
        if end > len(view):
            raise RecordError(f'record of opcode {opcode:#04x} runs past the end of the {where}')
        yield opcode, view[pos + 9 : end]
        pos = end


def _frames(decompressor: Callable[[], Any], data: bytes, size: int, name: str) -> bytes:
    """Every frame of `data` one after the other (a chunk may hold several), at most size+1."""
    out = bytearray()
    rest = data
    while rest:
        frame = decompressor()
        out += frame.decompress(rest, max_length=size + 1 - len(out))
        if len(out) > size:
            break
        if not frame.eof:
            raise RecordError(f'{name} frame ends early')
        rest = frame.unused_data
    return bytes(out)


def zstd_frames(data: bytes, limit: int) -> bytes:
    """zstd-compressed bytes (one frame or several) decompressed, at most `limit` bytes.

    Raises RecordError for damaged data or more than `limit` bytes (rosbag2's
    per-message compression: a damaged message is refused, never passed on).
    """
    if _BackportZstd is None:  # pragma: no cover - depends on the installed bindings
        raise RecordError('no zstd library to decompress the message')
    try:
        out = _frames(_BackportZstd, data, limit, 'zstd')
    except ZSTD_ERRORS as exc:
        raise RecordError(f'zstd decompression failed: {exc}') from exc
    if len(out) > limit:
        raise RecordError(f'decompresses to more than {limit} bytes')
    return out


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """Decompress at most `size` bytes; any library error becomes a RecordError."""
    try:
        if compression == '':
            out = data
        elif compression == 'zstd':
            if _BackportZstd is not None:
                out = _frames(_BackportZstd, data, size, 'zstd')
            elif _zstandard is not None:  # pragma: no cover - other binding installed
                reader = _zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True)
                out = reader.read(size + 1)
            else:  # pragma: no cover
                raise RecordError('no zstd library to decompress the chunk')
        elif compression == 'lz4':
            if _lz4 is None:  # pragma: no cover
                raise RecordError('no lz4 library to decompress the chunk')
            out = _frames(_lz4.LZ4FrameDecompressor, data, size, 'lz4')
        else:
            raise RecordError(f'unknown compression {compression!r}')
    except DECOMPRESSION_ERRORS as exc:
        if isinstance(exc, RecordError):
            raise
        raise RecordError(
            f'{compression} decompression failed: {type(exc).__name__}: {exc}'
        ) from exc
    if len(out) != size:
        raise RecordError(f'chunk decompresses to {len(out)}+ bytes, its header says {size}')
    return out


def _chunk_header(head: bytes, length: int) -> tuple[int, int, str, int, int]:
    """(uncompressed size, crc, compression, data offset, data length) if the fields agree.

    The records may be followed by fields of a later version (the record is then longer).
    """
    if length < CHUNK_FIXED or len(head) < 8 + 8 + 8 + 4 + 4:
        raise RecordError('chunk record shorter than its fixed fields')
    size, crc, name_length = struct.unpack_from('<QII', head, 16)
    if name_length > 4 or len(head) < 32 + name_length + 8:
        raise RecordError('chunk compression name is damaged')
    try:
        compression = head[32 : 32 + name_length].decode('ascii')
    except UnicodeDecodeError as exc:
        raise RecordError('chunk compression name is damaged') from exc
    if compression not in COMPRESSIONS:
        raise RecordError(f'unknown chunk compression {compression!r}')
    (data_length,) = struct.unpack_from('<Q', head, 32 + name_length)
    if data_length > length - CHUNK_FIXED - name_length:
        raise RecordError('chunk length fields disagree (a damaged length)')
    if size > MAX_RECORD_BYTES:
        raise RecordError(f'chunk claims {size} uncompressed bytes')
    return size, crc, compression, 32 + name_length + 8, data_length


class McapScan:
    """One MCAP file opened for damage-tolerant passes; `items()` is one pass."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self._fd = os.open(self.path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
        except OSError as exc:
            raise NotMcapError(f'cannot open {self.path}: {exc.strerror or exc}') from exc
        try:
            info = os.fstat(self._fd)
            if not stat.S_ISREG(info.st_mode):
                raise NotMcapError(f'{self.path} is not a regular file')
            self.size = info.st_size
            if self._read(0, len(MAGIC)) != MAGIC:
                raise NotMcapError(f'{self.path} does not start with the MCAP magic')
            self.summary = self._find_summary()
        except BaseException:
            os.close(self._fd)
            raise
        self.damage: list[DamagedRange] = []
        self.chunks_read: set[int] = set()
        self.data_end_seen = False
        self.profile = self.library = ''  # the Header's (after a pass)
        self.metadata: dict[str, dict[str, str]] = {}  # Metadata records by name (a pass)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> McapScan:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _read(self, offset: int, n: int) -> bytes:
        try:
            return os.pread(self._fd, n, offset)
        except OSError as exc:
            raise NotMcapError(f'cannot read {self.path}: {exc.strerror or exc}') from exc

    # --- summary ----------------------------------------------------------------------------

    def _find_summary(self) -> Summary | None:
        """The summary named by the last footer whose CRC holds (garbage may follow it)."""
        tail_start = max(len(MAGIC), self.size - SCAN_BLOCK)
        tail = self._read(tail_start, self.size - tail_start)
        at = len(tail)
        for _ in range(8):
            at = tail.rfind(MAGIC, 0, at)
            if at < 0:
                return None
            summary = self._summary_before(tail_start + at)
            if summary is not None:
                return summary
        return None

    def _summary_before(self, magic_at: int) -> Summary | None:
        footer_at = magic_at - FOOTER_BYTES
        if footer_at < len(MAGIC):
            return None
        footer = self._read(footer_at, FOOTER_BYTES)
        if footer[0] != FOOTER or int.from_bytes(footer[1:9], 'little') != 20:
            return None
        start, _offsets, crc = struct.unpack_from('<QQI', footer, 9)
        if start == 0:  # a file written without a summary: the data ends at the footer
            if crc and zlib.crc32(footer[:25]) != crc:
                return None
            return Summary(start=footer_at, footer_end=magic_at + len(MAGIC))
        if not len(MAGIC) < start <= footer_at or footer_at - start > MAX_RECORD_BYTES:
            return None
        section = self._read(start, footer_at - start)
        if crc and zlib.crc32(footer[:25], zlib.crc32(section)) != crc:
            return None
        summary = Summary(start=start, footer_end=magic_at + len(MAGIC))
        try:
            for opcode, content in _records(section, 'summary'):
                if opcode == SCHEMA:
                    schema = parse_schema(content)
                    if schema.id:  # id 0 is not valid: ignored, as the format says
                        summary.schemas[schema.id] = schema
                elif opcode == CHANNEL:
                    channel = parse_channel(content)
                    summary.channels[channel.id] = channel
                elif opcode == CHUNK_INDEX:
                    if len(content) < 32:
                        raise RecordError('chunk index too short')
                    (offset,) = struct.unpack_from('<Q', content, 16)
                    summary.chunk_offsets.add(offset)
                elif opcode == STATISTICS:
                    if len(content) < 8:
                        raise RecordError('statistics too short')
                    (summary.message_count,) = struct.unpack_from('<Q', content)
        except RecordError:
            return None
        return summary

    # --- data section ----------------------------------------------------------------------

    def _plausible_record(self, pos: int, limit: int) -> bool:
        """Whether a record can start at pos: a valid opcode and a length that fits.

        Without a summary the file may be cut short anywhere (a killed recorder): there a
        record that runs past the end is where the file was cut, not a sign of damage.
        """
        head = self._read(pos, 9)
        if len(head) < 9:
            return self.summary is None
        if head[0] == 0:
            return False
        length = int.from_bytes(head[1:9], 'little')
        if length > MAX_RECORD_BYTES:
            return False
        return pos + 9 + length <= limit or self.summary is None

    def _chunk_at(self, pos: int, limit: int, head: bytes | None = None) -> bool:
        """Whether a chunk whose header fields agree starts at `pos` and ends by `limit`."""
        if head is None or len(head) < CHUNK_HEAD:
            head = self._read(pos, CHUNK_HEAD)
        if len(head) < 9 or head[0] != CHUNK:
            return False
        length = int.from_bytes(head[1:9], 'little')
        end = pos + 9 + length
        if end > limit:
            return False
        try:
            _, _, _, data_at, data_length = _chunk_header(head[9:], length)
        except RecordError:
            return False
        # A chunk with fields after its records is taken only where the next record follows.
        return (
            data_at + data_length == length or end == limit or self._plausible_record(end, limit)
        )

    def _next_chunk(self, start: int, limit: int) -> int | None:
        """The next position >= start where a consistent chunk record begins."""
        block_start = start
        while block_start < limit:
            block = self._read(block_start, min(SCAN_BLOCK, limit - block_start))
            if not block:
                return None
            at = block.find(bytes((CHUNK,)))
            while at >= 0:
                if self._chunk_at(block_start + at, limit, block[at : at + CHUNK_HEAD]):
                    return block_start + at
                at = block.find(bytes((CHUNK,)), at + 1)
            block_start += len(block)
        return None

    def _chunk_items(
        self, pos: int, length: int
    ) -> tuple[list[SchemaRecord | ChannelRecord | MessageRecord], bool]:
        content = self._read(pos + 9, length)
        if len(content) != length:
            raise RecordError('the file ends inside the chunk')
        size, crc, compression, data_at, data_length = _chunk_header(content, length)
        records = _decompress(compression, content[data_at : data_at + data_length], size)
        if crc and zlib.crc32(records) != crc:
            raise RecordError('chunk CRC mismatch (damaged content)')
        items: list[SchemaRecord | ChannelRecord | MessageRecord] = []
        for opcode, inner in _records(records, 'chunk'):
            if opcode == SCHEMA:
                schema = parse_schema(inner)
                if schema.id:  # id 0 is not valid: ignored, as the format says
                    items.append(schema)
            elif opcode == CHANNEL:
                items.append(parse_channel(inner))
            elif opcode == MESSAGE:
                items.append(parse_message(inner))
            # Any other record (a private one, or one of a later version) is skipped.
        return items, data_at + data_length == length

    def _record_items(
        self, pos: int, opcode: int, length: int
    ) -> tuple[list[SchemaRecord | ChannelRecord | MessageRecord], bool]:
        """Items of the record at pos, and whether its fields fill it exactly.

        Raises RecordError when it does not check out. A record its fields do not fill (a
        message, whose data runs to its end, or one with extra bytes) or one skipped by its
        length (attachments, indexes, private records, records of later versions) is only
        as good as its length: the caller checks that the next record starts there.
        """
        if opcode == CHUNK:
            return self._chunk_items(pos, length)
        if opcode == 0:
            raise RecordError('opcode 0x00 is not valid')
        if opcode not in (SCHEMA, CHANNEL, MESSAGE, MESSAGE_INDEX, HEADER, METADATA, DATA_END):
            return [], False
        content = self._read(pos + 9, length)
        if len(content) != length:
            raise RecordError('the file ends inside a record')
        if opcode == MESSAGE:
            return [parse_message(content)], False
        cursor = _Cursor(content)
        found: list[SchemaRecord | ChannelRecord | MessageRecord] = []
        if opcode == SCHEMA:
            schema = _schema(cursor)
            found = [schema] if schema.id else []  # id 0 is not valid: ignored
        elif opcode == CHANNEL:
            found = [_channel(cursor)]
        elif opcode == MESSAGE_INDEX:
            _message_index(cursor)
        elif opcode == HEADER:
            self.profile, self.library = cursor.text(), cursor.text()
        elif opcode == METADATA:
            name = cursor.text()
            self.metadata.setdefault(name, cursor.text_map())
        else:
            cursor.take(4)  # the data end's CRC
        return found, cursor.pos == len(content)

    def items(self) -> Iterator[SchemaRecord | ChannelRecord | MessageRecord]:
        """One pass in file order; damage and the chunks read are recorded on the scan."""
        self.damage = []
        self.chunks_read = set()
        self.data_end_seen = False
        self.metadata = {}
        limit = self.summary.start if self.summary is not None else self.size
        pos = len(MAGIC)
        open_damage: DamagedRange | None = None
        while pos < limit:
            head = self._read(pos, 9)
            opcode = head[0] if head else -1
            length = int.from_bytes(head[1:9], 'little') if len(head) == 9 else -1
            try:
                if length < 0:
                    raise RecordError('the file ends inside a record header')
                if length > MAX_RECORD_BYTES or pos + 9 + length > limit:
                    raise RecordError(
                        f'record of opcode {opcode:#04x} runs past the end of the data'
                    )
                found, exact = self._record_items(pos, opcode, length)
                after = pos + 9 + length
                if (
                    not exact
                    and opcode != DATA_END
                    and after < limit
                    and not self._plausible_record(after, limit)
                ):
                    # The record's length does not lead to a record: the length (or what
                    # follows) is damaged, so neither the record nor what it holds is used.
                    raise RecordError(f'record of opcode {opcode:#04x} has a damaged length')
            except RecordError as exc:
                if open_damage is None:
                    open_damage = DamagedRange(pos, limit, str(exc))
                    self.damage.append(open_damage)
                if opcode == CHUNK:
                    open_damage.chunks += 1
                resume = self._next_chunk(pos + 1, limit)
                if resume is None:
                    open_damage.end = self.size
                    # cut short (a partial copy): the record runs past the end of the file
                    open_damage.truncated = self.summary is None and (
                        length < 0 or pos + 9 + length > self.size
                    )
                    return
                pos = resume
                continue
            if open_damage is not None:
                open_damage.end = pos
                open_damage = None
            if opcode == CHUNK:
                self.chunks_read.add(pos)
            yield from found
            pos = after
            if opcode in (DATA_END, FOOTER):
                self.data_end_seen = True
                break
        if self.summary is None and not self.data_end_seen:
            self.damage.append(
                DamagedRange(
                    pos, self.size, 'the file ends before its summary and footer', truncated=True
                )
            )
        elif self.summary is None:
            self.damage.append(
                DamagedRange(pos, self.size, 'summary or footer damaged (CRC); not used')
            )
        end = self.summary.footer_end if self.summary is not None else None
        if end is not None and end < self.size:
            self.damage.append(
                DamagedRange(end, self.size, f'{self.size - end} bytes after the end magic')
            )

    def lost_chunks(self) -> int:
        """Chunks refused or never found: from the summary's chunk index when it is valid."""
        if self.summary is not None and self.summary.chunk_offsets:
            return len(self.summary.chunk_offsets - self.chunks_read)
        return sum(item.chunks for item in self.damage)
