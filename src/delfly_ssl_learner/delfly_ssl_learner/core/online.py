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
from .learners import LEARNER_KINDS, Learner, make_learner
from .model_file import ModelContents, load_model, save_model
from .refusal import Refusal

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
    bad_ground_truth: int = 0
    bad_speed: int = 0
    time_jumps: int = 0

    def as_dict(self) -> dict[str, int]:
        """Counters by name."""
        return dict(self.__dict__)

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
    """One near collision's learning, done on copies of the learners (see
    `OnlineSelfSupervisedLearner.label_near_collision`)."""

    def __init__(
        self,
        base: dict[str, Learner],
        regions: tuple[str, ...],
        features: np.ndarray,
        labels: np.ndarray,
        in_place: bool = False,
    ) -> None:
        self.base = base  # the learners copied: committed only while they are still in use
        self.copies = base if in_place else {r: copy.deepcopy(base[r]) for r in regions}
        self.regions = regions
        self.features = features
        self.labels = labels
        self.learned: dict[str, Learner] | None = None

    def run(self) -> LearningJob:
        """The batch insert, into the copies (no lock needed: nothing else holds them)."""
        for index, region in enumerate(self.regions):
            self.copies[region].learn(self.features[:, index, :], self.labels)
        self.learned = self.copies
        return self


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
        for index, region in enumerate(regions):
            result = self.learners[region].estimate(rows[index])
            filtered = self._filters[region].update(stamp, result.distance, rate)
            estimates.append(
                RegionEstimate(
                    region=region,
                    distance=result.distance,
                    distance_filtered=filtered,
                    spread=result.spread,
                )
            )
            if region == self.correlation_region:
                self._pair_estimate(stamp, result.distance)
        primary = self.learners[self.correlation_region]
        return FrameEstimates(
            stamp, self.config.learner, primary.training_samples, tuple(estimates)
        )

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
        if not np.all(np.isfinite(rows)):
            return Refusal.NOT_FINITE
        sums = rows.sum(axis=1)
        if np.any(rows < 0) or np.any(np.abs(sums - 1.0) > self.config.histogram_sum_tolerance):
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
        self, stamp: float, trigger_distance: float, speed: float | None = None
    ) -> int:
        """Label the buffered frames up to `stamp` and learn from them; returns how many
        (0 for a refused trigger: `offer_near_collision` says why)."""
        result = self.offer_near_collision(stamp, trigger_distance, speed)
        return 0 if isinstance(result, Refusal) else result

    def offer_near_collision(
        self, stamp: float, trigger_distance: float, speed: float | None = None
    ) -> int | Refusal:
        """Label the buffered frames up to `stamp` and learn from them; returns how many,
        or (counted) why the trigger is refused.

        A speed that is missing, NaN or not positive means "use the default speed".
        Frames that carried odometry speeds are labelled by integrating those instead.
        """
        job = self.label_near_collision(stamp, trigger_distance, speed, in_place=True)
        if isinstance(job, Refusal):
            return job
        return self.commit_learning(job.run()) if job is not None else 0

    def label_near_collision(
        self,
        stamp: float,
        trigger_distance: float,
        speed: float | None = None,
        in_place: bool = False,
    ) -> LearningJob | Refusal | None:
        """The cheap half of `near_collision`: label the buffered frames now and return the
        learning to do on copies of the learners (`job.run()`, outside any lock the frames
        take), put in place by `commit_learning`; None when there is nothing to learn, the
        (counted) reason for a refused trigger. The batch insert into a full clustered store
        is the slow part: frames keep being estimated meanwhile, with the store as it was
        before this near collision. `in_place`: learn into the learners in use (no copy; for
        a caller that runs the job at once)."""
        if not (
            math.isfinite(stamp) and math.isfinite(trigger_distance) and trigger_distance >= 0
        ):
            return self._refuse(Refusal.BAD_NEAR_COLLISION)
        usable_speed = speed if speed is not None and math.isfinite(speed) and speed > 0 else None
        batch = self._labeller.label(stamp, trigger_distance, usable_speed)
        self.near_collisions += 1
        if len(batch) == 0 or self.num_bins is None or self.regions is None:
            return None
        features = batch.features.reshape(len(batch), len(self.regions), self.num_bins)
        return LearningJob(self.learners, self.regions, features, batch.labels, in_place)

    def commit_learning(self, job: LearningJob) -> int:
        """Put a run job's learners in place; returns the frames learned (0, nothing changed,
        when the model was replaced meanwhile: a reset, a load, another dictionary)."""
        if job.base is not self.learners or job.learned is None:
            return 0
        self.learners = job.learned  # the same dict when learned in place
        self.labelled_total += len(job.labels)
        return len(job.labels)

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

    def adopt_model(self, contents: ModelContents, path: str | os.PathLike[str] = '') -> None:
        """Replace the model by one read from a file (`path` only names it in errors);
        refused (ModelFileError, nothing changed) unless it fits this learner: same kind,
        the expected dictionary, the bins and regions in use."""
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


def _count(value: Any) -> int:
    return value if isinstance(value, int) and not isinstance(value, bool) and value >= 0 else 0
