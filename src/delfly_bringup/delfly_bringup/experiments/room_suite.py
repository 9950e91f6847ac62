"""The room suite: the paper's Fig. 4 protocol flown in several simulated rooms, every learner.

A setting chosen in one room is only as good as the rooms it was not chosen on. The rooms
(delfly_sim_bridge.sim.rooms) come in two roles: *choosing* rooms, on which settings may be
tuned, and *reporting* rooms, flown only to report. In each room, with the simulator's
data-collection autopilot (straight at 0.55 m/s, a random new heading at every near
collision, as in paper §V-A):

- flight A: `duration` s (600) without disturbances: every learner learns online; r of the
  last 60 s (raw and low-pass filtered estimates);
- flight B: `held_out_duration` s (300) with the real-flight disturbances (altitude, heading
  noise, vibration, image noise), never learned from: the learners trained on A are scored
  on it (held-out r);
- flight C: `duration` s with disturbances, learned online as A (the paper's real flights),
  and scored on B as well.

The texton dictionary is made in flight from each learning flight's first seconds (no manual
step), as the histogram node does; B is described with the dictionary of the flight that
trained the learner. Histograms are computed once per flight and dictionary and shared by
all learners; rooms run in parallel over the cores.

    delfly rooms                           # reporting rooms, the shipped settings
    delfly rooms --role choosing --jobs 2  # the rooms settings may be chosen on
    delfly rooms --rooms gallery --set online.filter_time_constant_s=0.5
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from delfly_ssl_learner.core.evaluation import pearson
from delfly_ssl_learner.core.histogram import DEFAULT_GRID, HistogramExtractor, InFlightHistograms
from delfly_ssl_learner.core.learners import LEARNER_KINDS
from delfly_ssl_learner.core.offline import OfflineRun, run_sequence
from delfly_ssl_learner.core.online import OnlineConfig
from delfly_ssl_learner.core.textons import InFlightSettings, TextonDictionary

from delfly_bringup.experiments.closed_loop import DISTURBANCES

WINDOW_S = 60.0
CACHE_VERSION = 2  # raise when what a cached flight holds changes
ROLES = ('reporting', 'choosing', 'all')


@dataclass
class SuiteSettings:
    """What every room is flown and scored with."""

    duration: float = 600.0
    held_out_duration: float = 300.0
    seed: int = 1
    learners: tuple[str, ...] = LEARNER_KINDS
    grid: tuple[int, int] = DEFAULT_GRID
    in_flight: dict[str, Any] = field(default_factory=dict)  # InFlightSettings fields
    online: dict[str, Any] = field(default_factory=dict)  # OnlineConfig fields
    learner_parameters: dict[str, dict[str, Any]] = field(default_factory=dict)


@dataclass
class SimulatedFlight:
    """One autopilot flight's series (and, for a held-out flight, its images)."""

    truth: np.ndarray  # (n, 2) stamp, range
    proximity: np.ndarray  # (n, 4) stamp, range, min, max
    odometry: np.ndarray  # (n, 4) stamp, forward speed, yaw, yaw rate
    images: list[np.ndarray] | None = None


@dataclass
class DescribedFlight:
    """A flight's histograms (from the frame the dictionary was fixed on) and its truth."""

    stamps: np.ndarray
    bins: np.ndarray  # (frames, regions, R)
    regions: tuple[str, ...]
    dictionary_id: str

    def frames(self) -> Iterator[tuple[float, dict[str, np.ndarray]]]:
        """(stamp, {region: bins}) as run_sequence takes histogram frames."""
        for stamp, rows in zip(self.stamps, self.bins, strict=True):
            yield float(stamp), dict(zip(self.regions, rows, strict=True))

    def region(self, name: str) -> np.ndarray:
        """(frames, R) histograms of one region."""
        return self.bins[:, self.regions.index(name), :]


