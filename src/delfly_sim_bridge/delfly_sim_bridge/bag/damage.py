"""A damaged-bag corpus: damage an intact bag in one byte range and score what a reader got.

The ground truth comes from the intact file read by the mcap library's own stream reader
(an implementation independent of `mcap_scan`), chunk by chunk with its byte span. For a
damaged copy, a chunk is *intact* when its record does not overlap the damaged range; the
score is how many messages of the intact chunks `BagReader` returns, and how many returned
messages are not byte-identical to a recorded one (corrupted messages passed on: must be 0).

Used by the tests (test_bag_damage.py) and bench/bench_bag_damage.py:

    python -m delfly_sim_bridge.bag.damage BAG_DIR   # one line per damage kind
"""

from __future__ import annotations

import shutil
import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from delfly_sim_bridge.bag.reader import BagReader, resolve_mcap_files

Key = tuple[str, int, bytes]  # topic, log time, payload


@dataclass(frozen=True)
class ChunkSpan:
    """One chunk record of the intact file: bytes [start, end) and its messages."""

    start: int
    end: int
    messages: tuple[Key, ...]


@dataclass(frozen=True)
class Layout:
    """An intact MCAP file as chunks, plus where its summary section starts."""

    size: int
    chunks: tuple[ChunkSpan, ...]
    data_end: int  # end of the last chunk's trailing records (the summary follows)


def layout_of(mcap_file: Path) -> Layout:
    """Chunk spans and messages of an intact file, by the mcap library's stream reader."""
    chunks = []
    topics: dict[int, str] = {}
    with mcap_file.open('rb') as stream:
        reader = StreamReader(stream, emit_chunks=True, validate_crcs=True)
        previous = 8
        data_end = 8
        for record in reader.records:
            here = stream.tell()
            if isinstance(record, Chunk):
                keys = []
                for inner in breakup_chunk(record, validate_crc=True):
                    if isinstance(inner, Channel):
                        topics[inner.id] = inner.topic
                    elif isinstance(inner, Message):
                        keys.append((topics[inner.channel_id], inner.log_time, bytes(inner.data)))
                chunks.append(ChunkSpan(previous, here, tuple(keys)))
                data_end = here
            previous = here
    return Layout(mcap_file.stat().st_size, tuple(chunks), data_end)


# The damaged bytes and the range [start, end) that was damaged.
Damaged = tuple[bytearray, int, int]
Damage = Callable[[bytearray, Layout, np.random.Generator], Damaged]


