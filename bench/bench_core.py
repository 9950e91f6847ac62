#!/usr/bin/env python3
"""Benchmarks of the learning core against baselines measured in the same run.

Prints one line per figure: `BENCH <name> <value> <unit> baseline=<...> ratio=<...>`,
where ratio = baseline time / our time (above 1: we are faster).

Baselines: bench/c/firmware_baseline.c compiled here with `cc -O2` (the firmware's way:
scalar loops, uint8 patches and textons, full pair search per insert), and
scikit-learn's KNeighborsRegressor for the estimate. Same inputs, same work; the outputs
are compared so a faster but different result would show.

Run from the repository root:
python bench/bench_core.py [insert] [replay] [in_flight] [normalisation]
"""

from __future__ import annotations

import ctypes
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'src' / 'delfly_ssl_learner'))
sys.path.insert(0, str(ROOT / 'src' / 'delfly_runtime'))  # the core's errors and fields

from delfly_ssl_learner.core import (  # noqa: E402
    HistogramExtractor,
    KnnClusteredLearner,
    OnlineConfig,
    OnlineSelfSupervisedLearner,
    RegionSpec,
    TextonDictionary,
    learn_dictionary,
)
from delfly_ssl_learner.core.histogram import DENSE_GRID, ON_BOARD_GRID  # noqa: E402
from delfly_ssl_learner.core.textons import (  # noqa: E402
    NORMALISATIONS,
    InFlightPatchCollector,
    InFlightSettings,
    learn_in_flight,
    learn_kmeans,
)

BUILD = ROOT / 'bench' / '_build'
SOURCE = ROOT / 'bench' / 'c' / 'firmware_baseline.c'
WIDTH, HEIGHT = 128, 96
NUM_TEXTONS, PATCH = 24, 5
CAPACITY, K, BATCH = 500, 5, 64
ROUNDS = 5

c_double_p = ctypes.POINTER(ctypes.c_double)
c_float_p = ctypes.POINTER(ctypes.c_float)
c_int_p = ctypes.POINTER(ctypes.c_int)
c_u8_p = ctypes.POINTER(ctypes.c_uint8)


def build_baseline() -> ctypes.CDLL:
    """Compile the C baseline into bench/_build with cc -O2 (the machine's compiler)."""
    BUILD.mkdir(parents=True, exist_ok=True)
    library = BUILD / 'firmware_baseline.so'
    subprocess.run(['cc', '-O2', '-shared', '-fPIC', '-o', str(library), str(SOURCE)], check=True)
    lib = ctypes.CDLL(str(library))
    lib.bench_histogram.restype = ctypes.c_double
    lib.bench_knn.restype = ctypes.c_double
    lib.bench_clustered_insert.restype = ctypes.c_double
    return lib


def ptr(array: np.ndarray, kind):  # noqa: ANN001, ANN201 - ctypes plumbing
    return array.ctypes.data_as(kind)


def best_time(function, repeats: int) -> float:  # noqa: ANN001
    """Fastest mean over ROUNDS rounds of `repeats` calls (robust on a shared machine)."""
    best = math.inf
    for _ in range(ROUNDS):
        start = time.perf_counter()
        for _ in range(repeats):
            function()
        best = min(best, (time.perf_counter() - start) / repeats)
    return best


def report(name: str, value: float, unit: str, baseline_name: str, baseline: float) -> None:
    ratio = baseline / value
    print(
        f'BENCH {name} {value:.3f} {unit} baseline_{baseline_name}={baseline:.3f}{unit} '
        f'ratio={ratio:.2f}',
        flush=True,
    )


def sample_images(count: int) -> list[np.ndarray]:
    """128×96 RGB crops of scikit-image's sample photographs (deterministic)."""
    from skimage import data, transform

    sources = [data.astronaut(), data.chelsea(), data.coffee(), data.rocket()]
    rng = np.random.default_rng(1)
    images = []
    for index in range(count):
        source = sources[index % len(sources)]
        scale = rng.uniform(0.3, 0.6)
        h, w = int(source.shape[0] * scale), int(source.shape[1] * scale)
        small = (transform.resize(source, (h, w), anti_aliasing=True) * 255).astype(np.uint8)
        y = rng.integers(0, h - HEIGHT + 1)
        x = rng.integers(0, w - WIDTH + 1)
        images.append(np.ascontiguousarray(small[y : y + HEIGHT, x : x + WIDTH]))
    return images


