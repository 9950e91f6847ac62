"""rosbag2 MCAP directory writer (metadata.yaml + <name>.mcap, profile ros2, ros2msg, cdr).

Crash safety: chunks are compressed (zstd by default) and flushed to disk as soon as
they are complete, and metadata.yaml is written when the bag opens and whenever a topic is
added, so a recording killed with SIGKILL leaves a bag that `BagReader` reads up to its
last complete chunk (only the summary section is missing). `close()` writes the summary
and the final metadata.yaml with message counts (atomically, temp file + rename).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, TypedDict

import yaml
from mcap.writer import CompressionType, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys.store import Typestore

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
        self._types: dict[str, str] = {}
        self._schema_data: dict[str, tuple[str, bytes]] = {}
        self._counts: dict[str, int] = {}
        self._files: list[_FileEntry] = []
        self._start_ns: int | None = None
        self._end_ns = 0
        self._closed = False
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
        try:
            self._file = (self.path / name).open('wb')
        except OSError as exc:
            raise BagWriteError(f'cannot create {self.path / name}: {exc}') from exc
        self._writer = Writer(
            self._file, chunk_size=self.chunk_size, compression=self._compression
        )
        self._writer.start(profile='ros2', library='delfly_sim_bridge')
        self._files.append({'name': name, 'start_ns': None, 'end_ns': 0, 'count': 0})
        self._flushed_at = 0
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        for topic, typename in self._types.items():
            self._register(topic, typename)

    def _register(self, topic: str, typename: str) -> None:
        if typename not in self._schemas:
            encoding, data = self._schema_data[typename]
            self._schemas[typename] = self._writer.register_schema(
                name=typename, encoding=encoding, data=bytes(data)
            )
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schemas[typename]
        )

    def _finish_file(self) -> None:
        self._writer.finish()
        self._file.flush()
        self._file.close()

    def _split_due(self, stamp: int) -> bool:
        current = self._files[-1]
        start_ns = current['start_ns']  # set by the file's first message
        if not self.splitting or current['count'] == 0 or start_ns is None:
            return False
        if self.max_bytes and self._file.tell() >= self.max_bytes:
            return True
        return bool(self.max_duration_ns and stamp - start_ns >= self.max_duration_ns)

    @property
    def topics(self) -> dict[str, str]:
        """Topic name to message type (ROS 2 form 'pkg/msg/Name')."""
        return dict(self._types)

    def add_topic(
        self, topic: str, typename: str, schema: tuple[str, bytes] | None = None
    ) -> None:
        """Declare a topic; the schema comes from the typestore (custom types included).

        `schema` (encoding, data) keeps a schema copied from another bag byte for byte
        (the repair tool); the type must still be known to the typestore for its hash.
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
        self._counts[topic] = 0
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
        position = self._file.tell()
        if position != self._flushed_at:  # a chunk was just written: put it on disk
            self._file.flush()
            self._flushed_at = position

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
                            'serialization_format': 'cdr',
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
        with temp.open('w') as stream:
            yaml.safe_dump(self._metadata(), stream, sort_keys=False)
            stream.flush()
            os.fsync(stream.fileno())
        temp.replace(target)

    def close(self) -> None:
        """Finish the MCAP summary and write the final metadata.yaml."""
        if self._closed:
            return
        self._closed = True
        self._finish_file()
        self._write_metadata()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
