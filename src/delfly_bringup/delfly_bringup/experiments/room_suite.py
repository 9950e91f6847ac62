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
  and scored on B as well;
- flight T: `duration` s with the disturbances and the troubles of a real camera and range
  sensor (`--trouble`, the realistic mix `real` by default: delfly_sim_bridge.sim.troubles),
  learned online and scored on B flown with the same troubles;
- cross-lighting: the learners of A (the textures' own light) scored on B flown under
  another light (troubles.OTHER_LIGHT: dimmer, a lamp's colour, the gradient from the other
  side, auto-exposure);
- with `--per-trouble`, one trouble at a time: A flown with it (the same seed, so the same
  path where the trouble does not change it) and scored on B with it.

The texton dictionary is made in flight from each learning flight's first seconds (no manual
step), as the histogram node does; B is described with the dictionary of the flight that
trained the learner. Histograms are computed once per flight and dictionary and shared by
all learners; rooms run in parallel over the cores.

    delfly rooms                           # reporting rooms, the shipped settings
    delfly rooms --role choosing --jobs 2  # the rooms settings may be chosen on
    delfly rooms --rooms gallery --set online.filter_time_constant_s=0.5
    delfly rooms --per-trouble --cache /tmp/rc   # and one trouble at a time
    delfly rooms --room my_lab.yaml        # the room a room file describes (furniture too)
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from delfly_sim_bridge.sim.config import SimConfigError
from delfly_sim_bridge.sim.troubles import (
    MIXES,
    OTHER_LIGHT,
    TROUBLES,
    trouble_names,
    trouble_values,
)
from delfly_ssl_learner.core.evaluation import pearson
from delfly_ssl_learner.core.histogram import DEFAULT_GRID, HistogramExtractor
from delfly_ssl_learner.core.in_flight import BlockDescriber, InFlightDictionary
from delfly_ssl_learner.core.learners import LEARNER_KINDS
from delfly_ssl_learner.core.offline import OfflineRun, run_sequence
from delfly_ssl_learner.core.online import OnlineConfig
from delfly_ssl_learner.core.textons import InFlightSettings, TextonDictionary

from delfly_bringup.assignments import (
    AssignmentError,
    Table,
    dataclass_table,
    parse_and_check,
    signature_table,
)
from delfly_bringup.experiments.closed_loop import DISTURBANCES, add_trouble_argument
from delfly_bringup.experiments.closed_loop_suite import PROTOCOLS, SWITCH
from delfly_bringup.experiments.fleet import FleetError, ProgressBar, run_tasks, where
from delfly_bringup.experiments.report import mean_absolute_error

WINDOW_S = 60.0
CACHE_VERSION = 4  # raise when what a cached flight holds changes
ROLES = ('reporting', 'choosing', 'all')
HELD_OUT_SEED = 100  # seed offsets of the flights: B, C, T (A and the per-trouble flights: 0)
DISTURBED_SEED = 200
TROUBLED_SEED = 300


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
    troubles: tuple[str, ...] = MIXES['real']  # of flight T (and its B); (): no flight T
    per_trouble: tuple[str, ...] = ()  # single troubles flown one at a time


@dataclass(frozen=True)
class HeldOut:
    """A flight never learned from, scored with a condition's learners: `r_held_out` (or
    `r_held_out_<name>`) of each learner."""

    name: str
    sim: dict[str, Any]  # simulator values
    seed_offset: int = HELD_OUT_SEED

    @property
    def key(self) -> str:
        """The figure's name in a learner's results."""
        return f'r_held_out_{self.name}' if self.name else 'r_held_out'


@dataclass(frozen=True)
class Condition:
    """One learning flight (simulator values, a seed offset) and its held-out flights."""

    name: str
    sim: dict[str, Any]
    seed_offset: int
    held_outs: tuple[HeldOut, ...]
    troubles: tuple[str, ...] = ()


def conditions(settings: SuiteSettings) -> list[Condition]:
    """What every room is flown under: A, C, T (when troubles are set) and one flight per
    single trouble of `per_trouble`."""
    held_out = HeldOut('', dict(DISTURBANCES))
    result = [
        Condition(
            'plain', {}, 0, (held_out, HeldOut('other_light', {**DISTURBANCES, **OTHER_LIGHT}))
        ),
        Condition('disturbed', dict(DISTURBANCES), DISTURBED_SEED, (held_out,)),
    ]
    if settings.troubles:
        mix = {**DISTURBANCES, **trouble_values(settings.troubles)}
        result.append(
            Condition('troubled', mix, TROUBLED_SEED, (HeldOut('', mix),), settings.troubles)
        )
    for name in settings.per_trouble:
        values = trouble_values(name)
        result.append(
            Condition(
                f'trouble:{name}',
                values,
                0,
                (HeldOut('', {**DISTURBANCES, **values}),),
                (name,),
            )
        )
    return result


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


