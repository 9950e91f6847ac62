"""Read rosbag2 bags (MCAP or sqlite3 storage, file- or message-compressed) and bare files.

What a bag directory holds is decided by its metadata.yaml (`storage_identifier`,
`compression_mode`, `compression_format`), as rosbag2 does; a bare `.mcap` or `.db3` file (or
a zstd-compressed one) by its first bytes. What is not supported is refused with one line
(`BagReadError`): another storage plugin, a compression format other than zstd.

MCAP files are walked by `mcap_scan.McapScan`, not trusted to the summary: a file cut short
(a crashed or SIGKILLed recorder, a partial copy) yields every message up to the cut; a
damaged chunk (bad CRC, bad length field, a decompression error) is refused as a whole,
counted, and reading goes on at the next intact chunk. No message of a damaged chunk is
ever passed on. When the chunk that defined the channels is the damaged one, the messages
of the intact chunks keep their topics if the file was written by this project's writer
(its channel ids follow metadata.yaml's topic order). sqlite3 databases are read with
rosbags' reader. A file-compressed bag is decompressed into a private temporary directory
(as rosbags and rosbag2 do), removed by `close()` or when the reader is collected; a
damaged compressed stream yields what precedes the damage. `damage`, `warnings`,
`skipped_chunks` and `lost_messages` say what was lost.
"""

from __future__ import annotations

import os
import tempfile
import weakref
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any

import apsw
import yaml
from rosbags.interfaces import ConnectionExtRosbag2, MessageDefinitionFormat
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

from delfly_sim_bridge.bag.mcap_scan import (
    MAGIC,
    MAX_RECORD_BYTES,
    ZSTD_ERRORS,
    ChannelRecord,
    DamagedRange,
    McapScan,
    MessageRecord,
    NotMcapError,
    RecordError,
    SchemaRecord,
    zstd_frames,
)
from delfly_sim_bridge.errors import SimBridgeError

try:
    from backports.zstd import ZstdDecompressor
except ImportError:  # pragma: no cover - depends on the installed bindings
    ZstdDecompressor = None  # type: ignore[assignment, misc]

STORAGES = ('mcap', 'sqlite3')
SQLITE_MAGIC = b'SQLite format 3\x00'
ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'
# The header library the project's BagWriter writes: its channel ids are metadata.yaml's
# topics in order (1, 2, ...), in every file of a bag.
WRITER_LIBRARY = 'delfly_sim_bridge'
COPY_BLOCK = 1 << 16  # compressed bytes per step: bounds what one step inflates to


class BagReadError(SimBridgeError, RuntimeError):
    """The bag cannot be opened at all (missing, not a bag, an unsupported form)."""


@dataclass(frozen=True)
class BagDamage:
    """A damaged or missing part of a file: bytes [offset, end) were not used."""

    file: Path
    offset: int  # where the damage starts (the end of the last complete record read)
    size: int  # file size on disk
    error: str  # why the record there was refused
    last_log_time_ns: int | None  # stamp of the last message read before the damage
    end: int | None = None  # where reading went on (size: nothing readable after it)
    chunks: int = 0  # damaged chunks refused in the range
    truncated: bool = False  # the file just ends there (killed recorder, partial copy)

    @property
    def lost_bytes(self) -> int:
        """Bytes of the file that were not read: the range, not the rest of the file."""
        return (self.size if self.end is None else self.end) - self.offset


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: CDR bytes as they were on the wire."""

    topic: str
    typename: str
    log_time_ns: int
    data: bytes


@dataclass(frozen=True)
class TopicMetadata:
    """A topic as metadata.yaml lists it."""

    name: str
    type: str
    serialization_format: str


@dataclass(frozen=True)
class BagLayout:
    """What a bag is made of, before any file is read."""

    storage: str  # 'mcap' or 'sqlite3'
    files: tuple[Path, ...]  # the files on disk, in metadata order
    compression_mode: str  # '', 'file' or 'message' (zstd)
    ros_distro: str | None  # metadata.yaml's; None: it does not say
    topics: tuple[TopicMetadata, ...]  # metadata.yaml's, in its order (empty without one)


def _sniff(file: Path) -> str:
    """'mcap', 'sqlite3' or 'zstd' from a file's first bytes ('' for none of them)."""
    try:
        with file.open('rb') as stream:
            head = stream.read(len(SQLITE_MAGIC))
    except OSError as exc:
        raise BagReadError(f'cannot read {file}: {exc.strerror or exc}') from exc
    if head.startswith(MAGIC):
        return 'mcap'
    if head.startswith(SQLITE_MAGIC):
        return 'sqlite3'
    if head.startswith(ZSTD_MAGIC):
        return 'zstd'
    return ''


