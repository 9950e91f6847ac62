"""Read rosbag2 MCAP directories or bare .mcap files, tolerating damage and truncation.

The records are walked by `mcap_scan.McapScan`, not trusted to the summary: a file cut
short (a crashed or SIGKILLed recorder, a partial copy) yields every message up to the cut;
a damaged chunk (bad CRC, bad length field, a decompression error) is refused as a whole,
counted, and reading goes on at the next intact chunk. No message of a damaged chunk is
ever passed on. `damage`, `warnings`, `skipped_chunks` and `lost_messages` say what was lost.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import yaml

from delfly_sim_bridge.bag.mcap_scan import (
    ChannelRecord,
    DamagedRange,
    McapScan,
    MessageRecord,
    NotMcapError,
    SchemaRecord,
)
from delfly_sim_bridge.errors import SimBridgeError


class BagReadError(SimBridgeError, RuntimeError):
    """The bag cannot be opened at all (missing, not MCAP, not ros2)."""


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


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: CDR bytes as they were on the wire."""

    topic: str
    typename: str
    log_time_ns: int
    data: bytes


def resolve_mcap_files(path: str | os.PathLike[str]) -> list[Path]:
    """The .mcap files of a bag directory (metadata order) or the bare file itself."""
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        if path.exists():  # a FIFO, socket or device: never opened, so never waited on
            raise BagReadError(f'{path} is not a regular file or a bag directory')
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
    """Iterate the messages of a bag; `topics`, `counts` and the damage after one scan."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.files = resolve_mcap_files(self.path)
        self.topics: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.warnings: list[str] = []
        self.damage: list[BagDamage] = []
        self.skipped_chunks = 0  # damaged chunks refused (or lost, by the summary's index)
        self.lost_messages: int | None = 0  # None: damaged, and no valid summary to count
        # typename -> (schema encoding, schema data): lets a copy keep the recorded schemas
        self.schemas: dict[str, tuple[str, bytes]] = {}
        self._channels: dict[Path, dict[int, tuple[str, str]]] = {}
        for file in self.files:
            self._survey(file)

    @property
    def truncated(self) -> bool:
        """Some part of the bag could not be read (damaged, cut short, garbage appended)."""
        return bool(self.damage)

    @staticmethod
    def _open(file: Path) -> McapScan:
        try:
            return McapScan(file)
        except NotMcapError as exc:
            raise BagReadError(f'{file} is not a readable MCAP file: {exc}') from exc

    def _survey(self, file: Path) -> None:
        """First pass: channels, counts, time range and damage of one file."""
        with self._open(file) as scan:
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
        if damage and not channels:
            raise BagReadError(f'{file} is not a readable MCAP file: {damage[0].error}')
        for schema in schemas.values():
            self.schemas.setdefault(schema.name, (schema.encoding, schema.data))
        table: dict[int, tuple[str, str]] = {}
        for channel_id in sorted(channels):
            channel = channels[channel_id]
            channel_schema = schemas.get(channel.schema_id)
            table[channel_id] = (channel.topic, channel_schema.name if channel_schema else '')
            self.topics.setdefault(channel.topic, table[channel_id][1])
        self._channels[file] = table
        recovered = 0
        orphans = 0
        for channel_id, (count, first, last) in per_channel.items():
            if channel_id not in table:
                orphans += count  # no readable record says what these are
                continue
            recovered += count
            topic = table[channel_id][0]
            self.counts[topic] = self.counts.get(topic, 0) + count
            self.start_ns = first if self.start_ns is None else min(self.start_ns, first)
            self.end_ns = last if self.end_ns is None else max(self.end_ns, last)
        self.skipped_chunks += lost_chunks
        if expected is not None:
            lost = max(0, expected - recovered)
        elif damage or orphans:
            lost = None  # damaged and no summary to say how many were there
        else:
            lost = 0
        if lost is None or self.lost_messages is None:
            self.lost_messages = None
        else:
            self.lost_messages += lost
        for damaged, stamp in zip(damage, last_stamp, strict=True):
            self.damage.append(self._damage(file, size, damaged, stamp))
            self.warnings.append(self._warning(file, size, damaged))
        if damage or orphans:
            lost_text = 'an unknown number of' if lost is None else str(lost)
            orphan_text = f', {orphans} on channels no readable record defines' if orphans else ''
            self.warnings.append(
                f'{file.name}: {lost_chunks} damaged chunk(s) skipped, {lost_text} message(s) '
                f'lost{orphan_text}; {recovered} read'
            )

    @staticmethod
    def _damage(file: Path, size: int, item: DamagedRange, stamp: int | None) -> BagDamage:
        return BagDamage(
            file, item.offset, size, item.error, stamp, item.end, item.chunks, item.truncated
        )

    @staticmethod
    def _warning(file: Path, size: int, item: DamagedRange) -> str:
        if item.truncated:
            return (
                f'{file.name}: {item.error} (byte {item.offset} of {size}: killed recorder or '
                'partial copy); read up to the damage'
            )
        after = (
            'nothing readable after it'
            if item.end >= size
            else f'reading went on at byte {item.end}'
        )
        return (
            f'{file.name}: damaged bytes {item.offset}..{item.end} of {size} ({item.error}); '
            f'{item.chunks} chunk(s) refused there, {after}'
        )

    def messages(self, topics: list[str] | None = None) -> Iterator[BagMessage]:
        """Messages in file order (time order for bags written by a recorder)."""
        wanted = None if topics is None else set(topics)
        for file in self.files:
            table = self._channels[file]
            with self._open(file) as scan:
                for item in scan.items():
                    if not isinstance(item, MessageRecord) or item.channel_id not in table:
                        continue
                    topic, typename = table[item.channel_id]
                    if wanted is None or topic in wanted:
                        yield BagMessage(topic, typename, item.log_time, item.data)
