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
import itertools
import json
import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import CoreError, DictionaryError
from ..core.evaluation import pearson
from ..core.histogram import DEFAULT_GRID, InFlightHistograms, in_flight_histograms
from ..core.learners import LEARNER_KINDS
from ..core.model_file import load_model
from ..core.offline import OfflineRun, run_sequence
from ..core.online import OnlineConfig
from ..core.proximity import NearCollisionDetector
from ..core.textons import (
    DEFAULT_IN_FLIGHT_SECONDS,
    DEFAULT_NUM_TEXTONS,
    InFlightSettings,
    TextonDictionary,
    load_dictionary,
)
from .flight_log import (
    FlightLog,
    FlightLogError,
    FlightLogReader,
    stamp_of,
    topic_suffix,
    truth_at,
)
from .operating_point import sim_room_parameters

HISTOGRAM_TYPE = 'delfly_ssl_msgs/msg/TextonHistogramArray'


class EvaluationError(RuntimeError):
    """The flight cannot be evaluated (no frames, no ground truth, bad files)."""


def recorded_histograms(reader: FlightLogReader) -> Iterator[tuple[float, dict[str, Any]]]:
    """(stamp, {region: bins}) of the bag's textons/histograms topic."""
    topics = [
        topic
        for topic, kind in reader.reader.topics.items()
        if kind == HISTOGRAM_TYPE and topic_suffix(topic, 'textons/histograms')
    ]
    for message in reader.reader.messages(topics):
        msg = reader.typestore.deserialize_cdr(message.data, message.typename)
        yield stamp_of(msg), {h.region: np.asarray(h.bins) for h in msg.histograms}


def recorded_dictionary_id(reader: FlightLogReader) -> str | None:
    """The dictionary_id of the first recorded histogram message, if any."""
    for message in reader.reader.messages(
        [t for t, kind in reader.reader.topics.items() if kind == HISTOGRAM_TYPE]
    ):
        return reader.typestore.deserialize_cdr(message.data, message.typename).dictionary_id
    return None


class Flight:
    """One bag prepared for run_sequence: its series and a way to iterate its frames.

    Histograms from images come from an InFlightHistograms stream: learning the dictionary
    from the flight's first seconds (in-flight, the default), or frozen from the start with
    a file's dictionary or another flight's. The first pass over the images learns it; later
    passes skip the frames it was learned from, so every pass has the same frames.
    """

    def __init__(
        self, path: Path, stream: InFlightHistograms | None, use_images: bool = True
    ) -> None:
        self.reader = FlightLogReader(path)
        self.log: FlightLog = self.reader.read()
        self.stream = stream
        self.use_images = use_images and stream is not None and self.log.image_count > 0
        if not len(self.log.ground_truth):
            raise EvaluationError(f'{path}: no ground_truth/range to evaluate against')
        self.recorded_id: str | None = None
        if not self.use_images:
            self.recorded_id = recorded_dictionary_id(self.reader)
            if self.recorded_id is None:
                raise EvaluationError(f'{path}: neither camera images nor texton histograms')

    @property
    def dictionary_id(self) -> str | None:
        """The histograms' dictionary (None while an in-flight one is not learned yet)."""
        if not self.use_images:
            return self.recorded_id
        dictionary = self.stream.dictionary
        return dictionary.dictionary_id if dictionary is not None else None

    def frames(self) -> Iterator[tuple]:
        """(stamp, {region: bins}[, dictionary_id]) frames as run_sequence takes them."""
        if not self.use_images:
            yield from recorded_histograms(self.reader)
            return
        images = self.reader.images()
        if self.stream.dictionary is not None:
            images = itertools.islice(images, self.stream.frames_before_frozen, None)
        try:
            yield from in_flight_histograms(images, self.stream)
        except DictionaryError as exc:
            raise EvaluationError(f'{self.reader.path}: {exc}') from exc

    def histograms(self, region: str) -> tuple[np.ndarray, np.ndarray]:
        """(stamps, histograms) of one region over the flight (from the frozen dictionary)."""
        stamps, rows = [], []
        for frame in self.frames():
            stamps.append(frame[0])
            rows.append(frame[1][region])
        return np.array(stamps), np.array(rows)

    def run(self, learners: tuple[str, ...], config: OnlineConfig) -> dict[str, OfflineRun]:
        log = self.log
        return run_sequence(
            self.frames(),
            proximity=log.proximity,
            ground_truth=log.ground_truth,
            speeds=log.speeds,
            heading_changes=log.heading_changes,
            learners=learners,
            dictionary_id=self.recorded_id,
            config=config,
            detector=NearCollisionDetector(),
        )

    def dictionary_record(self, file: str | None) -> dict[str, Any]:
        """Which dictionary the histograms were made with, and how (for the JSON)."""
        if not self.use_images:
            return {'id': self.recorded_id, 'made': 'as recorded in the bag'}
        dictionary = self.stream.dictionary
        record: dict[str, Any] = {
            'id': dictionary.dictionary_id if dictionary is not None else None,
            'num_textons': dictionary.num_textons if dictionary is not None else None,
            'method': dictionary.method if dictionary is not None else None,
        }
        if file:
            record.update(made='file', file=file)
        elif self.stream.frozen_stamp is None:
            record['made'] = 'in flight, on another flight'
        else:
            settings = self.stream.settings
            record.update(
                made='in flight',
                seconds=settings.seconds,
                patches_per_frame=settings.patches_per_frame,
                seed=settings.seed,
                frames_before_frozen=self.stream.frames_before_frozen,
                frozen_at_stamp=self.stream.frozen_stamp,
                learning_seconds=self.stream.learning_seconds,
            )
        return record