def _simulator(room_name: str, disturbed: bool, seed: int) -> Any:
    from delfly_sim_bridge.sim.rooms import room
    from delfly_sim_bridge.sim.simulator import Simulator

    overrides = dict(DISTURBANCES) if disturbed else {}
    return Simulator(room(room_name).config(**overrides), seed)


def fly(
    room_name: str,
    disturbed: bool,
    seed: int,
    duration: float,
    keep_images: bool = False,
    on_image: Any = None,
) -> SimulatedFlight:
    """Fly the data-collection autopilot once; `on_image(stamp, image)` sees every frame."""
    simulator = _simulator(room_name, disturbed, seed)
    config = simulator.config
    truth, proximity, odometry, images = [], [], [], []
    for _ in range(round(duration * config.frame_rate)):
        frame = simulator.step()
        now = frame.stamp
        truth.append((now, frame.ground_truth_range))
        proximity.append(
            (now, frame.proximity_range, config.proximity_min_range, config.proximity_max_range)
        )
        odometry.append((now, frame.forward_speed, frame.yaw, frame.yaw_rate))
        if keep_images:
            images.append(frame.image)
        if on_image is not None:
            on_image(now, frame.image)
    return SimulatedFlight(
        np.array(truth),
        np.array(proximity),
        np.array(odometry).reshape(-1, 4),
        images if keep_images else None,
    )


class InFlightDescriber:
    """Collects a flight's histograms from the core's in-flight stream (what the histogram
    node publishes in in-flight mode: nothing before the dictionary is frozen)."""

    BLOCK_FRAMES = 256  # frames after the freeze matched at once (compute_bins_many)

    def __init__(self, settings: InFlightSettings, grid: tuple[int, int]) -> None:
        self.stream = InFlightHistograms(settings, grid=grid)
        self.stamps: list[float] = []
        self.rows: list[np.ndarray] = []
        self._pending: list[np.ndarray] = []

    def __call__(self, stamp: float, image: np.ndarray) -> None:
        if self.stream.extractor is None:
            self.stream.add(stamp, image, 'rgb8')  # collecting: no histograms until frozen
            return
        self.stamps.append(stamp)
        self._pending.append(image)
        if len(self._pending) >= self.BLOCK_FRAMES:
            self._flush()

    def _flush(self) -> None:
        if self._pending:
            assert self.stream.extractor is not None  # frames wait only once frozen
            self.rows.extend(self.stream.extractor.compute_bins_many(self._pending, 'rgb8'))
            self._pending = []

    @property
    def dictionary(self) -> TextonDictionary:
        """The frozen dictionary (ValueError before it is learned)."""
        if self.stream.dictionary is None:
            raise ValueError('the flight ended before the dictionary was learned')
        return self.stream.dictionary

    def described(self) -> DescribedFlight:
        """The histograms of the frames after the freeze."""
        dictionary = self.dictionary
        assert self.stream.extractor is not None  # frozen with the dictionary
        self._flush()
        return DescribedFlight(
            np.array(self.stamps),
            np.array(self.rows),
            self.stream.extractor.region_names,
            dictionary.dictionary_id,
        )


def describe_images(
    stamps: np.ndarray, images: Sequence[np.ndarray], extractor: HistogramExtractor
) -> DescribedFlight:
    """Histograms of every image of a (held-out) flight with a given extractor."""
    rows = extractor.compute_bins_many(images, 'rgb8')
    return DescribedFlight(
        np.asarray(stamps), rows, extractor.region_names, extractor.dictionary.dictionary_id
    )


def learn_online(
    flight: SimulatedFlight, described: DescribedFlight, settings: SuiteSettings
) -> dict[str, OfflineRun]:
    """Every learner over the flight, online, as the learner node would."""
    config = OnlineConfig(**{'correlation_window_s': WINDOW_S, **settings.online})
    return run_sequence(
        described.frames(),
        proximity=flight.proximity,
        ground_truth=flight.truth,
        odometry=flight.odometry,  # speeds, and heading changes as the learner node sees them
        learners=settings.learners,
        dictionary_id=described.dictionary_id,
        config=config,
        learner_parameters=settings.learner_parameters,
    )