def _simulator(room_name: str, sim: bool | dict[str, Any], seed: int) -> Any:
    from delfly_sim_bridge.sim.room_file import resolve_room
    from delfly_sim_bridge.sim.simulator import Simulator

    overrides = sim if isinstance(sim, dict) else dict(DISTURBANCES) if sim else {}
    return Simulator(resolve_room(room_name).config(**overrides), seed)


def room_stem(spec: str) -> str:
    """What a room's cached flights are named after: a named room's name; a room file's name
    and a digest of its text, so that a changed file is flown anew."""
    from delfly_sim_bridge.sim.room_file import is_room_file

    if not is_room_file(spec):
        return spec
    path = Path(spec)
    return f'{path.stem}-{hashlib.sha256(path.read_bytes()).hexdigest()[:8]}'


def room_label(spec: str) -> str:
    """How tables name a room: a named room's name, a room file's `name`."""
    from delfly_sim_bridge.sim.room_file import resolve_room

    return resolve_room(spec).name


def fly(
    room_name: str,
    sim: bool | dict[str, Any],
    seed: int,
    duration: float,
    keep_images: bool = False,
    on_image: Any = None,
    frames: Path | None = None,
) -> SimulatedFlight:
    """Fly the data-collection autopilot once; `on_image(stamp, image)` sees every frame.

    sim: simulator values on top of the room's (True: the disturbances, False: none).
    frames: a folder of rendered flights (FrameStore): a flight flown before is replayed
    from there (the simulator is deterministic per seed), a new one is kept there."""
    store = FrameStore(frames) if frames is not None else None
    key = (room_name, _sorted(sim) if isinstance(sim, dict) else sim, seed, duration)
    if store is not None and store.has(key):
        return store.replay(key, keep_images, on_image)
    simulator = _simulator(room_name, sim, seed)
    config = simulator.config
    truth, proximity, odometry, images = [], [], [], []
    writer = store.writer(key) if store is not None else None
    for _ in range(round(duration * config.frame_rate)):
        frame = simulator.step()
        now = frame.stamp
        truth.append((now, frame.ground_truth_range))
        proximity.append(
            (now, frame.proximity_range, config.proximity_min_range, config.proximity_max_range)
        )
        # What the vehicle measures (the odometry's noise), as the sim node's odom.
        odometry.append((now, frame.odometry_speed, frame.yaw, frame.yaw_rate))
        if writer is not None:
            writer.add(frame.image)
        if keep_images:
            images.append(frame.image)
        if on_image is not None:
            on_image(now, frame.image)
    flight = SimulatedFlight(
        np.array(truth),
        np.array(proximity),
        np.array(odometry).reshape(-1, 4),
        images if keep_images else None,
    )
    if writer is not None:
        writer.close(flight)
    return flight


class FrameStore:
    """Rendered flights on disk (frames zstd-compressed, about 1 GB a room for the whole
    suite), so that other histogram or texton settings replay them instead of rendering:
    rendering is most of a flight's cost."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder

    def _paths(self, key: Any) -> tuple[Path, Path]:
        digest = hashlib.sha256(json.dumps(key, default=str).encode()).hexdigest()[:16]
        stem = self.folder / f'{room_stem(key[0])}-{digest}'
        return stem.with_suffix('.frames.zst'), stem.with_suffix('.series.npz')

    def has(self, key: Any) -> bool:
        """Whether this flight is stored whole (the series are written last)."""
        return self._paths(key)[1].exists()

    def writer(self, key: Any) -> _FrameWriter:
        """Keeps a flight's frames as they are rendered; `close(flight)` commits it."""
        self.folder.mkdir(parents=True, exist_ok=True)
        return _FrameWriter(*self._paths(key))

    def replay(self, key: Any, keep_images: bool, on_image: Any) -> SimulatedFlight:
        """A stored flight: its series, and its frames to `on_image` (and kept, if asked)."""
        import zstandard

        frames_path, series_path = self._paths(key)
        with np.load(series_path) as data:
            flight = SimulatedFlight(data['truth'], data['proximity'], data['odometry'])
            shape = tuple(int(v) for v in data['shape'])
        size = int(np.prod(shape))
        images = []
        with open(frames_path, 'rb') as raw, zstandard.ZstdDecompressor().stream_reader(raw) as z:
            for stamp in flight.truth[:, 0]:
                buffer = z.read(size)
                if len(buffer) != size:
                    raise ValueError(f'{frames_path} ends before its series')
                image = np.frombuffer(buffer, np.uint8).reshape(shape)
                if keep_images:
                    images.append(image)
                if on_image is not None:
                    on_image(float(stamp), image)
        flight.images = images if keep_images else None
        return flight


