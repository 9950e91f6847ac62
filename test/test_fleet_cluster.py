"""Fleets on a real Dask cluster: a scheduler and two workers as processes on loopback.

`delfly rooms` (rooms x seeds) and `delfly evaluate` (a folder of flights) run on the
cluster through --scheduler, and on a local Dask cluster (--jobs 2); both must write the
documents the same runs write in one process (--jobs 1), to the last digit (only the wall
times differ).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from delfly_bringup.experiments.fleet import WALL_TIME_KEYS, without_wall_times

pytestmark = pytest.mark.integration

LEFT_OUT = (*WALL_TIME_KEYS, 'bag')  # the flights' paths differ too

REPO = Path(__file__).resolve().parent.parent
BAG = REPO / 'bags' / 'sim_flight_40s'
ROOMS = [
    '--rooms', 'workshop', '--seeds', '1', '2', '--duration', '20', '--held-out-duration',
    '10', '--set', 'in_flight.seconds=5', '--learners', 'knn_clustered', 'knn',
]  # fmt: skip


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return int(probe.getsockname()[1])


def dask_command() -> str:
    found = shutil.which('dask') or str(Path(sys.executable).parent / 'dask')
    if not Path(found).exists():
        pytest.fail('the dask command is not installed (requirements/requirements.in)')
    return found


@pytest.fixture(scope='module')
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1; its address."""
    folder = tmp_path_factory.mktemp('dask')
    address = f'tcp://127.0.0.1:{free_port()}'
    port = address.rpartition(':')[2]
    common = {'stdout': subprocess.PIPE, 'stderr': subprocess.STDOUT, 'cwd': folder}
    processes = [
        subprocess.Popen(
            [dask_command(), 'scheduler', '--host', '127.0.0.1', '--port', port,
             '--no-dashboard'],
            **common,
        )
    ]  # fmt: skip
    try:
        from dask.distributed import Client

        for index in range(2):
            processes.append(
                subprocess.Popen(
                    [dask_command(), 'worker', address, '--nthreads', '1', '--nworkers', '1',
                     '--name', f'worker{index}', '--no-dashboard', '--local-directory',
                     str(folder / f'worker{index}')],
                    **common,
                )
            )  # fmt: skip
        deadline = time.monotonic() + 120.0
        while True:
            try:
                with Client(address, timeout=10) as client:
                    client.wait_for_workers(2, timeout=max(1.0, deadline - time.monotonic()))
                    assert len(client.scheduler_info()['workers']) == 2
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(1.0)
        yield address
    finally:
        for process in reversed(processes):
            process.send_signal(signal.SIGINT)
        for process in reversed(processes):
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def delfly(*args: str) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(
        [sys.executable, '-m', 'delfly_bringup.cli', *args],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, 'PYTHONUNBUFFERED': '1'},
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return result


def test_rooms_on_a_cluster_equal_the_same_runs_here(cluster: str, tmp_path: Path) -> None:
    delfly('rooms', *ROOMS, '--jobs', '1', '--output', str(tmp_path / 'here'))
    remote = delfly('rooms', *ROOMS, '--scheduler', cluster, '--output', str(tmp_path / 'far'))
    assert f'on the Dask cluster at {cluster}' in remote.stdout
    assert '2/2 100%' in remote.stdout and 'workshop seed 2: done' in remote.stdout
    local = delfly('rooms', *ROOMS, '--jobs', '2', '--output', str(tmp_path / 'local'))
    assert 'on a local Dask cluster of 2 worker processes' in local.stdout
    documents = [
        json.loads((tmp_path / name / 'rooms.json').read_text())
        for name in ('here', 'far', 'local')
    ]
    assert [room['seed'] for room in documents[0]['rooms']] == [1, 2]
    assert documents[0]['rooms'][0] != documents[0]['rooms'][1]  # the seeds differ
    assert without_wall_times(documents[1], LEFT_OUT) == without_wall_times(documents[0], LEFT_OUT)
    assert without_wall_times(documents[2], LEFT_OUT) == without_wall_times(documents[0], LEFT_OUT)
    tables = {(tmp_path / name / 'table.md').read_text() for name in ('here', 'far', 'local')}
    assert len(tables) == 1 and '| workshop | choosing | 2 |' in tables.pop()


def test_a_folder_of_flights_on_a_cluster_equals_the_same_here(
    cluster: str, tmp_path: Path
) -> None:
    flights = tmp_path / 'flights'
    flights.mkdir()
    for name in ('flight_a', 'flight_b'):
        shutil.copytree(BAG, flights / name)
    (flights / 'notes.txt').write_text('not a flight')
    options = ['--learners', 'knn_clustered', 'widrow_hoff', '--in-flight-seconds', '5']
    here = delfly('evaluate', str(flights), *options, '--jobs', '1', '--output',
                  str(tmp_path / 'here'))  # fmt: skip
    remote = delfly('evaluate', str(flights), *options, '--scheduler', cluster, '--output',
                    str(tmp_path / 'far'))  # fmt: skip
    assert '2 flights' in here.stdout and '| flight_b | widrow_hoff |' in here.stdout
    assert f'on the Dask cluster at {cluster}' in remote.stdout
    documents = [
        json.loads((tmp_path / name / 'fleet.json').read_text()) for name in ('here', 'far')
    ]
    assert [Path(d['bag']).name for d in documents[1]] == ['flight_a', 'flight_b']
    assert all('error' not in document for document in documents[0])
    assert without_wall_times(documents[1], LEFT_OUT) == without_wall_times(documents[0], LEFT_OUT)
    for name in ('flight_a', 'flight_b'):  # each flight's own files, as one evaluation
        assert (tmp_path / 'far' / name / 'evaluation.json').is_file()
        assert (tmp_path / 'far' / name / 'correlation_per_learner.png').is_file()
