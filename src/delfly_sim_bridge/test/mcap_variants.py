"""The MCAP conformance suite's variants, generated here (CI reaches no outside repository).

The same inputs and feature combinations as the foxglove/mcap repository's
tests/conformance (its variants/inputs.ts and scripts/generate-inputs.ts): six inputs (no
data, a schemaless message, one message, an attachment, a metadata record, ten messages out
of log-time order) times the features

    ch chunks   mx message indexes   chx chunk indexes   st statistics
    rsh / rch schemas / channels repeated in the summary   ax / mdx attachment / metadata
    indexes   sum summary offsets   pad extra bytes at the end of every record that may have
    them (not Message, Chunk, Data End, Footer; not inside chunks, as upstream)

with the same validity rules (a feature only where the input has what it indexes), so the
names (`TenMessages-ch-chx-mx-pad-st-sum`) and the layouts match upstream's. Upstream writes
uncompressed chunks only; these dimensions are added here, for chunked variants:

    lz4 / zstd   the chunk's compression
    mf           the compressed records as two frames (a multi-frame zstd or lz4 chunk)
    pr           private records (opcodes 0x80 and up) and a record of a future opcode in the
                 data section, inside the chunk and in the summary (also unchunked)
    cpad         extra bytes at the end of the Schema and Channel records inside the chunk

Every variant knows the messages it holds (`expected`), in file order.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from itertools import combinations

import lz4.frame
from backports import zstd

MAGIC = b'\x89MCAP0\r\n'
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = range(1, 9)
ATTACHMENT, ATTACHMENT_INDEX, STATISTICS, METADATA, METADATA_INDEX = range(9, 14)
SUMMARY_OFFSET, DATA_END = 0x0E, 0x0F
PAD = b'\x01\xff\xff'  # what upstream's record builder appends with padRecords
PRIVATE = (0x80, 0xA5, 0xFF)
FUTURE = 0x70  # reserved for a future version of the format: skipped like a private record

UPSTREAM_FEATURES = ('ch', 'mx', 'st', 'rsh', 'rch', 'ax', 'mdx', 'chx', 'sum', 'pad')


@dataclass(frozen=True)
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class Message:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass(frozen=True)
class Attachment:
    log_time: int
    create_time: int
    name: str
    media_type: str
    data: bytes


@dataclass(frozen=True)
class Metadata:
    name: str
    metadata: tuple[tuple[str, str], ...]


Record = Schema | Channel | Message | Attachment | Metadata

_EXAMPLE_SCHEMA = Schema(1, 'Example', 'c', bytes([4, 5, 6]))
_EXAMPLE_CHANNEL = Channel(1, 1, 'example', 'a', (('foo', 'bar'),))
INPUTS: dict[str, tuple[Record, ...]] = {
    'NoData': (),
    'OneSchemalessMessage': (
        Channel(1, 0, 'example', 'text', ()),
        Message(1, 10, 2, 1, bytes([1, 2, 3])),
    ),
    'OneMessage': (_EXAMPLE_SCHEMA, _EXAMPLE_CHANNEL, Message(1, 10, 2, 1, bytes([1, 2, 3]))),
    'OneAttachment': (Attachment(2, 1, 'myFile', 'application/octet-stream', bytes([1, 2, 3])),),
    'OneMetadata': (Metadata('myMetadata', (('foo', 'bar'),)),),
    'TenMessages': (
        _EXAMPLE_SCHEMA,
        _EXAMPLE_CHANNEL,
        *(
            Message(1, sequence, log_time, log_time, bytes([1, 2, 3]))
            for sequence, log_time in enumerate((0, 2, 1, 3, 3, 5, 4, 7, 8, 9))
        ),
    ),
}


@dataclass(frozen=True)
class Expected:
    """One message as every reader must return it."""

    topic: str
    schema_name: str  # '' for a schemaless channel
    message_encoding: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass(frozen=True)
class Variant:
    base: str
    features: frozenset[str]
    records: tuple[Record, ...]

    @property
    def name(self) -> str:
        """Upstream's file name (without .mcap): the input, then the features sorted."""
        return '-'.join([self.base, *sorted(self.features)])

    @property
    def compression(self) -> str:
        for name in ('lz4', 'zstd'):
            if name in self.features:
                return name
        return ''

    @property
    def expected(self) -> list[Expected]:
        """The messages in file order (the generator writes them in record order)."""
        schemas = {r.id: r for r in self.records if isinstance(r, Schema)}
        channels = {r.id: r for r in self.records if isinstance(r, Channel)}
        out = []
        for record in self.records:
            if isinstance(record, Message):
                channel = channels[record.channel_id]
                schema = schemas.get(channel.schema_id)
                out.append(
                    Expected(
                        channel.topic,
                        schema.name if schema else '',
                        channel.message_encoding,
                        record.log_time,
                        record.publish_time,
                        record.sequence,
                        record.data,
                    )
                )
        return out


