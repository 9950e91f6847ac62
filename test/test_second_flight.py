"""The paper's real-flight protocol over DDS (`tools/fly --second-flight`): a training
flight, then a second flight in the same room that starts from the training flight's model
and dictionary and steers by vision from its first frame."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from delfly_bringup.experiments.flight_log import FlightLogReader

pytestmark = pytest.mark.integration


def test_the_second_flight_starts_from_the_training_flights_model(tmp_path) -> None:
    output = tmp_path / 'protocol'
    result = subprocess.run(
        [
            sys.executable,
            '-m',
            'delfly_bringup.experiments.closed_loop',
            '--second-flight',
            '--duration', '30',
            '--vision-from', '15',
            '--real-time-factor', '0',
            '--output', str(output),
            '--set', 'histogram.in_flight_seconds=3.0',
        ],
        capture_output=True,
        text=True,
        timeout=400,
        check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    training = json.loads((output / 'training' / 'summary.json').read_text())
    second = json.loads((output / 'second_flight' / 'summary.json').read_text())
    assert training['training_samples'] > 0
    assert second['training_flight']['training_samples'] == training['training_samples']
    assert second['seed'] == training['seed'] + 1000  # another flight in the same room
    log = FlightLogReader(output / 'second_flight' / 'flight').read()
    # The training flight's dictionary from the first frame, and its trained model: every
    # estimate a number, from the start.
    assert log.dictionary['id'] == training['dictionary']['id']
    front = log.estimates['front']
    assert front[0, 0] < 1.0 and all(math.isfinite(value) for value in front[:, 1])
    assert log.status[0, 1] >= training['training_samples']
    learner_log = (output / 'second_flight' / 'logs' / 'learner.log').read_text()
    assert 'REUSED the model' in learner_log
