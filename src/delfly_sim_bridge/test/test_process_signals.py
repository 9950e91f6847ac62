"""The installed executables end cleanly on SIGINT and SIGTERM (real processes, real DDS).

Exit status 0, no traceback, the stop logged while the context was still valid, and the
record node's bag complete: rosbags (which needs the summary) reads it without repair.
"""

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

ament_index = pytest.importorskip('ament_index_python.packages')
from delfly_runtime.exit_status import EXIT_CONFIG  # noqa: E402
from delfly_sim_bridge.bag import BagReader  # noqa: E402
from rosbags.rosbag2 import Reader  # noqa: E402

pytestmark = pytest.mark.integration

SAMPLE = Path(__file__).resolve().parents[3] / 'bags' / 'sim_flight_40s'
SIGNALS = [signal.SIGINT, signal.SIGTERM]


def executable(name: str) -> str:
    prefix = ament_index.get_package_prefix('delfly_sim_bridge')
    path = Path(prefix) / 'lib' / 'delfly_sim_bridge' / name
    assert path.is_file(), f'{path}: run tools/setup'
    return str(path)


class Proc:
    """An installed node with its output in a file, so tests can poll it."""

    def __init__(self, tmp: Path, name: str, *params: str) -> None:
        self.log = tmp / f'{name}-{time.monotonic_ns()}.log'
        args = [executable(name), '--ros-args']
        for param in params:  # __ns:=... is a remap, everything else a parameter
            args += ['-r' if param.startswith('__') else '-p', param]
        env = dict(os.environ, RCUTILS_LOGGING_BUFFERED_STREAM='0', PYTHONUNBUFFERED='1')
        with self.log.open('w') as out:
            self.popen = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, env=env)

    def text(self) -> str:
        return self.log.read_text()

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(timeout=10)


def wait_for(condition, timeout: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return condition()


def recorded_topics(bag: Path) -> list[str]:
    try:
        info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    except (OSError, yaml.YAMLError, TypeError, KeyError):
        return []
    return [t['topic_metadata']['name'] for t in info['topics_with_message_count']]


def assert_clean_exit(proc: Proc, status: int, sig: signal.Signals) -> None:
    """Status 0, no traceback, and the node logged the stop (its context was still valid)."""
    text = proc.text()
    assert status == 0, text
    assert 'Traceback' not in text, text
    assert f'{sig.name} received: shutting down' in text, text


@pytest.fixture(scope='module')
def ended(tmp_path_factory):
    """All processes at once (start-up dominates): signalled, or ending by themselves.

    Returns name -> (Proc, exit status). Namespaces keep the nodes' topics apart; only the
    `sim_SIGTERM` one (default namespace) is recorded, by both record nodes.
    """
    tmp = tmp_path_factory.mktemp('procs')
    procs = {
        'sim_SIGTERM': Proc(tmp, 'sim_node', 'real_time_factor:=3.0'),
        'sim_SIGINT': Proc(tmp, 'sim_node', '__ns:=/b', 'publish_clock:=false'),
        'sim_max_time': Proc(
            tmp,
            'sim_node',
            '__ns:=/c',
            'publish_clock:=false',
            'real_time_factor:=0.0',
            'max_sim_time:=1.0',
        ),
        'replay_refused': Proc(tmp, 'replay_node', f'bag:={tmp / "missing"}'),
    }
    for sig in SIGNALS:
        procs[f'record_{sig.name}'] = Proc(
            tmp, 'record_node', f'output:={tmp / sig.name}', 'topics:=[proximity, odom]'
        )
        procs[f'replay_{sig.name}'] = Proc(
            tmp,
            'replay_node',
            f'bag:={SAMPLE}',
            'loop:=true',
            'publish_clock:=false',
            f'__ns:=/{sig.name.lower()}',
        )
    results = {}
    try:
        for sig in SIGNALS:
            bag = tmp / sig.name
            assert wait_for(lambda b=bag: len(recorded_topics(b)) == 2), procs[
                f'record_{sig.name}'
            ].text()
            assert wait_for(lambda s=sig: 'replaying' in procs[f'replay_{s.name}'].text())
        assert wait_for(lambda: 'simulator running' in procs['sim_SIGINT'].text())
        # The record nodes subscribe once they discover the topics; DDS then matches them to
        # the publisher, which on a loaded 2-core machine took over 0.7 s (0 of 5 messages
        # recorded in a CI run): 2 s, then at least 5 frames must be in each bag.
        time.sleep(2.0)
        for name in ('record_SIGINT', 'record_SIGTERM', 'replay_SIGINT', 'replay_SIGTERM'):
            assert procs[name].popen.poll() is None, procs[name].text()  # still running
        for name, proc in procs.items():  # records first, while the sim still publishes
            if name.startswith(('record', 'replay_SIG', 'sim_SIG')):
                proc.popen.send_signal(getattr(signal, name.rpartition('_')[2]))
                results[name] = (proc, proc.popen.wait(timeout=10))
        for name in ('sim_max_time', 'replay_refused'):
            results[name] = (procs[name], procs[name].popen.wait(timeout=20))
    finally:
        for proc in procs.values():
            proc.kill()
    return tmp, results


@pytest.mark.parametrize('sig', SIGNALS, ids=lambda s: s.name)
def test_record_node_ends_cleanly_with_a_complete_bag(sig, ended):
    tmp, results = ended
    bag = tmp / sig.name
    assert_clean_exit(*results[f'record_{sig.name}'], sig)
    with Reader(bag) as reader:  # needs the summary: fails on a bag that was not closed
        counts = {c.topic: 0 for c in reader.connections}
        for connection, _, _ in reader.messages():
            counts[connection.topic] += 1
        assert reader.message_count == sum(counts.values())
    assert set(counts) == {'/proximity', '/odom'}
    assert min(counts.values()) >= 5
    assert not BagReader(bag).truncated
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == sum(counts.values())  # final metadata, not the start one


@pytest.mark.parametrize('node', ['sim', 'replay'])
@pytest.mark.parametrize('sig', SIGNALS, ids=lambda s: s.name)
def test_sim_and_replay_nodes_end_cleanly(node, sig, ended):
    _, results = ended
    assert_clean_exit(*results[f'{node}_{sig.name}'], sig)


def test_sim_node_stops_at_max_sim_time(ended):
    proc, status = ended[1]['sim_max_time']
    text = proc.text()
    assert status == 0 and 'Traceback' not in text, text
    assert 'flight ended at sim time 1.0 s (max_sim_time)' in text, text


def test_refused_start_exits_ex_config_without_traceback(ended):
    proc, status = ended[1]['replay_refused']
    text = proc.text()
    assert status == EXIT_CONFIG and 'Traceback' not in text, text
    assert 'cannot start' in text, text
