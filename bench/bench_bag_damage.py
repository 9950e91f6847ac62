#!/usr/bin/env python3
"""Damaged-bag recovery per damage kind and compression, and the reader's speed.

Writes a 10 s simulated flight (500 messages, ~15 chunks) with zstd, lz4 and no
compression into a temp folder, then runs delfly_sim_bridge.bag.damage on each: one line
per damage kind (and 20 random ranges) with messages recovered / messages in intact
chunks, corrupted messages passed on (must be 0) and chunks damaged / reported. Last, the
time to open and read the 40 s sample bag once.

Run from the repository root (after tools/setup, source env.sh): python bench/bench_bag_damage.py
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from delfly_sim_bridge.bag import BagReader
from delfly_sim_bridge.bag.damage import main as damage_main
from delfly_sim_bridge.bag.sample import write_flight

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        for compression in ('zstd', 'lz4', 'none'):
            bag = Path(tmp) / compression
            write_flight(str(bag), duration=10.0, seed=1, compression=compression)
            print(f'== {compression}', flush=True)
            damage_main([str(bag)])
    sample = ROOT / 'bags' / 'sim_flight_40s'
    start = time.perf_counter()
    count = sum(1 for _ in BagReader(sample).messages())
    print(f'BENCH read_sample_40s {time.perf_counter() - start:.3f} s ({count} messages)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
