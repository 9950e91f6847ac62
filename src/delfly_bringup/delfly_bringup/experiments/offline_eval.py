"""Offline evaluation: all four learners over a recorded flight, in-process, without DDS.

The bag's images (or, for flights whose camera board computed them, its texton
histograms) go through the same core the learner node runs: histograms, near collisions from
the recorded proximity readings, retrograde labels, learning. The output is the paper's
Fig. 4 (correlation over time per learner) and a JSON of the figures; with `--held-out` each
trained learner is also scored on another flight without learning from it, and `--model`
scores a model file (e.g. a learner node's autosave) on the flight. `--tsne` adds the paper's
Fig. 5: a t-SNE map of the histograms coloured by true distance.

The texton dictionary is learned in flight from the first seconds of the flight's images,
with the histogram node's default settings, and the frames before it is frozen get no
histograms, as live (`--dictionary FILE` uses a file instead). A held-out flight is described
with the training flight's dictionary, as the next flight reuses the vehicle's saved one.

    delfly evaluate bags/sim_flight_40s --output /tmp/eval
    delfly evaluate flight_a --held-out flight_b --output /tmp/eval_ab
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml
from delfly_ssl_learner.core.errors import (
    CoreError,
    DelflySslError,
    DictionaryError,
    DictionaryMismatchError,
)
from delfly_ssl_learner.core.evaluation import pearson
from delfly_ssl_learner.core.histogram import DEFAULT_GRID
from delfly_ssl_learner.core.in_flight import InFlightDictionary, in_flight_histograms
from delfly_ssl_learner.core.learners import LEARNER_KINDS
from delfly_ssl_learner.core.model_file import load_model
from delfly_ssl_learner.core.offline import OfflineRun, run_sequence
from delfly_ssl_learner.core.online import OnlineConfig
from delfly_ssl_learner.core.proximity import NearCollisionDetector
from delfly_ssl_learner.core.textons import (
    DEFAULT_IN_FLIGHT_SECONDS,
    DEFAULT_NUM_TEXTONS,
    IN_FLIGHT_FILE,
    InFlightSettings,
    TextonDictionary,
    load_dictionary,
)

from delfly_bringup.errors import BringupError
from delfly_bringup.experiments.fleet import FleetError, ProgressBar, run_tasks, where
from delfly_bringup.experiments.flight_log import (
    IMAGE_TYPE,
    FlightLog,
    FlightLogError,
    FlightLogReader,
    FlightTopics,
    stamp_of,
    topic_suffix,
    truth_at,
)
from delfly_bringup.experiments.learn_textons import is_flight_log
from delfly_bringup.experiments.operating_point import PAPER_HISTOGRAM, paper_online
from delfly_bringup.experiments.report import correlation_limits, mean_absolute_error

HISTOGRAM_TYPE = 'delfly_ssl_msgs/msg/TextonHistogramArray'


class EvaluationError(BringupError, RuntimeError):
    """The flight cannot be evaluated (no frames, no ground truth, bad files)."""


def recorded_histograms(reader: FlightLogReader) -> Iterator[tuple[float, dict[str, Any]]]:
    """(stamp, {region: bins}) of the bag's textons/histograms topic."""
    topics = [
        topic
        for topic, kind in reader.reader.topics.items()
        if kind == HISTOGRAM_TYPE and topic_suffix(topic, 'textons/histograms')
    ]
    for message in reader.reader.messages(topics):
        msg: Any = reader.typestore.deserialize_cdr(message.data, message.typename)
        yield stamp_of(msg), {h.region: np.asarray(h.bins) for h in msg.histograms}


def recorded_dictionary_id(reader: FlightLogReader) -> str | None:
    """The dictionary_id of the first recorded histogram message, if any."""
    for message in reader.reader.messages(
        [t for t, kind in reader.reader.topics.items() if kind == HISTOGRAM_TYPE]
    ):
        msg: Any = reader.typestore.deserialize_cdr(message.data, message.typename)
        dictionary_id: str = msg.dictionary_id
        return dictionary_id
    return None


ItemT = TypeVar('ItemT')


class Progress:
    """A line every `every_s` seconds of wall time while frames go through the learners.

    A long flight takes minutes; the line says how far it is (frames done of the bag's
    total) and which learners run. every_s <= 0: no lines.
    """

    def __init__(self, total: int, learners: tuple[str, ...], every_s: float) -> None:
        self.total = total
        self.learners = learners
        self.every_s = every_s
        self.done = 0
        self.lines = 0
        self._started = time.monotonic()
        self._last = self._started

    def counted(self, items: Iterable[ItemT]) -> Iterator[ItemT]:
        """The items, unchanged, counted and reported on the way."""
        for item in items:
            yield item
            self.done += 1
            now = time.monotonic()
            if self.every_s > 0 and now - self._last >= self.every_s:
                self._last = now
                self.report(now)

    def report(self, now: float) -> None:
        """One progress line (frames done of the total, wall seconds, learners)."""
        share = f' ({100.0 * self.done / self.total:.0f} %)' if self.total else ''
        self.lines += 1
        print(
            f'[evaluate] frame {self.done}/{self.total}{share}, '
            f'{now - self._started:.1f} s; learners {", ".join(self.learners)}',
            flush=True,
        )


