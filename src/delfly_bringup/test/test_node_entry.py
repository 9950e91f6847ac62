"""The nodes' process entry point (delfly_runtime.entry.run_node): refused start parameters end
the process with status EXIT_CONFIG (78, not respawned by the launcher) and a reason; SIGTERM
and SIGINT end it cleanly with status 0."""

import signal
import subprocess
import time

import pytest
from delfly_bringup.packages import executable_path
from delfly_runtime.exit_status import EXIT_CONFIG

pytestmark = pytest.mark.integration


def start(executable: str, *ros_args: str) -> subprocess.Popen:
    path = executable_path('delfly_ssl_learner', executable)
    return subprocess.Popen(
        [str(path), '--ros-args', *ros_args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def test_a_missing_params_file_is_a_one_line_error(tmp_path) -> None:
    node = start('learner_node', '--params-file', str(tmp_path / 'missing.yaml'))
    out, _ = node.communicate(timeout=30)
    assert node.returncode == 2, out
    assert 'cannot start' in out and 'Traceback' not in out


def test_a_refused_start_parameter_ends_the_process_with_a_reason(tmp_path) -> None:
    node = start('learner_node', '-p', 'learner:=bogus', '-p', f'model_directory:={tmp_path}')
    out, _ = node.communicate(timeout=30)
    assert node.returncode == EXIT_CONFIG, out
    assert 'cannot start' in out and 'bogus' in out


def test_a_whole_number_for_a_double_parameter_is_a_one_line_error(tmp_path) -> None:
    node = start('proximity_node', '-p', 'trigger_distance:=1')
    out, _ = node.communicate(timeout=30)
    assert node.returncode == EXIT_CONFIG, out
    assert 'cannot start' in out and 'Traceback' not in out


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_ends_the_node_cleanly(signum) -> None:
    # use_sim_time without a /clock: no timer ever fires and no message arrives, the case of
    # a graph whose simulator has ended. The node must still see the signal.
    node = start('proximity_node', '-p', 'use_sim_time:=true')
    try:
        time.sleep(2.0)  # let it come up
        assert node.poll() is None
        node.send_signal(signum)
        out, _ = node.communicate(timeout=5)
    finally:
        node.kill()
    assert node.returncode == 0, out
    assert 'Traceback' not in out


def test_help_prints_the_parameter_table_and_starts_nothing() -> None:
    from delfly_ssl_learner.learner_node import PARAMS

    path = executable_path('delfly_ssl_learner', 'learner_node')
    done = subprocess.run([str(path), '--help'], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith('usage: learner_node [-h] [--ros-args')
    for spec in PARAMS:  # every parameter, with its type, default and read-only flag
        heads = [line for line in lines if line.startswith(f'  {spec.name} (')]
        assert len(heads) == 1, spec.name
        assert ('read-only' in heads[0]) is spec.read_only
        assert lines[lines.index(heads[0]) + 1] == f'      {spec.description}'
    assert '  k (integer, default: 5)' in lines  # settable at run time
    assert '  capacity (integer, default: 500, read-only)' in lines
    assert "  learner (string, default: 'knn_clustered')" in lines
    assert '  default_speed (double, default: 0.55)' in lines
    assert '      accepts: 1..1000' in lines  # k's range, in words
    assert any(line.startswith('  executor (string, default: ') for line in lines)
    assert 'cannot start' not in done.stderr and done.stderr == ''
    # --help after --ros-args belongs to rcl: the node is not asked for its help there
    done = subprocess.run([str(path), '-h'], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0 and done.stdout.startswith('usage: learner_node')


def test_a_start_error_is_logged_under_the_node_name() -> None:
    node = start('proximity_node', '-r', '__node:=front_ir', '-p', 'trigger_distance:=-1.0')
    out, _ = node.communicate(timeout=30)
    assert node.returncode == EXIT_CONFIG, out
    (line,) = [line for line in out.splitlines() if 'cannot start' in line]
    assert '[front_ir]: cannot start: ' in line and 'delfly_runtime' not in out
    node = start('learner_node', '-r', '__ns:=/delfly2', '-p', 'k:=2.0')  # rclpy's own refusal
    out, _ = node.communicate(timeout=30)
    assert node.returncode == EXIT_CONFIG, out
    assert '[delfly2.learner]: cannot start: ' in out