def bench_histogram(
    lib: ctypes.CDLL,
    dictionary: TextonDictionary,
    image: np.ndarray,
    regions: tuple[RegionSpec, ...],
    name: str,
) -> tuple[float, float]:
    extractor = HistogramExtractor(dictionary, regions=regions, grid=ON_BOARD_GRID)
    ours = extractor.compute_bins(image, 'rgb8')
    origins = extractor.patch_origins(HEIGHT, WIDTH)
    oy = np.ascontiguousarray(np.concatenate([o[0] for o in origins]), dtype=np.int32)
    ox = np.ascontiguousarray(np.concatenate([o[1] for o in origins]), dtype=np.int32)
    textons_u8 = np.ascontiguousarray(dictionary.textons.astype(np.uint8))
    out = np.zeros(len(regions) * NUM_TEXTONS, dtype=np.float32)
    repeats = 2000

    def run_c() -> float:
        return lib.bench_histogram(
            ptr(image, c_u8_p),
            WIDTH,
            ptr(textons_u8, c_u8_p),
            NUM_TEXTONS,
            PATCH,
            ptr(oy, c_int_p),
            ptr(ox, c_int_p),
            oy.size,
            extractor.patches_per_region,
            ptr(out, c_float_p),
            repeats,
        )

    c_time = min(run_c() for _ in range(ROUNDS))
    if not np.allclose(out.reshape(ours.shape), ours, atol=1e-6):
        raise SystemExit(f'{name}: C and Python histograms differ')
    py_time = best_time(lambda: extractor.compute_bins(image, 'rgb8'), repeats)
    report(name, py_time * 1e6, 'us', 'c', c_time * 1e6)
    return py_time, c_time


def full_store(rng: np.random.Generator, **options: Any) -> KnnClusteredLearner:
    """A clustered store filled to capacity with histogram-like points."""
    learner = KnnClusteredLearner(NUM_TEXTONS, k=K, capacity=CAPACITY, **options)
    histograms = rng.dirichlet(np.full(NUM_TEXTONS, 0.5), CAPACITY + 200)
    labels = rng.uniform(0.5, 4.0, CAPACITY + 200)
    learner.learn(histograms, labels)
    return learner


def bench_estimate(lib: ctypes.CDLL, rng: np.random.Generator) -> tuple[float, float]:
    from sklearn.neighbors import KNeighborsRegressor

    learner = full_store(rng)
    points = np.ascontiguousarray(learner.store.points[:CAPACITY])
    labels = np.ascontiguousarray(learner.store.labels[:CAPACITY])
    queries = np.ascontiguousarray(rng.dirichlet(np.full(NUM_TEXTONS, 0.5), 200))
    ours = learner.estimate_many(queries)[0]
    c_out = np.zeros(queries.shape[0])
    c_time = min(
        lib.bench_knn(
            ptr(points, c_double_p),
            ptr(labels, c_double_p),
            CAPACITY,
            NUM_TEXTONS,
            ptr(queries, c_double_p),
            queries.shape[0],
            K,
            ptr(c_out, c_double_p),
            20,
        )
        for _ in range(ROUNDS)
    )
    if not np.allclose(c_out, ours):
        raise SystemExit('estimate: C and Python k-NN estimates differ')
    rows = list(queries)
    counter = iter(range(10**9))

    def one_estimate() -> None:
        learner.estimate(rows[next(counter) % len(rows)])

    py_time = best_time(one_estimate, 2000)
    sklearn_model = KNeighborsRegressor(n_neighbors=K).fit(points, labels)
    sk_rows = [row[None, :] for row in rows]
    sk_counter = iter(range(10**9))

    def sk_estimate() -> None:
        sklearn_model.predict(sk_rows[next(sk_counter) % len(sk_rows)])

    sk_time = best_time(sk_estimate, 200)
    if not np.allclose(sklearn_model.predict(queries), ours):
        raise SystemExit('estimate: scikit-learn and our k-NN estimates differ')
    report('estimate_knn_500', py_time * 1e6, 'us', 'sklearn', sk_time * 1e6)
    report('estimate_knn_500_vs_c', py_time * 1e6, 'us', 'c', c_time * 1e6)
    return py_time, c_time