class Flight:
    """One bag prepared for run_sequence: its series and a way to iterate its frames.

    Histograms from images come from an InFlightDictionary stream: learning the dictionary
    from the flight's first seconds (in-flight, the default), or frozen from the start with
    a file's dictionary or another flight's. The first pass over the images learns it; later
    passes skip the frames it was learned from, so every pass has the same frames.
    """

    def __init__(
        self,
        path: Path,
        stream: InFlightDictionary | None,
        use_images: bool = True,
        topics: FlightTopics | None = None,
    ) -> None:
        try:
            self.reader = FlightLogReader(path, topics=topics)
        except FlightLogError as exc:
            raise EvaluationError(str(exc)) from exc
        names = self.reader.topics
        self.log: FlightLog = self.reader.read()
        self.stream = stream
        self.use_images = use_images and stream is not None and self.log.image_count > 0
        cameras = [t for t, kind in self.reader.reader.topics.items() if kind == IMAGE_TYPE]
        if use_images and stream is not None and not self.use_images and cameras:
            raise EvaluationError(
                f'{path}: no image topic {names.image} (its image topics: {", ".join(cameras)}'
                '); --image-topic names it'
            )
        self.truth_source = names.truth
        if not len(self.log.ground_truth):
            # A robot without ground truth: score against its range sensor's readings where
            # it has one (a 4 m ultrasonic sensor reads the distance ahead; REP-117 +inf is
            # no number and is left out).
            readings = self.log.proximity
            finite = readings[np.isfinite(readings[:, 1])] if len(readings) else readings
            if not len(finite):
                raise EvaluationError(
                    f'{path}: no {names.truth} to evaluate against, nor a finite reading of '
                    f'the range sensor ({names.range}); --truth-topic or --range-topic name '
                    "the bag's own topics"
                )
            self.log.ground_truth = finite[:, :2].copy()
            self.truth_source = (
                f'the range sensor ({names.range}): {len(finite)} finite readings of '
                f'{len(readings)}, since the bag has no {names.truth}'
            )
        self.recorded_id: str | None = None
        self._frames: list[tuple[Any, ...]] | None = None
        if not self.use_images:
            self.recorded_id = recorded_dictionary_id(self.reader)
            if self.recorded_id is None:
                raise EvaluationError(f'{path}: neither camera images nor texton histograms')

    @property
    def _image_stream(self) -> InFlightDictionary:
        """The stream the images go through (there is one whenever use_images is true)."""
        assert self.stream is not None, 'use_images implies a stream'
        return self.stream

    @property
    def dictionary_id(self) -> str | None:
        """The histograms' dictionary (None while an in-flight one is not learned yet)."""
        if not self.use_images:
            return self.recorded_id
        dictionary = self._image_stream.dictionary
        return dictionary.dictionary_id if dictionary is not None else None

    @property
    def frame_count(self) -> int:
        """Frames the bag holds: its images, or its recorded histogram messages."""
        if self.use_images:
            return self.log.image_count
        return sum(
            count
            for topic, count in self.reader.reader.counts.items()
            if self.reader.reader.topics.get(topic) == HISTOGRAM_TYPE
        )

    def frames(self, progress: Progress | None = None) -> Iterator[tuple[Any, ...]]:
        """(stamp, {region: bins}[, dictionary_id]) frames as run_sequence takes them.

        The first complete pass keeps them: later passes (the learners after a pre-pass,
        the model, t-SNE) reuse the histograms instead of reading and matching again.
        """
        if self._frames is not None:
            yield from progress.counted(iter(self._frames)) if progress else self._frames
            return
        kept = []
        for frame in self._read_frames(progress):
            kept.append(frame)
            yield frame
        self._frames = kept

    def prepare(self, progress: Progress | None = None) -> None:
        """Read and match every frame now (the dictionary is known afterwards)."""
        for _ in self.frames(progress):
            pass

    def _read_frames(self, progress: Progress | None) -> Iterator[tuple[Any, ...]]:
        if not self.use_images:
            source = recorded_histograms(self.reader)
            yield from progress.counted(source) if progress else source
            return
        images: Iterator[tuple[float, np.ndarray, str]] = self.reader.images()
        if progress is not None:
            images = progress.counted(images)
        stream = self._image_stream
        if stream.dictionary is not None:
            images = itertools.islice(images, stream.frames_before_frozen, None)
        try:
            yield from in_flight_histograms(images, stream)
        except DictionaryError as exc:
            raise EvaluationError(f'{self.reader.path}: {exc}') from exc

    def histograms(self, region: str) -> tuple[np.ndarray, np.ndarray]:
        """(stamps, histograms) of one region over the flight (from the frozen dictionary)."""
        stamps, rows = [], []
        for frame in self.frames():
            stamps.append(frame[0])
            rows.append(frame[1][region])
        return np.array(stamps), np.array(rows)

    def run(
        self,
        learners: tuple[str, ...],
        config: OnlineConfig,
        progress: Progress | None = None,
    ) -> dict[str, OfflineRun]:
        log = self.log
        return run_sequence(
            self.frames(progress),
            proximity=log.proximity,
            ground_truth=log.ground_truth,
            odometry=log.odometry,  # speeds, and heading changes as the learner node sees them
            learners=learners,
            dictionary_id=self.recorded_id,
            config=config,
            detector=NearCollisionDetector(),
        )

    def dictionary_record(self, file: str | None) -> dict[str, Any]:
        """Which dictionary the histograms were made with, and how (for the JSON)."""
        if not self.use_images:
            return {'id': self.recorded_id, 'made': 'as recorded in the bag'}
        stream = self._image_stream
        dictionary = stream.dictionary
        record: dict[str, Any] = {
            'id': dictionary.dictionary_id if dictionary is not None else None,
            'num_textons': dictionary.num_textons if dictionary is not None else None,
            'method': dictionary.method if dictionary is not None else None,
        }
        if file:
            record.update(made='file', file=file)
        elif stream.frozen_stamp is None:
            record['made'] = 'in flight, on another flight'
        else:
            settings = stream.settings
            record.update(
                made='in flight',
                seconds=settings.seconds,
                patches_per_frame=settings.patches_per_frame,
                seed=settings.seed,
                frames_before_frozen=stream.frames_before_frozen,
                frozen_at_stamp=stream.frozen_stamp,
                learning_seconds=stream.learning_seconds,
            )
        return record


