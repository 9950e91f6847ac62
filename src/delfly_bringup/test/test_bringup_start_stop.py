"""`delfly launch` starts and stops cleanly under every timing, with real learning nodes.

- Ctrl-C (SIGINT to the launcher) at seeded random moments of start-up, while the nodes are
  still importing or constructing: no traceback, status 0, nothing left running.
- A node that refuses its configuration ends with one line and EXIT_CONFIG; the launcher
  does not respawn it and a required one fails the graph (status 1).
- --duration prints a progress line; fly-in-process with a bad learner is one line.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from delfly_bringup import BringupError, package_prefix

sys.path.insert(0, str(Path(__file__).resolve().parent))  # --import-mode=importlib
from test_bringup_launch import LaunchRun, group_gone, write_graph  # noqa: E402

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[3]


def installed() -> bool:
    try:
        package_prefix('delfly_ssl_learner')
    except BringupError:
        return False
    return True


needs_nodes = pytest.mark.skipif(not installed(), reason='workspace not built (tools/setup)')


def learning_graph(tmp_path: Path, **learner: object) -> Path:
    return write_graph(
        tmp_path,
        [
            {
                'name': 'learner',
                'package': 'delfly_ssl_learner',
                'executable': 'learner_node',
                'parameters': {'model_directory': str(tmp_path / 'models'), **learner},
                'respawn': True,
                'respawn_delay': 0.2,
                'respawn_max': 5,
            },
            {'name': 'proximity', 'package': 'delfly_ssl_learner', 'executable': 'proximity_node'},
            {'name': 'avoidance', 'package': 'delfly_ssl_learner', 'executable': 'avoidance_node'},
        ],
    )


# Seeded moments (s after the launcher's first line) covering interpreter start, imports,
# rclpy.init, node construction and a running graph on a busy 2-core machine.
MOMENTS = [round(random.Random(seed).uniform(0.0, 3.0), 2) for seed in range(6)]


@needs_nodes
@pytest.mark.parametrize('delay', MOMENTS)
def test_ctrl_c_at_any_moment_of_start_up_is_clean(tmp_path, delay):
    run = LaunchRun(learning_graph(tmp_path), '--log-dir', str(tmp_path / 'logs'))
    assert run.wait_for(r'^\[launch\] graph '), run.text
    time.sleep(delay)
    run.popen.send_signal(signal.SIGINT)
    status = run.finish(timeout=40)
    assert status == 0, run.text
    assert 'Traceback' not in run.text and 'KeyboardInterrupt' not in run.text, run.text
    assert '[launch] stopped' in run.lines
    for pids in run.pids().values():
        assert all(group_gone(pid) for pid in pids), run.text


@needs_nodes
def test_a_refused_configuration_is_one_line_and_not_respawned(tmp_path):
    run = LaunchRun(learning_graph(tmp_path, learner='bogus'), '--log-dir', str(tmp_path / 'l'))
    status = run.finish(timeout=60)
    assert status == 1, run.text
    assert len(run.pids()['learner']) == 1, run.text  # started once, never respawned
    reasons = [line for line in run.lines if line.startswith('[learner]')]
    assert len(reasons) == 1 and 'cannot start' in reasons[0] and 'bogus' in reasons[0], reasons
    assert "'learner' refused its configuration (exit 78); not respawned" in run.text
    assert 'Traceback' not in run.text


@needs_nodes
def test_a_required_node_that_never_comes_up_fails_a_timed_run(tmp_path):
    # k=2.5 for an integer parameter: what the issue measured (status 0 and a traceback).
    # In the graph's parameters the launcher refuses it before anything starts; given as
    # `-p` past those checks (ros_arguments), the node refuses it at start.
    refused = LaunchRun(learning_graph(tmp_path, k=2.5), '--duration', '30')
    assert refused.finish(timeout=60) == 2, refused.text
    assert 'k: 2.5 is a double; expected an integer' in refused.text
    assert '[launch] graph' not in refused.text  # nothing started
    graph = yaml.safe_load(learning_graph(tmp_path).read_text())
    graph['processes'][0]['ros_arguments'] = ['-p', 'k:=2.5']
    path = tmp_path / 'past_the_checks.yaml'
    path.write_text(yaml.safe_dump(graph))
    run = LaunchRun(path, '--duration', '30', '--log-dir', str(tmp_path / 'l'))
    status = run.finish(timeout=60)
    assert status == 1, run.text
    assert len(run.pids()['learner']) == 1 and 'Traceback' not in run.text, run.text
    # the node's own one-line reason (runtime params.type_hint), not rcl's type error
    assert "k is an integer, but '2.5' was read as a double; give an integer" in run.text


def test_a_required_process_waiting_for_a_respawn_at_the_end_fails_the_graph(tmp_path):
    graph = write_graph(
        tmp_path,
        [
            {'name': 'sleeper', 'command': ['sleep', '60']},
            {
                'name': 'crasher',
                'command': ['sh', '-c', 'exit 3'],
                'respawn': True,
                'respawn_delay': 30.0,
            },
        ],
    )
    run = LaunchRun(
        graph, '--duration', '2', '--progress', '0.5', '--log-dir', str(tmp_path / 'l')
    )
    status = run.finish(timeout=30)
    assert status == 1, run.text
    assert "required process 'crasher' was not running" in run.text
    progress = [line for line in run.lines if line.endswith('%)')]
    assert progress[:2] == ['[launch] 0.5/2 s (25%)', '[launch] 1/2 s (50%)'], run.text


def test_no_progress_line_without_duration_and_its_format(tmp_path):
    quick = {'name': 'quick', 'command': ['sh', '-c', 'sleep 1.5'], 'required': False}
    graph = write_graph(tmp_path, [quick])
    run = LaunchRun(graph, '--progress', '0.5', '--log-dir', str(tmp_path / 'l'))
    assert run.finish(timeout=30) == 0, run.text
    assert not any(line.endswith('%)') for line in run.lines), run.text
    graph = write_graph(tmp_path, [{'name': 'slow', 'command': ['sleep', '30']}])
    run = LaunchRun(graph, '--duration', '3', '--progress', '1', '--log-dir', str(tmp_path / 'm'))
    assert run.finish(timeout=30) == 0, run.text
    progress = [line for line in run.lines if line.endswith('%)')]
    assert progress[:2] == ['[launch] 1/3 s (33%)', '[launch] 2/3 s (67%)'], run.text


def test_fly_in_process_with_a_bad_learner_is_one_line(tmp_path):
    done = subprocess.run(
        [sys.executable, '-m', 'delfly_bringup.cli', 'fly-in-process', '--learner', 'bogus',
         '--output', str(tmp_path / 'out')],
        capture_output=True,
        text=True,
        timeout=120,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith("delfly fly-in-process: unknown learner 'bogus'"), done.stderr
    assert 'Traceback' not in done.stderr and len(done.stderr.splitlines()) == 1


@pytest.mark.skipif(not (REPO / '.venv' / 'bin' / 'python').exists(), reason='no workspace')
def test_tools_fly_help_does_not_build(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != 'DELFLY_REPO'}
    done = subprocess.run(
        [str(REPO / 'tools' / 'fly'), '--help'],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith('usage: ') and '[setup]' not in done.stdout + done.stderr
