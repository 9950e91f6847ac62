"""Read rosbag2 MCAP directories or bare .mcap files, tolerating truncation.

The reader streams records instead of trusting the summary, so a file cut short (a
crashed or SIGKILLed recorder, a partial copy) yields every message up to the damage and
sets `truncated` with a warning text instead of raising.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

try:  # the decompressors raise their own errors on a damaged chunk
    from backports.zstd import ZstdError
except ImportError:  # pragma: no cover - depends on the installed zstd binding
    ZstdError = ValueError

DAMAGE_ERRORS = (McapError, EOFError, struct.error, ValueError, ZstdError, RuntimeError)


class BagReadError(RuntimeError):
    """The bag cannot be opened at all (missing, not MCAP, not ros2)."""


@dataclass(frozen=True)
class BagDamage:
    """Where a file stops being readable: bytes [0, offset) held complete records."""

    file: Path
    offset: int  # end of the last complete record read (chunk granularity)
    size: int  # file size on disk; size - offset bytes were lost
    error: str  # what the stream reader raised at the damage
    last_log_time_ns: int | None  # stamp of the last message read before the damage


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: CDR bytes as they were on the wire."""

    topic: str
    typename: str
    log_time_ns: int
    data: bytes


def resolve_mcap_files(path: str | os.PathLike) -> list[Path]:
    """The .mcap files of a bag directory (metadata order) or the bare file itself."""
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagReadError(f'{path} does not exist')
    metadata = path / 'metadata.yaml'
    if metadata.is_file():
        try:
            info = yaml.safe_load(metadata.read_text())['rosbag2_bagfile_information']
            files = [path / name for name in info.get('relative_file_paths', [])]
        except (yaml.YAMLError, KeyError, TypeError) as exc:
            raise BagReadError(f'{metadata} is not rosbag2 metadata: {exc}') from exc
        existing = [f for f in files if f.is_file()]
        if existing:
            return existing
    found = sorted(path.glob('*.mcap'))
    if not found:
        raise BagReadError(f'{path} has no .mcap file')
    return found


class BagReader:
    """Iterate the messages of a bag; `topics`, `counts` and `truncated` after one scan."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.files = resolve_mcap_files(self.path)
        self.topics: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.truncated = False
        self.warnings: list[str] = []
        self.damage: list[BagDamage] = []
        # typename -> (schema encoding, schema data): lets a copy keep the recorded schemas
        self.schemas: dict[str, tuple[str, bytes]] = {}
        for message in self._iterate(collect=True):
            self.counts[message.topic] = self.counts.get(message.topic, 0) + 1
            stamp = message.log_time_ns
            self.start_ns = stamp if self.start_ns is None else min(self.start_ns, stamp)
            self.end_ns = stamp if self.end_ns is None else max(self.end_ns, stamp)

    def _iterate(self, collect: bool) -> Iterator[BagMessage]:
        for file in self.files:
            schemas: dict[int, str] = {}
            channels: dict[int, tuple[str, str]] = {}
            try:
                stream = file.open('rb')
            except OSError as exc:
                raise BagReadError(f'cannot open {file}: {exc}') from exc
            with stream:
                good_offset = 0
                last_stamp = None
                try:
                    for record in StreamReader(stream).records:
                        good_offset = stream.tell()
                        if isinstance(record, Schema):
                            schemas[record.id] = record.name
                            if collect:
                                self.schemas.setdefault(
                                    record.name, (record.encoding, bytes(record.data))
                                )
                        elif isinstance(record, Channel):
                            typename = schemas.get(record.schema_id, '')
                            channels[record.id] = (record.topic, typename)
                            if collect:
                                self.topics.setdefault(record.topic, typename)
                        elif isinstance(record, Message) and record.channel_id in channels:
                            topic, typename = channels[record.channel_id]
                            last_stamp = record.log_time
                            yield BagMessage(topic, typename, record.log_time, bytes(record.data))
                except DAMAGE_ERRORS as exc:
                    if collect:
                        self.truncated = True
                        self.damage.append(
                            BagDamage(
                                file,
                                good_offset,
                                file.stat().st_size,
                                f'{type(exc).__name__}: '
                                f'{exc or "the file ends before its summary and footer"}',
                                last_stamp,
                            )
                        )
                        self.warnings.append(
                            f'{file.name}: damaged or truncated after the last complete '
                            f'record ({type(exc).__name__}: {exc}); read up to the damage'
                        )
                    if collect and not schemas:
                        raise BagReadError(f'{file} is not a readable MCAP file: {exc}') from exc

    def messages(self, topics: list[str] | None = None) -> Iterator[BagMessage]:
        """Messages in file order (time order for bags written by a recorder)."""
        wanted = None if topics is None else set(topics)
        for message in self._iterate(collect=False):
            if wanted is None or message.topic in wanted:
                yield message