def _upstream_valid(records: tuple[Record, ...], features: set[str]) -> bool:
    """generateTestVariants.ts's rules: a feature only where the data gives it meaning."""

    def has(kind: type) -> bool:
        return any(isinstance(r, kind) for r in records)

    if 'ax' in features and not has(Attachment):
        return False
    if 'mdx' in features and not has(Metadata):
        return False
    if 'rsh' in features and not has(Schema):
        return False
    if 'rch' in features and not has(Channel):
        return False
    if not (has(Message) or has(Channel) or has(Schema)) and features & {'ch', 'chx', 'mx'}:
        return False
    if 'sum' in features and not features & {'chx', 'rsh', 'rch', 'mdx', 'ax', 'st'}:
        return False
    return not (features & {'chx', 'mx'} and 'ch' not in features)


def upstream_variants() -> Iterator[Variant]:
    """The 416 files of upstream's suite (208 of them padded), by name and layout."""
    for base, records in INPUTS.items():
        for size in range(len(UPSTREAM_FEATURES) + 1):
            for chosen in combinations(UPSTREAM_FEATURES, size):
                if _upstream_valid(records, set(chosen)):
                    yield Variant(base, frozenset(chosen), records)


def variants() -> Iterator[Variant]:
    """Upstream's variants, then each again with the added dimensions where they apply."""
    for variant in upstream_variants():
        yield variant
        extras: list[frozenset[str]] = [frozenset({'pr'})]
        if 'ch' in variant.features:
            extras += [frozenset({'cpad'}), frozenset({'cpad', 'pr'})]
            for compression in ('lz4', 'zstd'):
                extras += [
                    frozenset({compression}),
                    frozenset({compression, 'mf'}),
                    frozenset({compression, 'mf', 'pr', 'cpad'}),
                ]
        for extra in extras:
            yield Variant(variant.base, variant.features | extra, variant.records)


# --- serialization --------------------------------------------------------------------------


def _string(text: str) -> bytes:
    data = text.encode()
    return struct.pack('<I', len(data)) + data


def _map(pairs: tuple[tuple[str, str], ...]) -> bytes:
    body = b''.join(_string(k) + _string(v) for k, v in pairs)
    return struct.pack('<I', len(body)) + body


def _schema(schema: Schema) -> bytes:
    return (
        struct.pack('<H', schema.id)
        + _string(schema.name)
        + _string(schema.encoding)
        + struct.pack('<I', len(schema.data))
        + schema.data
    )


def _channel(channel: Channel) -> bytes:
    return (
        struct.pack('<HH', channel.id, channel.schema_id)
        + _string(channel.topic)
        + _string(channel.message_encoding)
        + _map(channel.metadata)
    )


class _Builder:
    """Records appended to a buffer; `pad` adds upstream's extra bytes where allowed."""

    def __init__(self, pad: bool) -> None:
        self.buffer = bytearray()
        self.pad = pad

    def __len__(self) -> int:
        return len(self.buffer)

    def record(self, opcode: int, content: bytes, paddable: bool = True) -> int:
        """Append one record; its length in bytes (opcode and length field included)."""
        if self.pad and paddable:
            content += PAD
        self.buffer += struct.pack('<BQ', opcode, len(content)) + content
        return 9 + len(content)

    def schema(self, schema: Schema) -> int:
        return self.record(SCHEMA, _schema(schema))

    def channel(self, channel: Channel) -> int:
        return self.record(CHANNEL, _channel(channel))

    def message(self, message: Message) -> int:
        fixed = struct.pack(
            '<HIQQ', message.channel_id, message.sequence, message.log_time, message.publish_time
        )
        return self.record(MESSAGE, fixed + message.data, paddable=False)

    def private(self, opcode: int, payload: bytes) -> int:
        return self.record(opcode, payload, paddable=False)


