"""Run a recorded sequence through the online learner in-process, for several learners.

Used to compare learners on one flight (the paper's Fig. 4) and to evaluate on held-out
flights; the replay tools only have to turn a bag into the iterables taken here. Each
stream must be in time order; the streams are merged by stamp. Histograms are computed
once per frame and shared by all learners.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ConfigurationError
from .evaluation import correlation_over_time
from .histogram import HistogramExtractor
from .learners import LEARNER_KINDS
from .online import OnlineConfig, OnlineSelfSupervisedLearner
from .proximity import NearCollisionDetector

# Order of simultaneous events: a frame taken at the trigger instant is still labelled, and
# a frame taken at the instant of a heading change already belongs to the new heading.
_SPEED, _TRUTH, _HEADING, _FRAME, _RANGE = range(5)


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


def _stream(items: Iterable[Any], kind: int) -> Iterable[tuple[float, int, Any]]:
    for item in items:
        yield float(item[0]), kind, item


def run_sequence(
    frames: Iterable[Sequence[Any]],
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
) -> dict[str, OfflineRun]:
    """Replay a sequence through one online learner per entry of `learners`.

    frames: (stamp, image, encoding) with an extractor, or (stamp, {region: bins}) with a
    dictionary_id, or (stamp, {region: bins}, dictionary_id) carrying their own (histograms
    made with a dictionary learned in flight, core.histogram.in_flight_histograms).
    proximity: (stamp, range, min_range, max_range) REP-117 readings fed to a
    NearCollisionDetector. ground_truth: (stamp, range). speeds: (stamp, speed) from
    odometry. heading_changes: stamps at which the heading changed.
    """
    if extractor is not None:
        dictionary_id = extractor.dictionary.dictionary_id
    base = config or OnlineConfig()
    per_learner = learner_parameters or {}
    online = {}
    for kind in learners:
        settings = OnlineConfig(**{**base.__dict__, 'learner': kind})
        settings.learner_parameters = dict(
            per_learner.get(kind, base.learner_parameters if kind == base.learner else {})
        )
        online[kind] = OnlineSelfSupervisedLearner(settings)
    detector = detector or NearCollisionDetector()
    tolerance = base.ground_truth_tolerance_s

    stamps: list[float] = []
    truths: list[float] = []
    results: dict[str, dict[str, list[list[float]]]] = {
        kind: {'estimates': [], 'filtered': [], 'spreads': []} for kind in learners
    }
    regions: dict[str, tuple[str, ...]] = {}
    last_truth: tuple[float, float] | None = None
    pending_frame: int | None = None
    latest_speed: float | None = None

    merged = heapq.merge(
        _stream(frames, _FRAME),
        _stream(proximity, _RANGE),
        _stream(ground_truth, _TRUTH),
        _stream(speeds, _SPEED),
        _stream(((stamp,) for stamp in heading_changes), _HEADING),
        key=lambda event: (event[0], event[1]),
    )
    for stamp, event_kind, item in merged:
        if event_kind == _FRAME:
            if extractor is not None:
                encoding = item[2] if len(item) > 2 else 'rgb8'
                hist = extractor.compute_bins(item[1], encoding)
                bins = dict(zip(extractor.region_names, hist, strict=True))
                frame_dictionary = dictionary_id
            else:
                bins = item[1]
                frame_dictionary = item[2] if len(item) > 2 else dictionary_id
            if frame_dictionary is None:
                raise ConfigurationError(
                    'histogram frames need the dictionary_id they were made with'
                )
            accepted = False
            for name, learner in online.items():
                learner.expect_dictionary(frame_dictionary)  # told, never taken from the frame
                frame = learner.add_histograms(stamp, bins, frame_dictionary)
                if frame is None:
                    continue
                accepted = True
                regions[name] = tuple(e.region for e in frame.estimates)
                results[name]['estimates'].append([e.distance for e in frame.estimates])
                results[name]['filtered'].append([e.distance_filtered for e in frame.estimates])
                results[name]['spreads'].append([e.spread for e in frame.estimates])
            if accepted:
                stamps.append(stamp)
                if last_truth is not None and abs(last_truth[0] - stamp) <= tolerance:
                    truths.append(last_truth[1])
                    pending_frame = None
                else:
                    truths.append(math.nan)
                    pending_frame = len(truths) - 1
        elif event_kind == _TRUTH:
            for learner in online.values():
                learner.ground_truth(stamp, float(item[1]))
            last_truth = (stamp, float(item[1]))
            if pending_frame is not None and abs(stamps[pending_frame] - stamp) <= tolerance:
                truths[pending_frame] = float(item[1])
                pending_frame = None
        elif event_kind == _SPEED:
            latest_speed = float(item[1])
            for learner in online.values():
                learner.odometry_speed(stamp, latest_speed)
        elif event_kind == _RANGE:
            min_range = float(item[2]) if len(item) > 2 else 0.0
            max_range = float(item[3]) if len(item) > 3 else math.inf
            event = detector.feed(stamp, float(item[1]), min_range, max_range)
            if event is not None:
                for learner in online.values():
                    learner.near_collision(event.stamp, event.distance, latest_speed)
        else:
            for learner in online.values():
                learner.heading_changed(stamp)

    stamp_array = np.array(stamps)
    truth_array = np.array(truths)
    runs = {}
    for name, learner in online.items():
        names = regions.get(name, ())
        data = {
            key: np.array(values).reshape(len(values), len(names))
            for key, values in results[name].items()
        }
        by_region = {
            key: {region: data[key][:, i] for i, region in enumerate(names)} for key in data
        }
        if names:
            primary = learner._correlation_region
            times, curve = correlation_over_time(
                stamp_array,
                by_region['estimates'][primary],
                truth_array,
                curve_window_s,
                curve_step_s,
            )
        else:
            times, curve = np.empty(0), np.empty(0)
        runs[name] = OfflineRun(
            learner=name,
            stamps=stamp_array,
            estimates=by_region['estimates'],
            filtered=by_region['filtered'],
            spreads=by_region['spreads'],
            ground_truth=truth_array,
            correlation_times=times,
            correlation=curve,
            near_collisions=learner.near_collisions,
            labelled_total=learner.labelled_total,
            online=learner,
        )
    return runs
