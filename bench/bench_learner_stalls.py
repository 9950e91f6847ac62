"""What blocks the learner node's frame path, and for how long: in-process, no DDS.

A full learner (knn_clustered, 500 points per region, 3 regions, R = 24 and 48) is built as
the node builds it; then each candidate stall is timed where the node runs it:

- `snapshot`: the copy of the model autosave takes under the learner lock (frames wait);
- `save`: writing that copy (serialisation, checksum, fsync, rename) on the I/O thread;
- `near_collision`: labelling 64 buffered frames and the batch insert into the full store,
  under the learner lock on the frame thread;
- `frame_during_save`: one frame's estimate (`add_histograms`) on one thread while another
  thread saves again and again (GIL contention across the node's threads), against
  `frame_alone`;
- `log_line`: one rclpy logger line (the near-collision INFO line), to stderr.

Per figure it prints `BENCH stall_<what>_r<R> p50=<ms> max=<ms> of <n>`. Run from the
repository root: `source env.sh && python bench/bench_learner_stalls.py [--repeats 30]`.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REGIONS = ('full', 'front', 'left')


def full_learner(bins: int, seed: int = 1):
    """An online learner with a full clustered store in every region and 64 frames buffered."""
    from delfly_ssl_learner.core.online import OnlineConfig, OnlineSelfSupervisedLearner

    online = OnlineSelfSupervisedLearner(
        OnlineConfig(
            learner='knn_clustered',
            learner_parameters={'k': 5, 'capacity': 500},
            dictionary_id='bench',
        )
    )
    rng = np.random.default_rng(seed)
    stamp = 0.0
    while not online.learners or online.learners['front'].training_samples < 500:
        for _ in range(64):
            stamp += 0.1
            feed(online, rng, stamp, bins)
        online.near_collision(stamp, 0.5, 0.55).learn()
    for _ in range(64):
        stamp += 0.1
        feed(online, rng, stamp, bins)
    return online, rng, stamp


def feed(online, rng, stamp: float, bins: int):
    rows = rng.random((len(REGIONS), bins))
    rows /= rows.sum(axis=1, keepdims=True)
    return online.add_histograms(stamp, dict(zip(REGIONS, rows.tolist(), strict=True)), 'bench')


def timed(function, repeats: int) -> list[float]:
    durations = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        durations.append((time.perf_counter() - start) * 1e3)
    return durations


def report(name: str, durations: list[float]) -> None:
    ordered = sorted(durations)
    p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
    print(
        f'BENCH stall_{name} p50={ordered[len(ordered) // 2]:.2f}ms p99={p99:.2f}ms '
        f'max={ordered[-1]:.2f}ms '
        f'of {len(ordered)} load={os.getloadavg()[0]:.2f}',
        flush=True,
    )


def during(work, frame, repeats: int) -> list[float]:
    """Frame durations (ms) while another thread repeats `work`, as the node's I/O or
    learning thread would."""
    stop = threading.Event()

    def loop() -> None:
        while not stop.is_set():
            work()

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    time.sleep(0.05)
    try:
        durations = []
        for _ in range(repeats):
            durations.append(timed(frame, 1)[0])
            time.sleep(0.002)  # frames arrive at a rate, not back to back
        return durations
    finally:
        stop.set()
        thread.join()


def snapshot_of(online):
    """The copy autosave takes under the learner lock (core.session.model_snapshot)."""
    from delfly_ssl_learner.core.session import model_snapshot  # imported by main() already

    return model_snapshot(online)


def measure(bins: int, store, folder: Path, repeats: int) -> None:
    """Every figure of one number of textons (see the module docstring)."""
    online, rng, stamp = full_learner(bins)
    path = folder / f'model_r{bins}.json'
    report(f'snapshot_r{bins}', timed(lambda: snapshot_of(online), repeats))
    snapshot = snapshot_of(online)
    saved = timed(lambda: store.write(path, snapshot), repeats)
    report(f'save_r{bins}', saved)
    durations: list[float] = []
    for _ in range(max(3, repeats // 3)):
        for _ in range(64):
            stamp += 0.1
            feed(online, rng, stamp, bins)
        start = time.perf_counter()
        online.near_collision(stamp, 0.5, 0.55).learn()
        durations.append((time.perf_counter() - start) * 1e3)
    report(f'near_collision_r{bins}', durations)

    lock = threading.Lock()
    fed = threading.Semaphore(0)  # one release per frame: a near collision after 64 frames

    def frame() -> None:
        nonlocal stamp
        with lock:  # as the node's frame callback: the learner lock, then the estimate
            stamp += 0.1
            feed(online, rng, stamp, bins)
        fed.release()

    def wait_for_frames() -> bool:
        return all(fed.acquire(timeout=0.5) for _ in range(64))

    def save() -> None:
        with lock:
            pending = snapshot_of(online)
        store.write(path, pending)

    def learn_locked() -> None:  # the node before: labelling and the insert under the lock
        if wait_for_frames():
            with lock:
                online.near_collision(stamp, 0.5, 0.55).learn()

    def learn_job() -> None:  # the node now: labelling under the lock, the insert outside
        if not wait_for_frames():
            return
        with lock:
            job = online.near_collision(stamp, 0.5, 0.55, copy=True)
        job.run()
        with lock:
            job.commit()

    report(f'frame_alone_r{bins}', timed(frame, 20 * repeats))
    for name, work in (
        ('save', save),
        ('near_collision_locked', learn_locked),
        ('near_collision_job', learn_job),
    ):
        for interval in (0.005, 0.0005):
            sys.setswitchinterval(interval)
            durations = during(work, frame, 20 * repeats)
            report(f'frame_during_{name}_switch{interval * 1e3:g}ms_r{bins}', durations)
        sys.setswitchinterval(0.005)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--repeats', type=int, default=30)
    args = parser.parse_args()
    import delfly_ssl_learner.learner_node  # noqa: F401  its ~0.2 s import is no timed snapshot
    from delfly_ssl_learner.core.model_store import ModelStore

    with tempfile.TemporaryDirectory(prefix='bench_stalls_') as tmp:
        store = ModelStore(tmp, 'default', '{vehicle}/{learner}-{dictionary}.json')
        for bins in (24, 48):
            measure(bins, store, Path(tmp), args.repeats)
    import rclpy

    rclpy.init()
    try:
        node = rclpy.create_node('bench_stalls')
        logger = node.get_logger()
        stderr = os.dup(2)
        with open(os.devnull, 'w') as null:
            os.dup2(null.fileno(), 2)
            try:
                durations = timed(
                    lambda: logger.info('near collision at 0.50 m: 64 frames labelled'),
                    args.repeats,
                )
            finally:
                os.dup2(stderr, 2)
        report('log_line', durations)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
