"""The simulator's lockstep in the learning graph: when the avoidance node answers a frame,
and in which order the learner takes in a frame and its near collision.

In lockstep (docs/lockstep.md) the simulator steps the next frame only once the controller
has answered the last one, and the controller answers a frame once, when both chains from
the simulator have answered it:
- the range chain: the proximity node's `proximity/checked` with the frame's stamp (the near
  collision the reading may have started is published before it);
- the vision chain: the learner's estimate of the frame, or, where there is none, the
  histogram node's `textons/skipped` (no dictionary yet, or a refused image) or the
  learner's `distance/skipped` (refused histograms).
Stamps are integer nanoseconds, compared exactly.
"""

from __future__ import annotations

from typing import Any, Generic, Protocol, TypeVar

Item = TypeVar('Item')
Frame = TypeVar('Frame')


class Stamped(Protocol):
    """A ROS header (std_msgs/Header), as far as lockstep reads it."""

    @property
    def stamp(self) -> Any: ...


def stamp_ns(header: Stamped) -> int:
    """A header's stamp in integer nanoseconds (exact, as lockstep compares them)."""
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


class LockstepAnswers:
    """Which frame, if any, is due for its one command after each input."""

    def __init__(self) -> None:
        self.checked = 0  # the newest frame the range chain answered (ns; 0: none)
        self.seen = 0  # the newest frame the vision chain answered
        self.answered = 0
        self.answers = 0

    @property
    def newest(self) -> int:
        """The newest frame stamp either chain answered (ns; 0 before any)."""
        return max(self.checked, self.seen)

    def on_checked(self, stamp: int) -> int | None:
        """The proximity node has taken in the reading of this frame."""
        self.checked = max(self.checked, stamp)
        return self._due()

    def on_vision(self, stamp: int) -> int | None:
        """The vision chain has answered this frame (an estimate, or skipped)."""
        self.seen = max(self.seen, stamp)
        return self._due()

    def _due(self) -> int | None:
        frame = min(self.checked, self.seen)
        if frame <= self.answered:
            return None
        self.answered = frame
        self.answers += 1
        return frame


FRAME, NEAR_COLLISION = 'frame', 'near_collision'


class AvoidanceInputOrder(Generic[Item]):
    """The avoidance controller's inputs in lockstep, taken in when their frame is answered.

    The in-process loop gives the controller a frame's near collision, then its estimates,
    then asks for the command, all at the frame's stamp. Over DDS the near collision (from the
    proximity node) and the estimates (from the learner) arrive in either order, and the node
    clock (/clock) may still be at the previous frame when they do: taken in on arrival, the
    same seed turned a frame earlier or later on another run. This holds both until the frame
    is answered; `due` returns them in the in-process order: oldest frame first, at one stamp
    the near collision before the estimates. Stamps are integer nanoseconds.
    """

    def __init__(self) -> None:
        self._held: list[tuple[int, int, str, Item | None]] = []

    def on_near_collision(self, stamp: int) -> None:
        """A near collision of the frame with this stamp arrived."""
        self._held.append((stamp, 0, NEAR_COLLISION, None))

    def on_estimates(self, stamp: int, estimates: Item) -> None:
        """The estimates of the frame with this stamp arrived."""
        self._held.append((stamp, 1, FRAME, estimates))

    def due(self, frame: int) -> list[tuple[str, Item | None]]:
        """What to take in before answering `frame`: (NEAR_COLLISION, None) or
        (FRAME, estimates), of this frame and any before it."""
        ready = sorted((e for e in self._held if e[0] <= frame), key=lambda e: e[:2])
        self._held = [entry for entry in self._held if entry[0] > frame]
        return [(kind, item) for _, _, kind, item in ready]

    @property
    def held(self) -> int:
        """Inputs waiting for their frame's answer (for diagnostics)."""
        return len(self._held)


