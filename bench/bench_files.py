#!/usr/bin/env python3
"""Model-file size and reader memory: what the 64 MiB limit of core/_fileio.py rests on.

Prints `BENCH <name> <value> <unit>` lines:
- the size of a k-NN-all-points model (every frame of a flight labelled, the upper bound:
  labels come only from near collisions, at most 64 frames each) for 10 min and 1 h at
  10 Hz, R = 24 and 48, 3 regions;
- peak resident memory of a fresh process loading the 1 h, R = 48 model, and of one
  handed a 200 MB JSON string (refused by the size limit before it is read) and a
  100,000-deep array (refused by the depth limit, no RecursionError).

Run from the repository root: python bench/bench_files.py
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SOURCES = [str(ROOT / 'src' / 'delfly_ssl_learner'), str(ROOT / 'src' / 'delfly_runtime')]
sys.path[:0] = SOURCES

from delfly_ssl_learner.core import make_learner, save_model  # noqa: E402
from delfly_ssl_learner.core._fileio import MAX_FILE_BYTES  # noqa: E402

REGIONS = ('full', 'front', 'left')
FRAME_RATE = 10.0

LOAD = """
import sys, time
sys.path[:0] = {src!r}
from delfly_ssl_learner.core import CoreError, load_model
def hwm():  # peak resident set of this process (fresh at exec, unlike ru_maxrss)
    for line in open('/proc/self/status'):
        if line.startswith('VmHWM:'):
            return int(line.split()[1])
base = hwm()
start = time.perf_counter()
try:
    contents = load_model({path!r})
    outcome = 'loaded %d samples' % contents.learners['full'].training_samples
except CoreError as exc:
    outcome = 'refused: ' + str(exc)[-70:]
print(hwm() - base, base,
      time.perf_counter() - start, outcome)
"""


def knn_model(path: Path, seconds: float, bins: int) -> int:
    samples = int(seconds * FRAME_RATE)
    rng = np.random.default_rng(0)
    learners = {}
    for region in REGIONS:
        learner = make_learner('knn', bins)
        learner.learn(rng.dirichlet(np.ones(bins), samples), rng.uniform(0.5, 5.0, samples))
        learners[region] = learner
    save_model(path, learners, 'bench-dictionary')
    return path.stat().st_size


def peak_load(path: Path) -> tuple[float, float, float, str]:
    out = subprocess.run(
        [
            sys.executable,
            '-c',
            LOAD.format(src=SOURCES, path=str(path)),
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split(maxsplit=3)
    return int(out[0]) / 1024, int(out[1]) / 1024, float(out[2]), out[3].strip()


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for seconds, label in ((600, '10min'), (3600, '1h')):
            for bins in (24, 48):
                size = knn_model(tmp / 'm.json', seconds, bins)
                print(f'BENCH model_size_knn_all_{label}_R{bins} {size / 1e6:.1f} MB')
        knn_model(tmp / 'big.json', 3600, 48)
        extra, base, seconds, outcome = peak_load(tmp / 'big.json')
        print(
            f'BENCH load_peak_rss_knn_all_1h_R48 {extra:.0f} MB above_start={base:.0f}MB '
            f'time={seconds:.2f}s ({outcome})'
        )
        string = tmp / 'string.json'
        with string.open('w') as stream:
            stream.write('{"format": "delfly-ssl-model", "x": "' + 'A' * 200_000_000 + '"}')
        extra, base, seconds, outcome = peak_load(string)
        print(f'BENCH load_peak_rss_200MB_string {extra:.0f} MB time={seconds:.2f}s ({outcome})')
        with string.open('w') as stream:  # the largest string the limit lets through
            stream.write('{"format": "delfly-ssl-model", "x": "' + 'A' * 67_000_000 + '"}')
        extra, base, seconds, outcome = peak_load(string)
        print(f'BENCH load_peak_rss_67MB_string {extra:.0f} MB time={seconds:.2f}s ({outcome})')
        string.unlink()
        deep = tmp / 'deep.json'
        deep.write_text('[' * 100_000 + ']' * 100_000)
        extra, base, seconds, outcome = peak_load(deep)
        print(f'BENCH load_deep_100k {extra:.0f} MB time={seconds:.3f}s ({outcome})')
        print(f'BENCH file_limit {MAX_FILE_BYTES / 2**20:.0f} MiB')
    return 0


if __name__ == '__main__':
    sys.exit(main())