def _compress(data: bytes, compression: str, frames: int) -> bytes:
    if not compression:
        return data
    cut = [round(len(data) * i / frames) for i in range(frames + 1)]
    parts = [data[a:b] for a, b in zip(cut, cut[1:], strict=False)]
    if compression == 'zstd':
        return b''.join(zstd.compress(part) for part in parts)
    return b''.join(lz4.frame.compress(part) for part in parts)


@dataclass
class _Index:
    chunk: list[bytes] = field(default_factory=list)
    attachment: list[bytes] = field(default_factory=list)
    metadata: list[bytes] = field(default_factory=list)


def generate(variant: Variant) -> bytes:
    """The file's bytes: upstream's layout (generate-inputs.ts) plus the added dimensions."""
    features = variant.features
    private = 'pr' in features
    out = _Builder(pad='pad' in features)
    out.buffer += MAGIC
    out.record(HEADER, _string('') + _string(''))
    if private:
        out.private(PRIVATE[0], b'private record after the header')
        out.private(FUTURE, b'a record of a later version of the format')
    chunk = _Builder(pad='cpad' in features) if 'ch' in features else None
    index = _Index()
    counts: dict[int, int] = {}
    message_times: list[int] = []
    chunk_messages: dict[int, list[tuple[int, int]]] = {}  # channel -> (log time, offset)
    counter = {'schema': 0, 'channel': 0, 'attachment': 0, 'metadata': 0}
    target = out if chunk is None else chunk  # where schemas, channels and messages go
    for record in variant.records:
        if isinstance(record, Schema):
            counter['schema'] += 1
            target.schema(record)
        elif isinstance(record, Channel):
            counter['channel'] += 1
            if chunk is not None and 'mx' in features:
                chunk_messages.setdefault(record.id, [])
            target.channel(record)
            if private:
                target.private(PRIVATE[1], b'\x00' * 5)
        elif isinstance(record, Message):
            counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
            message_times.append(record.log_time)
            if chunk is not None and 'mx' in features:
                chunk_messages.setdefault(record.channel_id, []).append(
                    (record.log_time, len(chunk))
                )
            target.message(record)
        elif isinstance(record, Attachment):
            counter['attachment'] += 1
            offset = len(out)
            body = (
                struct.pack('<QQ', record.log_time, record.create_time)
                + _string(record.name)
                + _string(record.media_type)
                + struct.pack('<Q', len(record.data))
                + record.data
            )
            length = out.record(ATTACHMENT, body + struct.pack('<I', zlib.crc32(body)))
            if 'ax' in features:
                index.attachment.append(
                    struct.pack(
                        '<QQQQQ',
                        offset,
                        length,
                        record.log_time,
                        record.create_time,
                        len(record.data),
                    )
                    + _string(record.name)
                    + _string(record.media_type)
                )
        else:
            counter['metadata'] += 1
            offset = len(out)
            length = out.record(METADATA, _string(record.name) + _map(record.metadata))
            if 'mdx' in features:
                index.metadata.append(struct.pack('<QQ', offset, length) + _string(record.name))
    if chunk is not None:
        records = bytes(chunk.buffer)
        if private:  # private records at the end of the chunk too
            chunk.private(PRIVATE[2], b'the end of the chunk')
            chunk.private(FUTURE, b'')
            records = bytes(chunk.buffer)
        compression = variant.compression
        data = _compress(records, compression, 2 if 'mf' in features else 1)
        chunk_times = message_times or [0]
        start_time, end_time = min(chunk_times), max(chunk_times)
        chunk_start = len(out)
        chunk_length = out.record(
            CHUNK,
            struct.pack('<QQQI', start_time, end_time, len(records), zlib.crc32(records))
            + _string(compression)
            + struct.pack('<Q', len(data))
            + data,
            paddable=False,
        )
        offsets = b''
        index_length = 0
        for channel_id, entries in chunk_messages.items():
            offsets += struct.pack('<HQ', channel_id, len(out))
            body = b''.join(struct.pack('<QQ', t, o) for t, o in entries)
            index_length += out.record(
                MESSAGE_INDEX, struct.pack('<HI', channel_id, len(body)) + body
            )
        if 'chx' in features:
            index.chunk.append(
                struct.pack('<QQQQ', start_time, end_time, chunk_start, chunk_length)
                + struct.pack('<I', len(offsets))
                + offsets
                + struct.pack('<Q', index_length)
                + _string(compression)
                + struct.pack('<QQ', len(data), len(records))
            )
    if private:
        out.private(PRIVATE[0], b'before the data end')
    out.record(DATA_END, struct.pack('<I', zlib.crc32(out.buffer)), paddable=False)

    summary_start = len(out)
    groups: list[tuple[int, int, int]] = []  # opcode, start, length

    def group(opcode: int, bodies: list[bytes]) -> None:
        start = len(out)
        for body in bodies:
            out.record(opcode, body)
        if len(out) > start:
            groups.append((opcode, start, len(out) - start))

    if 'rsh' in features:
        group(SCHEMA, [_schema(r) for r in variant.records if isinstance(r, Schema)])
    if 'rch' in features:
        group(CHANNEL, [_channel(r) for r in variant.records if isinstance(r, Channel)])
    if 'st' in features:
        per_channel = b''.join(struct.pack('<HQ', c, n) for c, n in counts.items())
        group(
            STATISTICS,
            [
                struct.pack(
                    '<QHIIIIQQ',
                    len(message_times),
                    counter['schema'],
                    counter['channel'],
                    counter['attachment'],
                    counter['metadata'],
                    1 if chunk is not None else 0,
                    min(message_times, default=0),
                    max(message_times, default=0),
                )
                + struct.pack('<I', len(per_channel))
                + per_channel
            ],
        )
    group(METADATA_INDEX, index.metadata)
    group(ATTACHMENT_INDEX, index.attachment)
    group(CHUNK_INDEX, index.chunk)
    if private and len(out) > summary_start:
        out.private(PRIVATE[1], b'a private record in the summary')
    has_summary = len(out) > summary_start
    offsets_start = 0
    if 'sum' in features:
        offsets_start = len(out)
        for opcode, start, length in groups:
            out.record(SUMMARY_OFFSET, struct.pack('<BQQ', opcode, start, length))
    footer = struct.pack('<BQQQ', FOOTER, 20, summary_start if has_summary else 0, offsets_start)
    crc = zlib.crc32(footer, zlib.crc32(bytes(out.buffer[summary_start:])))
    out.buffer += footer + struct.pack('<I', crc) + MAGIC
    return bytes(out.buffer)


