"""The learning pipeline as one object: typed events in, estimates, labels and refusals out.

Histograms (or images, with a describer), proximity readings (through the near-collision
trigger), near collisions detected elsewhere, odometry (speed for labelling, yaw for heading
changes), ground truth, time jumps and dictionary announcements go into `Pipeline.feed` one
at a time; every call returns an `Outcome` that says what came of the event: the frame's
estimates, the near collision and how many frames it labelled, a heading change, or why the
event was refused (a `Refusal`). The learner node converts messages into these events, the
offline tools (`run_sequence`, the in-process loop) make them from recorded or simulated
series, so live and offline learning are the same code.

Simultaneous events are ordered by `EVENT_ORDER` when series are merged (`merge_events`):
odometry and heading changes first (a frame taken at the instant of a turn already belongs to
the new heading), then ground truth, frames, and range readings last (a frame taken at the
trigger instant is still labelled).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .evaluation import NearestTruth
from .heading import HeadingChangeDetector
from .online import FrameEstimates, OnlineSelfSupervisedLearner
from .proximity import NearCollisionDetector, NearCollisionEvent, reading_problem
from .refusal import Refusal

__all__ = [
    'EVENT_ORDER',
    'DictionaryExpected',
    'Event',
    'GroundTruth',
    'HeadingChange',
    'HistogramFrame',
    'ImageFrame',
    'NearCollision',
    'Odometry',
    'Outcome',
    'Pipeline',
    'RangeReading',
    'Refusal',
    'TimeJump',
    'heading_changes',
    'merge_events',
    'turned',
]


# --- events ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class HistogramFrame:
    """One frame's texton histograms by region, made with `dictionary_id`."""

    stamp: float
    histograms: Mapping[str, Sequence[float] | np.ndarray]
    dictionary_id: str


@dataclass(frozen=True)
class ImageFrame:
    """One camera image; the pipeline's describer turns it into a HistogramFrame."""

    stamp: float
    image: np.ndarray
    encoding: str = 'rgb8'


@dataclass(frozen=True)
class RangeReading:
    """A REP-117 proximity reading, for the near-collision trigger."""

    stamp: float
    range: float
    min_range: float = 0.0
    max_range: float = math.inf


@dataclass(frozen=True)
class NearCollision:
    """A near collision detected elsewhere (the proximity node): label and learn. speed
    None: the learner's default speed (frames that carried odometry speeds integrate
    those)."""

    stamp: float
    trigger_distance: float
    speed: float | None = None


@dataclass(frozen=True)
class Odometry:
    """Forward speed (m/s) and yaw (rad) with yaw rate (rad/s); NaN where not known."""

    stamp: float
    speed: float = math.nan
    yaw: float = math.nan
    yaw_rate: float = 0.0


@dataclass(frozen=True)
class HeadingChange:
    """The heading changed at `stamp` (a commanded turn, or detected elsewhere)."""

    stamp: float


@dataclass(frozen=True)
class GroundTruth:
    """The true distance along the flight direction (m), for correlation only."""

    stamp: float
    range: float


@dataclass(frozen=True)
class TimeJump:
    """Time went backwards (a bag loop, a restarted simulator), noticed at `stamp`."""

    stamp: float = math.nan


@dataclass(frozen=True)
class DictionaryExpected:
    """Histograms of this dictionary are to be expected from now on (None: of none)."""

    dictionary_id: str | None
    num_bins: int | None = None


Event = (
    HistogramFrame
    | ImageFrame
    | RangeReading
    | NearCollision
    | Odometry
    | HeadingChange
    | GroundTruth
    | TimeJump
    | DictionaryExpected
)

EVENT_ORDER: dict[type, int] = {
    Odometry: 0,
    HeadingChange: 0,
    GroundTruth: 1,
    HistogramFrame: 2,
    ImageFrame: 2,
    NearCollision: 3,
    RangeReading: 3,
}