def _metadata_topics(info: dict[str, Any]) -> tuple[TopicMetadata, ...]:
    topics = []
    for entry in info.get('topics_with_message_count') or []:
        meta = entry['topic_metadata']
        topics.append(
            TopicMetadata(
                str(meta['name']), str(meta['type']), str(meta.get('serialization_format', ''))
            )
        )
    return tuple(topics)


def _directory_layout(path: Path) -> BagLayout:
    metadata = path / 'metadata.yaml'
    if not metadata.is_file():
        for storage, pattern in (('mcap', '*.mcap'), ('sqlite3', '*.db3')):
            found = sorted(path.glob(pattern))
            if found:
                return BagLayout(storage, tuple(found), '', None, ())
        raise BagReadError(f'{path} has no metadata.yaml, .mcap or .db3 file')
    try:
        info = yaml.safe_load(metadata.read_text())['rosbag2_bagfile_information']
        storage = str(info.get('storage_identifier') or '')
        names = [PurePath(str(name)).name for name in info.get('relative_file_paths') or []]
        mode = str(info.get('compression_mode') or '').lower()
        compression = str(info.get('compression_format') or '').lower()
        distro = info.get('ros_distro')
        topics = _metadata_topics(info)
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as exc:
        raise BagReadError(f'{metadata} is not rosbag2 metadata: {exc}') from exc
    mode = '' if mode == 'none' else mode
    if not storage:  # older metadata: the files say
        sqlite = names and all(n.endswith(('.db3', '.db3.zstd')) for n in names)
        storage = 'sqlite3' if sqlite else 'mcap'
    if storage not in STORAGES:
        raise BagReadError(f'{path}: storage {storage!r} is not supported (mcap and sqlite3 are)')
    if mode not in ('', 'file', 'message'):
        raise BagReadError(f'{path}: compression mode {mode!r} is not supported')
    if mode and compression != 'zstd':
        raise BagReadError(
            f'{path}: compression format {compression!r} is not supported (zstd is)'
        )
    files = [path / name for name in names if (path / name).is_file()]
    if not files:  # metadata.yaml of a recording still being written, or a renamed file
        suffix = '.mcap' if storage == 'mcap' else '.db3'
        files = sorted(path.glob(f'*{suffix}' + ('.zstd' if mode == 'file' else '')))
    if not files:
        raise BagReadError(f'{path} has none of the files its metadata.yaml names')
    return BagLayout(storage, tuple(files), mode, str(distro) if distro else None, topics)


