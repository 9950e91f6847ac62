"""`delfly launch` with real processes: streaming, required exits, respawn, signals, cleanup.

Each test runs the launcher as its own process (as a user would) on small plain commands;
one test starts real ROS nodes (sim + record) with DDS isolated by domain id.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from delfly_bringup import BringupError, package_prefix

pytestmark = pytest.mark.integration

SOURCE = Path(__file__).resolve().parents[1]
PYTHON_POLITE = (
    'import signal, sys, time\n'
    'def bye(*_):\n'
    '    print("bye", flush=True); sys.exit(0)\n'
    'signal.signal(signal.SIGINT, bye)\n'
    'print("ready", flush=True)\n'
    'time.sleep(60)\n'
)


def cli_env() -> dict[str, str]:
    """The test's environment with the source tree first and DDS kept to this test run."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (str(SOURCE), env.get('PYTHONPATH')) if p)
    env['ROS_DOMAIN_ID'] = os.environ['ROS_DOMAIN_ID']  # this pytest process's (conftest.py)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['NO_COLOR'] = '1'
    return env


class LaunchRun:
    """A `delfly launch` child whose output is collected line by line."""

    def __init__(self, graph: Path, *options: str) -> None:
        self.lines: list[str] = []
        self.popen = subprocess.Popen(
            [sys.executable, '-m', 'delfly_bringup.cli', 'launch', str(graph), *options],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=cli_env(),
        )
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            self.lines.append(line.rstrip('\n'))

    def wait_for(self, pattern: str, timeout: float = 15.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(re.search(pattern, line) for line in self.lines):
                return True
            if self.popen.poll() is not None and not self.reader.is_alive():
                break
            time.sleep(0.05)
        return any(re.search(pattern, line) for line in self.lines)

    def finish(self, timeout: float = 20.0) -> int:
        try:
            status = self.popen.wait(timeout)
        finally:
            if self.popen.poll() is None:
                self.popen.kill()
        self.reader.join(5)
        return status

    @property
    def text(self) -> str:
        return '\n'.join(self.lines)

    def pids(self) -> dict[str, list[int]]:
        found: dict[str, list[int]] = {}
        for match in re.finditer(r"started '(\w+)' pid (\d+)", self.text):
            found.setdefault(match.group(1), []).append(int(match.group(2)))
        return found


def group_gone(pgid: int) -> bool:
    """True when no live process of the child's process group is left (zombies, whose
    parent was killed and which this container's init may never reap, count as gone)."""
    for stat in Path('/proc').glob('[0-9]*/stat'):
        try:
            fields = stat.read_text().rsplit(')', 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] != 'Z':
            return False
    return True


def write_graph(folder: Path, processes: list[dict], **top: object) -> Path:
    path = folder / 'graph.yaml'
    path.write_text(yaml.safe_dump({**top, 'processes': processes}))
    return path


def python_command(code: str) -> list[str]:
    return [sys.executable, '-c', code]


def test_required_exit_stops_the_rest_with_an_error(tmp_path):
    graph = write_graph(
        tmp_path,
        [
            {'name': 'sleeper', 'command': ['sleep', '60']},
            {'name': 'quitter', 'command': ['sh', '-c', 'sleep 0.5; echo going; exit 3']},
        ],
    )
    started = time.monotonic()
    run = LaunchRun(graph, '--log-dir', str(tmp_path / 'logs'))
    status = run.finish()
    assert status == 1, run.text
    assert time.monotonic() - started < 15
    assert '[quitter] going' in run.lines
    assert "required process 'quitter' exited with code 3" in run.text
    assert all(group_gone(pid) for pids in run.pids().values() for pid in pids)
    assert (tmp_path / 'logs' / 'quitter.log').read_text().splitlines()[-1] == 'going'


def test_signals_escalate_from_sigint_to_sigterm_to_sigkill(tmp_path):
    graph = write_graph(
        tmp_path,
        [
            {'name': 'polite', 'command': python_command(PYTHON_POLITE)},
            {
                'name': 'deaf',  # ignores SIGINT: needs SIGTERM
                'command': ['bash', '-c', "trap '' INT; echo ready; sleep 60 & wait"],
            },
            {
                'name': 'stone',  # ignores SIGINT and SIGTERM: needs SIGKILL
                'command': [
                    'bash',
                    '-c',
                    "trap '' INT TERM; echo ready; while :; do sleep 1; done",
                ],
            },
        ],
        grace_period=1.0,
    )
    run = LaunchRun(graph, '--log-dir', str(tmp_path / 'logs'))
    for name in ('polite', 'deaf', 'stone'):
        assert run.wait_for(rf'^\[{name}\] ready$'), run.text
    sent = time.monotonic()
    run.popen.send_signal(signal.SIGINT)
    status = run.finish()
    elapsed = time.monotonic() - sent
    assert status == 0, run.text
    assert 'SIGINT: stopping the graph' in run.text
    assert '[polite] bye' in run.lines
    assert "'polite' still running" not in run.text
    assert "'deaf' still running: SIGTERM" in run.text
    assert "'stone' still running: SIGKILL" in run.text
    assert "'deaf' still running: SIGKILL" not in run.text
    assert "'stone' ended with signal SIGKILL at shutdown" in run.text
    assert "'polite' ended with" not in run.text  # a clean exit is not worth a line
    assert 1.0 <= elapsed < 8.0  # grace 1 s + SIGTERM wait 2 s, plus start-up slack
    assert all(group_gone(pid) for pids in run.pids().values() for pid in pids)


def test_respawn_is_bounded_then_the_required_exit_ends_the_graph(tmp_path):
    graph = write_graph(
        tmp_path,
        [
            {'name': 'sleeper', 'command': ['sleep', '60'], 'required': False},
            {
                'name': 'flaky',
                'command': ['sh', '-c', 'echo attempt; exit 1'],
                'respawn': True,
                'respawn_delay': 0.1,
                'respawn_max': 2,
            },
        ],
    )
    run = LaunchRun(graph, '--log-dir', str(tmp_path / 'logs'))
    assert run.finish() == 1, run.text
    assert run.lines.count('[flaky] attempt') == 3
    assert len(run.pids()['flaky']) == 3
    assert "required process 'flaky' exited with code 1 after its last respawn" in run.text
    log = (tmp_path / 'logs' / 'flaky.log').read_text()
    assert log.splitlines().count('attempt') == 3 and log.count('# start') == 3
    assert group_gone(run.pids()['sleeper'][0])


def test_duration_and_shutdown_on_exit_end_the_graph_normally(tmp_path):
    graph = write_graph(tmp_path, [{'name': 'sleeper', 'command': ['sleep', '60']}])
    started = time.monotonic()
    run = LaunchRun(graph, '--duration', '1', '--log-dir', str(tmp_path / 'a'))
    assert run.finish() == 0, run.text
    assert 1.0 <= time.monotonic() - started < 10
    assert 'duration of 1 s reached' in run.text
    graph = write_graph(
        tmp_path,
        [
            {'name': 'sleeper', 'command': ['sleep', '60']},
            {'name': 'oneshot', 'command': ['true'], 'shutdown_on_exit': True},
        ],
    )
    run = LaunchRun(graph, '--log-dir', str(tmp_path / 'b'))
    assert run.finish() == 0, run.text
    assert "'oneshot' exited with code 0: ending the graph" in run.text
    assert group_gone(run.pids()['sleeper'][0])


def test_an_invalid_graph_is_refused_before_anything_starts(tmp_path):
    marker = tmp_path / 'started'
    graph = write_graph(
        tmp_path,
        [
            {'name': 'toucher', 'command': ['touch', str(marker)]},
            {'name': 'bad', 'command': ['true'], 'respawn': 'often'},
        ],
    )
    run = LaunchRun(graph, '--log-dir', str(tmp_path / 'logs'))
    assert run.finish() == 2
    assert 'respawn: expected a boolean' in run.text
    assert not marker.exists() and not (tmp_path / 'logs').exists()
    run = LaunchRun(graph.with_name('missing.yaml'))
    assert run.finish() == 2 and 'no such graph file' in run.text
    graph = write_graph(tmp_path, [{'name': 'toucher', 'command': ['touch', str(marker)]}])
    run = LaunchRun(graph, '--set', 'toucher.x=1', '--log-dir', str(tmp_path / 'logs'))
    assert run.finish() == 2 and 'plain command' in run.text and not marker.exists()


def ros_nodes_available() -> bool:
    try:
        package_prefix('delfly_sim_bridge')
    except BringupError:
        return False
    return True


@pytest.mark.skipif(not ros_nodes_available(), reason='delfly_sim_bridge not installed')
def test_a_ros_graph_streams_logs_and_leaves_nothing_behind(tmp_path):
    graph = write_graph(
        tmp_path,
        [
            {
                'name': 'sim',
                'package': 'delfly_sim_bridge',
                'executable': 'sim_node',
                'parameters': {'real_time_factor': 2.0},
            },
            {
                'name': 'rec',
                'package': 'delfly_sim_bridge',
                'executable': 'record_node',
                'parameters': {'output': str(tmp_path / 'bag'), 'topics': ['proximity']},
            },
        ],
        namespace='probe',
    )
    # 8 s of graph: two processes start, discover each other and match before the recorder
    # sees a message, which at load averages of 15 took longer than 4 s.
    run = LaunchRun(graph, '--duration', '8', '--log-dir', str(tmp_path / 'logs'))
    assert run.finish(40) == 0, run.text
    assert re.search(
        r'^\[sim\] \[INFO\] \[\d+\.\d+\] \[probe\.sim\]: simulator running', run.text, re.M
    )
    assert re.search(r"^\[rec\] .*recording \['/probe/proximity'\]", run.text, re.M)
    assert 'simulator running' in (tmp_path / 'logs' / 'sim.log').read_text()
    metadata = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())
    info = metadata['rosbag2_bagfile_information']
    assert info['message_count'] > 0, info
    assert all(group_gone(pid) for pids in run.pids().values() for pid in pids)


