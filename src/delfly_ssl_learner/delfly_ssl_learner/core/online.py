"""The online self-supervised learner that the learner node wraps (no ROS in here).

Which regions are learned: every region of the histogram messages gets its own learner
(one learner per region, e.g. `full`, `front`, `left`). All of them are trained at each
near collision with the same retrograde labels, each on its own region's histograms: the
label is the distance along the flight direction at the time of the frame, and each
region's learner learns how *its* part of the view looks at that distance. This is the
paper's control set-up (separate front and left estimates from image halves) without
hard-wiring which halves exist.

Running correlation vs ground truth uses one region (`correlation_region`, default
`front`, which looks along the flight direction where the ground-truth range is measured;
`full` or the first region when there is no `front`).

Which near collisions teach: a range sensor that fires falsely would label up to 64 frames
with a distance wrong by metres, so a trigger is checked first (`trigger_problem`): against
the range readings before it (core.proximity.TriggerCheck: a real obstacle is seen coming,
a spike is not) and, once the learner knows the room, against its own estimates (a trained
learner that confidently sees the obstacle far away). A refused trigger labels nothing, is
counted (`no_approach`, `seen_far`, LearnerStatus.rejected_near_collisions) and leaves the
buffer as it was; a missed trigger costs only its own frames (the heading change that
follows empties the buffer).

Which dictionary: the learner is told which texton dictionary to expect (`dictionary_id` in
the config, or `expect_dictionary()` when it is announced); it never adopts the dictionary
of whichever frame arrives first, so one forged frame cannot lock the genuine ones out.
Frames before an expected dictionary is known are refused (`no_dictionary`), frames of
another dictionary too (`wrong_dictionary`); the first frame OF the expected dictionary
fixes the bin count (unless the announcement gave it) and the regions.
"""

from __future__ import annotations

import copy
import math
import os
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ConfigurationError, DictionaryMismatchError, ModelFileError
from .estimates import RegionEstimate
from .evaluation import LowPassFilter, NearestTruth, SlidingCorrelation
from .labels import (
    DEFAULT_BUFFER_SIZE,
    DEFAULT_MAX_LABEL_DISTANCE,
    DEFAULT_SPEED,
    RetrogradeLabeller,
)
from .learners import LEARNER_KINDS, Learner, make_learner, run_time_changes, with_defaults
from .model_file import ModelContents, load_model, save_model
from .proximity import TriggerCheck
from .refusal import Refusal

# The settings `retune` applies to a running learner (the others are read at start).
RUN_TIME_FIELDS = (
    'default_speed',
    'max_label_distance',
    'filter_time_constant_s',
    'filter_follows_motion',
    'correlation_window_s',
    'correlation_region',
)
# The trigger check's settings, also applied by `retune` (set_trigger_check).
TRIGGER_FIELDS = (
    'trigger_doubt_distance',
    'trigger_doubt_spread',
    'trigger_doubt_samples',
    'trigger_approach_readings',
    'trigger_approach_window_s',
    'trigger_max_closing_speed',
)

# One frame's histograms by region: lists (messages) or arrays (the describer, offline).
RegionHistograms = Mapping[str, Sequence[float] | np.ndarray]


