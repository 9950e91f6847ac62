"""Run a recorded sequence through the online learner in-process, for several learners.

Used to compare learners on one flight (the paper's Fig. 4) and to evaluate on held-out
flights; the replay tools only have to turn a bag into the iterables taken here. Each
stream must be in time order; the streams become typed events (core.pipeline), merged by
stamp, and every learner's Pipeline, the object the learner node drives, gets each event.
Histograms are computed once per frame and shared by all learners.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ConfigurationError
from .evaluation import correlation_over_time
from .histogram import HistogramExtractor
from .learners import LEARNER_KINDS
from .online import OnlineConfig, OnlineSelfSupervisedLearner
from .pipeline import (
    DictionaryExpected,
    GroundTruth,
    HeadingChange,
    HistogramFrame,
    ImageFrame,
    Odometry,
    Outcome,
    Pipeline,
    RangeReading,
    merge_events,
)
from .proximity import NearCollisionDetector


@dataclass
class OfflineRun:
    """Per-frame results of one learner over a sequence."""

    learner: str
    stamps: np.ndarray
    estimates: dict[str, np.ndarray]
    filtered: dict[str, np.ndarray]
    spreads: dict[str, np.ndarray]
    ground_truth: np.ndarray  # per frame, NaN where none was close enough in time
    correlation_times: np.ndarray
    correlation: np.ndarray
    near_collisions: int
    labelled_total: int
    online: OnlineSelfSupervisedLearner = field(repr=False)


def frame_events(
    frames: Iterable[Any],
    extractor: HistogramExtractor | None = None,
    dictionary_id: str | None = None,
) -> Iterator[HistogramFrame]:
    """HistogramFrames of `frames`: HistogramFrame or ImageFrame events, or the tuples
    (stamp, image[, encoding]) with an extractor, (stamp, {region: bins}) with a
    dictionary_id, (stamp, {region: bins}, dictionary_id). Images are described once here,
    so every learner of a run shares the histograms."""
    for item in frames:
        if isinstance(item, HistogramFrame):
            yield item
            continue
        if not isinstance(item, ImageFrame) and extractor is not None:
            item = ImageFrame(float(item[0]), item[1], *item[2:3])
        if isinstance(item, ImageFrame):
            if extractor is None:
                raise ConfigurationError('image frames need an extractor')
            bins = extractor.compute_bins(item.image, item.encoding)
            histograms = dict(zip(extractor.region_names, bins, strict=True))
            yield HistogramFrame(item.stamp, histograms, extractor.dictionary.dictionary_id)
            continue
        frame_dictionary = item[2] if len(item) > 2 else dictionary_id
        if frame_dictionary is None:
            raise ConfigurationError('histogram frames need the dictionary_id they were made with')
        yield HistogramFrame(float(item[0]), item[1], frame_dictionary)


def series_events(
    proximity: Iterable[Sequence[float]] = (),
    ground_truth: Iterable[Sequence[float]] = (),
    speeds: Iterable[Sequence[float]] = (),
    heading_changes: Iterable[float] = (),
    odometry: Iterable[Sequence[float]] = (),
) -> list[Iterator[Any]]:
    """Event streams of recorded series (rows of arrays, each in time order)."""
    return [
        (Odometry(float(row[0]), float(row[1])) for row in speeds),
        (Odometry(*(float(value) for value in row[:4])) for row in odometry),
        (HeadingChange(float(stamp)) for stamp in heading_changes),
        (GroundTruth(float(row[0]), float(row[1])) for row in ground_truth),
        (RangeReading(*(float(value) for value in row[:4])) for row in proximity),
    ]


class _Recorder:
    """Collects one learner's per-frame outcomes into arrays."""

    def __init__(self) -> None:
        self.stamps: list[float] = []
        self.truths: list[float] = []
        self.rows: dict[str, list[list[float]]] = {'estimates': [], 'filtered': [], 'spreads': []}
        self.regions: tuple[str, ...] = ()

    def record(self, outcome: Outcome) -> None:
        frame = outcome.estimates
        if frame is not None:
            self.regions = tuple(e.region for e in frame.estimates)
            self.stamps.append(frame.stamp)
            self.truths.append(outcome.truth)
            self.rows['estimates'].append([e.distance for e in frame.estimates])
            self.rows['filtered'].append([e.distance_filtered for e in frame.estimates])
            self.rows['spreads'].append([e.spread for e in frame.estimates])
        elif outcome.paired is not None and self.stamps and self.stamps[-1] == outcome.paired[0]:
            self.truths[-1] = outcome.paired[1]

    def run(
        self, name: str, online: OnlineSelfSupervisedLearner, window_s: float, step_s: float
    ) -> OfflineRun:
        stamps, truths, names = np.array(self.stamps), np.array(self.truths), self.regions
        by_region = {
            key: {
                region: column
                for region, column in zip(
                    names, np.array(values).reshape(len(values), len(names)).T, strict=True
                )
            }
            for key, values in self.rows.items()
        }
        if names:
            times, curve = correlation_over_time(
                stamps, by_region['estimates'][online.correlation_region], truths, window_s, step_s
            )
        else:
            times, curve = np.empty(0), np.empty(0)
        return OfflineRun(
            learner=name,
            stamps=stamps,
            estimates=by_region['estimates'],
            filtered=by_region['filtered'],
            spreads=by_region['spreads'],
            ground_truth=truths,
            correlation_times=times,
            correlation=curve,
            near_collisions=online.near_collisions,
            labelled_total=online.labelled_total,
            online=online,
        )