PARAM_PROBE = '''#!{python}
"""Prints the parameters it was given, then exits: a ROS node for precedence tests."""
import json
import sys

import rclpy

rclpy.init(args=sys.argv)
node = rclpy.create_node('unnamed', automatically_declare_parameters_from_overrides=True)
values = {{name: p.value for name, p in node._parameters.items() if name.startswith('p_')}}
print('PARAMS ' + json.dumps(values, sort_keys=True), flush=True)
print('NAME ' + node.get_fully_qualified_name(), flush=True)
node.destroy_node()
rclpy.try_shutdown()
'''


@pytest.mark.skipif(pytest.importorskip('rclpy') is None, reason='no rclpy')
def test_parameter_precedence_in_a_real_node(tmp_path, monkeypatch):
    """graph use_sim_time < the package config file < inline parameters < --set, even when
    the config file uses a node-specific key (which plain -p k:=v would lose against)."""
    root = tmp_path / 'prefix'
    marker = root / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'probe_pkg'
    marker.parent.mkdir(parents=True)
    marker.touch()
    config = root / 'share' / 'probe_pkg' / 'config' / 'probe.yaml'
    config.parent.mkdir(parents=True)
    config.write_text(
        '/**/probe:\n  ros__parameters: {p_file: file, p_inline: file, p_set: file}\n'
    )
    script = root / 'lib' / 'probe_pkg' / 'param_probe'
    script.parent.mkdir(parents=True)
    script.write_text(PARAM_PROBE.format(python=sys.executable))
    script.chmod(0o755)
    monkeypatch.setenv(
        'AMENT_PREFIX_PATH', f'{root}{os.pathsep}{os.environ.get("AMENT_PREFIX_PATH", "")}'
    )
    graph = write_graph(
        tmp_path,
        [
            {
                'name': 'probe',
                'package': 'probe_pkg',
                'executable': 'param_probe',
                'namespace': 'inner',
                'shutdown_on_exit': True,
                'parameters': [
                    '$(find-pkg-share probe_pkg)/config/probe.yaml',
                    {'p_inline': 'inline', 'p_set': 'inline', 'use_sim_time': False},
                ],
            }
        ],
        namespace='outer',
        use_sim_time=True,
    )
    run = LaunchRun(graph, '--set', 'probe.p_set=set', '--log-dir', str(tmp_path / 'logs'))
    assert run.finish(30) == 0, run.text
    assert '[probe] NAME /outer/inner/probe' in run.lines
    params = json.loads(run.text.split('[probe] PARAMS ', 1)[1].splitlines()[0])
    assert params == {'p_file': 'file', 'p_inline': 'inline', 'p_set': 'set'}


