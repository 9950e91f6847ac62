"""Near-collision detection from a range sensor following REP-117.

REP-117: +inf means nothing within max_range, -inf means closer than min_range, NaN
means an invalid reading. Negative finite ranges are invalid too. The detector fires once
when the range stays at or below the trigger for `debounce` consecutive readings, and
re-arms only after `rearm_samples` readings beyond trigger + hysteresis, so a hovering
obstacle at the threshold does not fire again and again. An obstacle that stays within the
trigger (the vehicle's turn did not get it clear, it is pinned in a corner) fires again every
`repeat_interval` seconds, so a controller keeps turning instead of waiting for a re-arm
that never comes.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from delfly_runtime.fields import described

from .errors import ConfigurationError

DEFAULT_TRIGGER_DISTANCE = 0.5  # m, the IR sensor of the paper


def range_reading_problem(value: float) -> str | None:
    """Why a range value is no REP-117 reading (`nan`, `negative`), or None: finite >= 0,
    +inf (nothing within max_range) and -inf (closer than min_range) are readings."""
    if math.isnan(value):
        return 'nan'
    if value < 0 and value != -math.inf:
        return 'negative'
    return None


def reading_problem(stamp: float, range_m: float) -> str:
    """Why a timed reading is invalid ('nan' or 'negative', the counter it goes to), or ''
    for a valid one: a NaN stamp, else the REP-117 check of the value."""
    return 'nan' if math.isnan(stamp) else (range_reading_problem(range_m) or '')


@dataclass(frozen=True)
class NearCollisionEvent:
    """The sensor saw an obstacle: when it first came within the trigger, and how close."""

    stamp: float
    distance: float


@dataclass
class ProximityCounters:
    """Readings accepted and rejected, for diagnostics."""

    accepted: int = 0
    nan: int = 0
    negative: int = 0
    time_backwards: int = 0
    too_close: int = 0  # -inf or below min_range: accepted as "at min_range"
    out_of_range: int = 0  # +inf or above max_range: accepted as "nothing in range"
    events: int = 0
    repeats: int = 0  # events of an obstacle that never left the trigger range

    def as_dict(self) -> dict[str, int]:
        """Counters by name."""
        return dict(self.__dict__)


@dataclass
class NearCollisionDetector:
    """Debounced, hysteretic near-collision trigger on REP-117 range readings.

    Each setting says what it is (`described`): the proximity node's table is made from them.
    """

    trigger_distance: float = described(
        DEFAULT_TRIGGER_DISTANCE, 'near collision at or below this range, m'
    )
    # 1 = fire on the first reading at or below the trigger: a vehicle (or the simulator's
    # autopilot) that turns at that reading gives no second one. Raise it for noisy sensors.
    debounce: int = described(
        1, 'consecutive valid readings at or below trigger to fire (1: the first one)'
    )
    hysteresis: float = described(0.1, 're-arm only beyond trigger_distance + this, m')
    rearm_samples: int = described(3, 'consecutive readings beyond the hysteresis to re-arm')
    repeat_interval: float = described(
        1.0, 'fire again every this many s while the obstacle stays within the trigger; 0: never'
    )
    counters: ProximityCounters = field(default_factory=ProximityCounters)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.trigger_distance) and self.trigger_distance > 0):
            raise ConfigurationError(f'trigger_distance must be > 0, got {self.trigger_distance}')
        if self.debounce < 1 or self.rearm_samples < 1:
            raise ConfigurationError('debounce and rearm_samples must be >= 1')
        if not (math.isfinite(self.hysteresis) and self.hysteresis >= 0):
            raise ConfigurationError(f'hysteresis must be >= 0, got {self.hysteresis}')
        if not (math.isfinite(self.repeat_interval) and self.repeat_interval >= 0):
            raise ConfigurationError(f'repeat_interval must be >= 0, got {self.repeat_interval}')
        self.reset()

    def reset(self) -> None:
        """Arm the detector and forget any partial run (counters are kept)."""
        self.armed = True
        self._near_run = 0
        self._far_run = 0
        self._run_start: tuple[float, float] | None = None
        self._last_stamp = -math.inf
        self._last_event = -math.inf

    def feed(
        self, stamp: float, range_m: float, min_range: float = 0.0, max_range: float = math.inf
    ) -> NearCollisionEvent | None:
        """Process one reading; returns an event the moment a near collision is confirmed."""
        problem = reading_problem(stamp, range_m)
        if problem:
            setattr(self.counters, problem, getattr(self.counters, problem) + 1)
            return None
        if stamp < self._last_stamp:
            # Time went backwards (bag loop, restarted sim): start over, do not mix runs.
            self.counters.time_backwards += 1
            self.reset()
        self._last_stamp = stamp
        self.counters.accepted += 1
        low = min_range if math.isfinite(min_range) and min_range >= 0 else 0.0
        if range_m == -math.inf or range_m < low:
            self.counters.too_close += 1
            distance = low
        elif range_m == math.inf or range_m > max_range:
            self.counters.out_of_range += 1
            distance = math.inf
        else:
            distance = range_m
        if distance <= self.trigger_distance:
            self._far_run = 0
            if not self.armed:
                if 0 < self.repeat_interval <= stamp - self._last_event:
                    self._last_event = stamp
                    self.counters.events += 1
                    self.counters.repeats += 1
                    return NearCollisionEvent(stamp=stamp, distance=distance)
                return None
            if self._near_run == 0:
                self._run_start = (stamp, distance)
            self._near_run += 1
            if self._near_run >= self.debounce:
                self.armed = False
                self._near_run = 0
                self.counters.events += 1
                start = self._run_start or (stamp, distance)
                self._run_start = None
                self._last_event = stamp
                return NearCollisionEvent(stamp=start[0], distance=start[1])
            return None
        self._near_run = 0
        self._run_start = None
        if not self.armed and distance > self.trigger_distance + self.hysteresis:
            self._far_run += 1
            if self._far_run >= self.rearm_samples:
                self.armed = True
                self._far_run = 0
        elif not self.armed:
            self._far_run = 0
        return None


APPROACH_MARGIN = 0.1  # m: range noise allowed on top of the closing speed between readings
APPROACH_MEMORY_S = 3.0  # s of readings kept; none seen for this long: no evidence


@dataclass
class TriggerCheck:
    """Is a near collision the end of an approach, or a spike?

    A range sensor that fires falsely (a reflection, sunlight in an IR sensor) gives one
    short reading out of nothing; a real obstacle is seen coming: the readings before the
    trigger are finite and fall towards it no faster than the vehicle closes in. A trigger
    with fewer than `readings` finite readings in the `window` before it, or whose last one
    lies farther above it than `max_closing_speed` allows, is no approach's end, and its
    frames are not labelled (a spike would label up to 64 frames with a distance wrong by
    metres). Without any range reading in the few seconds before a trigger there is no
    evidence either way and it passes (a learner that gets near collisions but no ranges). A
    binary sensor, which reads only 'near' or nothing, needs `readings` = 0.
    """

    readings: int = 1
    window: float = 0.5
    max_closing_speed: float = 2.0

    def __post_init__(self) -> None:
        if self.readings < 0:
            raise ConfigurationError(f'approach readings must be >= 0, got {self.readings}')
        for name in ('window', 'max_closing_speed'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigurationError(f'approach {name} must be > 0, got {value}')
        self._readings: deque[tuple[float, float]] = deque()

    def observe(
        self, stamp: float, range_m: float, min_range: float = 0.0, max_range: float = math.inf
    ) -> None:
        """Remember one REP-117 reading (invalid ones are ignored, as the trigger does)."""
        if reading_problem(stamp, range_m):
            return
        if self._readings and stamp < self._readings[-1][0]:
            self.clear()  # time went backwards: another run
        low = min_range if math.isfinite(min_range) and min_range >= 0 else 0.0
        if range_m == -math.inf or range_m < low:
            distance = low
        elif range_m == math.inf or range_m > max_range:
            distance = math.inf
        else:
            distance = range_m
        self._readings.append((stamp, distance))
        while self._readings and self._readings[0][0] < stamp - APPROACH_MEMORY_S:
            self._readings.popleft()

    def clear(self) -> None:
        """Forget the readings (a time jump, a reset)."""
        self._readings.clear()

    def problem(self, stamp: float, distance: float) -> str | None:
        """'no_approach' when a trigger at `stamp` (`distance` m) is no approach's end,
        None when it is one, or when there is no evidence (no recent readings, readings 0)."""
        if self.readings == 0:
            return None
        earlier = [
            (s, d) for s, d in self._readings if stamp - APPROACH_MEMORY_S <= s < stamp - 1e-9
        ]
        if not earlier:
            return None  # the sensor said nothing before: no evidence either way
        seen = [(s, d) for s, d in earlier if s >= stamp - self.window and math.isfinite(d)]
        if len(seen) < self.readings:
            return 'no_approach'
        last_stamp, last = seen[-1]
        if last - distance > self.max_closing_speed * (stamp - last_stamp) + APPROACH_MARGIN:
            return 'no_approach'
        return None