def _finite(value: float) -> float | None:
    return round(float(value), 4) if math.isfinite(value) else None


def online_figures(run: OfflineRun, region: str) -> dict[str, Any]:
    """r of the last window of a flight, raw and filtered, and the whole-flight r."""
    last = run.stamps >= run.stamps[-1] - WINDOW_S
    raw, filtered = run.estimates[region], run.filtered[region]
    return {
        'r_last_window': _finite(pearson(raw[last], run.ground_truth[last])),
        'r_filtered_last_window': _finite(pearson(filtered[last], run.ground_truth[last])),
        'r_whole_flight': _finite(pearson(raw, run.ground_truth)),
        'training_samples': run.online.status().training_samples,
        'labelled_total': run.labelled_total,
        'near_collisions': run.near_collisions,
    }


def held_out_r(run: OfflineRun, held_out: DescribedFlight, truth: np.ndarray, region: str) -> Any:
    """r of a trained learner's estimates on a flight it never learned from."""
    learner = run.online.learners.get(region)
    if learner is None:
        return None
    estimates, _ = learner.estimate_many(held_out.region(region))
    return _finite(pearson(estimates, truth))


def _cache_file(cache: Path | None, *key: Any) -> Path | None:
    if cache is None:
        return None
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()
    return cache / f'{key[0]}-{digest[:16]}.npz'


def described_flights(
    room_name: str,
    disturbed: bool,
    seed: int,
    settings: SuiteSettings,
    held_out: Callable[[], SimulatedFlight],
    cache: Path | None = None,
) -> tuple[SimulatedFlight, DescribedFlight, DescribedFlight, np.ndarray]:
    """A learning flight with its in-flight dictionary's histograms, and the held-out flight
    described with that dictionary, and its true ranges; read from `cache` when the same
    flight was made before (the simulator is deterministic per seed), so comparing learners
    needs no rendering. `held_out` renders the held-out flight (with images) when needed."""
    path = _cache_file(
        cache,
        room_name,
        disturbed,
        seed,
        settings.duration,
        settings.in_flight,
        settings.grid,
        settings.held_out_duration,
        CACHE_VERSION,
    )
    if path is not None and path.exists():
        with np.load(path) as data:
            regions = tuple(str(name) for name in data['regions'])
            dictionary_id = str(data['dictionary_id'])
            flight = SimulatedFlight(data['truth'], data['proximity'], data['odometry'])
            return (
                flight,
                DescribedFlight(data['stamps'], data['bins'], regions, dictionary_id),
                DescribedFlight(
                    data['held_out_stamps'], data['held_out_bins'], regions, dictionary_id
                ),
                data['held_out_truth'],
            )
    describer = InFlightDescriber(InFlightSettings(**settings.in_flight), settings.grid)
    flight = fly(room_name, disturbed, seed, settings.duration, on_image=describer)
    described = describer.described()
    other = held_out()
    held_out_described = describe_images(
        other.truth[:, 0],
        other.images or [],
        HistogramExtractor(describer.dictionary, grid=settings.grid),
    )
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        temporary = path.with_suffix('.tmp.npz')
        np.savez(
            temporary,
            truth=flight.truth,
            proximity=flight.proximity,
            odometry=flight.odometry,
            stamps=described.stamps,
            bins=described.bins,
            regions=np.array(described.regions),
            dictionary_id=np.array(described.dictionary_id),
            held_out_stamps=held_out_described.stamps,
            held_out_bins=held_out_described.bins,
            held_out_truth=other.truth[:, 1],
        )
        os.replace(temporary, path)
    return flight, described, held_out_described, other.truth[:, 1]