def learner_figures(run: OfflineRun, region: str, window_s: float) -> dict[str, Any]:
    """The figures of one learner's run."""
    estimates = run.estimates.get(region, np.empty(0))
    truth = run.ground_truth
    curve = run.correlation
    finite = curve[np.isfinite(curve)]
    last = run.stamps >= (run.stamps[-1] - window_s) if run.stamps.size else np.empty(0, bool)
    span = float(run.stamps[-1] - run.stamps[0]) if run.stamps.size else 0.0
    return {
        'final_correlation': float(curve[-1]) if curve.size and np.isfinite(curve[-1]) else None,
        # A flight (with histograms) shorter than the window is correlated over all of it.
        'final_window_s': min(window_s, span),
        'mean_correlation_last_window': (
            _finite(pearson(estimates[last], truth[last])) if estimates.size else None
        ),
        'best_correlation': float(finite.max()) if finite.size else None,
        'correlation_whole_flight': _finite(pearson(estimates, truth)) if estimates.size else None,
        # Beside r, an error in metres: r says whether near reads near, this how near.
        'mean_absolute_error_m': mean_absolute_error(estimates, truth),
        'mean_absolute_error_last_window_m': (
            mean_absolute_error(estimates[last], truth[last]) if estimates.size else None
        ),
        'near_collisions': run.near_collisions,
        'labelled_total': run.labelled_total,
        'training_samples': run.online.status().training_samples,
    }


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


@dataclass
class HeldOutFlight:
    """What the evaluation needs of the held-out flight: its histograms of one region and
    the true distances at their stamps, plain data (read in a worker process)."""

    bag: str
    dictionary_id: str | None
    coverage: dict[str, Any]
    bag_damage: dict[str, Any]
    stamps: np.ndarray
    rows: np.ndarray
    truth: np.ndarray


def read_held_out(
    args: argparse.Namespace,
    dictionary: TextonDictionary | None,
    use_images: bool,
) -> HeldOutFlight:
    """The held-out flight described with the training flight's dictionary."""
    flight = Flight(
        Path(args.held_out), histogram_stream(args, dictionary), use_images, flight_topics(args)
    )
    stamps, rows = flight.histograms(args.region)
    return HeldOutFlight(
        str(args.held_out),
        flight.dictionary_id,
        coverage(flight),
        bag_damage(flight),
        stamps,
        rows,
        truth_at(flight.log, stamps),
    )


def held_out_figures(
    runs: dict[str, OfflineRun], flight: HeldOutFlight, region: str
) -> dict[str, dict[str, Any]]:
    """Each trained learner scored on another flight, without learning from it."""
    rows, truth = flight.rows, flight.truth
    result = {}
    for kind, run in runs.items():
        learner = run.online.learners.get(region)
        if learner is None:
            continue
        estimates = np.array([learner.estimate(row).distance for row in rows])
        result[kind] = {
            'correlation': _finite(pearson(estimates, truth)),
            'frames': int(rows.shape[0]),
            'rmse_m': _rmse(estimates, truth),
            'mean_absolute_error_m': mean_absolute_error(estimates, truth),
        }
    return result


def _rmse(estimates: np.ndarray, truth: np.ndarray) -> float | None:
    finite = np.isfinite(estimates) & np.isfinite(truth)
    if not finite.any():
        return None
    return float(np.sqrt(np.mean((estimates[finite] - truth[finite]) ** 2)))


def dictionaries_beside(model: Path) -> dict[str, Path]:
    """{dictionary_id: file} of the in-flight dictionaries saved beside a model.

    The histogram node saves textons_in_flight.json beside the learner's models, and keeps
    a replaced one as textons_in_flight.json.<its id>.
    """
    found: dict[str, Path] = {}
    for candidate in sorted(model.parent.glob(f'{IN_FLIGHT_FILE}*')):
        try:
            found.setdefault(load_dictionary(candidate).dictionary_id, candidate)
        except (CoreError, OSError):
            continue
    return found


def dictionary_mismatch_hint(
    model: Path, model_id: str, flight_id: str | None, record: dict[str, Any]
) -> str:
    """Which dictionaries differ, and the option that evaluates this model."""
    made = record.get('made')
    if made == 'in flight':
        used = (
            f'dictionary {flight_id}, learned in flight from the first '
            f'{record["seconds"]:g} s of this flight (each flight learns its own)'
        )
    elif made == 'file':
        used = f'dictionary {flight_id} from --dictionary {record["file"]}'
    else:
        used = f'dictionary {flight_id} ({made})'
    beside = dictionaries_beside(model).get(model_id)
    if beside is not None:
        fix = f'evaluate with --dictionary {beside} (dictionary {model_id}, beside the model)'
    else:
        fix = (
            f'evaluate with --dictionary FILE, FILE being dictionary {model_id} (the vehicle '
            f'saves it beside its models as {IN_FLIGHT_FILE}; none with that id is in '
            f'{model.parent})'
        )
    return (
        f'{model}: the model was learned with texton dictionary {model_id}, but the '
        f'histograms of this evaluation use {used}; {fix}'
    )