class _FrameWriter:
    def __init__(self, frames_path: Path, series_path: Path) -> None:
        import zstandard

        self.frames_path, self.series_path = frames_path, series_path
        # Two processes may render the same flight (a held-out flight two conditions share,
        # flown in parallel): each writes its own temporary file, the same content wins.
        self._temporary = frames_path.with_name(f'{frames_path.name}.{os.getpid()}.tmp')
        self._file = open(self._temporary, 'wb')  # noqa: SIM115 (closed in close)
        self._stream: Any = zstandard.ZstdCompressor(level=1).stream_writer(self._file)
        self.shape: tuple[int, ...] = ()

    def add(self, image: np.ndarray) -> None:
        self.shape = image.shape
        self._stream.write(np.ascontiguousarray(image).tobytes())

    def close(self, flight: SimulatedFlight) -> None:
        self._stream.close()  # closes the file too
        os.replace(self._temporary, self.frames_path)
        temporary = self.series_path.with_name(f'{self.series_path.stem}.{os.getpid()}.tmp.npz')
        np.savez(
            temporary,
            truth=flight.truth,
            proximity=flight.proximity,
            odometry=flight.odometry,
            shape=np.array(self.shape),
        )
        os.replace(temporary, self.series_path)


class InFlightDescriber:
    """Collects a flight's histograms from the core's in-flight dictionary (what the histogram
    node publishes in in-flight mode: nothing before the dictionary is frozen), matched
    `block_frames` at a time."""

    def __init__(
        self, settings: InFlightSettings, grid: tuple[int, int], block_frames: int = 256
    ) -> None:
        self.stream = InFlightDictionary(settings, grid=grid)
        self.blocks = BlockDescriber(self.stream, block_frames)
        self.stamps: list[float] = []
        self.rows: list[np.ndarray] = []

    def __call__(self, stamp: float, image: np.ndarray) -> None:
        self._keep(self.blocks.add(stamp, image, 'rgb8'))

    def _keep(self, described: Iterator[tuple[float, np.ndarray]]) -> None:
        for stamp, rows in described:
            self.stamps.append(stamp)
            self.rows.append(rows)

    @property
    def dictionary(self) -> TextonDictionary:
        """The frozen dictionary (ValueError before it is learned)."""
        dictionary = self.stream.dictionary
        if dictionary is None:
            raise ValueError('the flight ended before the dictionary was learned')
        return dictionary

    def described(self) -> DescribedFlight:
        """The histograms of the frames after the freeze."""
        dictionary = self.dictionary
        assert self.stream.extractor is not None  # frozen with the dictionary
        self._keep(self.blocks.flush())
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
        'mae_last_window_m': _metres(mean_absolute_error(raw[last], run.ground_truth[last])),
        'training_samples': run.online.status().training_samples,
        'labelled_total': run.labelled_total,
        'near_collisions': run.near_collisions,
        'rejected_near_collisions': run.online.counters.rejected_near_collisions,
    }


def _metres(value: float | None) -> float | None:
    return None if value is None else round(value, 3)


def held_out_figures(
    run: OfflineRun, held_out: DescribedFlight, truth: np.ndarray, region: str, name: str = ''
) -> dict[str, Any]:
    """r and the mean absolute error (m) of a trained learner's estimates on a flight it
    never learned from (`r_held_out_<name>`, `mae_held_out_<name>_m` for a named one)."""
    suffix = f'_{name}' if name else ''
    keys = (f'r_held_out{suffix}', f'mae_held_out{suffix}_m')
    learner = run.online.learners.get(region)
    if learner is None:
        return dict.fromkeys(keys)
    estimates, _ = learner.estimate_many(held_out.region(region))
    return {
        keys[0]: _finite(pearson(estimates, truth)),
        keys[1]: _metres(mean_absolute_error(estimates, truth)),
    }


def _cache_file(cache: Path | None, *key: Any) -> Path | None:
    if cache is None:
        return None
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()
    return cache / f'{room_stem(key[0])}-{digest[:16]}.npz'


def _sorted(values: dict[str, Any]) -> list[tuple[str, Any]]:
    return sorted(values.items())