def learner_figures(run: OfflineRun, region: str, window_s: float) -> dict[str, Any]:
    """The figures of one learner's run."""
    estimates = run.estimates.get(region, np.empty(0))
    truth = run.ground_truth
    curve = run.correlation
    finite = curve[np.isfinite(curve)]
    last = run.stamps >= (run.stamps[-1] - window_s) if run.stamps.size else np.empty(0, bool)
    return {
        'final_correlation': float(curve[-1]) if curve.size and np.isfinite(curve[-1]) else None,
        'mean_correlation_last_window': (
            _finite(pearson(estimates[last], truth[last])) if estimates.size else None
        ),
        'best_correlation': float(finite.max()) if finite.size else None,
        'correlation_whole_flight': _finite(pearson(estimates, truth)) if estimates.size else None,
        'near_collisions': run.near_collisions,
        'labelled_total': run.labelled_total,
        'training_samples': run.online.status().training_samples,
    }


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def held_out_figures(
    runs: dict[str, OfflineRun], flight: Flight, region: str
) -> dict[str, dict[str, Any]]:
    """Each trained learner scored on another flight, without learning from it."""
    stamps, rows = flight.histograms(region)
    truth = truth_at(flight.log, stamps)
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
        }
    return result


def _rmse(estimates: np.ndarray, truth: np.ndarray) -> float | None:
    finite = np.isfinite(estimates) & np.isfinite(truth)
    if not finite.any():
        return None
    return float(np.sqrt(np.mean((estimates[finite] - truth[finite]) ** 2)))


def model_figures(model: Path, flight: Flight, region: str) -> dict[str, Any]:
    """A model file (e.g. the learner node's autosave) scored on the flight."""
    try:
        contents = load_model(model, expected_dictionary_id=flight.dictionary_id)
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
        'training_samples': learner.training_samples,
        'correlation': _finite(pearson(estimates, truth)),
        'rmse_m': _rmse(estimates, truth),
    }