def bag_layout(path: str | os.PathLike[str]) -> BagLayout:
    """The storage, files and compression of a bag directory or of a bare storage file."""
    path = Path(path)
    if path.is_dir():
        return _directory_layout(path)
    if not path.is_file():
        if path.exists():  # a FIFO, socket or device: never opened, so never waited on
            raise BagReadError(f'{path} is not a regular file or a bag directory')
        raise BagReadError(f'{path} does not exist')
    kind = _sniff(path)
    if kind == 'zstd':
        inner = PurePath(path.stem).suffix  # name.mcap.zstd, name.db3.zstd
        storage = {'.mcap': 'mcap', '.db3': 'sqlite3'}.get(inner)
        if storage is None:
            raise BagReadError(
                f'{path} is zstd-compressed but its name does not say what is inside '
                '(name.mcap.zstd or name.db3.zstd)'
            )
        return BagLayout(storage, (path,), 'file', None, ())
    if kind:
        return BagLayout(kind, (path,), '', None, ())
    if path.suffix == '.mcap':  # garbage where the magic should be: the scanner says so
        return BagLayout('mcap', (path,), '', None, ())
    raise BagReadError(f'{path} is neither an MCAP file nor an sqlite3 database')


def resolve_mcap_files(path: str | os.PathLike[str]) -> list[Path]:
    """The .mcap files of an uncompressed MCAP bag directory, or the bare file itself."""
    layout = bag_layout(path)
    if layout.storage != 'mcap' or layout.compression_mode:
        raise BagReadError(f'{path} is not an uncompressed MCAP bag')
    return list(layout.files)


def _decompress_file(source: Path, target: Path) -> str | None:
    """Decompress a zstd file (one frame or several); the error that stopped it early."""
    if ZstdDecompressor is None:  # pragma: no cover - depends on the installed bindings
        raise BagReadError('no zstd library to decompress a file-compressed bag')
    decompressor = None
    done = 0
    try:
        with source.open('rb') as infile, target.open('wb') as outfile:
            while block := infile.read(COPY_BLOCK):
                data = block
                while data:
                    if decompressor is None:
                        decompressor = ZstdDecompressor()
                    outfile.write(decompressor.decompress(data))
                    data = b''
                    if decompressor.eof:  # the next frame, if any, starts in unused_data
                        data = decompressor.unused_data
                        decompressor = None
                done += len(block)
    except ZSTD_ERRORS as exc:
        return f'the zstd stream is damaged near compressed byte {done}: {exc}'
    except OSError as exc:
        raise BagReadError(
            f'cannot decompress {source} into {target.parent}: {exc.strerror or exc}'
        ) from exc
    if decompressor is not None:
        return f'the zstd stream ends inside a frame (after {done} compressed bytes)'
    return None


