"""Reactive obstacle avoidance of the paper (section V-B, VI): proximity-only and vision modes.

Proximity-only: fly straight at `forward_speed`; at each near collision make an evasive turn
(constant rate, a random angle in [evasive_angle_min, evasive_angle_max] degrees, direction
`random` (seeded), `alternate`, `left`, `right`, `open_side` (once vision is on, the side
its estimates see open, else random) or `seen_side` (once vision is on, left, the side the
camera sees, unless its left estimate is near; else random), then fly straight again. The
default is `seen_side` (measured: docs/results.md: with vision on, a near collision is
mostly one the camera could not see, on its blind right); before vision is on it is
`random`, like the paper's simulation
(a random heading offset at each wall, the `--paper-defaults` side): alternating turns tend
to trap the vehicle in a corner, a fixed side makes it circle one wall.

Vision: turn left at `vision_turn_rate` while the `front` estimate is below `front_threshold`
or the `left` estimate is below `left_threshold` (larger: keeps free space on the left for the
turn), else fly straight. Which way (`vision_turn_direction`): `left` always, as the paper's
DelFly, which needed an external tracker to choose on oblique approaches; or `away`: right
when the left estimate is nearer than the front one by more than `turn_away_margin` (an
oblique approach to an obstacle on the left), else left; a turn keeps its side until it
ends, so it never swings back and forth in front of a wall; with `vision_turn_extra_deg` it
turns on that many degrees once the estimates clear (a wall met obliquely is left behind, not
flown along). Near collisions still trigger
the evasive turn, which has priority. An estimate that is NaN (learner untrained) or
missing gives no information: with no usable estimate the controller behaves as
proximity-only. Vision starts once `vision_start_time` is reached (-1: never, 0: at once),
measured as controller time since the first update (`vision_start_reference: elapsed`) or
as the clock value itself (`clock`, e.g. sim time).

Stale estimates (none received for `estimate_timeout` s while vision is on, including none at
all yet) are a fault of the learner or the link: the controller then flies proximity-only at
the reduced `stale_speed` (a lower speed leaves more room for the evasive turn when the
proximity sensor fires) and reports `estimates_stale` for diagnostics.

Late estimates (`lag_compensation`): an estimate describes the image it was made from, and
the vehicle has flown on since. With the image's stamp passed in, the controller knows the
estimate's age on the caller's clock; it subtracts the distance flown straight since
(forward_speed × age) from the front and left estimates before comparing them with the
thresholds, so a graph that lags turns earlier instead of later; an estimate whose image is
older than `estimate_timeout` is stale (reduced speed, as above). The age is counted for
diagnostics (last, mean, max). A stamp from another clock than the caller's (an age below
-`STAMP_SKEW_S` or above `MAX_PLAUSIBLE_AGE_S`) is counted (`stamp_clock_mismatches`) and
the estimate taken at its arrival instead.

Time is passed in by the caller (the node clock, so sim time works). Internally durations run
on an accumulated controller time that never goes backwards: a clock jump back (bag loop,
simulator restart) is counted and treated as zero elapsed time, so a turn in progress or the
elapsed vision start are not restarted.
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

from delfly_runtime.fields import described

from .errors import ConfigurationError
from .estimates import RegionEstimate

DIRECTIONS = ('random', 'alternate', 'left', 'right', 'open_side', 'seen_side')
VISION_TURN_DIRECTIONS = ('left', 'away')
ESTIMATE_SOURCES = ('filtered', 'raw', 'nearer')
VISION_START_REFERENCES = ('elapsed', 'clock')

MODE_PROXIMITY_ONLY = 'proximity_only'
MODE_VISION = 'vision'
BEHAVIOUR_STRAIGHT = 'straight'
BEHAVIOUR_VISION_TURN = 'vision_turn'
BEHAVIOUR_EVASIVE_TURN = 'evasive_turn'


class AvoidanceConfigError(ConfigurationError):
    """An avoidance parameter is out of range or inconsistent with another one."""


PAPER_THRESHOLDS = (1.2, 1.5)  # m, front and left: the paper's flight value and one above it
# An estimate's stamp this far ahead of the caller's clock is still the same clock (the two
# nodes' readings of /clock differ by a step or so); further ahead, or older than
# MAX_PLAUSIBLE_AGE_S, it is another clock's stamp and the age is not used.
STAMP_SKEW_S = 0.5
MAX_PLAUSIBLE_AGE_S = 10.0


@dataclass(frozen=True)
class AvoidanceConfig:
    """Parameters of the controller.

    The thresholds are the measured 1.5 m / 1.8 m, not the paper's 1.2 m (PAPER_THRESHOLDS,
    the --paper-defaults preset): with 1.2 m the estimate crosses the threshold too late
    (k-NN averages pull short distances up) to turn away in time (docs/results.md). The
    vision turn rate (the paper gives none) is measured: a 0.37 m radius turn at 1.5 rad/s
    needs less room than 0.55 m at 1 rad/s. Each field says what it is (`described`): the
    avoidance node's parameter table is made from them.
    """

    forward_speed: float = described(0.55, 'straight flight speed, m/s')
    vision_turn_rate: float = described(
        1.5, 'left turn rate while an estimate is below its threshold, rad/s'
    )
    front_threshold: float = described(
        1.5, 'turn left while the front estimate is below this, m (paper: 1.2)'
    )
    left_threshold: float = described(
        1.8,
        'turn left while the left estimate is below this, m (more conservative than front; '
        'paper preset: 1.5)',
    )
    vision_turn_direction: str = described(
        'left',
        'left: every vision turn to the left (the paper); away: to the right when the left '
        'estimate is nearer than the front one by more than turn_away_margin',
    )
    turn_away_margin: float = described(
        0.3, 'away: how much nearer the left estimate must be to turn right, m'
    )
    threshold_hysteresis: float = described(
        0.0, 'once turning, keep turning until estimates exceed threshold + this, m (0: paper)'
    )
    vision_turn_extra_deg: float = described(
        15.0,
        'once a vision turn ends, turn on this many degrees the same way (0: the paper): a '
        'vehicle that turned away from a wall met obliquely leaves it instead of flying '
        'along it, its blind right side to the wall',
    )
    vision_turn_speed_factor: float = described(
        1.0,
        'forward speed during a vision turn, as a share of the straight flight speed (1: the '
        'paper): slower, the turn is tighter (radius speed / vision_turn_rate) and sweeps the '
        "vehicle's body less far towards what the range sensor does not see",
    )
    vision_start_time: float = described(
        -1.0, 'switch from proximity-only to vision control at this time, s; -1 never, 0 at once'
    )
    vision_start_reference: str = described(
        'elapsed',
        'elapsed: s since this node started; clock: the node clock value (e.g. sim time)',
    )
    estimate_source: str = described(
        'filtered',
        'filtered: distance_filtered; raw: distance; nearer: the nearer of the two (the '
        "filter's lag at close range, the raw one's noise far)",
    )
    estimate_timeout: float = described(
        1.0, 'no estimates for this long (s): proximity-only at stale_speed, flagged stale'
    )
    stale_speed: float = described(0.3, 'forward speed while estimates are stale, m/s')
    lag_compensation: bool = described(
        True,
        "subtract the distance flown since the estimate's image (forward_speed x its age by "
        'stamp) from the estimates before the thresholds: a lagging graph turns earlier',
    )
    proximity_reflex: bool = described(
        True,
        'with vision on (and estimates fresh), a near collision still starts the evasive turn; '
        'false: vision alone steers then, near collisions are only counted',
    )
    front_region: str = described('front', 'estimate region looking ahead')
    left_region: str = described('left', 'estimate region looking left')
    evasive_turn_rate: float = described(
        1.5, 'turn rate of the evasive turn after a near collision, rad/s'
    )
    evasive_speed: float = described(
        0.05,
        'forward speed during the evasive turn, m/s (turn radius 0.03 m at 1.5 rad/s: nearly '
        'in place, so the body does not sweep into what the range sensor saw; 0.2 before)',
    )
    evasive_angle_min: float = described(90.0, 'smallest evasive turn, degrees')
    evasive_angle_max: float = described(
        180.0, 'largest evasive turn, degrees (the angle is uniform in [min, max])'
    )
    evasive_direction: str = described(
        'seen_side',
        'random (seeded) | alternate | left | right | open_side (with vision on: left when the '
        'left estimate is farther than the front by turn_away_margin, right when nearer, else '
        'random) | seen_side (with vision on: left, the side the camera sees, unless the left '
        'estimate is below left_threshold and nearer than the front, then right; else random)',
    )
    seed: int = described(0, 'seed of the evasive turn random choices', read_only=True)

    def validate(self) -> AvoidanceConfig:
        """Raise AvoidanceConfigError naming the first bad value; returns self for chaining."""

        def finite(name: str, low: float | None = None, positive: bool = False) -> None:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise AvoidanceConfigError(f'{name} must be a finite number, got {value!r}')
            if positive and value <= 0:
                raise AvoidanceConfigError(f'{name} must be > 0, got {value}')
            if low is not None and value < low:
                raise AvoidanceConfigError(f'{name} must be >= {low}, got {value}')

        for name in ('vision_turn_rate', 'estimate_timeout', 'evasive_turn_rate'):
            finite(name, positive=True)
        for name in ('front_threshold', 'left_threshold'):
            finite(name, positive=True)
        for name in (
            'forward_speed',
            'stale_speed',
            'evasive_speed',
            'threshold_hysteresis',
            'vision_turn_extra_deg',
            'turn_away_margin',
            'evasive_angle_min',
        ):
            finite(name, low=0.0)
        finite('evasive_angle_max', positive=True)
        finite('vision_turn_speed_factor', positive=True)
        if self.vision_turn_speed_factor > 1.0:
            raise AvoidanceConfigError(
                f'vision_turn_speed_factor must be <= 1, got {self.vision_turn_speed_factor}'
            )
        finite('vision_start_time')
        if self.evasive_angle_max > 360.0:
            raise AvoidanceConfigError(
                f'evasive_angle_max must be <= 360 degrees, got {self.evasive_angle_max}'
            )
        if self.evasive_angle_min > self.evasive_angle_max:
            raise AvoidanceConfigError(
                f'evasive_angle_min ({self.evasive_angle_min}) must not exceed '
                f'evasive_angle_max ({self.evasive_angle_max})'
            )
        if self.vision_start_time < 0 and self.vision_start_time != -1:
            raise AvoidanceConfigError(
                f'vision_start_time must be -1 (never) or >= 0, got {self.vision_start_time}'
            )
        for name, allowed in (
            ('evasive_direction', DIRECTIONS),
            ('vision_turn_direction', VISION_TURN_DIRECTIONS),
            ('estimate_source', ESTIMATE_SOURCES),
            ('vision_start_reference', VISION_START_REFERENCES),
        ):
            if getattr(self, name) not in allowed:
                raise AvoidanceConfigError(
                    f'{name} must be one of {", ".join(allowed)}, got {getattr(self, name)!r}'
                )
        if not self.front_region or not self.left_region:
            raise AvoidanceConfigError('front_region and left_region must not be empty')
        if not isinstance(self.proximity_reflex, bool):
            raise AvoidanceConfigError(
                f'proximity_reflex must be true or false, got {self.proximity_reflex!r}'
            )
        if not isinstance(self.lag_compensation, bool):
            raise AvoidanceConfigError(
                f'lag_compensation must be true or false, got {self.lag_compensation!r}'
            )
        if not isinstance(self.seed, int):
            raise AvoidanceConfigError(f'seed must be an integer, got {self.seed!r}')
        return self

    @classmethod
    def from_mapping(cls, values: Mapping[str, object]) -> AvoidanceConfig:
        """Build and validate from e.g. ROS parameters; unknown keys are ignored."""
        names = {f.name for f in fields(cls)}
        known: dict[str, Any] = {k: v for k, v in values.items() if k in names}  # validated
        try:
            config = cls(**known)
        except TypeError as error:
            raise AvoidanceConfigError(str(error)) from error
        return config.validate()


@dataclass(frozen=True)
class Command:
    """Velocity command: linear_x forward m/s, angular_z rad/s (left positive)."""

    linear_x: float
    angular_z: float
    behaviour: str


def estimate_value(estimate: RegionEstimate, source: str) -> float:
    """The distance an estimate gives the controller by `estimate_source` (NaN: none; for
    `nearer`, NaN only when both are); TypeError/ValueError for a value that is no number."""
    filtered, raw = float(estimate.distance_filtered), float(estimate.distance)
    if source == 'filtered':
        return filtered
    if source == 'raw':
        return raw
    if math.isnan(filtered) or math.isnan(raw):
        return raw if math.isnan(filtered) else filtered
    return min(filtered, raw)


@dataclass
class AvoidanceCounters:
    """Event counts for diagnostics."""

    updates: int = 0
    near_collisions: int = 0
    evasive_turns: int = 0
    near_collisions_during_turn: int = 0
    near_collisions_without_reflex: int = 0  # vision on, proximity_reflex false: no turn
    vision_turn_updates: int = 0
    vision_turns_right: int = 0  # vision turns begun to the right (vision_turn_direction away)
    vision_turn_extra_updates: int = 0  # turning on after a vision turn (vision_turn_extra_deg)
    uninformed_updates: int = 0  # vision on, but every estimate NaN/missing
    stale_updates: int = 0
    estimate_messages: int = 0
    rejected_estimates: int = 0  # negative or -inf distances
    missing_regions: int = 0
    time_jumps_back: int = 0
    stamp_clock_mismatches: int = 0  # a stamp of another clock: its age not used

    def as_dict(self) -> dict[str, int]:
        """Counters by name."""
        return dict(self.__dict__)


@dataclass
class EstimateAge:
    """How old the estimates were when they arrived (caller's clock minus their image's
    stamp), s: the lag of the graph from camera to controller."""

    count: int = 0
    last: float = math.nan
    total: float = 0.0
    largest: float = 0.0

    def add(self, age: float) -> None:
        """One estimate's age at its arrival."""
        self.count += 1
        self.last = age
        self.total += age
        self.largest = max(self.largest, age)

    @property
    def mean(self) -> float:
        """The mean age (NaN before any)."""
        return self.total / self.count if self.count else math.nan


