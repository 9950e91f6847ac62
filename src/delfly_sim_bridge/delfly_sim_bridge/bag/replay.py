"""Replay planning (no rclpy): which message goes out when, on which topic, at which clock.

Timing: a message logged at t is due (t - t_first) / rate wall seconds after playback
starts. With `loop`, playback starts over after the last message (plus `loop_gap_s` /
rate); the clock then jumps back to the first stamp, which downstream nodes on
use_sim_time see as time going backwards. Output topic names are relative (the leading
'/' of recorded names is dropped, so a namespace applies), after remapping. Only CDR
topics are played: a publisher sends its bytes as CDR (`unplayable` names the others).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field

from delfly_sim_bridge.bag.reader import BagReader
from delfly_sim_bridge.errors import SimBridgeError


class ReplayConfigError(SimBridgeError, ValueError):
    """A replay option is invalid."""


@dataclass(frozen=True)
class PlaybackEvent:
    """One message to publish."""

    due_s: float  # wall seconds after playback start
    clock_ns: int  # sim clock at this message (its log time)
    topic: str  # output topic (relative, remapped)
    typename: str
    data: bytes
    loop: int  # 0 for the first pass


def normalise_topic(name: str) -> str:
    """Recorded '/camera/image_raw' and relative 'camera/image_raw' are the same topic."""
    return name.lstrip('/')


# `topics: [all]` plays every recorded topic (as an empty list does).
ALL_TOPICS = 'all'


@dataclass(frozen=True)
class TopicSelection:
    """Which recorded topics a replay plays (normalised names, with their message counts),
    which it leaves out, which required ones the bag lacks, and which derived topics (ones
    the replaying graph's own nodes publish) it plays all the same."""

    played: dict[str, int] = field(default_factory=dict)
    left_out: dict[str, int] = field(default_factory=dict)
    missing: tuple[str, ...] = ()
    derived_played: tuple[str, ...] = ()

    def wanted(self) -> list[str] | None:
        """The `topics` of playback_events (None: all)."""
        return list(self.played) if self.left_out else None


def select_topics(
    recorded: Mapping[str, int],
    topics: Iterable[str] = (),
    required: Iterable[str] = (),
    derived: Iterable[str] = (),
) -> TopicSelection:
    """What a replay of a bag with `recorded` {topic: messages} plays, given the topics asked
    for (empty or `all`: every one), the topics it must have (a learning graph's camera and
    range sensor) and the topics the graph's nodes derive from them (played again, their
    recorded copies would make every near collision count twice)."""
    counts: dict[str, int] = {}
    for name, count in recorded.items():
        key = normalise_topic(name)
        counts[key] = counts.get(key, 0) + count
    asked = {normalise_topic(t) for t in topics if t}
    every = not asked or ALL_TOPICS in asked
    played = {name: n for name, n in counts.items() if every or name in asked}
    left_out = {name: n for name, n in counts.items() if name not in played}
    missing = tuple(
        name for name in (normalise_topic(t) for t in required if t) if not played.get(name)
    )
    derived_names = {normalise_topic(t) for t in derived if t}
    return TopicSelection(
        played,
        left_out,
        missing,
        tuple(name for name in played if name in derived_names),
    )


def parse_remaps(items: list[str]) -> dict[str, str]:
    """'from:=to' strings (ros2 bag play style) to a mapping of normalised names."""
    remaps = {}
    for item in items:
        source, sep, target = item.partition(':=')
        if not sep or not source.strip('/') or not target.strip('/'):
            raise ReplayConfigError(f'remap {item!r} must look like from:=to')
        remaps[normalise_topic(source)] = normalise_topic(target)
    return remaps


def unplayable(reader: BagReader) -> dict[str, str]:
    """Recorded topics whose serialization format is not CDR, with that format."""
    return {topic: fmt for topic, fmt in reader.formats.items() if fmt != 'cdr'}


def playback_events(
    reader: BagReader,
    rate: float = 1.0,
    loop: bool = False,
    start_offset_s: float = 0.0,
    topics: list[str] | None = None,
    remaps: dict[str, str] | None = None,
    max_loops: int | None = None,
    loop_gap_s: float = 0.1,
) -> Iterator[PlaybackEvent]:
    """Yield events in order; endless with loop=True unless max_loops is given."""
    if not rate > 0:
        raise ReplayConfigError(f'rate must be > 0, got {rate!r}')
    if not start_offset_s >= 0:
        raise ReplayConfigError(f'start offset must be >= 0, got {start_offset_s!r}')
    if reader.start_ns is None:
        return
    wanted = None if not topics else {normalise_topic(t) for t in topics}
    skipped = set(unplayable(reader))
    remaps = remaps or {}
    first_ns = reader.start_ns + round(start_offset_s * 1e9)
    wall_base = 0.0
    loop_index = 0
    while True:
        last_ns = None
        for message in reader.messages():
            if message.log_time_ns < first_ns or message.topic in skipped:
                continue
            name = normalise_topic(message.topic)
            if wanted is not None and name not in wanted:
                continue
            last_ns = message.log_time_ns
            yield PlaybackEvent(
                due_s=wall_base + (message.log_time_ns - first_ns) / 1e9 / rate,
                clock_ns=message.log_time_ns,
                topic=remaps.get(name, name),
                typename=message.typename,
                data=message.data,
                loop=loop_index,
            )
        loop_index += 1
        if last_ns is None or not loop or (max_loops is not None and loop_index >= max_loops):
            return
        wall_base += ((last_ns - first_ns) / 1e9 + loop_gap_s) / rate