def described_flights(
    room_name: str,
    condition: Condition,
    seed: int,
    settings: SuiteSettings,
    held_out: Callable[[HeldOut], SimulatedFlight],
    cache: Path | None = None,
    frames: Path | None = None,
) -> tuple[SimulatedFlight, DescribedFlight, dict[str, tuple[DescribedFlight, np.ndarray]]]:
    """A condition's learning flight with its in-flight dictionary's histograms, and each
    held-out flight described with that dictionary, with its true ranges; read from `cache`
    when the same flights were made before (the simulator is deterministic per seed), so
    comparing learners needs no rendering. `held_out(spec)` renders a held-out flight (with
    images) when needed. The cache key holds every simulator value, so the troubles too."""
    path = _cache_file(
        cache,
        room_name,
        _sorted(condition.sim),
        seed,
        settings.duration,
        asdict(InFlightSettings(**settings.in_flight)),  # the defaults too: they may change
        settings.grid,
        settings.held_out_duration,
        [(spec.name, _sorted(spec.sim), spec.seed_offset) for spec in condition.held_outs],
        CACHE_VERSION,
    )
    names = [spec.name for spec in condition.held_outs]
    if path is not None and path.exists():
        with np.load(path) as data:
            regions = tuple(str(name) for name in data['regions'])
            dictionary_id = str(data['dictionary_id'])
            flight = SimulatedFlight(data['truth'], data['proximity'], data['odometry'])
            held_outs = {
                name: (
                    DescribedFlight(
                        data[f'held_out_{name}_stamps'],
                        data[f'held_out_{name}_bins'],
                        regions,
                        dictionary_id,
                    ),
                    data[f'held_out_{name}_truth'],
                )
                for name in names
            }
            return (
                flight,
                DescribedFlight(data['stamps'], data['bins'], regions, dictionary_id),
                held_outs,
            )
    describer = InFlightDescriber(InFlightSettings(**settings.in_flight), settings.grid)
    flight = fly(
        room_name, condition.sim, seed, settings.duration, on_image=describer, frames=frames
    )
    described = describer.described()
    held_outs = {}
    for spec in condition.held_outs:
        other = held_out(spec)
        # An extractor per flight: a white balance is set from each flight's own first
        # seconds, as a camera's in a new flight, not held over from another flight.
        extractor = HistogramExtractor(describer.dictionary, grid=settings.grid)
        held_outs[spec.name] = (
            describe_images(other.truth[:, 0], other.images or [], extractor),
            other.truth[:, 1],
        )
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        temporary = path.with_suffix(f'.{os.getpid()}.tmp.npz')
        arrays: dict[str, Any] = {}
        for name, (flight_b, truth_b) in held_outs.items():
            arrays[f'held_out_{name}_stamps'] = flight_b.stamps
            arrays[f'held_out_{name}_bins'] = flight_b.bins
            arrays[f'held_out_{name}_truth'] = truth_b
        np.savez(
            temporary,
            truth=flight.truth,
            proximity=flight.proximity,
            odometry=flight.odometry,
            stamps=described.stamps,
            bins=described.bins,
            regions=np.array(described.regions),
            dictionary_id=np.array(described.dictionary_id),
            **arrays,
        )
        os.replace(temporary, path)
    return flight, described, held_outs