@dataclass(frozen=True)
class AvoidanceStatus:
    """What the controller is doing and why, for diagnostics."""

    mode: str
    behaviour: str
    vision_active: bool
    estimates_stale: bool
    vision_informed: bool
    front: float
    left: float
    turn_remaining: float  # s of evasive turn left
    elapsed: float  # controller time, s
    estimate_age: EstimateAge = field(default_factory=EstimateAge)
    counters: dict[str, int] = field(default_factory=dict)


class AvoidanceController:
    """The paper's avoidance rules as a deterministic state machine; time is passed in."""

    def __init__(self, config: AvoidanceConfig | None = None) -> None:
        self._config = (config or AvoidanceConfig()).validate()
        self._rng = random.Random(self._config.seed)
        self.counters = AvoidanceCounters()
        self._last_now: float | None = None
        self._elapsed = 0.0
        self._turn_remaining = 0.0
        self._extra_remaining = 0.0  # s of vision_turn_extra_deg left after a vision turn
        self._turn_sign = 1.0
        self._last_direction_sign = -1.0  # so that `alternate` starts with a left turn
        self._estimate_at: float | None = None  # controller time of the last estimate message
        # The caller's clock at which the last estimate's image was taken: its stamp, or its
        # arrival when it came without one (or with another clock's).
        self._image_at: float | None = None
        self.estimate_age = EstimateAge()
        self._front = math.nan
        self._left = math.nan
        self._vision_turning = False
        self._vision_turn_sign = 1.0  # the side of the vision turn in progress (left +)
        self._behaviour = BEHAVIOUR_STRAIGHT

    @property
    def config(self) -> AvoidanceConfig:
        """The configuration in use."""
        return self._config

    def reconfigure(self, config: AvoidanceConfig) -> None:
        """Switch to new parameters keeping the state; a new seed restarts the random stream."""
        config.validate()
        if config.seed != self._config.seed:
            self._rng = random.Random(config.seed)
        self._config = config

    def update_config(self, **changes: object) -> None:
        """reconfigure() with some fields changed."""
        fields_changed: dict[str, Any] = changes  # reconfigure() validates them
        self.reconfigure(replace(self._config, **fields_changed))

    # -- inputs ----------------------------------------------------------------------------------

    def _advance(self, now: float) -> None:
        if not math.isfinite(now):
            raise ValueError(f'time must be finite, got {now}')
        if self._last_now is not None:
            dt = now - self._last_now
            if dt < 0:
                self.counters.time_jumps_back += 1
                dt = 0.0
            self._elapsed += dt
            self._turn_remaining = max(0.0, self._turn_remaining - dt)
            self._extra_remaining = max(0.0, self._extra_remaining - dt)
        self._last_now = now

    def observe_estimates(
        self, now: float, regions: Mapping[str, RegionEstimate], stamp: float | None = None
    ) -> None:
        """Take one DistanceEstimateArray; NaN means untrained, negative values are rejected.
        `stamp`: its image's time on the caller's clock (None: taken as now)."""
        self._advance(now)
        self.counters.estimate_messages += 1
        self._estimate_at = self._elapsed
        image_at = now
        if stamp is not None and math.isfinite(stamp):
            age = now - stamp
            if -STAMP_SKEW_S <= age <= MAX_PLAUSIBLE_AGE_S:
                image_at = min(stamp, now)
                self.estimate_age.add(now - image_at)
            else:
                self.counters.stamp_clock_mismatches += 1
        self._image_at = image_at
        self._front = self._pick(regions, self._config.front_region)
        self._left = self._pick(regions, self._config.left_region)

    def _pick(self, regions: Mapping[str, RegionEstimate], name: str) -> float:
        estimate = regions.get(name)
        if estimate is None:
            self.counters.missing_regions += 1
            return math.nan
        try:
            value = estimate_value(estimate, self._config.estimate_source)
        except (TypeError, ValueError):
            self.counters.rejected_estimates += 1
            return math.nan
        if value < 0:  # includes -inf; NaN compares False and stays "no information"
            self.counters.rejected_estimates += 1
            return math.nan
        return value

    def observe_near_collision(self, now: float) -> None:
        """The proximity sensor fired: start an evasive turn (or restart the one in progress)."""
        self._advance(now)
        self.counters.near_collisions += 1
        config = self._config
        if not config.proximity_reflex and self.vision_active(now) and not self.estimates_stale():
            self.counters.near_collisions_without_reflex += 1
            return
        if self._turn_remaining > 0:
            # A new obstacle during the turn: turn further the same way; flipping would
            # oscillate in front of the wall.
            self.counters.near_collisions_during_turn += 1
        else:
            self._turn_sign = self._choose_direction()
            self.counters.evasive_turns += 1
        angle = math.radians(self._rng.uniform(config.evasive_angle_min, config.evasive_angle_max))
        self._turn_remaining = angle / config.evasive_turn_rate

    def _choose_direction(self) -> float:
        direction = self._config.evasive_direction
        if direction == 'left':
            sign = 1.0
        elif direction == 'right':
            sign = -1.0
        elif direction == 'alternate':
            sign = -self._last_direction_sign
        elif direction == 'open_side' and (seen := self._open_side()) is not None:
            sign = seen
        elif direction == 'seen_side' and (seen := self._seen_side()) is not None:
            sign = seen
        else:
            sign = 1.0 if self._rng.random() < 0.5 else -1.0
        self._last_direction_sign = sign
        return sign

    def _open_side(self) -> float | None:
        """The side vision sees open (left +1, right -1), or None: vision off, estimates
        stale or unknown, or the two within turn_away_margin of each other. The camera sees
        ahead and to the left only, so a left that looks nearer than the front is an
        obstacle there: turn right."""
        if not self.vision_active() or self.estimates_stale():
            return None
        left, front = self._left, self._front
        if math.isnan(left) or math.isnan(front):
            return None
        margin = self._config.turn_away_margin
        if left - front >= margin:
            return 1.0
        if front - left >= margin:
            return -1.0
        return None

    def _seen_side(self) -> float | None:
        """The side the camera sees (left, +1), or right (-1) when the left estimate is below
        left_threshold and nearer than the front one; None: vision off or estimates stale.

        The camera looks ahead and to the left, and vision would have turned already had it
        seen the obstacle ahead: a near collision with vision on and fresh estimates is mostly
        one it could not see, on the blind right (a wall met obliquely, an obstacle beside
        the path). Turning left turns away from it, into space the camera judged open."""
        if not self.vision_active() or self.estimates_stale():
            return None
        left, front = self._left, self._front
        near_left = left < self._config.left_threshold  # False for NaN: nothing seen there
        if near_left and (math.isnan(front) or left < front):
            return -1.0
        return 1.0

    # -- output ----------------------------------------------------------------------------------

    def vision_active(self, now: float | None = None) -> bool:
        """Whether vision-based control has been switched on (by vision_start_time)."""
        start = self._config.vision_start_time
        if start < 0:
            return False
        if self._config.vision_start_reference == 'clock':
            reference = self._last_now if now is None else now
            return reference is not None and reference >= start
        return self._elapsed >= start

    def estimates_stale(self) -> bool:
        """No estimate message within estimate_timeout, or the last one's image older than
        that by its stamp (or none at all yet)."""
        if self._estimate_at is None:
            return True
        timeout = self._config.estimate_timeout
        return self._elapsed - self._estimate_at > timeout or self._age() > timeout

    def _age(self) -> float:
        """How old the last estimate's image is now, on the caller's clock (0 before any)."""
        if self._image_at is None or self._last_now is None:
            return 0.0
        return max(0.0, self._last_now - self._image_at)

    def update(self, now: float) -> Command:
        """The command to send now (call at the control rate)."""
        self._advance(now)
        self.counters.updates += 1
        config = self._config
        vision = self.vision_active(now)
        stale = vision and self.estimates_stale()
        if stale:
            self.counters.stale_updates += 1
            self._vision_turning = False
            self._extra_remaining = 0.0
        speed = config.stale_speed if stale else config.forward_speed
        if self._turn_remaining > 0:
            command = Command(
                config.evasive_speed,
                self._turn_sign * config.evasive_turn_rate,
                BEHAVIOUR_EVASIVE_TURN,
            )
            self._vision_turning = False
            self._extra_remaining = 0.0
        elif vision and not stale and (self._vision_says_turn() or self._extra_remaining > 0):
            if self._vision_turning:
                self.counters.vision_turn_updates += 1
            else:  # the turn has ended: its extra angle
                self.counters.vision_turn_extra_updates += 1
            command = Command(
                speed * config.vision_turn_speed_factor,
                self._vision_turn_sign * config.vision_turn_rate,
                BEHAVIOUR_VISION_TURN,
            )
        else:
            if vision and not stale and not self._informed():
                self.counters.uninformed_updates += 1
            command = Command(speed, 0.0, BEHAVIOUR_STRAIGHT)
        self._behaviour = command.behaviour
        return command

    def _informed(self) -> bool:
        return not (math.isnan(self._front) and math.isnan(self._left))

    def _vision_says_turn(self) -> bool:
        config = self._config
        margin = config.threshold_hysteresis if self._vision_turning else 0.0
        # The distance flown since the estimates' image: they are that much too far.
        flown = config.forward_speed * self._age() if config.lag_compensation else 0.0
        # NaN < x is False: an unknown region never asks for a turn.
        turn = self._front - flown < config.front_threshold + margin or (
            self._left - flown < config.left_threshold + margin
        )
        if turn and not self._vision_turning:  # a new turn chooses its side
            right = config.vision_turn_direction == 'away' and (
                self._left < self._front - config.turn_away_margin
            )
            self._vision_turn_sign = -1.0 if right else 1.0
            self.counters.vision_turns_right += int(right)
        if self._vision_turning and not turn:  # a turn ends: turn on the extra angle
            self._extra_remaining = math.radians(config.vision_turn_extra_deg) / (
                config.vision_turn_rate
            )
        self._vision_turning = turn
        return turn

    def status(self) -> AvoidanceStatus:
        """Snapshot for diagnostics (as of the last call)."""
        vision = self.vision_active()
        return AvoidanceStatus(
            mode=MODE_VISION if vision else MODE_PROXIMITY_ONLY,
            behaviour=self._behaviour,
            vision_active=vision,
            estimates_stale=vision and self.estimates_stale(),
            vision_informed=self._informed(),
            front=self._front,
            left=self._left,
            turn_remaining=self._turn_remaining,
            elapsed=self._elapsed,
            estimate_age=replace(self.estimate_age),
            counters=self.counters.as_dict(),
        )