def restoring_insert(store: Any, new_points: np.ndarray, new_labels: np.ndarray) -> Any:
    """A function timing one insert of the batch into the store as it is now (restored
    before each call); the store is left as after the last insert."""
    saved = {
        name: getattr(store, name).copy()
        for name in ('points', 'labels', 'weights', 'norms', 'nn', 'nn_dist')
    }

    def timed() -> float:
        for name, value in saved.items():
            getattr(store, name)[:] = value
        store.count = CAPACITY
        start = time.perf_counter()
        store.insert_batch(new_points, new_labels)
        return time.perf_counter() - start

    return timed


def paired_best(ours: Any, baseline: Any, rounds: int = 2 * ROUNDS) -> tuple[float, float]:
    """The best time of each, calls alternated (ours three times, the baseline once, ...),
    so a shared machine's load moves both alike; (ours, baseline) in seconds."""
    best_ours = best_baseline = math.inf
    for _ in range(rounds):
        best_ours = min(best_ours, ours(), ours(), ours())
        best_baseline = min(best_baseline, baseline())
    return best_ours, best_baseline


def bench_insert(lib: ctypes.CDLL, rng: np.random.Generator) -> None:
    """The firmware's rule (plain merges of disjoint closest pairs) against the C full pair
    search, stores compared; then the default rule (Ward with a label term) on the same
    store and batch, against the same C search, each timed alternately with it."""
    state = rng.bit_generator.state
    learner = full_store(rng, merge='plain', label_weight=0.0)
    store = learner.store
    init_points = np.ascontiguousarray(store.points[:CAPACITY].copy())
    init_labels = np.ascontiguousarray(store.labels[:CAPACITY].copy())
    new_points = np.ascontiguousarray(rng.dirichlet(np.full(NUM_TEXTONS, 0.5), BATCH))
    new_labels = np.ascontiguousarray(rng.uniform(0.5, 4.0, BATCH))
    work_points = np.zeros((CAPACITY + BATCH, NUM_TEXTONS))
    work_labels = np.zeros(CAPACITY + BATCH)
    used = np.zeros(CAPACITY + BATCH, dtype=np.uint8)
    pair_i = np.zeros(BATCH, dtype=np.int32)
    pair_j = np.zeros(BATCH, dtype=np.int32)
    count = ctypes.c_int(0)

    def run_c() -> float:
        return float(
            lib.bench_clustered_insert(
                ptr(init_points, c_double_p),
                ptr(init_labels, c_double_p),
                CAPACITY,
                CAPACITY,
                NUM_TEXTONS,
                ptr(new_points, c_double_p),
                ptr(new_labels, c_double_p),
                BATCH,
                ptr(work_points, c_double_p),
                ptr(work_labels, c_double_p),
                ctypes.byref(count),
                ptr(used, c_u8_p),
                ptr(pair_i, c_int_p),
                ptr(pair_j, c_int_p),
                1,
            )
        )

    timed = restoring_insert(store, new_points, new_labels)
    best, c_time = paired_best(timed, run_c, 6)
    ours = np.column_stack([store.points[:CAPACITY], store.labels[:CAPACITY]])
    theirs = np.column_stack([work_points[:CAPACITY], work_labels[:CAPACITY]])
    same = store.count == count.value == CAPACITY and np.allclose(ours, theirs)
    report('insert_batch64_full_store_500', best * 1e3, 'ms', 'c_full_pair_search', c_time * 1e3)
    print(f'# insert: stores after the batch identical to the C full pair search: {same}')
    for name, options in (
        ('weighted', {'merge': 'weighted'}),
        ('ward', {}),  # the default: Ward's rule, label term 0.1/m
        ('ward_sequential', {'pairing': 'sequential'}),
    ):
        rng.bit_generator.state = state
        timed = restoring_insert(full_store(rng, **options).store, new_points, new_labels)
        best, c_time = paired_best(timed, run_c, 6)
        report(
            f'insert_batch64_full_store_500_{name}',
            best * 1e3,
            'ms',
            'c_full_pair_search',
            c_time * 1e3,
        )