def run_room(
    room_name: str,
    settings: SuiteSettings,
    cache: Path | None = None,
    region: str = 'front',
    frames: Path | None = None,
    only: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Fly the protocol in one room; the figures of every learner under every condition (or
    under the conditions named in `only`)."""
    started = time.monotonic()
    plan = [c for c in conditions(settings) if only is None or c.name in only]
    # A held-out flight several conditions score on (B) is rendered once and kept while the
    # room runs; the others are rendered when needed and let go.
    uses: dict[str, int] = {}
    for condition in plan:
        for spec in condition.held_outs:
            key = json.dumps([_sorted(spec.sim), spec.seed_offset], default=str)
            uses[key] = uses.get(key, 0) + 1
    rendered: dict[str, SimulatedFlight] = {}

    def held_out(spec: HeldOut) -> SimulatedFlight:
        key = json.dumps([_sorted(spec.sim), spec.seed_offset], default=str)
        if key in rendered:
            return rendered[key]
        flight = fly(
            room_name,
            spec.sim,
            settings.seed + spec.seed_offset,
            settings.held_out_duration,
            True,
            frames=frames,
        )
        if uses[key] > 1:
            rendered[key] = flight
        return flight

    result: dict[str, Any] = {'room': room_label(room_name), 'conditions': {}}
    if room_label(room_name) != room_name:
        result['room_file'] = room_name
    for condition in plan:
        flight, described, held_outs = described_flights(
            room_name,
            condition,
            settings.seed + condition.seed_offset,
            settings,
            held_out,
            cache,
            frames,
        )
        runs = learn_online(flight, described, settings)
        figures = {}
        for kind, run in runs.items():
            figures[kind] = online_figures(run, region)
            for spec in condition.held_outs:
                other, truth = held_outs[spec.name]
                figures[kind].update(held_out_figures(run, other, truth, region, spec.name))
        result['conditions'][condition.name] = {
            'dictionary_id': described.dictionary_id,
            'troubles': list(condition.troubles),
            'learners': figures,
        }
    result['seconds'] = round(time.monotonic() - started, 1)
    return result


@dataclass(frozen=True)
class SuiteRun:
    """One task of a suite: a room flown with one seed and one setting."""

    room: str
    seed: int
    setting: str = ''  # the --vary assignments of this run, '' when nothing varies

    def label(self, seeds: int) -> str:
        """`gallery`, `gallery seed 3`, `gallery seed 3 knn_clustered.merge=plain`."""
        text = self.room if seeds <= 1 else f'{self.room} seed {self.seed}'
        return f'{text} {self.setting}' if self.setting else text


def suite_task(
    run: SuiteRun, settings: SuiteSettings, cache: Path | None = None, frames: Path | None = None
) -> dict[str, Any]:
    """One run of the suite (what a worker does): run_room with the run's seed, its result
    labelled with the seed and the setting."""
    result = run_room(run.room, replace(settings, seed=run.seed), cache, frames=frames)
    return {**result, 'seed': run.seed, 'setting': run.setting}


def run_suite(
    rooms: Sequence[str],
    settings: SuiteSettings,
    jobs: int = 1,
    progress: Any = None,
    cache: Path | None = None,
    frames: Path | None = None,
    *,
    seeds: Sequence[int] | None = None,
    variants: Mapping[str, SuiteSettings] | None = None,
    scheduler: str | None = None,
    bar: ProgressBar | None = None,
    failures: list[FleetError] | None = None,
) -> list[dict[str, Any]]:
    """Every room × seed × setting (`variants`: label -> settings; none: `settings` alone;
    `frames` keeps every rendered flight),
    on a local Dask cluster of `jobs` workers, on `scheduler`'s cluster, or here (jobs 1);
    the results in the order rooms, then seeds, then settings, wherever they ran. With
    `failures`, a run that fails is appended there and left out; the others run on."""
    chosen = {'': settings} if not variants else dict(variants)
    runs = [
        SuiteRun(room, seed, setting)
        for room in rooms
        for seed in (seeds or [settings.seed])
        for setting in chosen
    ]
    count = len(seeds or [settings.seed])
    arguments = [(run, chosen[run.setting], cache, frames) for run in runs]

    def finished(_: int, result: dict[str, Any]) -> None:
        if progress is not None:
            progress(result)

    results = run_tasks(
        suite_task,
        arguments,
        [run.label(count) for run in runs],
        workers=jobs,
        scheduler=scheduler,
        progress=bar,
        on_result=finished,
        failures=failures,
    )
    return [result for result in results if result is not None]


LABELS = {
    'knn_clustered': 'clustered',
    'knn': 'all points',
    'knn_fifo': 'most recent',
    'widrow_hoff': 'Widrow-Hoff',
}


def _cell(value: Any) -> str:
    return ' n/a' if value is None else f'{value:.2f}'


def _figure(result: dict[str, Any], condition: str, kind: str, name: str) -> Any:
    return result['conditions'].get(condition, {}).get('learners', {}).get(kind, {}).get(name)


def table(results: Sequence[dict[str, Any]], roles: dict[str, str]) -> str:
    """The per-room table (Markdown) of every learner: plain, disturbed and troubled, online
    and held-out, the filtered estimate's online r, and the cross-lighting held-out r; a
    seed and a setting column when the runs have more than one of them."""
    seeds = len({result.get('seed') for result in results}) > 1
    settings = len({result.get('setting', '') for result in results}) > 1
    extra = (' seed |' if seeds else '') + (' setting |' if settings else '')
    lines = [
        f'| room | role |{extra} learner | A online r | A error m | A filtered r '
        '| A → B held-out r | A → B error m | A → B other light | C (disturbed) online r '
        '| C → B held-out r | T (troubled) online r | T → B troubled held-out r |',
        '|---|---|' + '---|' * (seeds + settings) + '---|---|---|---|---|---|---|---|---|---|---|',
    ]
    columns = (
        ('plain', 'r_last_window'),
        ('plain', 'mae_last_window_m'),
        ('plain', 'r_filtered_last_window'),
        ('plain', 'r_held_out'),
        ('plain', 'mae_held_out_m'),
        ('plain', 'r_held_out_other_light'),
        ('disturbed', 'r_last_window'),
        ('disturbed', 'r_held_out'),
        ('troubled', 'r_last_window'),
        ('troubled', 'r_held_out'),
    )
    for result in results:
        labels = (f' {result.get("seed")} |' if seeds else '') + (
            f' {result.get("setting", "")} |' if settings else ''
        )
        for kind in result['conditions']['plain']['learners']:
            cells = ' | '.join(_cell(_figure(result, c, kind, n)) for c, n in columns)
            lines.append(
                f'| {result["room"]} | {roles.get(result["room"], "")} |{labels} '
                f'{LABELS.get(kind, kind)} | {cells} |'
            )
    return '\n'.join(lines)


def trouble_table(results: Sequence[dict[str, Any]]) -> str:
    """One trouble at a time (Markdown): online r / held-out r of every learner, clean first;
    empty when no single trouble was flown."""
    names = (
        [
            condition.split(':', 1)[1]
            for condition in results[0]['conditions']
            if condition.startswith('trouble:')
        ]
        if results
        else []
    )
    if not names:
        return ''
    lines = [
        '| room | learner | clean: A online / A → B | '
        + ' | '.join(f'{name}: online / held-out' for name in names)
        + ' |',
        '|---|---|---|' + '---|' * len(names),
    ]
    for result in results:
        for kind in result['conditions']['plain']['learners']:
            cells = [
                f'{_cell(_figure(result, "plain", kind, "r_last_window"))} / '
                f'{_cell(_figure(result, "plain", kind, "r_held_out"))}'
            ]
            for name in names:
                condition = f'trouble:{name}'
                cells.append(
                    f'{_cell(_figure(result, condition, kind, "r_last_window"))} / '
                    f'{_cell(_figure(result, condition, kind, "r_held_out"))}'
                )
            lines.append(f'| {result["room"]} | {LABELS.get(kind, kind)} | {" | ".join(cells)} |')
    return '\n'.join(lines)


def summary(results: Sequence[dict[str, Any]]) -> dict[str, dict[str, float | None]]:
    """Mean of every figure over the rooms (and seeds), per learner (the headline of a run)."""
    figures: dict[str, dict[str, list[float]]] = {}
    for result in results:
        for condition, content in result['conditions'].items():
            for kind, values in content['learners'].items():
                for name, value in values.items():
                    if not name.startswith(('r_', 'mae_')) or name == 'r_whole_flight':
                        continue
                    if value is not None:
                        key = f'{condition}_{name}'
                        figures.setdefault(kind, {}).setdefault(key, []).append(value)
    return {
        kind: {key: round(float(np.mean(values)), 4) for key, values in by_key.items()}
        for kind, by_key in figures.items()
    }


def summary_by_setting(results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """summary() of each setting's runs (label -> means), in the order they first appear."""
    labels = list(dict.fromkeys(result.get('setting', '') for result in results))
    return {
        label: summary([r for r in results if r.get('setting', '') == label]) for label in labels
    }


def set_tables() -> dict[str, Table | None]:
    """The names each `--set` group takes: OnlineConfig's and InFlightSettings' fields, and
    each learner kind's constructor parameters."""
    from delfly_ssl_learner.core.learners import make_learner

    tables: dict[str, Table | None] = {
        'online': dataclass_table(OnlineConfig),
        'in_flight': dataclass_table(InFlightSettings),
    }
    for kind in LEARNER_KINDS:
        tables[kind] = signature_table(type(make_learner(kind, 1)), skip=('num_bins',))
    return tables


def _parse_sets(assignments: Sequence[str]) -> dict[str, dict[str, Any]]:
    """online.NAME=VALUE, in_flight.NAME=VALUE or LEARNER.NAME=VALUE, through the one parser
    (assignments.py): a name the group does not take is refused with a did-you-mean."""
    groups = parse_and_check(assignments, set_tables(), 'group')
    learners = {kind: groups.pop(kind) for kind in LEARNER_KINDS if groups.get(kind)}
    for kind in LEARNER_KINDS:
        groups.pop(kind, None)
    return {**groups, 'learner_parameters': learners}


def _variants(
    parser: argparse.ArgumentParser, sets: list[str], vary: list[str]
) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The --set groups, and per setting label (the product of every --vary NAME=A,B,...;
    none: one unlabelled) its groups with that setting's values over the --set ones."""
    axes: list[list[str]] = []
    for item in vary:
        name, sep, values = item.partition('=')
        choices = [value for value in values.split(',') if value]
        if not sep or not name or not choices:
            parser.error(f'--vary {item!r}: GROUP.NAME=VALUE,VALUE,...')
        axes.append([f'{name}={value}' for value in choices])
    try:
        base: dict[str, Any] = _parse_sets(sets)
        labelled: dict[str, dict[str, Any]] = {
            ' '.join(chosen): _parse_sets([*sets, *chosen]) for chosen in itertools.product(*axes)
        }
    except AssignmentError as exc:
        parser.error(str(exc))
    if len(labelled) != math.prod(len(axis) for axis in axes):
        parser.error('--vary: the same setting twice')
    return base, ({} if not axes else labelled)


def _room_file(parser: argparse.ArgumentParser, spec: str) -> tuple[Path, Any]:
    """A --room FILE as an absolute path (the workers may run elsewhere) and its Room; a
    parser error saying what is wrong with the file."""
    from delfly_sim_bridge.sim.room_file import load_room_file

    path = Path(spec).expanduser().resolve()
    try:
        return path, load_room_file(path)
    except SimConfigError as exc:
        parser.error(f'--room: {exc}')


def _closed_loop(
    parser: argparse.ArgumentParser, args: argparse.Namespace, names: list[str]
) -> int:
    """`delfly rooms --closed-loop`: the closed-loop suite (closed_loop_suite.py)."""
    from delfly_bringup.experiments.closed_loop_suite import ClosedLoopError, run_closed_loop_suite
    from delfly_bringup.experiments.inprocess_flight import parse_sets

    if args.vary or args.per_trouble is not None or args.cache or args.frames:
        parser.error('--closed-loop takes no --vary, --per-trouble, --cache or --frames')
    try:
        troubles = trouble_names(args.trouble)
        sets = parse_sets(args.set)
    except (SimConfigError, AssignmentError) as exc:
        parser.error(str(exc))
    seeds = list(dict.fromkeys(args.seeds)) if args.seeds else [args.seed]
    try:
        run_closed_loop_suite(
            names,
            seeds,
            troubles,
            duration=args.duration,
            paper_defaults=args.paper_defaults,
            sets=sets,
            protocols=list(dict.fromkeys(args.protocols)),
            jobs=args.jobs,
            scheduler=args.scheduler,
            output=args.output,
        )
    except (FleetError, ClosedLoopError) as exc:
        print(f'[closed-loop] error: {exc}', file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """Command line of the room suite."""
    from delfly_sim_bridge.sim.rooms import ROOMS, rooms_for

    parser = argparse.ArgumentParser(
        prog='delfly rooms', description=__doc__.split('\n\n')[0].replace('\n', ' ')
    )
    parser.add_argument('--rooms', nargs='+', choices=sorted(ROOMS), help='rooms to fly')
    parser.add_argument(
        '--room',
        action='append',
        default=[],
        metavar='FILE',
        dest='room_files',
        help='also fly the room a room file describes (sim/room_file.py; repeatable); alone: '
        'only the room files',
    )
    parser.add_argument(
        '--role',
        choices=ROLES,
        default='reporting',
        help='which rooms, without --rooms or --room',
    )
    parser.add_argument('--duration', type=float, default=600.0, help='learning flights, s')
    parser.add_argument('--held-out-duration', type=float, default=300.0, help='flight B, s')
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument(
        '--seeds', type=int, nargs='+', help='fly every room with each of these seeds (--seed)'
    )
    parser.add_argument('--learners', nargs='+', choices=LEARNER_KINDS, default=LEARNER_KINDS)
    parser.add_argument('--grid', type=int, nargs=2, metavar=('COLUMNS', 'ROWS'))
    parser.add_argument(
        '--jobs',
        type=int,
        default=os.cpu_count() or 1,
        help='worker processes of the local Dask cluster (the CPU count; 1: in this process)',
    )
    parser.add_argument(
        '--scheduler',
        metavar='tcp://HOST:8786',
        help="a running Dask cluster's scheduler to run the rooms on instead (README)",
    )
    parser.add_argument('--output', type=Path, help='folder for rooms.json and table.md')
    parser.add_argument(
        '--cache',
        type=Path,
        help="folder keeping each flight's histograms: a second run with other learner "
        'settings renders nothing (on a cluster: a folder every worker sees)',
    )
    parser.add_argument(
        '--set',
        action='append',
        default=[],
        help='online.NAME=VALUE, in_flight.NAME=VALUE or LEARNER.NAME=VALUE',
    )
    parser.add_argument(
        '--frames',
        type=Path,
        help='folder keeping every rendered flight (zstd, about 1 GB a room with '
        '--per-trouble): other histogram or texton settings render nothing',
    )
    add_trouble_argument(parser, 'real')  # the troubles of flight T
    parser.add_argument(
        '--paper-defaults',
        action='store_true',
        help="the paper's settings: R = 24 raw textons, 10 x 7 patches, every trigger learned "
        'from (--grid and --set still win)',
    )
    parser.add_argument(
        '--per-trouble',
        nargs='*',
        choices=list(TROUBLES),
        metavar='TROUBLE',
        help=f'also fly one trouble at a time (no names: all of {", ".join(TROUBLES)})',
    )
    parser.add_argument(
        '--vary',
        action='append',
        default=[],
        metavar='GROUP.NAME=A,B,...',
        help='fly every room with each of these values (several --vary: every combination)',
    )
    parser.add_argument(
        '--closed-loop',
        action='store_true',
        help='fly the main job instead (in-process closed loop, vision from half the '
        'duration) in each room x seed, clean and with --trouble: near collisions, contacts, '
        'r and coverage before and after the switch (closed_loop_suite.py); --set takes '
        'GROUP.NAME=VALUE of fly-in-process (online, avoidance, histogram, proximity, sim)',
    )
    parser.add_argument(
        '--protocols',
        nargs='+',
        default=[SWITCH],
        choices=PROTOCOLS,
        help='with --closed-loop: switch (vision from half the flight), from-start (vision '
        'from the first frame, Fig. 6 left), second-flight (a training flight, then a second '
        'from its model with vision from the start; the second measured); default: switch',
    )
    args = parser.parse_args(argv)
    if args.protocols != [SWITCH] and not args.closed_loop:
        parser.error('--protocols goes with --closed-loop')
    files = [_room_file(parser, spec) for spec in args.room_files]
    if args.rooms or files:
        names = list(args.rooms or []) + [str(path) for path, _ in files]
    elif args.role == 'all':
        names = list(ROOMS)
    else:
        names = [entry.name for entry in rooms_for(args.role)]
    roles = {entry.name: entry.role for entry in ROOMS.values()}
    roles.update({described.name: described.role for _, described in files})
    if args.closed_loop:
        return _closed_loop(parser, args, names)
    groups, varied = _variants(parser, args.set, args.vary)
    try:
        troubles = trouble_names(args.trouble)
    except SimConfigError as exc:
        parser.error(f'--trouble: {exc}')
    per_trouble = tuple(TROUBLES) if args.per_trouble == [] else tuple(args.per_trouble or ())
    grid = tuple(args.grid) if args.grid else DEFAULT_GRID
    if args.paper_defaults:
        from delfly_bringup.experiments.operating_point import PAPER_HISTOGRAM, paper_online

        if not args.grid:
            grid = (PAPER_HISTOGRAM['grid_columns'], PAPER_HISTOGRAM['grid_rows'])
        paper_in_flight = {
            'num_textons': PAPER_HISTOGRAM['in_flight_textons'],
            'normalisation': PAPER_HISTOGRAM['normalisation'],
        }
        for group in (groups, *varied.values()):
            group['in_flight'] = {**paper_in_flight, **group['in_flight']}
            group['online'] = {**paper_online(), **group['online']}
    common: dict[str, Any] = {
        'duration': args.duration,
        'held_out_duration': args.held_out_duration,
        'seed': args.seed,
        'learners': tuple(args.learners),
        'grid': grid,
        'troubles': troubles,
        'per_trouble': per_trouble,
    }
    settings = SuiteSettings(**common, **groups)
    variants = {label: SuiteSettings(**common, **g) for label, g in varied.items()}
    seeds = list(dict.fromkeys(args.seeds)) if args.seeds else [args.seed]
    count = len(names) * len(seeds) * max(1, len(variants))
    print(
        f'[rooms] {len(names)} rooms {names} x {len(seeds)} seeds x {max(1, len(variants))} '
        f'settings = {count} runs: A {settings.duration:g} s plain, C {settings.duration:g} s '
        f'disturbed, B {settings.held_out_duration:g} s disturbed held out (and under another '
        'light)'
        + (f', T {settings.duration:g} s with {",".join(troubles)}' if troubles else '')
        + (f', one at a time: {",".join(per_trouble)}' if per_trouble else '')
        + f'; {where(args.jobs, args.scheduler)}',
        flush=True,
    )

    def finished(result: dict[str, Any]) -> str:
        line = f'done in {result["seconds"]:.0f} s; clustered'
        for condition, label in (('plain', 'A'), ('troubled', 'T')):
            if condition in result['conditions']:
                online = _figure(result, condition, 'knn_clustered', 'r_last_window')
                error = _figure(result, condition, 'knn_clustered', 'mae_last_window_m')
                other = _figure(result, condition, 'knn_clustered', 'r_held_out')
                line += f' {label} r {_cell(online)} (error {_cell(error)} m)'
                line += f', held-out {_cell(other)}'
        return line

    bar = _DoneBar(count, finished)
    failures: list[FleetError] = []
    try:
        results = run_suite(
            names,
            settings,
            max(1, args.jobs),
            bar.keep,
            args.cache,
            args.frames,
            seeds=seeds,
            variants=variants,
            scheduler=args.scheduler,
            bar=bar,
            failures=failures,
        )
    except FleetError as exc:  # the cluster, not a run
        print(f'[rooms] error: {exc}', file=sys.stderr)
        return 1
    for failure in failures:  # the rooms that finished are still tabled below
        print(f'[rooms] error: {failure}', file=sys.stderr)
    if not results:
        return 1
    roles = {room_label(name): roles[room_label(name)] for name in names}
    text = table(results, roles)
    per_trouble_text = trouble_table(results)
    if per_trouble_text:
        text += '\n\n' + per_trouble_text
    print(text)
    means = summary(results)
    print(json.dumps(means if not variants else summary_by_setting(results), indent=1))
    if args.output:
        args.output.mkdir(parents=True, exist_ok=True)
        document = {
            'settings': {
                **asdict(settings),
                'learners': list(settings.learners),
                'trouble_values': trouble_values(settings.troubles),
            },
            'seeds': seeds,
            'rooms': results,
            'roles': roles,
            'mean_over_rooms': means,
            'failed': [str(failure) for failure in failures],
        }
        if variants:
            document['variants'] = {
                label: {**asdict(v), 'learners': list(v.learners)} for label, v in variants.items()
            }
            document['mean_by_setting'] = summary_by_setting(results)
        (args.output / 'rooms.json').write_text(json.dumps(document, indent=1) + '\n')
        (args.output / 'table.md').write_text(text + '\n')
        print(f'[rooms] results in {args.output}')
    if failures:
        print(
            f'[rooms] {len(failures)} of {count} runs failed (above); the table has the others',
            file=sys.stderr,
        )
        return 1
    return 0


class _DoneBar(ProgressBar):
    """The progress bar with each finished run's headline as its label."""

    def __init__(self, total: int, describe: Callable[[dict[str, Any]], str]) -> None:
        super().__init__(total, 'rooms', sys.stdout)
        self.describe = describe
        self.last = ''

    def keep(self, result: dict[str, Any]) -> None:
        self.last = self.describe(result)

    def advance(self, label: str) -> None:
        super().advance(f'{label}: {self.last}')


if __name__ == '__main__':
    sys.exit(main())