def test_a_second_ctrl_c_skips_the_grace_period(tmp_path):
    graph = write_graph(
        tmp_path,
        [{'name': 'deaf', 'command': ['bash', '-c', "trap '' INT; echo ready; sleep 60 & wait"]}],
        grace_period=30.0,
    )
    run = LaunchRun(graph, '--log-dir', str(tmp_path / 'logs'))
    assert run.wait_for(r'^\[deaf\] ready$'), run.text
    sent = time.monotonic()
    run.popen.send_signal(signal.SIGINT)
    assert run.wait_for('SIGINT: stopping the graph')
    time.sleep(0.3)
    run.popen.send_signal(signal.SIGINT)
    assert run.finish() == 0, run.text
    assert time.monotonic() - sent < 10.0  # far below the 30 s grace period
    assert "'deaf' still running: SIGTERM" in run.text
    assert group_gone(run.pids()['deaf'][0])


def test_children_do_not_outlive_a_killed_launcher(tmp_path):
    graph = write_graph(tmp_path, [{'name': 'polite', 'command': python_command(PYTHON_POLITE)}])
    run = LaunchRun(graph, '--log-dir', str(tmp_path / 'logs'))
    assert run.wait_for(r'^\[polite\] ready$'), run.text
    run.popen.kill()  # no chance to stop anything: the kernel's parent-death signal must
    run.finish()
    pid = run.pids()['polite'][0]
    deadline = time.monotonic() + 5.0
    while not group_gone(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert group_gone(pid)