class LearnerInputOrder(Generic[Frame, Item]):
    """The learner's inputs in lockstep, taken in in the in-process loop's order.

    The in-process loop takes a frame's odometry, then its histograms (estimates), then the
    near collision its range reading started. Over DDS they arrive by different paths, in
    any order; this holds:
    - a frame's histograms until its odometry (`odom` with its stamp, or a later one: one
      lost costs the simulator a timeout) has been taken in;
    - each near collision until its frame is known (the next `proximity/checked`: the
      proximity node publishes it after the near collision) and that frame's histograms
      (or its `textons/skipped`) have been taken in.
    Every call returns what to take in now, in order: (FRAME, frame) or (NEAR_COLLISION,
    item). Stamps are integer nanoseconds. More than `max_held` inputs waiting (a graph
    where the proximity node or odometry is not in lockstep) releases them all, in stamp
    order, counted in `overflows`: memory stays bounded and nothing is lost.
    """

    def __init__(self, max_held: int = 200) -> None:
        self.max_held = max_held
        self.overflows = 0
        self._frames: list[tuple[int, Frame]] = []  # held: (stamp, histograms)
        self._untagged: list[Item] = []  # arrived; their frame's check not yet
        self._tagged: list[tuple[int, Item]] = []  # (frame stamp, near collision)
        self.odom = 0  # the newest frame whose odometry was taken in
        self.checked = 0  # the newest frame the proximity node checked
        self.vision = 0  # the newest frame whose histograms (or skip) were taken in

    def on_frame(self, stamp: int, frame: Frame) -> list[tuple[str, Any]]:
        """A frame's histograms arrived."""
        self._frames.append((stamp, frame))
        return self._flush() if self.held > self.max_held else self._ready()

    def on_near_collision(self, item: Item) -> list[tuple[str, Any]]:
        """A near collision arrived: held until its frame is known and taken in."""
        self._untagged.append(item)
        return self._flush() if self.held > self.max_held else []

    def _flush(self) -> list[tuple[str, Any]]:
        """Everything held, in stamp order (untagged near collisions last), counted."""
        self.overflows += 1
        entries: list[tuple[int, int, str, Any]] = [
            (stamp, 0, FRAME, frame) for stamp, frame in self._frames
        ]
        entries += [(stamp, 1, NEAR_COLLISION, item) for stamp, item in self._tagged]
        entries.sort(key=lambda entry: entry[:2])
        ready: list[tuple[str, Any]] = [(kind, value) for _, _, kind, value in entries]
        ready += [(NEAR_COLLISION, item) for item in self._untagged]
        if self._frames:
            self.vision = max(self.vision, max(stamp for stamp, _ in self._frames))
        self._frames, self._tagged, self._untagged = [], [], []
        return ready

    def on_odom(self, stamp: int) -> list[tuple[str, Any]]:
        """A frame's odometry has been taken in."""
        self.odom = max(self.odom, stamp)
        return self._ready()

    def on_checked(self, stamp: int) -> list[tuple[str, Any]]:
        """The proximity node's check of a frame: the near collisions held are of it."""
        self.checked = max(self.checked, stamp)
        self._tagged += [(stamp, item) for item in self._untagged]
        self._untagged.clear()
        return self._ready()

    def on_skipped(self, stamp: int) -> list[tuple[str, Any]]:
        """A frame the histogram node answered without histograms."""
        self.vision = max(self.vision, stamp)
        return self._ready()

    def _ready(self) -> list[tuple[str, Any]]:
        ready: list[tuple[str, Any]] = []
        while True:
            frames = [entry for entry in self._frames if entry[0] <= self.odom]
            near = [entry for entry in self._tagged if entry[0] <= self.vision]
            if not frames and not near:
                return ready
            # The earliest first; at one stamp the frame before its near collision.
            frame_at = min((stamp for stamp, _ in frames), default=None)
            near_at = min((stamp for stamp, _ in near), default=None)
            if frame_at is not None and (near_at is None or frame_at <= near_at):
                entry = next(e for e in self._frames if e[0] == frame_at)
                self._frames.remove(entry)
                self.vision = max(self.vision, frame_at)
                ready.append((FRAME, entry[1]))
            else:
                assert near_at is not None
                tagged = next(e for e in self._tagged if e[0] == near_at)
                self._tagged.remove(tagged)
                ready.append((NEAR_COLLISION, tagged[1]))

    @property
    def held(self) -> int:
        """Inputs waiting (for diagnostics)."""
        return len(self._frames) + len(self._untagged) + len(self._tagged)