def model_figures(
    model: Path, flight: Flight, region: str, record: dict[str, Any]
) -> dict[str, Any]:
    """A model file (e.g. the learner node's autosave) scored on the flight."""
    try:
        contents = load_model(model, expected_dictionary_id=flight.dictionary_id)
    except DictionaryMismatchError as exc:
        try:
            model_id = load_model(model).dictionary_id
        except CoreError:
            raise EvaluationError(str(exc)) from exc
        raise EvaluationError(
            dictionary_mismatch_hint(model, model_id, flight.dictionary_id, record)
        ) from exc
    except CoreError as exc:
        raise EvaluationError(str(exc)) from exc
    learner = contents.learners.get(region)
    if learner is None:
        raise EvaluationError(f'{model}: no {region!r} region (has {sorted(contents.learners)})')
    stamps, rows = flight.histograms(region)
    truth = truth_at(flight.log, stamps)
    estimates = np.array([learner.estimate(row).distance for row in rows])
    return {
        'model': str(model),
        'learner': contents.learner_kind,
        'dictionary_id': contents.dictionary_id,
        'training_samples': learner.training_samples,
        'correlation': _finite(pearson(estimates, truth)),
        'rmse_m': _rmse(estimates, truth),
        'mean_absolute_error_m': mean_absolute_error(estimates, truth),
    }


LEARNER_LABELS = {
    'knn_clustered': 'k-NN, 500 clustered points',
    'knn': 'k-NN, all points',
    'knn_fifo': 'k-NN, 500 most recent points',
    'widrow_hoff': 'Widrow-Hoff (α = 0.05)',
}
# Distinct style, marker and width per learner: curves that coincide (the k-NN variants
# before their memory fills) stay visible under one another.
LEARNER_STYLES = {
    'knn_clustered': {'linestyle': '-', 'linewidth': 3.2, 'marker': 'o', 'alpha': 0.55},
    'knn': {'linestyle': '--', 'linewidth': 2.0, 'marker': 's'},
    'knn_fifo': {'linestyle': ':', 'linewidth': 1.6, 'marker': '^'},
    'widrow_hoff': {'linestyle': '-.', 'linewidth': 1.2, 'marker': 'D'},
}


def plot_learners(
    runs: dict[str, OfflineRun],
    path: Path,
    window_s: float,
    title: str,
    held_out: dict[str, dict[str, Any]] | None = None,
    model: dict[str, Any] | None = None,
    held_out_title: str = 'held out (no learning)',
) -> None:
    """Fig. 4 (learner_figure) as a PNG."""
    import matplotlib.pyplot as plt

    figure = learner_figure(runs, window_s, title, held_out, model, held_out_title)
    figure.savefig(path, dpi=120, bbox_inches='tight')
    plt.close(figure)