def merge_events(*streams: Iterable[Any]) -> Iterator[Any]:
    """Merge time-ordered streams of stamped events (those of EVENT_ORDER) into one, by
    stamp and then EVENT_ORDER."""
    return heapq.merge(*streams, key=lambda event: (event.stamp, EVENT_ORDER[type(event)]))


# --- outputs ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Outcome:
    """What one event did. `refused` is None for a used event."""

    refused: Refusal | None = None
    estimates: FrameEstimates | None = None  # an accepted frame
    truth: float = math.nan  # an accepted frame's true range, if already known
    paired: tuple[float, float] | None = None  # (frame stamp, range) a reading completed
    # A trigger, detected or given, whether learned from or refused (`refused` says why).
    near_collision: NearCollisionEvent | None = None
    labelled: int = 0  # frames the near collision labelled
    heading_changed: bool = False
    dictionary_changed: bool = False

    @property
    def accepted(self) -> bool:
        """The event was used."""
        return self.refused is None


USED = Outcome()


def turned(headings: HeadingChangeDetector, event: Odometry) -> bool:
    """Whether this odometry sample ends the straight segment: the pipeline's rule (a yaw
    rate that is not finite counts as none, a sample without a finite yaw is skipped)."""
    if not (math.isfinite(event.yaw) and math.isfinite(event.stamp)):
        return False
    rate = event.yaw_rate if math.isfinite(event.yaw_rate) else 0.0
    return headings.update(event.yaw, rate)


def heading_changes(
    odometry: Iterable[Sequence[float]], headings: HeadingChangeDetector | None = None
) -> np.ndarray:
    """Stamps at which a Pipeline sees the heading change in time-ordered odometry rows
    (stamp, speed, yaw, yaw_rate), e.g. for a flight report."""
    detector = headings or HeadingChangeDetector()
    events = (Odometry(*(float(value) for value in row[:4])) for row in odometry)
    return np.array([event.stamp for event in events if turned(detector, event)], dtype=float)


Describer = Callable[[float, np.ndarray, str], HistogramFrame | None]


