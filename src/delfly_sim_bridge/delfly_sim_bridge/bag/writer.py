"""rosbag2 MCAP directory writer (metadata.yaml + <name>.mcap, profile ros2, ros2msg, cdr).

Crash safety: chunks are compressed (zstd by default) and written to the file as soon as
they are complete (unbuffered: each block whole, or an error), and metadata.yaml is written
when the bag opens and whenever a topic is added, so a recording killed with SIGKILL leaves
a bag that `BagReader` reads up to its last complete chunk (only the summary section is
missing). `close()` writes the summary and the final metadata.yaml with message counts
(atomically, temp file + rename).

A write the disk refuses (full, over quota, an I/O error) stops the bag at once
(`BagDiskError`, one line): the file is cut back to its last whole record and ended with a
Data End and Footer (no summary: the format allows it, every MCAP reader reads it),
metadata.yaml gets the counts of what the file holds, and a file (or a whole bag) that holds
no message is removed, with its temp files: nothing empty is left behind.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, TypedDict, cast

import yaml
from mcap.writer import CompressionType, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys.store import Typestore

from delfly_sim_bridge.bag.mcap_scan import MAGIC, McapScan, MessageRecord, NotMcapError
from delfly_sim_bridge.bag.typestore import make_typestore
from delfly_sim_bridge.errors import SimBridgeError


class _FileEntry(TypedDict):
    """One .mcap file of the bag, as metadata.yaml describes it."""

    name: str
    start_ns: int | None
    end_ns: int
    count: int


DEFAULT_CHUNK_SIZE = 256 * 1024


class BagWriteError(SimBridgeError, RuntimeError):
    """The bag cannot be created or a message cannot be written."""


class BagDiskError(BagWriteError):
    """The disk refused a write (full, quota, I/O): the bag was stopped and closed."""

    def __init__(self, message: str, messages: int) -> None:
        super().__init__(message)
        self.messages = messages  # messages in the closed bag (0: it was removed)


# What ends a file whose summary cannot be written: a Data End (no CRC) and a Footer that
# names no summary, then the magic (the MCAP format's smallest valid end).
_MCAP_END = struct.pack('<BQI', 0x0F, 4, 0) + struct.pack('<BQQQI', 0x02, 20, 0, 0, 0) + MAGIC


class _WholeWrites:
    """An unbuffered file for the MCAP writer: each write() lands whole or raises.

    `committed` is where the last whole write ended: a record boundary, since the writer
    hands over whole records, and where a refused write is cut back to.
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        self._pos = 0
        self.committed = 0

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            self._pos += written
            view = view[written:]
        self.committed = self._pos
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered here: every write() is already the OS's."""

    def cut_back(self) -> None:
        """Drop what a refused write left after the last whole one."""
        os.ftruncate(self._fd, self.committed)
        self._pos = self.committed
        os.lseek(self._fd, self._pos, os.SEEK_SET)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