def flight_frames(frames: int) -> list[np.ndarray]:
    """A 128×96 window sliding and zooming over a panorama of sample photographs, so
    consecutive frames are similar but distinct, as in flight."""
    from skimage import data, transform

    strip = [data.astronaut(), data.chelsea()[:, :, :3], data.coffee(), data.rocket()]
    strip = [
        (transform.resize(img, (240, 320), anti_aliasing=True) * 255).astype(np.uint8)
        for img in strip
    ]
    panorama = np.concatenate(strip, axis=1)
    rng = np.random.default_rng(5)
    positions = np.cumsum(rng.integers(1, 4, frames)) % (panorama.shape[1] - WIDTH)
    rows = rng.integers(0, panorama.shape[0] - HEIGHT, frames)
    return [panorama[r : r + HEIGHT, c : c + WIDTH] for r, c in zip(rows, positions, strict=True)]


def replay(
    extractor: HistogramExtractor,
    frames: list[np.ndarray],
    batched: bool,
    learner_parameters: dict[str, Any] | None = None,
) -> tuple[float, list[list[tuple[float, float, float]]]]:
    """6,000 frames (600 s at 10 Hz) through histograms + the clustered learner, one
    near collision every 6 s (60 frames labelled) as in the paper's room. batched: the
    flight's histograms in matrix blocks first (the offline path), else frame by frame."""
    dictionary_id = extractor.dictionary.dictionary_id
    online = OnlineSelfSupervisedLearner(
        OnlineConfig(
            learner='knn_clustered',
            dictionary_id=dictionary_id,
            learner_parameters=dict(learner_parameters or {}),
        )
    )
    names = extractor.region_names
    estimates = []
    start = time.perf_counter()
    if batched:
        histograms: Any = extractor.compute_bins_many(frames, 'rgb8')
    else:
        histograms = (extractor.compute_bins(image, 'rgb8') for image in frames)
    for index, bins in enumerate(histograms):
        stamp = index * 0.1
        frame = online.add_histograms(stamp, dict(zip(names, bins, strict=True)), dictionary_id)
        estimates.append([(e.distance, e.distance_filtered, e.spread) for e in frame.estimates])
        if index % 60 == 59:
            online.near_collision(stamp, 0.5, 0.55).learn()
    return time.perf_counter() - start, estimates


def bench_replay(dictionary: TextonDictionary, images: list[np.ndarray]) -> None:
    """The offline replay, batched against frame by frame in the same run (same estimates
    checked), at the paper's settings (R = 24, 10 × 7 patches; the default merge rule and
    the paper's plain one) and at the operating point (48 textons, 20 × 14 patches)."""
    frames = flight_frames(6000)
    learned = learn_dictionary(images, 48, PATCH, iterations=20000, seed=0)
    dictionary_48 = TextonDictionary(np.rint(learned.textons), method=learned.method)
    for name, extractor, parameters in (
        ('', HistogramExtractor(dictionary, grid=ON_BOARD_GRID), {}),
        (
            '_plain_merge',
            HistogramExtractor(dictionary, grid=ON_BOARD_GRID),
            {'merge': 'plain', 'label_weight': 0},
        ),
        ('_operating_point', HistogramExtractor(dictionary_48, grid=DENSE_GRID), {}),
    ):
        batched = single = math.inf
        for _ in range(2):
            single_time, expected = replay(extractor, frames, False, parameters)
            batched_time, got = replay(extractor, frames, True, parameters)
            if not np.array_equal(np.array(got), np.array(expected), equal_nan=True):
                raise SystemExit(f'replay{name}: batched and frame-by-frame estimates differ')
            batched, single = min(batched, batched_time), min(single, single_time)
        report(
            f'offline_replay_6000_frames_3regions{name}', batched, 's', 'frame_by_frame', single
        )
        print(f'# replay{name}: 0.6 s target met: {batched <= 0.6}', flush=True)


def bench_normalisation(images: list[np.ndarray]) -> None:
    """One frame's histograms (3 regions of 20 × 14 patches, 48 textons) with each patch
    normalisation against raw patches ('none') in the same run: what the light-invariant
    features cost per frame."""
    extractors = {}
    for mode in NORMALISATIONS:
        learned = learn_dictionary(images, 48, PATCH, iterations=20000, seed=0, normalisation=mode)
        extractors[mode] = HistogramExtractor(learned, grid=DENSE_GRID)
    image = images[0]
    times = {
        mode: best_time(lambda e=extractor: e.compute_bins(image, 'rgb8'), 500)
        for mode, extractor in extractors.items()
    }
    for mode in NORMALISATIONS[1:]:
        report(f'histogram_dense_{mode}', times[mode] * 1e6, 'us', 'none', times['none'] * 1e6)