class Pipeline:
    """Feeds events to one online learner through the trigger and heading detectors.

    `online` may be replaced (another learner kind, a loaded model); the detectors and
    the per-frame ground-truth pairing stay. Range readings always reach the learner's
    trigger check (`observe_range`); with `detect_near_collisions` False (the learner node,
    whose near collisions come from the proximity node as NearCollision events) they start
    no near collision themselves. `describer` turns ImageFrames into histogram
    frames (None until it can, e.g. while an in-flight dictionary is learned); the learner
    is told the dictionary of the frames it describes, never that of a HistogramFrame.
    """

    def __init__(
        self,
        online: OnlineSelfSupervisedLearner,
        detector: NearCollisionDetector | None = None,
        headings: HeadingChangeDetector | None = None,
        describer: Describer | None = None,
        detect_near_collisions: bool = True,
    ) -> None:
        self.online = online
        self.detect_near_collisions = detect_near_collisions
        self.detector = detector or NearCollisionDetector()
        self.headings = headings or HeadingChangeDetector()
        self.describer = describer
        self.latest_speed: float | None = None
        self._frame_truth = NearestTruth(online.config.ground_truth_tolerance_s)

    def feed(self, event: Event) -> Outcome:
        """Process one event; returns what came of it."""
        handler = _HANDLERS.get(type(event))
        if handler is None:
            raise TypeError(f'not a pipeline event: {event!r}')
        return handler(self, event)

    # --- frames ----------------------------------------------------------------------------
    def _histograms(self, event: HistogramFrame) -> Outcome:
        result = self.online.offer_histograms(event.stamp, event.histograms, event.dictionary_id)
        if isinstance(result, Refusal):
            return Outcome(refused=result)
        truth = self._frame_truth.frame(event.stamp, event.stamp)
        return Outcome(estimates=result, truth=math.nan if truth is None else truth)

    def _image(self, event: ImageFrame) -> Outcome:
        if self.describer is None:
            raise TypeError('image frames need a pipeline with a describer')
        frame = self.describer(event.stamp, event.image, event.encoding)
        if frame is None:
            return Outcome(refused=Refusal.NOT_DESCRIBED)
        # The describer made these histograms: its dictionary is the one to expect.
        self.online.expect_dictionary(frame.dictionary_id)
        return self._histograms(frame)

    # --- near collisions -------------------------------------------------------------------
    def _range(self, event: RangeReading) -> Outcome:
        problem = reading_problem(event.stamp, event.range)
        self.online.observe_range(event.stamp, event.range, event.min_range, event.max_range)
        if not self.detect_near_collisions:  # near collisions come from elsewhere
            return Outcome(refused=Refusal.BAD_RANGE) if problem else USED
        trigger = self.detector.feed(event.stamp, event.range, event.min_range, event.max_range)
        if problem:
            return Outcome(refused=Refusal.BAD_RANGE)
        if trigger is None:
            return USED
        speed = self.latest_speed if self.online.config.use_odometry_speed else None
        return self._learn(trigger, speed)

    def _near_collision(self, event: NearCollision) -> Outcome:
        trigger = NearCollisionEvent(event.stamp, event.trigger_distance)
        return self._learn(trigger, event.speed)

    def _learn(self, trigger: NearCollisionEvent, speed: float | None) -> Outcome:
        job = self.online.near_collision(trigger.stamp, trigger.distance, speed)
        if job is Refusal.BAD_NEAR_COLLISION:  # no trigger at all
            return Outcome(refused=job)
        if isinstance(job, Refusal):  # not learned from; still a trigger (the controller's)
            return Outcome(refused=job, near_collision=trigger)
        return Outcome(near_collision=trigger, labelled=job.learn())

    # --- motion ----------------------------------------------------------------------------
    def _odometry(self, event: Odometry) -> Outcome:
        # Each part is used when it is finite: an autopilot that reports attitude but no
        # velocity (NaN) still tells heading changes.
        usable_speed = math.isfinite(event.speed) and math.isfinite(event.stamp)
        usable_yaw = math.isfinite(event.yaw) and math.isfinite(event.stamp)
        if not (usable_speed or usable_yaw):
            return Outcome(refused=Refusal.BAD_ODOMETRY)
        refused = None
        if usable_speed:
            self.latest_speed = event.speed
            refused = self.online.odometry_speed(event.stamp, event.speed)
        changed = turned(self.headings, event)
        if changed:
            self.online.heading_changed(event.stamp)
        return Outcome(refused=refused, heading_changed=changed)

    def _heading(self, event: HeadingChange) -> Outcome:
        self.online.heading_changed(event.stamp)
        return Outcome(heading_changed=True)

    # --- the rest --------------------------------------------------------------------------
    def _ground_truth(self, event: GroundTruth) -> Outcome:
        refused = self.online.ground_truth(event.stamp, event.range)
        # Every reading is paired with the frames, as recorded: REP-117's +inf included.
        paired = self._frame_truth.reading(event.stamp, event.range)
        return Outcome(
            refused=refused, paired=None if paired is None else (paired[0], event.range)
        )

    def _time_jump(self, event: TimeJump) -> Outcome:
        self.online.time_jumped_back()
        self.headings.reset()
        self.detector.reset()
        self.latest_speed = None
        self._frame_truth.clear()
        return USED

    def _dictionary(self, event: DictionaryExpected) -> Outcome:
        changed = self.online.expect_dictionary(event.dictionary_id, event.num_bins)
        return Outcome(dictionary_changed=changed)


_HANDLERS: dict[type, Callable[[Pipeline, Any], Outcome]] = {
    HistogramFrame: Pipeline._histograms,
    ImageFrame: Pipeline._image,
    RangeReading: Pipeline._range,
    NearCollision: Pipeline._near_collision,
    Odometry: Pipeline._odometry,
    HeadingChange: Pipeline._heading,
    GroundTruth: Pipeline._ground_truth,
    TimeJump: Pipeline._time_jump,
    DictionaryExpected: Pipeline._dictionary,
}