@dataclass
class OnlineConfig:
    """Settings of the online learner (the node maps its parameters onto these)."""

    learner: str = 'knn_clustered'
    learner_parameters: dict[str, Any] = field(default_factory=dict)
    regions: tuple[str, ...] | None = None  # None: the regions of the first accepted frame
    dictionary_id: str | None = None  # None: refuse frames until expect_dictionary()
    buffer_size: int = DEFAULT_BUFFER_SIZE
    default_speed: float = DEFAULT_SPEED
    max_label_distance: float = DEFAULT_MAX_LABEL_DISTANCE
    use_odometry_speed: bool = True
    odometry_max_age_s: float = 0.5
    filter_time_constant_s: float = 0.3  # s
    # The filtered estimate follows the approach: between frames it shrinks at the forward
    # speed (odometry, else default_speed), and it restarts at every heading change, where
    # the distance ahead jumps to the next wall.
    filter_follows_motion: bool = True
    correlation_window_s: float = 60.0
    correlation_region: str = 'front'
    ground_truth_tolerance_s: float = 0.15
    histogram_sum_tolerance: float = 0.02
    # Which near collisions teach (core.proximity.TriggerCheck, and the learner's own eyes).
    trigger_approach_readings: int = 1  # finite range readings before a trigger; 0: no check
    trigger_approach_window_s: float = 0.5
    trigger_max_closing_speed: float = 2.0  # m/s the range may fall between two readings
    trigger_doubt_distance: float = 0.0  # m; 0: the learner's estimates never refuse one
    trigger_doubt_spread: float = 0.5  # m: neighbours' label spread below which it is sure
    trigger_doubt_samples: int = 100  # training samples before its estimates count

    def validate(self) -> None:
        """Raise ConfigurationError for values the learner cannot work with."""
        if self.learner not in LEARNER_KINDS:
            raise ConfigurationError(f'unknown learner {self.learner!r} (one of {LEARNER_KINDS})')
        if self.regions is not None and (
            not self.regions or len(set(self.regions)) != len(self.regions)
        ):
            raise ConfigurationError(f'regions must be unique and non-empty: {self.regions}')
        if self.dictionary_id is not None and (
            not isinstance(self.dictionary_id, str) or not self.dictionary_id
        ):
            raise ConfigurationError('dictionary_id must be a non-empty string or None')
        for name in ('correlation_window_s', 'default_speed', 'max_label_distance'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigurationError(f'{name} must be > 0, got {value}')
        for name in (
            'filter_time_constant_s',
            'ground_truth_tolerance_s',
            'histogram_sum_tolerance',
            'odometry_max_age_s',
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigurationError(f'{name} must be >= 0, got {value}')
        if self.buffer_size < 1:
            raise ConfigurationError(f'buffer_size must be >= 1, got {self.buffer_size}')
        for name in ('trigger_doubt_distance', 'trigger_doubt_spread'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigurationError(f'{name} must be >= 0, got {value}')
        if self.trigger_doubt_samples < 0:
            raise ConfigurationError('trigger_doubt_samples must be >= 0')
        self.trigger_check()  # approach readings, window and speed

    def trigger_check(self) -> TriggerCheck:
        """The approach check these settings describe (ConfigurationError when bad)."""
        return TriggerCheck(
            self.trigger_approach_readings,
            self.trigger_approach_window_s,
            self.trigger_max_closing_speed,
        )


@dataclass(frozen=True)
class FrameEstimates:
    """All regions' estimates for one frame (DistanceEstimateArray.msg)."""

    stamp: float
    learner: str
    training_samples: int
    estimates: tuple[RegionEstimate, ...]


@dataclass(frozen=True)
class LearnerStatusSnapshot:
    """The fields of LearnerStatus.msg."""

    learner: str
    dictionary_id: str
    training_samples: int
    capacity: int
    near_collisions: int
    labelled_total: int
    correlation: float
    correlation_window: float
    rejected_near_collisions: int = 0  # refused by the trigger check (no_approach, seen_far)


@dataclass
class InputCounters:
    """Accepted and rejected inputs, for diagnostics."""

    frames: int = 0
    no_dictionary: int = 0
    wrong_length: int = 0
    wrong_dictionary: int = 0
    not_finite: int = 0
    not_normalised: int = 0
    missing_region: int = 0
    bad_near_collision: int = 0
    no_approach: int = 0  # near collisions that ended no approach (a spike)
    seen_far: int = 0  # near collisions the trained learner saw, confidently, far away
    bad_ground_truth: int = 0
    bad_speed: int = 0
    time_jumps: int = 0
    # Estimates outside what the learner can know, [0, max_label_distance], set to the bound
    # (`clamp_estimate`): the motion-following filter and Widrow-Hoff can leave it.
    clamped_estimates: int = 0
    # Near collisions while no dictionary was expected yet: none of them is the model's.
    near_collisions_before_dictionary: int = 0

    def as_dict(self) -> dict[str, int]:
        """Counters by name."""
        return dict(self.__dict__)

    @property
    def rejected_near_collisions(self) -> int:
        """Near collisions the trigger check refused."""
        return self.no_approach + self.seen_far

    @property
    def rejected_frames(self) -> int:
        """Frames refused for any reason."""
        return (
            self.no_dictionary
            + self.wrong_length
            + self.wrong_dictionary
            + self.not_finite
            + self.not_normalised
            + self.missing_region
        )


class LearningJob:
    """One near collision's learning (`OnlineSelfSupervisedLearner.near_collision`): the
    labelled frames, learned by `run()` into the learners in use or into copies of them, and
    put in place by `commit()`. A caller whose frames must not wait for the batch insert
    (tens of ms into a full clustered store) labels with `copy=True` under its lock, runs the
    job outside it and commits under it again; everyone else calls `learn()`."""

    def __init__(
        self,
        online: OnlineSelfSupervisedLearner,
        regions: tuple[str, ...],
        features: np.ndarray,
        labels: np.ndarray,
        copy_learners: bool = False,
    ) -> None:
        self._online = online
        self.base = online.learners  # the learners copied: committed only while still in use
        self.copies = (
            {r: copy.deepcopy(self.base[r]) for r in regions}
            if copy_learners and len(labels)
            else self.base
        )
        self.regions = regions
        self.features = features
        self.labels = labels
        self.learned: dict[str, Learner] | None = None

    def run(self) -> LearningJob:
        """The batch insert, into the copies (no lock needed: nothing else holds them)."""
        if len(self.labels):
            for index, region in enumerate(self.regions):
                self.copies[region].learn(self.features[:, index, :], self.labels)
        self.learned = self.copies
        return self

    def commit(self) -> int:
        """Put the learned learners in place; returns the frames learned (0, nothing changed,
        when nothing was labelled or the model was replaced meanwhile: a reset, a load,
        another dictionary)."""
        online = self._online
        if not len(self.labels) or self.base is not online.learners or self.learned is None:
            return 0
        if self.learned is not self.base:  # copies: a retune meanwhile applies to them too
            for learner in self.learned.values():
                changed = {
                    name: value
                    for name, value in online.learner_parameters.items()
                    if learner.parameters().get(name) != value
                }
                if changed:
                    learner.retune(**changed)
        online.learners = self.learned  # the same dict when learned in place
        online.labelled_total += len(self.labels)
        return len(self.labels)

    def learn(self) -> int:
        """Run and commit at once; the frames learned."""
        return self.run().commit()


class OnlineSelfSupervisedLearner:
    """Histograms in, estimates out; near collisions turn recent frames into training data."""

    def __init__(self, config: OnlineConfig | None = None) -> None:
        self.config = config or OnlineConfig()
        self.config.validate()
        make_learner(self.config.learner, 1, **self.config.learner_parameters)  # check early
        self.counters = InputCounters()
        self.regions: tuple[str, ...] | None = self.config.regions
        self.dictionary_id: str | None = self.config.dictionary_id
        self._expected_bins: int | None = None  # announced with the dictionary, if at all
        self.num_bins: int | None = None
        self.learners: dict[str, Learner] = {}
        self.learner_parameters = dict(self.config.learner_parameters)
        self.near_collisions = 0
        self.labelled_total = 0
        self._labeller = RetrogradeLabeller(
            self.config.buffer_size,
            self.config.default_speed,
            self.config.max_label_distance,
            use_frame_speeds=self.config.use_odometry_speed,
        )
        self._filters: dict[str, LowPassFilter] = {}
        self._correlation = SlidingCorrelation(self.config.correlation_window_s)
        self._last_stamp = -math.inf
        self._speed: tuple[float, float] | None = None
        self._truth = NearestTruth(self.config.ground_truth_tolerance_s)
        self._filter_restart_at: float | None = None
        self._trigger_check = self.config.trigger_check()
        # (stamp, distance, spread, training samples) of the correlation region's estimates.
        self._seen: deque[tuple[float, float, float, int]] = deque(maxlen=16)

    # --- frames ------------------------------------------------------------------------
    def add_histograms(
        self, stamp: float, histograms: RegionHistograms, dictionary_id: str
    ) -> FrameEstimates | None:
        """Estimate every region of one frame and buffer it for labelling; None (counted)
        for a refused frame (`offer_histograms` says why)."""
        result = self.offer_histograms(stamp, histograms, dictionary_id)
        return None if isinstance(result, Refusal) else result

    def offer_histograms(
        self, stamp: float, histograms: RegionHistograms, dictionary_id: str
    ) -> FrameEstimates | Refusal:
        """Estimate every region of one frame and buffer it for labelling.

        Returns (and counts) the reason for a frame before an expected dictionary is known,
        of another dictionary, of the wrong bin count or region set, or with non-finite or
        unnormalised bins.
        """
        checked = self._check_frame(stamp, histograms, dictionary_id)
        if isinstance(checked, Refusal):
            return self._refuse(checked)
        regions, rows = checked
        if stamp < self._last_stamp:
            self.time_jumped_back()
        if self.regions is None or self.num_bins is None or not self.learners:
            self._adopt(regions, rows.shape[1])
        self._last_stamp = stamp
        self.counters.frames += 1
        speed = self._fresh_speed(stamp)
        self._labeller.add(stamp, rows.reshape(-1), speed)
        if self._filter_restart_at is not None and stamp >= self._filter_restart_at:
            self._filter_restart_at = None
            for lowpass in self._filters.values():
                lowpass.reset()
        rate = 0.0
        if self.config.filter_follows_motion:
            rate = -(self.config.default_speed if speed is None else speed)
        estimates = []
        correlation_region = self.correlation_region
        primary = self.learners[correlation_region]
        samples = primary.training_samples
        for index, region in enumerate(regions):
            result = self.learners[region].estimate(rows[index])
            distance = self.clamp_estimate(result.distance)
            lowpass = self._filters[region]
            filtered = self.clamp_estimate(lowpass.update(stamp, distance, rate))
            lowpass.value = filtered  # the filter goes on from the bound, not beyond it
            estimates.append(
                RegionEstimate(
                    region=region,
                    distance=distance,
                    distance_filtered=filtered,
                    spread=result.spread,
                )
            )
            if region == correlation_region:
                self._pair_estimate(stamp, distance)
                self._seen.append((stamp, distance, result.spread, samples))
        return FrameEstimates(stamp, self.config.learner, samples, tuple(estimates))

    def clamp_estimate(self, distance: float) -> float:
        """`distance` within [0, max_label_distance], the range the labels span (counted
        when it was outside; NaN, no estimate, stays NaN).

        Two things leave it: the motion-following filter, whose state moves at minus the
        forward speed between frames, settles `filter_time_constant` x speed below a
        constant raw estimate (0.17 m at 0.3 s and 0.55 m/s), so near a wall, where the
        labels are a few tenths of a metre, it went below zero; and Widrow-Hoff's linear
        estimate, which no label bounds."""
        high = self.config.max_label_distance
        if distance < 0.0 or distance > high:
            self.counters.clamped_estimates += 1
            return 0.0 if distance < 0.0 else high
        return distance

    def _check_frame(
        self, stamp: float, histograms: RegionHistograms, dictionary_id: str
    ) -> tuple[tuple[str, ...], np.ndarray] | Refusal:
        """(regions, rows) of a usable frame, else why it is not."""
        if self.dictionary_id is None:
            return Refusal.NO_DICTIONARY
        if dictionary_id != self.dictionary_id:
            return Refusal.WRONG_DICTIONARY
        regions = self.regions if self.regions is not None else tuple(histograms)
        if not regions or any(region not in histograms for region in regions):
            return Refusal.MISSING_REGION
        try:
            rows = np.array([histograms[region] for region in regions], dtype=np.float64)
        except (ValueError, TypeError):
            return Refusal.WRONG_LENGTH
        if (
            rows.ndim != 2
            or rows.shape[1] == 0
            or (self.num_bins is not None and rows.shape[1] != self.num_bins)
        ):
            return Refusal.WRONG_LENGTH
        # Per frame, so few reductions: the least and the largest bin are finite exactly
        # when every bin is (min and max pass a NaN on), and the least tells a negative bin.
        low, high = float(rows.min()), float(rows.max())
        if not (math.isfinite(low) and math.isfinite(high)):
            return Refusal.NOT_FINITE
        tolerance = self.config.histogram_sum_tolerance
        if low < 0 or any(abs(total - 1.0) > tolerance for total in rows.sum(axis=1).tolist()):
            return Refusal.NOT_NORMALISED
        if not math.isfinite(stamp):
            return Refusal.NOT_FINITE
        return regions, rows

    def _refuse(self, reason: Refusal) -> Refusal:
        """Count a refusal under its reason and return it."""
        setattr(self.counters, reason.value, getattr(self.counters, reason.value) + 1)
        return reason

    def _adopt(self, regions: tuple[str, ...], num_bins: int) -> None:
        self.regions = tuple(regions)
        self.num_bins = num_bins
        self.learners = {
            region: make_learner(self.config.learner, num_bins, **self.learner_parameters)
            for region in self.regions
        }
        self._filters = {
            region: LowPassFilter(self.config.filter_time_constant_s) for region in self.regions
        }
        self._labeller.clear()

    @property
    def correlation_region(self) -> str:
        """The region whose estimates are compared with ground truth."""
        regions = self.regions or ()
        for candidate in (self.config.correlation_region, 'front', 'full'):
            if candidate in regions:
                return candidate
        return regions[0]

    # --- events ------------------------------------------------------------------------
    def odometry_speed(self, stamp: float, speed: float) -> Refusal | None:
        """Latest forward speed from odometry; frames carry it for retrograde labelling.
        Returns (and counts) the reason when the speed is not usable."""
        if not (math.isfinite(speed) and speed >= 0 and math.isfinite(stamp)):
            return self._refuse(Refusal.BAD_SPEED)
        self._speed = (stamp, speed)
        return None

    def _fresh_speed(self, stamp: float) -> float | None:
        if self._speed is None or abs(stamp - self._speed[0]) > self.config.odometry_max_age_s:
            return None
        return self._speed[1]

    def near_collision(
        self,
        stamp: float,
        trigger_distance: float,
        speed: float | None = None,
        copy: bool = False,
    ) -> LearningJob | Refusal:
        """A near collision at `stamp`: label the buffered frames up to it and return their
        learning (`job.learn()`, or `run()` then `commit()`), or (counted) why the trigger is
        refused. `copy`: learn into copies of the learners, so frames keep being estimated
        with the store as it was before this near collision while the job runs outside the
        caller's lock (the learning session).

        A speed that is missing, NaN or not positive means "use the default speed".
        Frames that carried odometry speeds are labelled by integrating those instead.
        """
        if not (
            math.isfinite(stamp) and math.isfinite(trigger_distance) and trigger_distance >= 0
        ):
            return self._refuse(Refusal.BAD_NEAR_COLLISION)
        problem = self.trigger_problem(stamp, trigger_distance)
        if problem is not None:
            return self._refuse(problem)
        usable_speed = speed if speed is not None and math.isfinite(speed) and speed > 0 else None
        batch = self._labeller.label(stamp, trigger_distance, usable_speed)
        if self.dictionary_id is None:
            # No model yet (the in-flight dictionary is still being made): nothing to learn,
            # and not the model's near collision either, so the model's count (learner/
            # status) starts at its dictionary instead of dropping back to 0 there.
            self.counters.near_collisions_before_dictionary += 1
            return LearningJob(self, (), np.empty((0, 0, 0)), np.empty(0))
        self.near_collisions += 1
        if len(batch) == 0 or self.num_bins is None or self.regions is None:
            return LearningJob(self, (), np.empty((0, 0, 0)), np.empty(0))  # nothing to learn
        features = batch.features.reshape(len(batch), len(self.regions), self.num_bins)
        return LearningJob(self, self.regions, features, batch.labels, copy)

    def set_trigger_check(self, config: OnlineConfig) -> None:
        """Take another config's trigger-check settings (a parameter changed at run time);
        the readings seen so far are kept."""
        check = config.trigger_check()  # validated
        current = self._trigger_check
        current.readings, current.window = check.readings, check.window
        current.max_closing_speed = check.max_closing_speed
        for name in TRIGGER_FIELDS:
            setattr(self.config, name, getattr(config, name))

    def observe_range(
        self, stamp: float, range_m: float, min_range: float = 0.0, max_range: float = math.inf
    ) -> None:
        """A proximity reading (REP-117), for the check of the next near collisions."""
        self._trigger_check.observe(stamp, range_m, min_range, max_range)

    def trigger_problem(self, stamp: float, trigger_distance: float) -> Refusal | None:
        """Why a near collision at `stamp` must not teach (not counted here), or None.

        NO_APPROACH: the range readings before it did not fall towards it. SEEN_FAR: the
        learner, trained on `trigger_doubt_samples` samples or more, estimated every frame
        of the last 0.35 s at `trigger_doubt_distance` or farther with a spread below
        `trigger_doubt_spread` (its neighbours agree): a near obstacle it could not miss.
        """
        if self._trigger_check.problem(stamp, trigger_distance) is not None:
            return Refusal.NO_APPROACH
        config = self.config
        if config.trigger_doubt_distance > 0:
            recent = [seen for seen in self._seen if stamp - 0.35 <= seen[0] <= stamp]
            if recent and all(
                samples >= config.trigger_doubt_samples
                and distance >= config.trigger_doubt_distance
                and spread <= config.trigger_doubt_spread
                for _, distance, spread, samples in recent
            ):
                return Refusal.SEEN_FAR
        return None

    def retune(self, config: OnlineConfig) -> dict[str, Any]:
        """Apply a new configuration's run-time settings (`RUN_TIME_FIELDS`, the trigger check's
        `TRIGGER_FIELDS`) and the learner
        parameters that changed from the current configuration and may change in flight
        (`LearnerParameter.run_time`: k, label_weight, merge, pairing, learning_rate), to
        the model in use too; the rest of `config` is ignored (read at start). Parameters
        that did not change keep the model's values (an autoloaded model's own k stays
        until k is set). Returns {name: new value} of what changed; ConfigurationError,
        nothing changed, for a value it cannot take."""
        config.validate()
        old = self.config
        if config.learner != old.learner:
            raise ConfigurationError('another learner kind is another model, not a retune')
        learner_changes = run_time_changes(
            old.learner, old.learner_parameters, config.learner_parameters
        )
        changes: dict[str, Any] = {
            name: getattr(config, name)
            for name in RUN_TIME_FIELDS
            if getattr(config, name) != getattr(old, name)
        }
        trigger_changes = {
            name: getattr(config, name)
            for name in TRIGGER_FIELDS
            if getattr(config, name) != getattr(old, name)
        }
        if trigger_changes:
            self.set_trigger_check(config)  # validated; the readings seen so far are kept
        for name, value in changes.items():
            setattr(old, name, value)
        old.learner_parameters = {**old.learner_parameters, **learner_changes}
        self.learner_parameters.update(learner_changes)
        for learner in self.learners.values():
            learner.retune(**learner_changes)
        labeller = self._labeller
        labeller.default_speed = old.default_speed
        labeller.max_label_distance = old.max_label_distance
        for lowpass in self._filters.values():
            lowpass.time_constant_s = float(old.filter_time_constant_s)
        self._correlation.window_s = float(old.correlation_window_s)
        if 'correlation_region' in changes:
            self._correlation.clear()
        return {**changes, **trigger_changes, **learner_changes}

    def heading_changed(self, stamp: float | None = None) -> None:
        """The vehicle turned (at `stamp`): frames before it no longer lie on the approach
        that a later near collision ends. Without a stamp the buffer is emptied at once."""
        if stamp is None:
            self._labeller.clear()
        else:
            self._labeller.heading_changed(stamp)
        if self.config.filter_follows_motion:
            # From the first frame at or after the turn on (odometry and images arrive in
            # either order), the filters start again.
            self._filter_restart_at = -math.inf if stamp is None else stamp

    def ground_truth(self, stamp: float, range_m: float) -> Refusal | None:
        """True distance along the flight direction, paired with estimates for correlation.
        Returns (and counts) the reason when the reading carries no usable range."""
        if not (math.isfinite(stamp) and math.isfinite(range_m) and range_m >= 0):
            return self._refuse(Refusal.BAD_GROUND_TRUTH)
        paired = self._truth.reading(stamp, range_m)
        if paired is not None:
            self._correlation.add(paired[0], paired[1], range_m)
        return None

    def _pair_estimate(self, stamp: float, distance: float) -> None:
        if not math.isfinite(distance):
            return
        truth = self._truth.frame(stamp, distance)
        if truth is not None:
            self._correlation.add(stamp, distance, truth)

    def time_jumped_back(self) -> None:
        """Time went backwards (bag loop): drop buffers, filters and the correlation window,
        which mix times; keep the trained model."""
        self.counters.time_jumps += 1
        self._clear_transient()

    def _clear_transient(self) -> None:
        self._labeller.clear()
        self._trigger_check.clear()
        self._seen.clear()
        for lowpass in self._filters.values():
            lowpass.reset()
        self._correlation.clear()
        self._last_stamp = -math.inf
        self._speed = None
        self._truth.clear()
        self._filter_restart_at = None

    def expect_dictionary(self, dictionary_id: str | None, num_bins: int | None = None) -> bool:
        """Expect frames of this dictionary from now on (None: of none, every frame is
        refused). Another dictionary than before is another model: the learner starts fresh
        (save the old one first) and the next frame of the new dictionary fixes regions and,
        unless `num_bins` (the announced number of textons) is given, the bin count.
        Returns whether the expectation changed."""
        if dictionary_id is not None and (not isinstance(dictionary_id, str) or not dictionary_id):
            raise ConfigurationError(
                f'dictionary_id must be a non-empty string, got {dictionary_id!r}'
            )
        if num_bins is not None and num_bins < 1:
            raise ConfigurationError(f'num_bins must be >= 1, got {num_bins}')
        if dictionary_id == self.dictionary_id and (num_bins is None or num_bins == self.num_bins):
            return False
        self._forget_model()
        self.dictionary_id = dictionary_id
        self._expected_bins = num_bins
        self.num_bins = num_bins
        return True

    @property
    def expected_num_bins(self) -> int | None:
        """The number of textons announced with the expected dictionary (None: not given)."""
        return self._expected_bins

    def _forget_model(self) -> None:
        self._clear_transient()
        self.learners = {}
        self._filters = {}
        self.num_bins = self._expected_bins
        self.regions = self.config.regions
        self.learner_parameters = dict(self.config.learner_parameters)
        self.near_collisions = 0
        self.labelled_total = 0

    def reset(self) -> None:
        """Forget everything learned (the learner/reset service); the expected dictionary
        stays, its next frame fixes regions and bins again."""
        self._forget_model()

    # --- status and persistence ---------------------------------------------------------
    @property
    def correlation(self) -> float:
        """Running Pearson r of the correlation region's estimates vs ground truth."""
        return self._correlation.value()

    def status(self) -> LearnerStatusSnapshot:
        """The numbers LearnerStatus.msg publishes."""
        if self.learners:
            primary = self.learners[self.correlation_region]
            samples, capacity = primary.training_samples, primary.capacity
        else:
            probe = make_learner(self.config.learner, 1, **self.learner_parameters)
            samples, capacity = 0, probe.capacity
        return LearnerStatusSnapshot(
            learner=self.config.learner,
            dictionary_id=self.dictionary_id or '',
            training_samples=samples,
            capacity=capacity,
            near_collisions=self.near_collisions,
            labelled_total=self.labelled_total,
            correlation=self.correlation,
            correlation_window=self.config.correlation_window_s,
            rejected_near_collisions=self.counters.rejected_near_collisions,
        )

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the model (all regions) atomically."""
        if not self.learners or self.dictionary_id is None:
            raise ModelFileError('nothing to save yet: no histograms received')
        save_model(
            path,
            self.learners,
            self.dictionary_id,
            metadata={
                'regions': list(self.regions or ()),
                'near_collisions': self.near_collisions,
                'labelled_total': self.labelled_total,
            },
        )

    def load(self, path: str | os.PathLike[str]) -> None:
        """Replace the model by a file's; on any error the model in memory is unchanged."""
        if self.dictionary_id is None:
            raise ModelFileError(f'{path}: no expected texton dictionary yet to load a model for')
        self.adopt_model(load_model(path, self.dictionary_id, self.num_bins), path)

    def adopt_model(
        self, contents: ModelContents, path: str | os.PathLike[str] = ''
    ) -> dict[str, tuple[Any, Any]]:
        """Replace the model by one read from a file (`path` only names it in errors);
        refused (ModelFileError, nothing changed) unless it fits this learner: same kind,
        the expected dictionary, the bins and regions in use.

        The model keeps the learner parameters it was learned with (its stored points were
        made with them); returns those that differ from the configured ones, {name:
        (configured, the model's)}, for the caller to say so. The configured ones apply
        again to a fresh model (`reset`, another dictionary)."""
        if contents.dictionary_id != self.dictionary_id:
            raise DictionaryMismatchError(
                f'{path}: model was learned with texton dictionary {contents.dictionary_id}, '
                f'but dictionary {self.dictionary_id} is expected'
            )
        if self.num_bins is not None and contents.num_bins != self.num_bins:
            raise DictionaryMismatchError(
                f'{path}: model has {contents.num_bins} bins, histograms in use have '
                f'{self.num_bins}'
            )
        if contents.learner_kind != self.config.learner:
            raise ModelFileError(
                f'{path}: model holds a {contents.learner_kind} learner, this learner is '
                f'configured for {self.config.learner}'
            )
        order = contents.metadata.get('regions')
        file_regions = tuple(order) if isinstance(order, list) else tuple(contents.learners)
        if set(file_regions) != set(contents.learners):
            file_regions = tuple(contents.learners)
        if self.regions is not None and set(self.regions) != set(file_regions):
            raise ModelFileError(
                f'{path}: model has regions {sorted(file_regions)}, '
                f'histograms in use have {sorted(self.regions)}'
            )
        regions = self.regions if self.regions is not None else file_regions
        configured = with_defaults(contents.learner_kind, self.config.learner_parameters)
        kept = with_defaults(contents.learner_kind, contents.parameters)
        differing = {
            name: (configured[name], value)
            for name, value in kept.items()
            if configured.get(name) != value
        }
        # Everything validated: switch over in one go.
        self.regions = regions
        self.num_bins = contents.num_bins
        self.learner_parameters = dict(contents.parameters)
        self.learners = {region: contents.learners[region] for region in regions}
        if set(self._filters) != set(regions):
            self._filters = {
                region: LowPassFilter(self.config.filter_time_constant_s) for region in regions
            }
        self.near_collisions = _count(contents.metadata.get('near_collisions'))
        self.labelled_total = _count(contents.metadata.get('labelled_total'))
        return differing


def _count(value: Any) -> int:
    return value if isinstance(value, int) and not isinstance(value, bool) and value >= 0 else 0