def plain_kmeans_rounds(samples: np.ndarray, centres: np.ndarray, rounds: int) -> np.ndarray:
    """Baseline: Lloyd's rounds as first written (one large product, np.add.at sums)."""
    norms = (samples**2).sum(1)
    for _ in range(rounds):
        dists = norms[:, None] - 2 * samples @ centres.T + (centres**2).sum(1)[None]
        assignment = np.argmin(dists, axis=1)
        counts = np.bincount(assignment, minlength=len(centres))
        sums = np.zeros_like(centres)
        np.add.at(sums, assignment, samples)
        filled = counts > 0
        centres = centres.copy()
        centres[filled] = sums[filled] / counts[filled, None]
    return centres


def bench_in_flight() -> None:
    """The dictionary made in flight: 30 s at 10 Hz of frames, 100 patches each (the node's
    defaults), collected per frame, then learned by k-means (R = 24 and the main job's 48)."""
    frames = flight_frames(301)
    for num_textons in (24, 48):
        settings = InFlightSettings(num_textons=num_textons)
        collector = InFlightPatchCollector(settings)
        start = time.perf_counter()
        for index, image in enumerate(frames):
            collector.add(index * 0.1, image)
        per_frame = (time.perf_counter() - start) / len(frames)
        assert collector.complete
        patches = collector.patches()
        start = time.perf_counter()
        rounds: list[str] = []
        dictionary = learn_in_flight(patches, settings, collector.frames, rounds.append)
        learned = time.perf_counter() - start
        iterations = sum(text.startswith('k-means: iteration') for text in rounds)
        # The same rounds from the same seeding, the way they were first written.
        seeded = learn_kmeans(patches, num_textons, 0, np.random.default_rng(settings.seed))
        start = time.perf_counter()
        plain = plain_kmeans_rounds(patches.astype(np.float64), seeded, iterations)
        baseline = time.perf_counter() - start
        assert np.allclose(np.clip(plain, 0, 255).ravel(), dictionary.textons.ravel(), atol=1e-3)
        name = f'in_flight_kmeans_r{num_textons}_{patches.shape[0]}_patches'
        report(name, learned, 's', 'plain_lloyd', baseline)
        report(f'in_flight_collect_r{num_textons}_per_frame', per_frame * 1e3, 'ms', 'frame', 100)


SECTIONS = ('insert', 'replay', 'in_flight', 'normalisation')


def main(argv: list[str]) -> int:
    """Every figure; with section names (insert, replay, in_flight, normalisation), the
    per-frame figures and those sections only."""
    sections = set(argv) or set(SECTIONS)
    if not sections <= set(SECTIONS):
        raise SystemExit(f'unknown sections {sorted(sections - set(SECTIONS))} (of {SECTIONS})')
    os.environ.setdefault('OMP_NUM_THREADS', '1')
    lib = build_baseline()
    images = sample_images(16)
    learned = learn_dictionary(images, NUM_TEXTONS, PATCH, iterations=20000, seed=0)
    # Integer textons, as the firmware stores them: both sides match the same patches.
    dictionary = TextonDictionary(np.rint(learned.textons), method=learned.method)
    full_only = (RegionSpec('full', 0.0, 1.0),)
    hist_py, hist_c = bench_histogram(
        lib, dictionary, images[0], full_only, 'histogram_128x96_n70'
    )
    bench_histogram(
        lib,
        dictionary,
        images[0],
        HistogramExtractor(dictionary).regions,
        'histogram_128x96_3regions_n210',
    )
    rng = np.random.default_rng(7)
    est_py, est_c = bench_estimate(lib, rng)
    report('histogram_plus_estimate', (hist_py + est_py) * 1e6, 'us', 'c', (hist_c + est_c) * 1e6)
    if 'insert' in sections:
        bench_insert(lib, rng)
    if 'replay' in sections:
        bench_replay(dictionary, images)
    if 'in_flight' in sections:
        bench_in_flight()
    if 'normalisation' in sections:
        bench_normalisation(images)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
