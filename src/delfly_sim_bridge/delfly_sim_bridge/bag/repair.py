"""Repair a damaged recording into a complete rosbag2 MCAP directory.

A recorder killed with SIGKILL (or a partial copy) leaves an MCAP file without its
summary and end magic, and a damaged disk or copy leaves chunks with bad bytes: `BagReader`
reads every intact chunk (damaged ones are refused and counted, never copied), but rosbags
and the mcap library's summary-based reader refuse such a file. This tool copies every
readable message (same topics, types, serialization formats, recorded schemas byte for byte,
log times) into a new bag written by `BagWriter`, which then has a summary and final
metadata.yaml. Any bag `BagReader` reads can be the input (an sqlite3 bag, a file- or
message-compressed one: what can be read of a damaged one is copied); the output is MCAP:

    python -m delfly_sim_bridge.bag.repair DAMAGED_BAG OUTPUT_BAG

Exit status 0 when the output is complete (also when the input was not damaged), 1 when
the input cannot be read at all or the output cannot be written.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from rosbags.typesys import get_types_from_msg
from rosbags.typesys.store import Typestore

from delfly_sim_bridge.bag.reader import BagDamage, BagReader, BagReadError
from delfly_sim_bridge.bag.typestore import make_typestore
from delfly_sim_bridge.bag.writer import BagWriteError, BagWriter
from delfly_sim_bridge.errors import SimBridgeError

PROGRESS_EVERY = 5000


class BagRepairError(SimBridgeError, RuntimeError):
    """The damaged bag cannot be read at all, or the repaired bag cannot be written."""


@dataclass
class RepairReport:
    """What was copied and where the input was damaged."""

    output: Path
    counts: dict[str, int] = field(default_factory=dict)  # topic -> messages recovered
    types: dict[str, str] = field(default_factory=dict)  # topic -> message type
    damage: list[BagDamage] = field(default_factory=list)
    skipped_chunks: int = 0  # damaged chunks refused while reading the input
    lost_messages: int | None = 0  # None: the input had no valid summary to count them
    start_ns: int | None = None
    end_ns: int | None = None

    @property
    def total(self) -> int:
        """Messages recovered over all topics."""
        return sum(self.counts.values())

    def summary(self) -> str:
        """Human-readable lines: per-topic counts, time range, where the damage was."""
        lines = [f'repaired bag: {self.output} ({self.total} messages)']
        for topic in sorted(self.counts):
            lines.append(f'  {topic} [{self.types[topic]}]: {self.counts[topic]} messages')
        if self.start_ns is not None and self.end_ns is not None:
            span = (self.end_ns - self.start_ns) / 1e9
            lines.append(f'  log time {self.start_ns} .. {self.end_ns} ns ({span:.3f} s)')
        if not self.damage:
            lines.append('  input was not damaged: copied as is')
        elif self.skipped_chunks or self.lost_messages != 0:
            lost = 'unknown' if self.lost_messages is None else self.lost_messages
            lines.append(
                f'  WARNING: {self.skipped_chunks} damaged chunk(s) skipped, messages lost: {lost}'
            )
        for item in self.damage:
            last = 'none' if item.last_log_time_ns is None else f'{item.last_log_time_ns} ns'
            if item.truncated:
                lost = item.size - item.offset
                where = (
                    f'{lost} damaged bytes after it'
                    if lost
                    else 'the file ends there: the chunk being filled was never written'
                )
                lines.append(
                    f'  damage in {item.file.name}: readable up to byte {item.offset} of '
                    f'{item.size} ({where}); last message read at {last}; {item.error}'
                )
                continue
            end = item.size if item.end is None else item.end
            after = 'nothing readable after it' if end >= item.size else f'read on from {end}'
            lines.append(
                f'  damage in {item.file.name}: bytes {item.offset}..{end} of {item.size} '
                f'skipped ({item.chunks} chunk(s) refused, {after}); last message before it '
                f'at {last}; {item.error}'
            )
        return '\n'.join(lines)


def _register_recorded_types(store: Typestore, schemas: dict[str, tuple[str, bytes]]) -> None:
    """Types the local typestore lacks are taken from the bag's own ros2msg schemas."""
    for typename, (encoding, data) in schemas.items():
        if typename in store.types or encoding != 'ros2msg':
            continue
        try:
            store.register(get_types_from_msg(data.decode(), typename))
        except (UnicodeDecodeError, ValueError) as exc:
            raise BagRepairError(f'cannot use the recorded schema of {typename}: {exc}') from exc


def repair(
    damaged: str | os.PathLike[str],
    output: str | os.PathLike[str],
    compression: str = 'zstd',
    progress: TextIO | None = None,
) -> RepairReport:
    """Copy the readable prefix of `damaged` into the new complete bag `output`."""
    try:
        reader = BagReader(damaged)
    except BagReadError as exc:
        raise BagRepairError(f'cannot read {damaged}: {exc}') from exc
    try:
        return _copy(reader, Path(output), compression, progress)
    finally:
        reader.close()


def _copy(
    reader: BagReader, output: Path, compression: str, progress: TextIO | None
) -> RepairReport:
    store = make_typestore()
    _register_recorded_types(store, reader.schemas)
    report = RepairReport(
        Path(output),
        damage=list(reader.damage),
        skipped_chunks=reader.skipped_chunks,
        lost_messages=reader.lost_messages,
    )
    expected = sum(reader.counts.values())
    try:
        with BagWriter(output, store, compression=compression) as writer:
            for topic, typename in reader.topics.items():
                writer.add_topic(
                    topic,
                    typename,
                    reader.schemas.get(typename),
                    reader.formats.get(topic, 'cdr'),
                )
                report.types[topic] = typename
                report.counts[topic] = 0
            for message in reader.messages():
                writer.write(message.topic, message.log_time_ns, message.data)
                report.counts[message.topic] += 1
                stamp = message.log_time_ns
                report.start_ns = stamp if report.start_ns is None else min(report.start_ns, stamp)
                report.end_ns = stamp if report.end_ns is None else max(report.end_ns, stamp)
                if progress is not None and report.total % PROGRESS_EVERY == 0:
                    print(f'  {report.total}/{expected} messages copied', file=progress)
    except BagWriteError as exc:
        raise BagRepairError(f'cannot write {output}: {exc}') from exc
    return report


def main(argv: list[str] | None = None) -> int:
    """Command line: repair, print progress to stderr and the summary to stdout."""
    parser = argparse.ArgumentParser(
        prog='python -m delfly_sim_bridge.bag.repair',
        description='Copy the readable part of a damaged (e.g. SIGKILLed) rosbag2 '
        'recording (MCAP or sqlite3) into a new, complete MCAP bag that rosbags, ros2 bag and '
        'Foxglove read.',
    )
    parser.add_argument('damaged', help='damaged bag directory, or a bare .mcap or .db3 file')
    parser.add_argument('output', help='new bag directory to write (must not exist)')
    parser.add_argument(
        '--compression', choices=('zstd', 'lz4', 'none'), default='zstd', help='chunks'
    )
    parser.add_argument('--quiet', action='store_true', help='no progress lines')
    args = parser.parse_args(argv)
    progress = None if args.quiet else sys.stderr
    if progress is not None:
        print(f'reading {args.damaged} ...', file=progress)
    try:
        report = repair(args.damaged, args.output, args.compression, progress)
    except BagRepairError as exc:
        print(f'repair failed: {exc}', file=sys.stderr)
        return 1
    print(report.summary())
    return 0


if __name__ == '__main__':
    sys.exit(main())
