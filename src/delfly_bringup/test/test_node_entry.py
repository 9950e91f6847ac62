"""The nodes' process entry point (runtime.entry.run_node): refused start parameters end the
process with status EXIT_CONFIG (78, not respawned by the launcher) and a reason; SIGTERM
and SIGINT end it cleanly with status 0."""

import signal
import subprocess
import time

import pytest
from delfly_bringup.packages import executable_path
from delfly_ssl_learner.runtime.exit_status import EXIT_CONFIG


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