def run_room(
    room_name: str, settings: SuiteSettings, cache: Path | None = None, region: str = 'front'
) -> dict[str, Any]:
    """Fly the protocol in one room; the figures of every learner."""
    started = time.monotonic()
    rendered: list[SimulatedFlight] = []

    def held_out() -> SimulatedFlight:
        if not rendered:
            rendered.append(
                fly(room_name, True, settings.seed + 100, settings.held_out_duration, True)
            )
        return rendered[0]

    result: dict[str, Any] = {'room': room_name, 'conditions': {}}
    for condition, disturbed, seed in (
        ('plain', False, settings.seed),
        ('disturbed', True, settings.seed + 200),
    ):
        flight, described, held_out_described, held_out_truth = described_flights(
            room_name, disturbed, seed, settings, held_out, cache
        )
        runs = learn_online(flight, described, settings)
        result['conditions'][condition] = {
            'dictionary_id': described.dictionary_id,
            'learners': {
                kind: {
                    **online_figures(run, region),
                    'r_held_out': held_out_r(run, held_out_described, held_out_truth, region),
                }
                for kind, run in runs.items()
            },
        }
    result['seconds'] = round(time.monotonic() - started, 1)
    return result


def run_suite(
    rooms: Sequence[str],
    settings: SuiteSettings,
    jobs: int = 1,
    progress: Any = None,
    cache: Path | None = None,
) -> list[dict[str, Any]]:
    """Every room (in parallel over `jobs` processes), in the order given."""
    results: dict[str, dict[str, Any]] = {}
    if jobs <= 1 or len(rooms) == 1:
        for name in rooms:
            results[name] = run_room(name, settings, cache)
            if progress is not None:
                progress(results[name])
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {name: pool.submit(run_room, name, settings, cache) for name in rooms}
            for name, future in futures.items():
                results[name] = future.result()
                if progress is not None:
                    progress(results[name])
    return [results[name] for name in rooms]


LABELS = {
    'knn_clustered': 'clustered',
    'knn': 'all points',
    'knn_fifo': 'most recent',
    'widrow_hoff': 'Widrow-Hoff',
}


def _cell(value: Any) -> str:
    return ' n/a' if value is None else f'{value:.2f}'