def main(argv: list[str] | None = None) -> int:
    """Tally how BagReader and the mcap library read every variant (or write them out).

    python src/delfly_sim_bridge/test/mcap_variants.py [--write DIR]
    """
    import argparse
    import io
    import tempfile
    from collections import Counter
    from pathlib import Path

    from delfly_sim_bridge.bag import BagReader, BagReadError
    from mcap.reader import NonSeekingReader

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument('--write', help='write the files to this folder (<input>/<name>.mcap)')
    args = parser.parse_args(argv)
    ours: Counter[tuple[str, str]] = Counter()
    library: Counter[tuple[str, str]] = Counter()
    added = {'pr', 'lz4', 'zstd', 'mf', 'cpad'}
    with tempfile.TemporaryDirectory() as tmp:
        for variant in variants():
            group = 'added' if variant.features & added else 'upstream'
            group += '-pad' if 'pad' in variant.features else ''
            data = generate(variant)
            if args.write:
                target = Path(args.write) / variant.base / f'{variant.name}.mcap'
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(data)
            path = Path(tmp) / 'file.mcap'
            path.write_bytes(data)
            want = [(e.topic, e.log_time, e.data) for e in variant.expected]
            try:
                reader = BagReader(path)
                got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
                outcome = 'right' if got == want else 'wrong'
                outcome += ', reported damaged' if reader.damage or reader.warnings else ''
            except BagReadError:
                outcome = 'error'
            ours[group, outcome] += 1
            try:
                read = Counter(
                    (channel.topic, message.log_time, bytes(message.data))
                    for _, channel, message in NonSeekingReader(
                        io.BytesIO(data), validate_crcs=True
                    ).iter_messages()
                )
                library[group, 'right' if read == Counter(want) else 'wrong'] += 1
            except Exception:  # noqa: BLE001 - any failure of the library is its outcome
                library[group, 'error'] += 1
    for name, tally in (('BagReader', ours), ('mcap library (NonSeekingReader)', library)):
        print(name)
        for (group, outcome), count in sorted(tally.items()):
            print(f'  {group:13s} {outcome:28s} {count:5d}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
