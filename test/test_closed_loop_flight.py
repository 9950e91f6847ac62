"""The main job, short: a closed-loop simulated flight over real DDS, recorded and reported.

Every node runs as its own process (simulator, histogram, proximity, learner, avoidance,
recorder); the test checks what a user checks: the flight ends by itself, the dictionary is
learned in flight, the learner trains from near collisions, estimates appear for the frames
after the dictionary was frozen, and the report is complete.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from delfly_bringup.experiments.flight_log import FlightLogReader
from delfly_ssl_learner.core.model_file import load_model
from delfly_ssl_learner.core.textons import IN_FLIGHT_FILE, load_dictionary

pytestmark = pytest.mark.integration


def test_short_closed_loop_flight_learns_and_reports(tmp_path) -> None:
    output = tmp_path / 'flight'
    result = subprocess.run(
        [
            sys.executable,
            '-m',
            'delfly_bringup.experiments.closed_loop',
            '--duration',
            '40',
            '--vision-from',
            '20',
            '--real-time-factor',
            '4',
            '--progress-every',
            '10',
            '--output',
            str(output),
            # 40 s of flight: the in-flight dictionary from the first 2 s, not the default 30.
            '--set',
            'histogram.in_flight_seconds=2.0',
        ],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert '[fly] t =   20.0 / 40 s sim' in result.stdout  # progress was shown
    summary = json.loads((output / 'summary.json').read_text())
    for figure in ('correlation_over_time.png', 'estimates_vs_truth.png', 'trajectory.png'):
        assert (output / figure).stat().st_size > 10_000
    log = FlightLogReader(output / 'flight').read()
    # The flight ran to its end (the simulator stops itself at 40 s) and the recorder, which
    # subscribes as topics appear, caught it from its first seconds.
    assert log.ground_truth[-1, 0] == pytest.approx(40.0, abs=0.15)
    assert log.ground_truth[0, 0] < 5.0
    assert summary['near_collisions_total'] >= 3
    assert summary['training_samples'] > 50
    # The dictionary was learned in flight (48 textons, the operating point), saved beside
    # the model in the flight's folder, and recorded; the frames before it have no estimates.
    saved = load_dictionary(output / 'model' / 'default' / IN_FLIGHT_FILE)
    assert saved.num_textons == 48 and saved.parameters['seconds'] == 2.0
    assert log.dictionary['id'] == saved.dictionary_id == summary['dictionary']['id']
    assert log.dictionary['source'] == 'in_flight'
    # Frozen (sim clock) after 2 s of image stamps, and no estimate before that.
    first_estimate = log.estimates['front'][0, 0]
    assert first_estimate >= log.dictionary['stamp'] >= 2.0
    # From then on nearly every frame got its estimates (sensor-data QoS may drop a few).
    frames_after = int((log.ground_truth[:, 0] >= first_estimate).sum())
    assert summary['estimates'] >= 0.95 * frames_after
    assert summary['final_correlation'] is not None
    assert summary['wall_contacts'] >= 0  # the simulator's count, from recorded diagnostics
    # Once the learner has samples (the first near collision after the freeze: one before it
    # labels no frames), every estimate is a number.
    first_trained = log.status[log.status[:, 1] > 0][0, 0]
    assert log.near_collisions[log.near_collisions[:, 0] <= first_trained].size
    later = log.estimates['front'][log.estimates['front'][:, 0] > first_trained + 1.0]
    assert later.size and all(math.isfinite(value) for value in later[:, 1])
    # The learner autosaved its model, named after vehicle, learner kind and its dictionary.
    (model,) = (output / 'model' / 'default').glob('knn_clustered-*.json')
    assert model.name == f'knn_clustered-{load_model(model).dictionary_id}.json'
    assert load_model(model).dictionary_id == saved.dictionary_id  # the in-flight one


def fly(*args: str, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, '-m', 'delfly_bringup.experiments.closed_loop', *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def test_a_misspelt_set_is_one_line_before_anything_starts(tmp_path) -> None:
    output = tmp_path / 'flight'
    result = fly('--output', str(output), '--set', 'learner.filter_time_constnt=0.5')
    assert result.returncode == 1
    assert result.stderr.splitlines() == [
        "[fly] error: --set 'learner.filter_time_constnt=0.5': learner has no parameter "
        "'filter_time_constnt'; did you mean 'filter_time_constant'?"
    ]
    assert not output.exists() and '[fly] 600 s simulated flight' not in result.stdout


def test_a_flight_that_cannot_finish_leaves_a_folder_marked_incomplete(tmp_path) -> None:
    output = tmp_path / 'flight'
    # A value of the right type that the learner refuses at start: the graph stops.
    result = fly('--duration', '20', '--output', str(output), '--set', 'learner.k=0')
    assert result.returncode == 1, result.stdout[-2000:]
    assert 'the graph ended with status 1' in result.stderr
    assert f'[fly] no report: {output / "INCOMPLETE.txt"} says why' in result.stderr
    marker = (output / 'INCOMPLETE.txt').read_text()
    assert marker.startswith('This flight has no report') and 'status 1' in marker
    assert not (output / 'summary.json').exists() and (output / 'logs' / 'learner.log').exists()