class BagReader:
    """Iterate the messages of a bag; `topics`, `counts` and the damage after one scan."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.layout = bag_layout(self.path)
        self.files = list(self.layout.files)
        self.storage = self.layout.storage
        self.compression_mode = self.layout.compression_mode
        self.topics: dict[str, str] = {}
        self.formats: dict[str, str] = {}  # topic -> serialization format ('cdr', ...)
        self.counts: dict[str, int] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.warnings: list[str] = []
        self.damage: list[BagDamage] = []
        self.skipped_chunks = 0  # damaged chunks refused (or lost, by the summary's index)
        self.lost_messages: int | None = 0  # None: damaged, and no valid summary to count
        # typename -> (schema encoding, schema data): lets a copy keep the recorded schemas
        self.schemas: dict[str, tuple[str, bytes]] = {}
        self._distro: str | None = self.layout.ros_distro
        self._channels: dict[Path, dict[int, tuple[str, str]]] = {}
        self._readable: dict[Path, int | None] = {}  # sqlite3: rows before the damage
        self._storage_files: list[Path] = []
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        self._cleanup: weakref.finalize[Any, Any] | None = None
        try:
            for file in self.files:
                storage_file = self._prepare(file)
                self._storage_files.append(storage_file)
                if self.storage == 'mcap':
                    self._survey_mcap(storage_file, file)
                else:
                    self._survey_sqlite(storage_file, file)
        except BaseException:
            self.close()
            raise

    @property
    def truncated(self) -> bool:
        """Some part of the bag could not be read (damaged, cut short, garbage appended)."""
        return bool(self.damage)

    @property
    def ros_distro(self) -> str:
        """The ROS distribution the bag names (metadata.yaml, or the MCAP's rosbag2 record)."""
        return self._distro or 'unknown'

    def close(self) -> None:
        """Remove the decompressed copies of a file-compressed bag (nothing otherwise)."""
        if self._cleanup is not None:
            self._cleanup()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- opening -----------------------------------------------------------------------------

    def _prepare(self, file: Path) -> Path:
        """The file to read: itself, or its decompressed copy in the reader's temp folder."""
        if self.compression_mode != 'file':
            return file
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix='delfly_bag_')
            self._cleanup = weakref.finalize(self, self._tmp.cleanup)
        target = Path(self._tmp.name) / (file.stem if file.suffix == '.zstd' else file.name)
        error = _decompress_file(file, target)
        if error is not None:
            self.warnings.append(f'{file.name}: {error}; read up to there')
            if self.storage == 'sqlite3':
                self.damage.append(
                    BagDamage(file, 0, file.stat().st_size, error, None, file.stat().st_size)
                )
        return target

    def _open_mcap(self, file: Path) -> McapScan:
        try:
            return McapScan(file)
        except NotMcapError as exc:
            raise BagReadError(f'{file} is not a readable MCAP file: {exc}') from exc

    # --- MCAP ----------------------------------------------------------------------------------

    def _survey_mcap(self, file: Path, shown: Path) -> None:
        """First pass over one MCAP file: channels, counts, time range and damage."""
        with self._open_mcap(file) as scan:
            summary = scan.summary
            schemas: dict[int, SchemaRecord] = dict(summary.schemas) if summary else {}
            channels: dict[int, ChannelRecord] = dict(summary.channels) if summary else {}
            per_channel: dict[int, list[int]] = {}  # id -> [count, first, last]
            last_stamp: list[int | None] = []  # per damage range, the stamp read before it
            stamp = None
            for item in scan.items():
                while len(last_stamp) < len(scan.damage):
                    last_stamp.append(stamp)
                if isinstance(item, MessageRecord):
                    stamp = item.log_time
                    entry = per_channel.setdefault(item.channel_id, [0, stamp, stamp])
                    entry[0] += 1
                    entry[1] = min(entry[1], stamp)
                    entry[2] = max(entry[2], stamp)
                elif isinstance(item, SchemaRecord):
                    schemas.setdefault(item.id, item)
                elif isinstance(item, ChannelRecord):
                    channels.setdefault(item.id, item)
            last_stamp.extend([stamp] * (len(scan.damage) - len(last_stamp)))
            lost_chunks = scan.lost_chunks()
            expected = summary.message_count if summary is not None else None
            size = scan.size
            damage = list(scan.damage)
            library = scan.library
            rosbag2 = scan.metadata.get('rosbag2', {})
        if self._distro is None:
            self._distro = _distro_of(rosbag2)
        table: dict[int, tuple[str, str]] = {}
        for channel_id in sorted(channels):
            channel = channels[channel_id]
            channel_schema = schemas.get(channel.schema_id)
            table[channel_id] = (channel.topic, channel_schema.name if channel_schema else '')
            self.topics.setdefault(channel.topic, table[channel_id][1])
            self.formats.setdefault(channel.topic, channel.message_encoding)
        undefined = sorted(set(per_channel) - set(table))
        if undefined and library == WRITER_LIBRARY:
            self._channels_from_metadata(shown, table, undefined)
        if damage and not table:
            raise BagReadError(f'{shown} is not a readable MCAP file: {damage[0].error}')
        for schema in schemas.values():
            self.schemas.setdefault(schema.name, (schema.encoding, schema.data))
        self._channels[file] = table
        recovered = 0
        orphans = 0
        for channel_id, (count, first, last) in per_channel.items():
            if channel_id not in table:
                orphans += count  # no readable record says what these are
                continue
            recovered += count
            self._count(table[channel_id][0], count, first, last)
        self.skipped_chunks += lost_chunks
        if expected is not None:
            lost: int | None = max(0, expected - recovered)
        elif damage or orphans:
            lost = None  # damaged and no summary to say how many were there
        else:
            lost = 0
        self._add_lost(lost)
        for damaged, before in zip(damage, last_stamp, strict=True):
            # Offsets are the file's read (of a file-compressed bag: the decompressed copy,
            # named without .zstd), so the name and the size shown are that file's.
            self.damage.append(_damage(file, size, damaged, before))
            self.warnings.append(_warning(file, size, damaged))
        if damage or orphans:
            lost_text = 'an unknown number of' if lost is None else str(lost)
            orphan_text = f', {orphans} on channels no readable record defines' if orphans else ''
            self.warnings.append(
                f'{shown.name}: {lost_chunks} damaged chunk(s) skipped, {lost_text} message(s) '
                f'lost{orphan_text}; {recovered} read'
            )

    def _channels_from_metadata(
        self, file: Path, table: dict[int, tuple[str, str]], undefined: list[int]
    ) -> None:
        """Channels whose records were lost with a damaged chunk, from metadata.yaml.

        Only for files of the project's writer, which registers channel i as the i-th topic
        of metadata.yaml (rewritten before the first message of each new topic).
        """
        topics = self.layout.topics
        known = [i for i in undefined if 1 <= i <= len(topics)]
        for channel_id in known:
            topic = topics[channel_id - 1]
            table[channel_id] = (topic.name, topic.type)
            self.topics.setdefault(topic.name, topic.type)
            self.formats.setdefault(topic.name, topic.serialization_format or 'cdr')
        if known:
            names = ', '.join(table[i][0] for i in known)
            self.warnings.append(
                f'{file.name}: the records defining {len(known)} channel(s) were in a damaged '
                f'chunk; their topics come from metadata.yaml ({names})'
            )

    # --- sqlite3 -------------------------------------------------------------------------------

    def _open_sqlite(self, file: Path) -> Sqlite3Reader:
        reader = Sqlite3Reader(file)
        try:
            reader.open()
        except (ReaderError, apsw.Error) as exc:
            raise BagReadError(f'{file} is not a readable sqlite3 bag: {exc}') from exc
        return reader

    def _sqlite_rows(self, file: Path, limit: int | None) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time, raw data) of one database, up to `limit` rows."""
        reader = self._open_sqlite(file)
        try:
            names = {c.id: c.topic for c in reader.connections}
            for index, (connection, stamp, data) in enumerate(reader.messages(reader.connections)):
                if limit is not None and index >= limit:
                    return
                yield names[connection.id], stamp, bytes(data)
        finally:
            reader.close()

    def _survey_sqlite(self, file: Path, shown: Path) -> None:
        """First pass over one sqlite3 database: every row read once (damage found here)."""
        reader = self._open_sqlite(file)
        try:
            table: dict[int, tuple[str, str]] = {}
            for connection in reader.connections:
                table[connection.id] = (connection.topic, connection.msgtype)
                self.topics.setdefault(connection.topic, connection.msgtype)
                ext = connection.ext
                if isinstance(ext, ConnectionExtRosbag2):
                    self.formats.setdefault(connection.topic, ext.serialization_format)
                definition = connection.msgdef
                if definition.format != MessageDefinitionFormat.NONE:
                    msg = definition.format == MessageDefinitionFormat.MSG
                    encoding = 'ros2msg' if msg else 'ros2idl'
                    self.schemas.setdefault(
                        connection.msgtype, (encoding, definition.data.encode())
                    )
        finally:
            reader.close()
        self._channels[file] = table
        rows = raw_rows = 0
        per_topic: dict[str, list[int]] = {}
        stamp = None
        try:
            for topic, stamp, data in self._sqlite_rows(file, None):
                raw_rows += 1
                if self.compression_mode == 'message' and self._unwrap(data) is None:
                    self._add_lost(1)
                    continue
                rows += 1
                entry = per_topic.setdefault(topic, [0, stamp, stamp])
                entry[0] += 1
                entry[1] = min(entry[1], stamp)
                entry[2] = max(entry[2], stamp)
            self._readable[file] = None
        except apsw.Error as exc:
            size = shown.stat().st_size
            error = f'database damaged after {rows} message(s): {exc}'
            self._readable[file] = raw_rows
            self.damage.append(BagDamage(shown, 0, size, error, stamp, size))
            self.warnings.append(f'{shown.name}: {error}; {rows} read')
            self._add_lost(None)
        for topic, (count, first, last) in per_topic.items():
            self._count(topic, count, first, last)

    # --- shared --------------------------------------------------------------------------------

    def _count(self, topic: str, count: int, first: int, last: int) -> None:
        self.counts[topic] = self.counts.get(topic, 0) + count
        self.start_ns = first if self.start_ns is None else min(self.start_ns, first)
        self.end_ns = last if self.end_ns is None else max(self.end_ns, last)

    def _add_lost(self, lost: int | None) -> None:
        if lost is None or self.lost_messages is None:
            self.lost_messages = None
        else:
            self.lost_messages += lost

    def _unwrap(self, data: bytes) -> bytes | None:
        """A message of a message-compressed bag decompressed (None: it is damaged)."""
        try:
            return zstd_frames(data, MAX_RECORD_BYTES)
        except RecordError:
            return None

    def messages(self, topics: list[str] | None = None) -> Iterator[BagMessage]:
        """Messages in file order (time order for bags written by a recorder)."""
        wanted = None if topics is None else set(topics)
        message_mode = self.compression_mode == 'message'
        for file in self._storage_files:
            table = self._channels[file]
            types = dict(table.values())
            for topic, stamp, data in self._raw(file, table):
                if wanted is not None and topic not in wanted:
                    continue
                if message_mode:
                    unwrapped = self._unwrap(data)
                    if unwrapped is None:
                        continue  # counted by the survey
                    data = unwrapped
                yield BagMessage(topic, types[topic], stamp, data)

    def _raw(
        self, file: Path, table: dict[int, tuple[str, str]]
    ) -> Iterator[tuple[str, int, bytes]]:
        if self.storage == 'sqlite3':
            yield from self._sqlite_rows(file, self._readable.get(file))
            return
        with self._open_mcap(file) as scan:
            for item in scan.items():
                if isinstance(item, MessageRecord) and item.channel_id in table:
                    yield table[item.channel_id][0], item.log_time, item.data


def _distro_of(rosbag2: dict[str, str]) -> str | None:
    """rosbag2's mcap storage names the distro in its 'rosbag2' metadata record."""
    if rosbag2.get('ROS_DISTRO'):
        return rosbag2['ROS_DISTRO']
    try:
        serialized = yaml.safe_load(rosbag2.get('serialized_metadata', '') or '{}')
        distro = (serialized or {}).get('ros_distro')
    except (yaml.YAMLError, AttributeError):
        return None
    return str(distro) if distro else None


def _damage(file: Path, size: int, item: DamagedRange, stamp: int | None) -> BagDamage:
    return BagDamage(
        file, item.offset, size, item.error, stamp, item.end, item.chunks, item.truncated
    )


def _warning(file: Path, size: int, item: DamagedRange) -> str:
    if item.truncated:
        return (
            f'{file.name}: {item.error} (byte {item.offset} of {size}: killed recorder or '
            'partial copy); read up to the damage'
        )
    after = (
        'nothing readable after it' if item.end >= size else f'reading went on at byte {item.end}'
    )
    return (
        f'{file.name}: damaged bytes {item.offset}..{item.end} of {size} ({item.error}); '
        f'{item.chunks} chunk(s) refused there, {after}'
    )