def run_sequence(
    frames: Iterable[Any],
    proximity: Iterable[Sequence[float]] = (),
    ground_truth: Iterable[Sequence[float]] = (),
    speeds: Iterable[Sequence[float]] = (),
    heading_changes: Iterable[float] = (),
    learners: Sequence[str] = LEARNER_KINDS,
    extractor: HistogramExtractor | None = None,
    dictionary_id: str | None = None,
    config: OnlineConfig | None = None,
    learner_parameters: Mapping[str, Mapping[str, Any]] | None = None,
    detector: NearCollisionDetector | None = None,
    curve_window_s: float = 60.0,
    curve_step_s: float = 1.0,
    odometry: Iterable[Sequence[float]] = (),
) -> dict[str, OfflineRun]:
    """Replay a sequence through one Pipeline (and online learner) per entry of `learners`.

    frames: as frame_events takes them. proximity: (stamp, range, min_range, max_range)
    REP-117 readings for the near-collision trigger. ground_truth: (stamp, range). speeds:
    (stamp, speed) from odometry; odometry: (stamp, speed, yaw, yaw_rate), whose heading
    changes the pipeline detects as the learner node does. heading_changes: stamps at which
    the heading changed (detected elsewhere).
    """
    base = config or OnlineConfig()
    per_learner = learner_parameters or {}
    pipelines = {}
    for kind in learners:
        settings = OnlineConfig(**{**base.__dict__, 'learner': kind})
        settings.learner_parameters = dict(
            per_learner.get(kind, base.learner_parameters if kind == base.learner else {})
        )
        pipelines[kind] = Pipeline(
            OnlineSelfSupervisedLearner(settings), copy.deepcopy(detector) if detector else None
        )
    recorders = {kind: _Recorder() for kind in learners}
    events = merge_events(
        frame_events(frames, extractor, dictionary_id),
        *series_events(proximity, ground_truth, speeds, heading_changes, odometry),
    )
    for event in events:
        for kind, pipeline in pipelines.items():
            if isinstance(event, HistogramFrame):
                # Told the dictionary the caller made the frames with, never taken from them.
                pipeline.feed(DictionaryExpected(event.dictionary_id))
            recorders[kind].record(pipeline.feed(event))
    return {
        kind: recorders[kind].run(kind, pipeline.online, curve_window_s, curve_step_s)
        for kind, pipeline in pipelines.items()
    }