def plot_learners(runs: dict[str, OfflineRun], path: Path, window_s: float, title: str) -> None:
    """Fig. 4: correlation over time of every learner."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    labels = {
        'knn_clustered': 'k-NN, 500 clustered points',
        'knn': 'k-NN, all points',
        'knn_fifo': 'k-NN, 500 most recent points',
        'widrow_hoff': 'Widrow-Hoff (α = 0.05)',
    }
    figure, axes = plt.subplots(figsize=(8, 4.5))
    for kind, run in runs.items():
        axes.plot(run.correlation_times, run.correlation, label=labels.get(kind, kind))
    axes.axhspan(0.6, 0.7, color='grey', alpha=0.15, label='paper, 600 s (simulation)')
    axes.set_xlabel('time [s]')
    axes.set_ylabel(f'Pearson r ({window_s:g} s window)')
    axes.set_ylim(-0.2, 1.0)
    axes.set_title(title)
    axes.grid(alpha=0.3)
    axes.legend(loc='lower right', fontsize='small')
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def plot_tsne(flight: Flight, region: str, path: Path, limit: int = 3000, seed: int = 0) -> None:
    """Fig. 5: t-SNE map of the histograms, coloured by the true distance."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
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
    figure, axes = plt.subplots(figsize=(6, 5.5))
    scatter = axes.scatter(points[:, 0], points[:, 1], c=truth, s=4, cmap='viridis')
    figure.colorbar(scatter, label='true distance [m]')
    axes.set_title(f't-SNE of {rows.shape[0]} {region} histograms')
    axes.set_xticks([])
    axes.set_yticks([])
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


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
) -> InFlightHistograms:
    """The histograms the arguments ask for: a file's dictionary, a given one, or in flight.

    The in-flight settings are the histogram node's defaults (or the operating point's with
    --sim-room), so the offline figures are those of the live default.
    """
    point = sim_room_parameters()['histogram'] if args.sim_room else {}
    grid = tuple(args.grid) if args.grid else None
    if grid is None and point:
        grid = (point['grid_columns'], point['grid_rows'])
    values = dict(point)
    if args.in_flight_seconds is not None:
        values['in_flight_seconds'] = args.in_flight_seconds
    if args.in_flight_textons is not None:
        values['in_flight_textons'] = args.in_flight_textons
    try:
        if dictionary is None and args.dictionary:
            dictionary = load_dictionary(args.dictionary)
        return InFlightHistograms(
            InFlightSettings.from_parameters(values),
            dictionary=dictionary,
            **({'grid': grid} if grid else {}),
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
    """Run the evaluation the arguments ask for; returns the JSON document."""
    use_images = not args.recorded_histograms
    stream = histogram_stream(args)
    flight = Flight(Path(args.bag), stream, use_images)
    damage = bag_damage(flight)
    config = OnlineConfig(correlation_window_s=args.window, correlation_region=args.region)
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
    started = time.monotonic()
    runs = flight.run(learners, config)
    elapsed = time.monotonic() - started
    record = flight.dictionary_record(args.dictionary)
    print(f'[evaluate] {describe_dictionary(record)}', flush=True)
    document: dict[str, Any] = {
        'bag': str(args.bag),
        'duration_s': flight.log.duration,
        'dictionary_id': flight.dictionary_id,
        'dictionary': record,
        'grid': list(stream.extractor_options.get('grid', DEFAULT_GRID)),
        'region': args.region,
        'correlation_window_s': args.window,
        'seconds_for_all_learners': elapsed,
        'bag_damage': damage,
        'learners': {
            kind: learner_figures(run, args.region, args.window) for kind, run in runs.items()
        },
    }
    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    plot_learners(
        runs,
        output / 'correlation_per_learner.png',
        args.window,
        f'Correlation of estimate and ground truth per learner — {Path(args.bag).name}',
    )
    if args.held_out:
        # The learners were trained with the training flight's dictionary (a saved in-flight
        # dictionary is reused at the next start): the held-out flight is described with it.
        held_out = Flight(
            Path(args.held_out), histogram_stream(args, stream.dictionary), use_images
        )
        if held_out.dictionary_id != flight.dictionary_id:
            raise EvaluationError('the held-out flight uses another texton dictionary')
        document['held_out'] = {
            'bag': str(args.held_out),
            'dictionary_id': held_out.dictionary_id,
            'bag_damage': bag_damage(held_out),
            'learners': held_out_figures(runs, held_out, args.region),
        }
    if args.model:
        document['model'] = model_figures(Path(args.model), flight, args.region)
    if args.tsne:
        plot_tsne(flight, args.region, output / 'tsne_histograms.png')
    (output / 'evaluation.json').write_text(json.dumps(document, indent=2) + '\n')
    return document


def main(argv: list[str] | None = None) -> int:
    """Command line of the offline evaluation."""
    parser = argparse.ArgumentParser(
        prog='delfly evaluate', description=__doc__.split('\n\n')[0].replace('\n', ' ')
    )
    parser.add_argument('bag', help='rosbag2 MCAP folder or .mcap file with a flight')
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
        help=f'R of the in-flight dictionary ({DEFAULT_NUM_TEXTONS}; 48 with --sim-room)',
    )
    parser.add_argument(
        '--grid', type=int, nargs=2, metavar=('COLUMNS', 'ROWS'), help='patch grid (10 7)'
    )
    parser.add_argument(
        '--sim-room',
        action='store_true',
        help="the simulated room's operating point (48 textons in flight, 20 x 14 patches)",
    )
    parser.add_argument('--region', default='front', help='region to evaluate (front)')
    parser.add_argument('--window', type=float, default=60.0, help='correlation window, s')
    parser.add_argument(
        '--recorded-histograms',
        action='store_true',
        help="use the bag's textons/histograms instead of computing them from its images",
    )
    parser.add_argument('--tsne', action='store_true', help='also draw the t-SNE map (Fig. 5)')
    args = parser.parse_args(argv)
    try:
        document = evaluate(args)
    except (EvaluationError, FlightLogError, CoreError, OSError) as exc:
        print(f'[evaluate] error: {exc}', file=sys.stderr)
        return 1
    for kind, figures in document['learners'].items():
        r = figures['final_correlation']
        print(
            f'[evaluate] {kind:14s} r(final {args.window:g} s) = '
            f'{"n/a" if r is None else f"{r:.3f}"}  labelled {figures["labelled_total"]}'
        )
    for kind, figures in document.get('held_out', {}).get('learners', {}).items():
        r = figures['correlation']
        print(f'[evaluate] {kind:14s} held-out r = {"n/a" if r is None else f"{r:.3f}"}')
    if 'model' in document:
        r = document['model']['correlation']
        print(f'[evaluate] model {args.model}: r = {"n/a" if r is None else f"{r:.3f}"}')
    print(
        f'[evaluate] learners ran in {document["seconds_for_all_learners"]:.1f} s; '
        f'results in {args.output}'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