class BagWriter:
    """Write serialized (CDR) or rosbags messages to a new rosbag2 MCAP directory."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        typestore: Typestore | None = None,
        compression: str = 'zstd',
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        max_bytes: int = 0,
        max_duration_ns: int = 0,
    ) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagWriteError(f'{self.path} already exists; refusing to overwrite a bag')
        try:
            self._compression = {
                'zstd': CompressionType.ZSTD,
                'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE,
            }[compression]
        except KeyError as exc:
            raise BagWriteError(
                f'compression must be zstd, lz4 or none, not {compression!r}'
            ) from exc
        if max_bytes < 0 or max_duration_ns < 0:
            raise BagWriteError('max_bytes and max_duration_ns must be >= 0 (0: no split)')
        self.compression = compression
        # Split like rosbag2 (-b/--max-bag-size, -d/--max-bag-duration): a new <name>_<i>.mcap
        # once the current file reached the size or spans the duration. The size on disk grows
        # a chunk at a time, so with a size limit chunks are at most 1/8 of it: a file
        # overshoots the limit by at most that. Without a limit: one <name>.mcap.
        if max_bytes:
            chunk_size = min(chunk_size, max(4096, max_bytes // 8))
        self.chunk_size = chunk_size
        self.max_bytes = max_bytes
        self.max_duration_ns = max_duration_ns
        self.typestore = typestore or make_typestore()
        try:
            self.path.mkdir(parents=True)
        except OSError as exc:
            raise BagWriteError(f'cannot create {self.path}: {exc}') from exc
        self._file: _WholeWrites | None = None
        self._types: dict[str, str] = {}
        self._formats: dict[str, str] = {}  # topic -> serialization format
        self._schema_data: dict[str, tuple[str, bytes]] = {}
        self._counts: dict[str, int] = {}
        self._files: list[_FileEntry] = []
        self._start_ns: int | None = None
        self._end_ns = 0
        self._closed = False
        self._counts_before_file: dict[str, int] = {}
        with self._disk('the new bag'):
            self._open_file()
            self._write_metadata()

    @property
    def splitting(self) -> bool:
        """True when the bag is split into numbered files."""
        return bool(self.max_bytes or self.max_duration_ns)

    @property
    def mcap_name(self) -> str:
        """The file being written now."""
        return self._files[-1]['name']

    def _open_file(self) -> None:
        """Start the next .mcap file, with every schema and channel declared again."""
        index = len(self._files)
        name = f'{self.path.name}_{index}.mcap' if self.splitting else f'{self.path.name}.mcap'
        self._files.append({'name': name, 'start_ns': None, 'end_ns': 0, 'count': 0})
        self._counts_before_file = dict(self._counts)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._file = _WholeWrites(self.path / name)
        self._writer = Writer(
            cast(IO[Any], self._file), chunk_size=self.chunk_size, compression=self._compression
        )
        self._writer.start(profile='ros2', library='delfly_sim_bridge')
        for topic, typename in self._types.items():
            self._register(topic, typename)

    def _register(self, topic: str, typename: str) -> None:
        if typename not in self._schemas:
            encoding, data = self._schema_data[typename]
            self._schemas[typename] = self._writer.register_schema(
                name=typename, encoding=encoding, data=bytes(data)
            )
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding=self._formats[topic], schema_id=self._schemas[typename]
        )

    def _finish_file(self) -> None:
        self._writer.finish()
        self._current_file().close()
        self._file = None  # a refused write from here on is not this file's

    def _current_file(self) -> _WholeWrites:
        assert self._file is not None, 'opened in the constructor'
        return self._file

    @contextlib.contextmanager
    def _disk(self, doing: str) -> Iterator[None]:
        """Turn a write the disk refuses into a stopped, closed bag and one BagDiskError."""
        try:
            yield
        except OSError as exc:
            reason = exc.strerror or str(exc)
            raise BagDiskError(*self._stop_after(reason, doing)) from exc

    def _stop_after(self, reason: str, doing: str) -> tuple[str, int]:
        """Close what reached the disk as a readable bag; the one line and its messages."""
        self._closed = True
        file = self._file
        name = self._files[-1]['name'] if self._files else ''
        if file is not None:
            with contextlib.suppress(OSError):
                file.cut_back()
                try:
                    file.write(_MCAP_END)  # the cut back may have freed room for 50 bytes
                except OSError:
                    file.cut_back()  # still a prefix of whole records: read as cut short
            file.close()
            self._recount(self.path / name)
        for entry in [f for f in self._files if f['count'] == 0]:
            (self.path / entry['name']).unlink(missing_ok=True)
            self._files.remove(entry)
        total = sum(self._counts.values())
        if total == 0:
            shutil.rmtree(self.path, ignore_errors=True)
            return (
                f'{self.path}: {reason} while writing {doing}: nothing was recorded, '
                'the bag was removed',
                0,
            )
        with contextlib.suppress(OSError):
            self._write_metadata()
        (self.path / 'metadata.yaml.tmp').unlink(missing_ok=True)
        files = ', '.join(f['name'] for f in self._files)
        return (
            f'{self.path}: {reason} while writing {doing}: recording stopped; the bag is '
            f'closed with {total} messages ({files}), readable without repair',
            total,
        )

    def _recount(self, path: Path) -> None:
        """Counts and times of the file being written, from what it holds after the cut."""
        per_channel: dict[int, list[int]] = {}
        try:
            with McapScan(path) as scan:
                for item in scan.items():
                    if isinstance(item, MessageRecord):
                        entry = per_channel.setdefault(item.channel_id, [0, item.log_time, 0])
                        entry[0] += 1
                        entry[1] = min(entry[1], item.log_time)
                        entry[2] = max(entry[2], item.log_time)
        except NotMcapError:
            pass  # not even the magic reached the disk: nothing in it
        topics = {channel: topic for topic, channel in self._channels.items()}
        self._counts = dict(self._counts_before_file)
        current = self._files[-1]
        current.update({'start_ns': None, 'end_ns': 0, 'count': 0})
        for channel, (count, first, last) in per_channel.items():
            topic = topics[channel]
            self._counts[topic] = self._counts.get(topic, 0) + count
            current['count'] += count
            start = current['start_ns']
            current['start_ns'] = first if start is None else min(start, first)
            current['end_ns'] = max(current['end_ns'], last)
        starts = [f['start_ns'] for f in self._files if f['start_ns'] is not None and f['count']]
        self._start_ns = min(starts) if starts else None
        self._end_ns = max((f['end_ns'] for f in self._files if f['count']), default=0)

    def _split_due(self, stamp: int) -> bool:
        current = self._files[-1]
        start_ns = current['start_ns']  # set by the file's first message
        if not self.splitting or current['count'] == 0 or start_ns is None:
            return False
        if self.max_bytes and self._current_file().tell() >= self.max_bytes:
            return True
        return bool(self.max_duration_ns and stamp - start_ns >= self.max_duration_ns)

    @property
    def topics(self) -> dict[str, str]:
        """Topic name to message type (ROS 2 form 'pkg/msg/Name')."""
        return dict(self._types)

    def add_topic(
        self,
        topic: str,
        typename: str,
        schema: tuple[str, bytes] | None = None,
        serialization_format: str = 'cdr',
    ) -> None:
        """Declare a topic; the schema comes from the typestore (custom types included).

        `schema` (encoding, data) keeps a schema copied from another bag byte for byte
        (the repair tool); the type must still be known to the typestore for its hash.
        `serialization_format` is the messages' (a copied bag's may not be CDR).
        """
        if self._closed:
            raise BagWriteError('bag is closed')
        if topic in self._types:
            if self._types[topic] != typename:
                raise BagWriteError(f'{topic} already has type {self._types[topic]}')
            return
        if typename not in self._schema_data:
            try:
                if typename not in self.typestore.types:
                    raise KeyError(typename)
                if schema is None:
                    msgdef, _ = self.typestore.generate_msgdef(typename, ros_version=2)
                    schema = ('ros2msg', msgdef.encode())
            except (KeyError, ValueError) as exc:
                raise BagWriteError(f'unknown message type {typename!r}') from exc
            self._schema_data[typename] = schema
        self._types[topic] = typename
        self._formats[topic] = serialization_format
        self._counts[topic] = 0
        with self._disk(f'the topic {topic}'):
            self._register(topic, typename)
            self._write_metadata()

    def write(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized CDR message received at log_time_ns."""
        if self._closed:
            raise BagWriteError('bag is closed')
        channel = self._channels.get(topic)
        if channel is None:
            raise BagWriteError(f'topic {topic!r} was not added')
        stamp = int(log_time_ns)
        if stamp < 0:
            raise BagWriteError(f'negative log time {stamp}')
        with self._disk(f'a message of {topic}'):
            if self._split_due(stamp):
                self._finish_file()
                self._open_file()
                self._write_metadata()
                channel = self._channels[topic]
            sequence = self._counts[topic]
            self._writer.add_message(
                channel_id=channel,
                log_time=stamp,
                data=bytes(data),
                publish_time=stamp,
                sequence=sequence,
            )
        self._counts[topic] = sequence + 1
        self._start_ns = stamp if self._start_ns is None else min(self._start_ns, stamp)
        self._end_ns = max(self._end_ns, stamp)
        current = self._files[-1]
        first = current['start_ns']
        current['start_ns'] = stamp if first is None else min(first, stamp)
        current['end_ns'] = max(current['end_ns'], stamp)
        current['count'] += 1

    def write_message(self, topic: str, log_time_ns: int, message: object) -> None:
        """Serialize a rosbags message object of the topic's type and append it."""
        data = self.typestore.serialize_cdr(message, self._types[topic])
        self.write(topic, log_time_ns, data)

    def _metadata(self) -> dict[str, Any]:
        start = self._start_ns or 0
        duration = max(0, self._end_ns - start)
        count = sum(self._counts.values())
        return {
            'rosbag2_bagfile_information': {
                'version': 9,
                'storage_identifier': 'mcap',
                'relative_file_paths': [file['name'] for file in self._files],
                'duration': {'nanoseconds': duration},
                'starting_time': {'nanoseconds_since_epoch': start},
                'message_count': count,
                'topics_with_message_count': [
                    {
                        'topic_metadata': {
                            'name': topic,
                            'type': typename,
                            'serialization_format': self._formats[topic],
                            'offered_qos_profiles': dump_qos_v9([]),
                            'type_description_hash': self.typestore.hash_rihs01(typename),
                        },
                        'message_count': self._counts[topic],
                    }
                    for topic, typename in self._types.items()
                ],
                'compression_format': '',
                'compression_mode': '',
                'files': [
                    {
                        'path': file['name'],
                        'starting_time': {'nanoseconds_since_epoch': file['start_ns'] or 0},
                        'duration': {
                            'nanoseconds': max(0, file['end_ns'] - (file['start_ns'] or 0))
                        },
                        'message_count': file['count'],
                    }
                    for file in self._files
                ],
                'custom_data': None,
                'ros_distro': 'jazzy',
            }
        }

    def _write_metadata(self) -> None:
        target = self.path / 'metadata.yaml'
        temp = self.path / 'metadata.yaml.tmp'
        try:
            with temp.open('w') as stream:
                yaml.safe_dump(self._metadata(), stream, sort_keys=False)
                stream.flush()
                os.fsync(stream.fileno())
            temp.replace(target)
        except OSError:
            temp.unlink(missing_ok=True)  # the metadata.yaml before it stays whole
            raise

    def close(self) -> None:
        """Finish the MCAP summary and write the final metadata.yaml."""
        if self._closed:
            return
        with self._disk('the summary'):
            self._finish_file()
            self._write_metadata()
        self._closed = True

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
