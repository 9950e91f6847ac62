"""A damage-tolerant MCAP record scanner: every intact chunk, never a corrupted message.

The mcap library's stream reader stops at the first bad record and neither checks chunk
CRCs nor catches every decompressor's errors. This scanner walks the records itself with
`os.pread` (no mmap: a file cut short under the reader cannot raise SIGBUS) and:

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
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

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
STATISTICS, DATA_END = 0x0B, 0x0F
KNOWN_OPCODES = frozenset(range(1, 0x10))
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

    def done(self) -> None:
        if self.pos != len(self.data):
            raise RecordError('record is longer than its fields')


def parse_schema(content: bytes | memoryview) -> SchemaRecord:
    cursor = _Cursor(content)
    record = SchemaRecord(cursor.uint(2), cursor.text(), cursor.text(), b'')
    data = bytes(cursor.take(cursor.uint(4)))
    cursor.done()
    return SchemaRecord(record.id, record.name, record.encoding, data)


def parse_channel(content: bytes | memoryview) -> ChannelRecord:
    cursor = _Cursor(content)
    record = ChannelRecord(cursor.uint(2), cursor.uint(2), cursor.text(), cursor.text())
    cursor.skip_map()  # metadata
    cursor.done()
    return record


def parse_message(content: bytes | memoryview) -> MessageRecord:
    if len(content) < 22:
        raise RecordError('message record shorter than its fixed fields')
    channel_id, _sequence, log_time, _publish = struct.unpack_from('<HIQQ', content)
    return MessageRecord(channel_id, log_time, bytes(content[22:]))


def _check_message_index(content: bytes) -> None:
    cursor = _Cursor(content)
    cursor.uint(2)
    length = cursor.uint(4)
    if length % 16:
        raise RecordError('message index entries are not 16 bytes each')
    cursor.take(length)
    cursor.done()


def _records(data: bytes | memoryview) -> Iterator[tuple[int, memoryview]]:
    view = memoryview(data)
    pos = 0
    while pos < len(view):
        if pos + 9 > len(view):
            raise RecordError('a record header runs past the end of the chunk')
        opcode = view[pos]
        length = int.from_bytes(view[pos + 1 : pos + 9], 'little')
        end = pos + 9 + length
        if end > len(view):
            raise RecordError(f'record of opcode {opcode} runs past the end of the chunk')
        yield opcode, view[pos + 9 : end]
        pos = end


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """Decompress at most `size` bytes; any library error becomes a RecordError."""
    try:
        if compression == '':
            out = data
        elif compression == 'zstd':
            if _BackportZstd is not None:
                decompressor = _BackportZstd()
                out = decompressor.decompress(data, max_length=size + 1)
                complete = decompressor.eof
            elif _zstandard is not None:  # pragma: no cover - other binding installed
                reader = _zstandard.ZstdDecompressor().stream_reader(data)
                out = reader.read(size + 1)
                complete = True
            else:  # pragma: no cover
                raise RecordError('no zstd library to decompress the chunk')
            if not complete:
                raise RecordError('zstd frame ends early')
        elif compression == 'lz4':
            if _lz4 is None:  # pragma: no cover
                raise RecordError('no lz4 library to decompress the chunk')
            decompressor = _lz4.LZ4FrameDecompressor()
            out = decompressor.decompress(data, max_length=size + 1)
            if not decompressor.eof:
                raise RecordError('lz4 frame ends early')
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


def _chunk_header(head: bytes, length: int) -> tuple[int, int, str, int]:
    """(uncompressed size, crc, compression, data offset) if the header fields agree."""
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
    if data_length != length - CHUNK_FIXED - name_length:
        raise RecordError('chunk length fields disagree (a damaged length)')
    if size > MAX_RECORD_BYTES:
        raise RecordError(f'chunk claims {size} uncompressed bytes')
    return size, crc, compression, 32 + name_length + 8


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
            for opcode, content in _records(section):
                if opcode == SCHEMA:
                    schema = parse_schema(content)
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

    def _chunk_at(self, pos: int, limit: int, head: bytes | None = None) -> bool:
        """Whether a chunk whose header fields agree starts at `pos` and ends by `limit`."""
        if head is None or len(head) < CHUNK_HEAD:
            head = self._read(pos, CHUNK_HEAD)
        if len(head) < 9 or head[0] != CHUNK:
            return False
        length = int.from_bytes(head[1:9], 'little')
        if pos + 9 + length > limit:
            return False
        try:
            _chunk_header(head[9:], length)
        except RecordError:
            return False
        return True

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
    ) -> list[SchemaRecord | ChannelRecord | MessageRecord]:
        content = self._read(pos + 9, length)
        if len(content) != length:
            raise RecordError('the file ends inside the chunk')
        size, crc, compression, data_at = _chunk_header(content, length)
        records = _decompress(compression, content[data_at:], size)
        if crc and zlib.crc32(records) != crc:
            raise RecordError('chunk CRC mismatch (damaged content)')
        items: list[SchemaRecord | ChannelRecord | MessageRecord] = []
        for opcode, inner in _records(records):
            if opcode == SCHEMA:
                items.append(parse_schema(inner))
            elif opcode == CHANNEL:
                items.append(parse_channel(inner))
            elif opcode == MESSAGE:
                items.append(parse_message(inner))
            else:
                raise RecordError(f'opcode {opcode} does not belong in a chunk')
        return items

    def _record_items(
        self, pos: int, opcode: int, length: int, limit: int
    ) -> list[SchemaRecord | ChannelRecord | MessageRecord]:
        """Items of the record at pos (raises RecordError when it does not check out)."""
        if opcode == CHUNK:
            return self._chunk_items(pos, length)
        if opcode not in KNOWN_OPCODES:
            raise RecordError(f'unknown opcode {opcode:#04x}')
        if opcode in (SCHEMA, CHANNEL, MESSAGE, MESSAGE_INDEX, HEADER, DATA_END, FOOTER):
            content = self._read(pos + 9, length)
            if len(content) != length:
                raise RecordError('the file ends inside a record')
            if opcode == SCHEMA:
                return [parse_schema(content)]
            if opcode == CHANNEL:
                return [parse_channel(content)]
            if opcode == MESSAGE:
                return [parse_message(content)]
            if opcode == MESSAGE_INDEX:
                _check_message_index(content)
            elif opcode == HEADER:
                cursor = _Cursor(content)
                cursor.text()
                cursor.text()
                cursor.done()
            elif length != (4 if opcode == DATA_END else 20):
                raise RecordError('data end or footer record of the wrong length')
            return []
        # Attachments, metadata, indexes: skipped by their length, which must land on a
        # plausible next record (or the end), else the length itself is suspect.
        after = pos + 9 + length
        if after < limit:
            head = self._read(after, 9)
            if len(head) < 9 or head[0] not in KNOWN_OPCODES:
                raise RecordError(f'record of opcode {opcode:#04x} has a damaged length')
        return []

    def items(self) -> Iterator[SchemaRecord | ChannelRecord | MessageRecord]:
        """One pass in file order; damage and the chunks read are recorded on the scan."""
        self.damage = []
        self.chunks_read = set()
        self.data_end_seen = False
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
                found = self._record_items(pos, opcode, length, limit)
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
            pos += 9 + length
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