def learner_figure(
    runs: dict[str, OfflineRun],
    window_s: float,
    title: str,
    held_out: dict[str, dict[str, Any]] | None = None,
    model: dict[str, Any] | None = None,
    held_out_title: str = 'held out (no learning)',
) -> Any:
    """Fig. 4: correlation over time of every learner; a second panel for held-out scores.

    The held-out panel has one bar per learner (r on the other flight, without learning
    from it) and one for a scored model file. Returns the matplotlib figure.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    scores = {LEARNER_LABELS.get(k, k): v['correlation'] for k, v in (held_out or {}).items()}
    if model is not None:
        scores[f'model {Path(model["model"]).name}'] = model['correlation']
    panels = 2 if scores else 1
    figure, axes_list = plt.subplots(
        1,
        panels,
        figsize=(8 + 4 * (panels - 1), 5.5),
        squeeze=False,
        gridspec_kw={'width_ratios': [2, 1][:panels]},
    )
    axes = axes_list[0][0]
    curves = []
    for number, (kind, run) in enumerate(runs.items()):
        style = dict(LEARNER_STYLES.get(kind, {}))
        step = max(1, run.correlation.size // (12 * len(runs)))
        axes.plot(
            run.correlation_times,
            run.correlation,
            label=LEARNER_LABELS.get(kind, kind),
            # Markers shifted per learner: on coinciding curves each one's still shows.
            markevery=(number * step, step * len(runs)),
            markersize=5,
            **style,
        )
        curves.append(run.correlation)
    axes.axhspan(0.6, 0.7, color='grey', alpha=0.15, label='paper, 600 s (simulation)')
    axes.set_xlabel('time [s]')
    axes.set_ylabel(f'Pearson r ({window_s:g} s window)')
    axes.set_ylim(*correlation_limits(curves))
    axes.set_title(title, fontsize='medium')
    axes.grid(alpha=0.3)
    # Below the axes, so the legend covers no curve.
    axes.legend(loc='upper center', bbox_to_anchor=(0.5, -0.14), fontsize='small', ncol=2)
    if scores:
        bars = axes_list[0][1]
        names = list(scores)
        values = [np.nan if v is None else v for v in scores.values()]
        bars.barh(names, np.nan_to_num(values), color='tab:purple', alpha=0.7)
        for y, value in enumerate(values):
            text = 'n/a' if not np.isfinite(value) else f'{value:.2f}'
            bars.annotate(text, (0, y), xytext=(3, 0), textcoords='offset points', va='center')
        bars.set_xlim(*correlation_limits([np.array(values, dtype=float)]))
        bars.axvline(0.0, color='black', lw=0.8)
        bars.set_xlabel('Pearson r, whole flight')
        bars.set_title(held_out_title, fontsize='medium')
        bars.invert_yaxis()
        bars.grid(alpha=0.3, axis='x')
    figure.tight_layout()
    return figure


def tsne_points(
    flight: Flight, region: str, limit: int = 3000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """(2-D t-SNE points, true distance) of the flight's histograms, for Fig. 5."""
    from sklearn.manifold import TSNE

    stamps, rows = flight.histograms(region)
    truth = truth_at(flight.log, stamps)
    keep = np.isfinite(truth)
    rows, truth = rows[keep], truth[keep]
    if rows.shape[0] > limit:
        chosen = np.random.default_rng(seed).choice(rows.shape[0], limit, replace=False)
        rows, truth = rows[chosen], truth[chosen]
    if rows.shape[0] < 10:
        raise EvaluationError('too few frames with ground truth for a t-SNE map')
    points = TSNE(
        n_components=2, perplexity=min(30, rows.shape[0] // 4), random_state=seed
    ).fit_transform(rows)
    return points, truth


def plot_tsne(points: np.ndarray, truth: np.ndarray, region: str, path: Path) -> None:
    """Fig. 5: t-SNE map of the histograms, coloured by the true distance."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 5.5))
    scatter = axes.scatter(points[:, 0], points[:, 1], c=truth, s=4, cmap='viridis')
    figure.colorbar(scatter, label='true distance [m]')
    axes.set_title(f't-SNE of {points.shape[0]} {region} histograms')
    axes.set_xticks([])
    axes.set_yticks([])
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def recorded_metadata(path: Path) -> dict[str, float | None]:
    """Duration and message count metadata.yaml says the recorder wrote (None without)."""
    metadata = path / 'metadata.yaml' if path.is_dir() else path.parent / 'metadata.yaml'
    result: dict[str, float | None] = {'duration_s': None, 'messages': None}
    if not metadata.is_file():
        return result
    try:
        info = yaml.safe_load(metadata.read_text())['rosbag2_bagfile_information']
        result['duration_s'] = float(info['duration']['nanoseconds']) * 1e-9
        result['messages'] = int(info['message_count'])
    except (yaml.YAMLError, KeyError, TypeError, ValueError):
        pass
    return result


def coverage(flight: Flight) -> dict[str, Any]:
    """How much of the recorded flight was evaluated, and whether the file was damaged.

    A truncated or damaged bag is read up to (and around) the damage; the recorded
    duration (metadata.yaml) says how much of the flight that was.
    """
    reader = flight.reader.reader
    metadata = recorded_metadata(flight.reader.path)
    recorded = metadata['duration_s']
    read = (
        (reader.end_ns - reader.start_ns) * 1e-9
        if reader.start_ns is not None and reader.end_ns is not None
        else 0.0
    )
    evaluated = flight.log.duration
    truncated = any(d.truncated for d in reader.damage)
    result: dict[str, Any] = {
        'recorded_duration_s': recorded,
        'read_duration_s': read,
        'evaluated_duration_s': evaluated,
        'evaluated_fraction': (
            min(1.0, evaluated / recorded) if recorded and recorded > 0 else None
        ),
        'recorded_messages': metadata['messages'],
        'read_messages': sum(reader.counts.values()),
        'truncated': truncated,
        'damaged': bool(reader.damage) and not truncated,
        'damaged_ranges': len(reader.damage),
    }
    short = recorded is not None and recorded - read > 1.0
    result['complete'] = not (reader.damage or short)
    return result


def describe_coverage(covered: dict[str, Any]) -> str:
    """One line on a bag that was not read whole."""
    what = 'truncated' if covered['truncated'] else 'damaged' if covered['damaged'] else 'short'
    recorded = covered['recorded_duration_s']
    of = (
        f' of the {recorded:.0f} s recorded ({100 * covered["evaluated_fraction"]:.0f} %)'
        if recorded
        else ' (the recorded duration is unknown: no metadata.yaml)'
    )
    messages = (
        f', {covered["read_messages"]} of {covered["recorded_messages"]} messages read'
        if covered['recorded_messages'] is not None
        else ''
    )
    return (
        f'the bag is {what}: {covered["evaluated_duration_s"]:.0f} s evaluated{of}, '
        f'{covered["damaged_ranges"]} damaged range(s){messages}'
    )


def bag_damage(flight: Flight) -> dict[str, Any]:
    """What the bag reader skipped (printed as warnings and kept in the results)."""
    reader = flight.reader.reader
    for warning in reader.warnings:
        print(f'[evaluate] warning: {warning}', file=sys.stderr, flush=True)
    return {
        'skipped_chunks': reader.skipped_chunks,
        'lost_messages': reader.lost_messages,
        'warnings': list(reader.warnings),
    }


def histogram_stream(
    args: argparse.Namespace, dictionary: TextonDictionary | None = None
) -> InFlightDictionary:
    """The histograms the arguments ask for: a file's dictionary, a given one, or in flight.

    The in-flight settings are the histogram node's defaults (or the paper's with
    --paper-defaults), so the offline figures are those of the live default.
    """
    point = dict(PAPER_HISTOGRAM) if args.paper_defaults else {}
    grid = tuple(args.grid) if args.grid else None
    if grid is None and point:
        grid = (point['grid_columns'], point['grid_rows'])
    extractor_options: dict[str, Any] = {'grid': grid} if grid else {}
    values = dict(point)
    if args.in_flight_seconds is not None:
        values['in_flight_seconds'] = args.in_flight_seconds
    if args.in_flight_textons is not None:
        values['in_flight_textons'] = args.in_flight_textons
    try:
        if dictionary is None and args.dictionary:
            dictionary = load_dictionary(args.dictionary)
        return InFlightDictionary(
            InFlightSettings.from_parameters(values),
            dictionary=dictionary,
            **extractor_options,
        )
    except (CoreError, OSError) as exc:
        raise EvaluationError(f'texton dictionary: {exc}') from exc


def describe_dictionary(record: dict[str, Any]) -> str:
    """One line about the dictionary used, for the console."""
    if record.get('made') == 'in flight':
        return (
            f'dictionary {record["id"]} learned in flight from the first {record["seconds"]:g} s '
            f'({record["frames_before_frozen"]} frames, {record["num_textons"]} textons, '
            f'{record["method"]}, {record["learning_seconds"]:.1f} s); the frames before it '
            'have no histograms, as live'
        )
    if record.get('made') == 'file':
        return f'dictionary {record["id"]} from the file {record["file"]}'
    return f'dictionary {record["id"]} ({record.get("made")})'


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    """Run the evaluation the arguments ask for; returns the JSON document.

    Every figure is computed before any file is written: an evaluation that fails (a model
    of another dictionary, a held-out flight that cannot be read) leaves no output behind.
    """
    use_images = not args.recorded_histograms
    stream = histogram_stream(args)
    flight = Flight(Path(args.bag), stream, use_images, flight_topics(args))
    damage = bag_damage(flight)
    covered = coverage(flight)
    config = OnlineConfig(
        correlation_window_s=args.window,
        correlation_region=args.region,
        **(paper_online() if args.paper_defaults else {}),
    )
    learners = tuple(args.learners)
    how = 'as recorded'
    if flight.use_images:
        how = 'from a dictionary file' if args.dictionary else 'in flight'
    print(
        f'[evaluate] {args.bag}: {flight.log.duration:.0f} s, {flight.log.image_count} images; '
        f'histograms {"computed from the images" if flight.use_images else "as recorded"}, '
        f'dictionary {how}; learners {list(learners)}',
        flush=True,
    )
    if covered['complete'] is False:
        print(f'[evaluate] warning: {describe_coverage(covered)}', file=sys.stderr, flush=True)
    if flight.truth_source != flight.reader.topics.truth:
        print(f'[evaluate] scored against {flight.truth_source}', flush=True)
    started = time.monotonic()
    progress = Progress(flight.frame_count, learners, args.progress_seconds)
    held_out_job: Future[HeldOutFlight] | None = None
    parallel = args.jobs > 1 and bool(args.held_out)
    with ProcessPoolExecutor(max_workers=1) if parallel else nullcontext(None) as pool:
        if pool is not None:
            # The held-out flight (read and matched with the training flight's dictionary,
            # known once the training flight's histograms are) in another process while the
            # learners run here; the same function as without --jobs, the same figures.
            flight.prepare(progress)
            held_out_job = pool.submit(read_held_out, args, stream.dictionary, use_images)
        runs = flight.run(learners, config, None if pool is not None else progress)
        elapsed = time.monotonic() - started
        if held_out_job is not None:
            held_out: HeldOutFlight | None = held_out_job.result()
        elif args.held_out:
            held_out = read_held_out(args, stream.dictionary, use_images)
        else:
            held_out = None
    record = flight.dictionary_record(args.dictionary)
    print(f'[evaluate] {describe_dictionary(record)}', flush=True)
    document: dict[str, Any] = {
        'bag': str(args.bag),
        'duration_s': flight.log.duration,
        'coverage': covered,
        'dictionary_id': flight.dictionary_id,
        'dictionary': record,
        'grid': list(stream.extractor_options.get('grid', DEFAULT_GRID)),
        'region': args.region,
        'truth': flight.truth_source,
        'topics': dataclasses.asdict(flight.reader.topics),
        'correlation_window_s': args.window,
        'seconds_for_all_learners': elapsed,
        'bag_damage': damage,
        'learners': {
            kind: learner_figures(run, args.region, args.window) for kind, run in runs.items()
        },
    }
    if args.model:
        document['model'] = model_figures(Path(args.model), flight, args.region, record)
    if held_out is not None:
        # The learners were trained with the training flight's dictionary (a saved in-flight
        # dictionary is reused at the next start): the held-out flight is described with it.
        if held_out.dictionary_id != flight.dictionary_id:
            raise EvaluationError(
                f'the held-out flight uses texton dictionary {held_out.dictionary_id}, the '
                f'training flight {flight.dictionary_id}: evaluate it from its images (without '
                '--recorded-histograms), so it is described with the training dictionary'
            )
        document['held_out'] = {
            'bag': str(args.held_out),
            'dictionary_id': held_out.dictionary_id,
            'coverage': held_out.coverage,
            'bag_damage': held_out.bag_damage,
            'learners': held_out_figures(runs, held_out, args.region),
        }
    tsne = tsne_points(flight, args.region) if args.tsne else None
    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    plot_learners(
        runs,
        output / 'correlation_per_learner.png',
        args.window,
        f'Correlation of estimate and ground truth per learner — {Path(args.bag).name}',
        held_out=document.get('held_out', {}).get('learners'),
        model=document.get('model'),
        held_out_title=(
            f'held out: {Path(args.held_out).name} (no learning)'
            if args.held_out
            else 'model file (no learning)'
        ),
    )
    if tsne is not None:
        plot_tsne(*tsne, args.region, output / 'tsne_histograms.png')
    (output / 'evaluation.json').write_text(json.dumps(document, indent=2) + '\n')
    return document


def flight_topics(args: argparse.Namespace) -> FlightTopics:
    """The topics --image-topic, --range-topic, --odom-topic and --truth-topic name."""
    defaults = FlightTopics()
    return FlightTopics(
        image=args.image_topic or defaults.image,
        range=args.range_topic or defaults.range,
        odom=args.odom_topic or defaults.odom,
        truth=args.truth_topic or defaults.truth,
    )


def positive_jobs(text: str) -> int:
    """--jobs: a whole number of processes, at least 1."""
    try:
        value = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f'--jobs needs a whole number, got {text!r}') from exc
    if value < 1:
        raise argparse.ArgumentTypeError(f'--jobs must be at least 1, got {value}')
    return value


def main(argv: list[str] | None = None) -> int:
    """Command line of the offline evaluation."""
    parser = argparse.ArgumentParser(
        prog='delfly evaluate', description=__doc__.split('\n\n')[0].replace('\n', ' ')
    )
    parser.add_argument(
        'bag',
        nargs='+',
        help='rosbag2 bag folder (MCAP or sqlite3) or a .mcap or .db3 file of a flight; '
        'several, or a folder of them: each flight is evaluated on its own (a local Dask '
        'cluster, or --scheduler), into OUTPUT/<flight>/, with a table of all of them at '
        'the end',
    )
    parser.add_argument('--output', default='reports/evaluation', help='folder for the results')
    parser.add_argument(
        '--learners', nargs='+', default=list(LEARNER_KINDS), choices=LEARNER_KINDS
    )
    parser.add_argument('--held-out', help='another flight to score the trained learners on')
    parser.add_argument('--model', help='a model file to score on the flight')
    parser.add_argument(
        '--dictionary',
        help='texton dictionary file (default: learned in flight from the first seconds of '
        "the flight's images, as the histogram node does)",
    )
    parser.add_argument(
        '--in-flight-seconds',
        type=float,
        help=f'seconds of images the in-flight dictionary is learned from '
        f'({DEFAULT_IN_FLIGHT_SECONDS:g}, the node default)',
    )
    parser.add_argument(
        '--in-flight-textons',
        type=int,
        help=f'R of the in-flight dictionary ({DEFAULT_NUM_TEXTONS}; 24 with --paper-defaults)',
    )
    parser.add_argument(
        '--grid',
        type=int,
        nargs=2,
        metavar=('COLUMNS', 'ROWS'),
        help=f'patch grid ({DEFAULT_GRID[0]} {DEFAULT_GRID[1]})',
    )
    parser.add_argument(
        '--paper-defaults',
        action='store_true',
        help="the paper's settings: R = 24 raw textons in flight, 10 x 7 patches, every "
        'trigger learned from (docs/defaults.md)',
    )
    topics = FlightTopics()
    for name, what in (
        ('image', 'camera images (sensor_msgs/Image)'),
        ('range', 'the range sensor whose near collisions label (sensor_msgs/Range)'),
        ('odom', 'odometry (nav_msgs/Odometry)'),
        ('truth', 'ground truth (sensor_msgs/Range); without it, the range sensor scores'),
    ):
        parser.add_argument(
            f'--{name}-topic',
            metavar='TOPIC',
            help=f'topic of {what} ({getattr(topics, name)}; matched without namespace)',
        )
    parser.add_argument('--region', default='front', help='region to evaluate (front)')
    parser.add_argument('--window', type=float, default=60.0, help='correlation window, s')
    parser.add_argument(
        '--recorded-histograms',
        action='store_true',
        help="use the bag's textons/histograms instead of computing them from its images",
    )
    parser.add_argument('--tsne', action='store_true', help='also draw the t-SNE map (Fig. 5)')
    parser.add_argument(
        '--jobs',
        type=positive_jobs,
        default=os.cpu_count() or 1,
        help='processes (the CPU count): the held-out flight is read in another one while '
        'the learners run; of several flights, the workers of the local Dask cluster; the '
        'figures do not depend on it',
    )
    parser.add_argument(
        '--scheduler',
        metavar='tcp://HOST:8786',
        help="of several flights: a running Dask cluster's scheduler to evaluate them on "
        '(every worker must see the flights and the output folder; README)',
    )
    parser.add_argument(
        '--progress-seconds',
        type=float,
        default=10.0,
        help='a progress line every so many seconds of wall time (10; 0: none)',
    )
    args = parser.parse_args(argv)
    try:
        flights = flight_paths(args.bag)
    except EvaluationError as exc:
        print(f'[evaluate] error: {exc}', file=sys.stderr)
        return 1
    if len(flights) > 1 or args.scheduler:
        return evaluate_fleet(args, flights)
    args.bag = str(flights[0])
    try:
        document = evaluate(args)
    except (DelflySslError, BringupError, OSError) as exc:  # ours or the file system's
        print(f'[evaluate] error: {exc}', file=sys.stderr)
        return 1
    for kind, figures in document['learners'].items():
        r = figures['final_correlation']
        error = figures['mean_absolute_error_last_window_m']
        print(
            f'[evaluate] {kind:14s} r(final {figures["final_window_s"]:.0f} s) = '
            f'{"n/a" if r is None else f"{r:.3f}"}  mean abs error '
            f'{"n/a" if error is None else f"{error:.2f} m"}  labelled {figures["labelled_total"]}'
        )
    for kind, figures in document.get('held_out', {}).get('learners', {}).items():
        r, error = figures['correlation'], figures['mean_absolute_error_m']
        print(
            f'[evaluate] {kind:14s} held-out r = {"n/a" if r is None else f"{r:.3f}"}  mean '
            f'abs error {"n/a" if error is None else f"{error:.2f} m"}'
        )
    if 'model' in document:
        r = document['model']['correlation']
        print(f'[evaluate] model {args.model}: r = {"n/a" if r is None else f"{r:.3f}"}')
    print(
        f'[evaluate] learners ran in {document["seconds_for_all_learners"]:.1f} s; '
        f'results in {args.output}'
    )
    return 0


def flight_paths(given: list[str]) -> list[Path]:
    """The flights the arguments name: each a flight, or a folder of flights (its
    sub-folders and .mcap files that are flights, by name)."""
    flights: list[Path] = []
    for text in given:
        path = Path(text)
        if is_flight_log(path) or not path.is_dir():
            flights.append(path)  # a missing path is the evaluation's error, as before
            continue
        found = sorted(child for child in path.iterdir() if is_flight_log(child))
        if not found:
            raise EvaluationError(f'{path} is neither a flight nor a folder of flights')
        flights += found
    names = [flight.stem if flight.is_file() else flight.name for flight in flights]
    if len(set(names)) != len(names):
        raise EvaluationError(f'two flights of the same name among {names}: OUTPUT/<name> clash')
    return flights


def evaluate_one(args: argparse.Namespace) -> dict[str, Any]:
    """One flight of a fleet (what a worker does): evaluate() into args.output, its console
    lines into args.output/evaluate.log; the document, or `{'error': ...}` when the flight
    cannot be evaluated (the others go on)."""
    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    with open(output / 'evaluate.log', 'w', encoding='utf-8') as log:
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            try:
                return evaluate(args)
            except (DelflySslError, BringupError, OSError) as exc:
                print(f'[evaluate] error: {exc}')
                return {'bag': str(args.bag), 'error': str(exc)}


def fleet_table(documents: list[dict[str, Any]]) -> str:
    """Markdown: every flight's learners (final r and mean absolute error, whole-flight r,
    labelled, near collisions, held-out r), or its error."""
    lines = [
        '| flight | learner | final r | final error m | whole-flight r | labelled '
        '| near collisions | held-out r |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for document in documents:
        name = Path(document['bag']).name
        if 'error' in document:
            lines.append(f'| {name} | error: {document["error"]} | | | | | | |')
            continue
        held_out = document.get('held_out', {}).get('learners', {})
        for kind, figures in document['learners'].items():
            lines.append(
                f'| {name} | {kind} | {_cell(figures["final_correlation"])} '
                f'| {_cell(figures.get("mean_absolute_error_last_window_m"))} '
                f'| {_cell(figures["correlation_whole_flight"])} | {figures["labelled_total"]} '
                f'| {figures["near_collisions"]} '
                f'| {_cell(held_out.get(kind, {}).get("correlation"))} |'
            )
    return '\n'.join(lines)


def _cell(value: float | None) -> str:
    return 'n/a' if value is None else f'{value:.3f}'


def evaluate_fleet(args: argparse.Namespace, flights: list[Path]) -> int:
    """Evaluate every flight on its own, on Dask (fleet.run_tasks), each into
    OUTPUT/<flight>/; then the table of all of them, and OUTPUT/fleet.json and table.md."""
    output = Path(args.output)
    tasks = []
    for flight in flights:
        one = argparse.Namespace(**vars(args))
        name = flight.stem if flight.is_file() else flight.name
        one.bag, one.output = str(flight), str(output / name)
        one.jobs, one.progress_seconds, one.scheduler = 1, 0.0, None
        tasks.append((one,))
    labels = [Path(task[0].output).name for task in tasks]
    print(
        f'[evaluate] {len(flights)} flights, each into {output}/<flight>/; '
        f'{where(args.jobs, args.scheduler)}',
        flush=True,
    )
    try:
        documents = run_tasks(
            evaluate_one,
            tasks,
            labels,
            workers=args.jobs,
            scheduler=args.scheduler,
            progress=ProgressBar(len(tasks), 'evaluate', sys.stdout),
        )
    except FleetError as exc:
        print(f'[evaluate] error: {exc}', file=sys.stderr)
        return 1
    text = fleet_table(documents)
    print(text)
    output.mkdir(parents=True, exist_ok=True)
    (output / 'fleet.json').write_text(json.dumps(documents, indent=2) + '\n')
    (output / 'table.md').write_text(text + '\n')
    failed = [document['bag'] for document in documents if 'error' in document]
    print(
        f'[evaluate] {len(documents) - len(failed)} of {len(documents)} flights evaluated; '
        f'results in {output}'
    )
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