def _middle(layout: Layout) -> ChunkSpan:
    return layout.chunks[len(layout.chunks) // 2]


def flip_bit(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
    """One flipped bit inside the data of a chunk in the middle of the file."""
    chunk = _middle(layout)
    at = int(rng.integers(chunk.start + 60, chunk.end))
    data[at] ^= 1 << int(rng.integers(0, 8))
    return data, at, at + 1


def bad_byte(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
    """One byte of a chunk's data replaced by another value."""
    chunk = _middle(layout)
    at = (chunk.start + chunk.end) // 2
    data[at] = (data[at] + 1 + int(rng.integers(0, 255))) % 256
    return data, at, at + 1


def chunk_length(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
    """The record length field of a chunk changed (its third byte: +-65 kB)."""
    chunk = _middle(layout)
    at = chunk.start + 1 + 2
    data[at] ^= 0x5A
    return data, at, at + 1


def chunk_opcode(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
    """A chunk's opcode byte zeroed (not a valid opcode): the chunk before it is intact."""
    chunk = _middle(layout)
    data[chunk.start] = 0
    return data, chunk.start, chunk.start + 1


def chunk_size_field(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
    """A chunk's uncompressed-size field made huge (2**46 more): no giant allocation."""
    chunk = _middle(layout)
    at = chunk.start + 9 + 16 + 5
    data[at] ^= 0x40
    return data, at, at + 1


def first_chunk(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
    """A bad byte in the first chunk, the one that defines the schemas and channels."""
    chunk = layout.chunks[0]
    at = (chunk.start + chunk.end) // 2
    data[at] ^= 0xFF
    return data, at, at + 1


def truncate(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
    """The file cut at 60 % of its size (a partial copy), inside some chunk."""
    cut = int(len(data) * 0.6)
    return data[:cut], cut, len(data)


def zero_across_boundary(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
    """4 kB of zeros across the boundary between two chunks."""
    chunk = _middle(layout)
    start, end = chunk.start - 2048, chunk.start + 2048
    data[start:end] = bytes(end - start)
    return data, start, end


def append_garbage(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
    """10 kB of random bytes appended after the end magic."""
    size = len(data)
    return data + rng.integers(0, 256, 10_000, dtype=np.uint8).tobytes(), size, size + 10_000


def damage_summary(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
    """A bad byte in the summary section (its CRC no longer holds)."""
    at = (layout.data_end + layout.size) // 2
    data[at] ^= 0xFF
    return data, at, at + 1


def damage_footer(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
    """The footer's summary start offset damaged."""
    at = layout.size - 8 - 20 + 2
    data[at] ^= 0xFF
    return data, at, at + 1


KINDS: dict[str, Damage] = {
    'bit flip in a chunk': flip_bit,
    'bad byte in a chunk': bad_byte,
    'chunk length field': chunk_length,
    'chunk opcode zeroed': chunk_opcode,
    'chunk size field': chunk_size_field,
    'bad byte in the first chunk': first_chunk,
    'truncated at 60 %': truncate,
    'zeros across a chunk boundary': zero_across_boundary,
    'garbage appended': append_garbage,
    'damaged summary': damage_summary,
    'damaged footer': damage_footer,
}


def random_range(seed: int) -> Damage:
    """Random bytes over a random range of 1..4096 bytes at a random position."""

    def damage(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
        local = np.random.default_rng(seed)
        length = int(local.integers(1, 4097))
        start = int(local.integers(8, len(data) - length))
        data[start : start + length] = local.integers(0, 256, length, dtype=np.uint8).tobytes()
        return data, start, start + length

    return damage


@dataclass(frozen=True)
class Score:
    """What a reader got from one damaged copy."""

    intact: int  # messages in chunks the damage does not touch
    recovered: int  # messages returned that were recorded
    corrupted: int  # messages returned that were never recorded (must be 0)
    damaged_chunks: int  # chunks the damaged range overlaps (or removes)
    skipped_chunks: int  # what the reader reported
    warnings: tuple[str, ...]

    @property
    def fraction(self) -> float:
        """Recovered share of the intact messages."""
        return self.recovered / self.intact if self.intact else 1.0


def damaged_copy(
    bag: Path, damage: Damage, workdir: Path, seed: int = 0
) -> tuple[Path, Layout, int, int]:
    """A copy of `bag` (one file) in `workdir` with `damage` applied to its MCAP file.

    Returns the copy, the intact file's layout and the damaged byte range [start, end).
    """
    (source,) = resolve_mcap_files(bag)
    layout = layout_of(source)
    target = workdir / bag.name
    if target.exists():
        shutil.rmtree(target)
    shutil.copytree(bag, target)
    damaged, start, end = damage(
        bytearray(source.read_bytes()), layout, np.random.default_rng(seed)
    )
    (target / source.name).write_bytes(bytes(damaged))
    return target, layout, start, end


def _crash(data: bytearray, layout: Layout, rng: np.random.Generator) -> Damaged:
    """A bad byte in the first chunk, then the file cut at 60 %: (data, bad byte, cut)."""
    data, bad, _ = first_chunk(data, layout, rng)
    data, cut, _ = truncate(data, layout, rng)
    return data, bad, cut


def crashed_copy(bag: Path, workdir: Path) -> tuple[Path, Counter[Key]]:
    """`bag` (one file) as a crash on a bad disk leaves it, and the messages still intact.

    A bad byte in the first chunk (the one whose records define every channel) and the file
    cut at 60 % (a recorder killed mid-chunk: no summary); the intact messages are those of
    the chunks neither touches.
    """
    target, layout, bad, cut = damaged_copy(bag, _crash, workdir)
    intact = Counter(
        k for c in layout.chunks if c.end <= cut and not c.start <= bad < c.end for k in c.messages
    )
    return target, intact


def score(bag: Path, damage: Damage, workdir: Path, seed: int = 0) -> Score:
    """Damage a copy of `bag` (one file) in `workdir` and score `BagReader` on it."""
    target, layout, start, end = damaged_copy(bag, damage, workdir, seed)
    touched = [c for c in layout.chunks if c.start < end and start < c.end]
    intact = Counter(k for c in layout.chunks if c not in touched for k in c.messages)
    recorded = Counter(k for c in layout.chunks for k in c.messages)
    reader = BagReader(target)
    got = Counter((m.topic, m.log_time_ns, m.data) for m in reader.messages())
    corrupted = sum((got - recorded).values())
    return Score(
        intact=sum(intact.values()),
        recovered=sum((got & intact).values()),
        corrupted=corrupted,
        damaged_chunks=len(touched),
        skipped_chunks=reader.skipped_chunks,
        warnings=tuple(reader.warnings),
    )


def main(argv: list[str] | None = None) -> int:
    """Score every damage kind (and 20 random ranges) on one bag; one line each."""
    import tempfile

    args = sys.argv[1:] if argv is None else argv
    bag = Path(args[0])
    kinds = dict(KINDS)
    kinds.update({f'random range (seed {s})': random_range(s) for s in range(20)})
    with tempfile.TemporaryDirectory() as tmp:
        for name, damage in kinds.items():
            result = score(bag, damage, Path(tmp))
            print(
                f'{name:34s} recovered {result.recovered:5d}/{result.intact:5d} intact '
                f'({result.fraction:6.1%})  corrupted passed on {result.corrupted}  '
                f'chunks damaged {result.damaged_chunks} reported {result.skipped_chunks}'
            )
    return 0


if __name__ == '__main__':
    sys.exit(main())