def table(results: Sequence[dict[str, Any]], roles: dict[str, str]) -> str:
    """The per-room table (Markdown) of every learner: plain and disturbed, online and
    held-out, and the filtered estimate's online r."""
    lines = [
        '| room | role | learner | A online r | A filtered r | A → B held-out r '
        '| C (disturbed) online r | C → B held-out r |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for result in results:
        plain = result['conditions']['plain']['learners']
        disturbed = result['conditions']['disturbed']['learners']
        for kind in plain:
            lines.append(
                f'| {result["room"]} | {roles.get(result["room"], "")} | {LABELS.get(kind, kind)} '
                f'| {_cell(plain[kind]["r_last_window"])} '
                f'| {_cell(plain[kind]["r_filtered_last_window"])} '
                f'| {_cell(plain[kind]["r_held_out"])} '
                f'| {_cell(disturbed[kind]["r_last_window"])} '
                f'| {_cell(disturbed[kind]["r_held_out"])} |'
            )
    return '\n'.join(lines)


def summary(results: Sequence[dict[str, Any]]) -> dict[str, dict[str, float | None]]:
    """Mean of every figure over the rooms, per learner (the headline of a run)."""
    figures: dict[str, dict[str, list[float]]] = {}
    for result in results:
        for condition, content in result['conditions'].items():
            for kind, values in content['learners'].items():
                for name in ('r_last_window', 'r_filtered_last_window', 'r_held_out'):
                    value = values[name]
                    if value is not None:
                        key = f'{condition}_{name}'
                        figures.setdefault(kind, {}).setdefault(key, []).append(value)
    return {
        kind: {key: round(float(np.mean(values)), 4) for key, values in by_key.items()}
        for kind, by_key in figures.items()
    }


def _parse_sets(assignments: Sequence[str]) -> dict[str, dict[str, Any]]:
    import yaml

    groups: dict[str, dict[str, Any]] = {'online': {}, 'in_flight': {}}
    learners: dict[str, dict[str, Any]] = {}
    for assignment in assignments:
        target, sep, text = assignment.partition('=')
        group, dot, name = target.partition('.')
        value = yaml.safe_load(text)
        if sep and dot and group in groups:
            groups[group][name] = value
        elif sep and dot and group in LEARNER_KINDS:
            learners.setdefault(group, {})[name] = value
        else:
            raise SystemExit(
                f'--set {assignment!r}: expected online.NAME=VALUE, in_flight.NAME=VALUE '
                f'or LEARNER.NAME=VALUE (LEARNER one of {LEARNER_KINDS})'
            )
    return {**groups, 'learner_parameters': learners}


def main(argv: list[str] | None = None) -> int:
    """Command line of the room suite."""
    from delfly_sim_bridge.sim.rooms import ROOMS, rooms_for

    parser = argparse.ArgumentParser(
        prog='delfly rooms', description=__doc__.split('\n\n')[0].replace('\n', ' ')
    )
    parser.add_argument('--rooms', nargs='+', choices=sorted(ROOMS), help='rooms to fly')
    parser.add_argument(
        '--role', choices=ROLES, default='reporting', help='which rooms, without --rooms'
    )
    parser.add_argument('--duration', type=float, default=600.0, help='learning flights, s')
    parser.add_argument('--held-out-duration', type=float, default=300.0, help='flight B, s')
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--learners', nargs='+', choices=LEARNER_KINDS, default=LEARNER_KINDS)
    parser.add_argument('--grid', type=int, nargs=2, metavar=('COLUMNS', 'ROWS'))
    parser.add_argument('--jobs', type=int, default=os.cpu_count() or 1, help='rooms at once')
    parser.add_argument('--output', type=Path, help='folder for rooms.json and table.md')
    parser.add_argument(
        '--cache',
        type=Path,
        help="folder keeping each flight's histograms: a second run with other learner "
        'settings renders nothing',
    )
    parser.add_argument(
        '--set',
        action='append',
        default=[],
        help='online.NAME=VALUE, in_flight.NAME=VALUE or LEARNER.NAME=VALUE',
    )
    args = parser.parse_args(argv)
    if args.rooms:
        names = list(args.rooms)
    elif args.role == 'all':
        names = list(ROOMS)
    else:
        names = [entry.name for entry in rooms_for(args.role)]
    groups = _parse_sets(args.set)
    settings = SuiteSettings(
        duration=args.duration,
        held_out_duration=args.held_out_duration,
        seed=args.seed,
        learners=tuple(args.learners),
        grid=tuple(args.grid) if args.grid else DEFAULT_GRID,
        **groups,
    )
    print(
        f'[rooms] {len(names)} rooms {names}: A {settings.duration:g} s plain, C '
        f'{settings.duration:g} s disturbed, B {settings.held_out_duration:g} s disturbed held '
        f'out; {args.jobs} at once',
        flush=True,
    )

    def progress(result: dict[str, Any]) -> None:
        clustered = result['conditions']['plain']['learners'].get('knn_clustered', {})
        print(
            f'[rooms] {result["room"]}: done in {result["seconds"]:.0f} s; clustered A r '
            f'{_cell(clustered.get("r_last_window"))}, held-out '
            f'{_cell(clustered.get("r_held_out"))}',
            flush=True,
        )

    results = run_suite(names, settings, max(1, args.jobs), progress, args.cache)
    roles = {name: ROOMS[name].role for name in names}
    text = table(results, roles)
    print(text)
    means = summary(results)
    print(json.dumps(means, indent=1))
    if args.output:
        args.output.mkdir(parents=True, exist_ok=True)
        document = {
            'settings': {**asdict(settings), 'learners': list(settings.learners)},
            'rooms': results,
            'roles': roles,
            'mean_over_rooms': means,
        }
        (args.output / 'rooms.json').write_text(json.dumps(document, indent=1) + '\n')
        (args.output / 'table.md').write_text(text + '\n')
        print(f'[rooms] results in {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
