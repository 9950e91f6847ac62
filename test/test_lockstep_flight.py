"""The main job in lockstep (docs/lockstep.md): a seed flies the same over DDS on a loaded
and a quiet machine, and the same as the in-process loop, frame for frame.

Every node runs as its own process. The first flight has a busy-looping process beside it;
the second flies alone; the in-process loop (the same core objects stepped together in this
process) is the reference both must equal: the trajectory, the near collisions and the
estimates, at every stamp both recorded.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from delfly_bringup.experiments.flight_log import FlightLog, FlightLogReader
from delfly_bringup.experiments.inprocess_flight import LoopSettings, fly_in_process

pytestmark = pytest.mark.integration

SEED, DURATION, VISION_FROM = 2, 50.0, 30.0
DICTIONARY_SECONDS = 10.0  # of images for the in-flight dictionary (the default is 30)


def fly_lockstep(output: Path) -> FlightLog:
    result = subprocess.run(
        [
            sys.executable,
            '-m',
            'delfly_bringup.experiments.closed_loop',
            '--lockstep',
            '--real-time-factor',
            '0',  # as fast as the graph answers
            '--seed',
            str(SEED),
            '--duration',
            str(DURATION),
            '--vision-from',
            str(VISION_FROM),
            '--output',
            str(output),
            '--set',
            f'histogram.in_flight_seconds={DICTIONARY_SECONDS}',
        ],
        capture_output=True,
        text=True,
        timeout=400,
        check=False,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return FlightLogReader(output / 'flight').read()


def by_stamp(rows: np.ndarray) -> dict[float, np.ndarray]:
    return {round(float(row[0]), 4): row[1:] for row in rows}


def assert_same(name: str, ours: np.ndarray, theirs: np.ndarray, atol: float) -> None:
    """Equal at every stamp both have; the recorder may have missed a few of ours."""
    mine, other = by_stamp(ours), by_stamp(theirs)
    common = sorted(set(mine) & set(other))
    assert len(common) >= 0.95 * min(len(mine), len(other)) > 0, name
    for stamp in common:
        assert np.allclose(mine[stamp], other[stamp], rtol=0, atol=atol, equal_nan=True), (
            f'{name} at {stamp} s: {mine[stamp]} vs {other[stamp]}'
        )


def assert_same_flight(ours: FlightLog, theirs: FlightLog) -> None:
    trajectory = [log.trajectory.copy() for log in (ours, theirs)]
    for rows in trajectory:
        rows[:, 3] = [math.remainder(yaw, math.tau) for yaw in rows[:, 3]]
    assert_same('trajectory', *trajectory, atol=1e-6)
    assert_same('near collisions', ours.near_collisions, theirs.near_collisions, atol=1e-6)
    assert len(ours.near_collisions) == len(theirs.near_collisions) > 0
    for region in ('front', 'left'):
        assert_same(region, ours.estimates[region], theirs.estimates[region], atol=1e-6)


def test_a_lockstep_flight_is_the_same_loaded_quiet_and_in_process(tmp_path) -> None:
    reference = fly_in_process(
        LoopSettings(
            duration=DURATION,
            vision_from=VISION_FROM,
            seed=SEED,
            histogram={'in_flight_seconds': DICTIONARY_SECONDS},
        )
    )
    busy = subprocess.Popen([sys.executable, '-c', 'while True: pass'])
    try:
        loaded = fly_lockstep(tmp_path / 'loaded')
    finally:
        busy.kill()
        busy.wait()
    quiet = fly_lockstep(tmp_path / 'quiet')
    assert len(reference.estimates['front']) > 100  # the estimates began early enough
    assert_same_flight(loaded, reference)
    assert_same_flight(quiet, reference)
    assert reference.near_collisions[-1, 0] > VISION_FROM - 20  # it flew, and met walls
