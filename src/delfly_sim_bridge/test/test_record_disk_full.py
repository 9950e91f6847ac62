"""A full disk under the writer and under the recorder, for real: a small tmpfs in a mount
namespace of its own (conftest's small_filesystem), real writes, real DDS.

Before: the recorder kept running after ENOSPC (an ERROR every 5 s), ended with a
traceback; started on a full disk it exited 1 with a chained traceback and left an empty
.mcap and a metadata.yaml.tmp. Now it stops at once, closes a readable bag, says so in one
line, exits EXIT_WRITE_FAILED, and leaves no empty file.
"""

import json
import os
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml
from delfly_sim_bridge.bag import BagReader
from delfly_sim_bridge.bag.sample import write_flight
from delfly_sim_bridge.record_node import EXIT_WRITE_FAILED
from mcap.reader import NonSeekingReader

pytestmark = pytest.mark.integration

FILL = 'dd if=/dev/zero of="{mount}/filler" bs=4k 2>/dev/null; true'
WRITE = """
import json, sys
from delfly_sim_bridge.bag.sample import write_flight
from delfly_sim_bridge.bag.writer import BagDiskError
try:
    write_flight(sys.argv[1], 20.0, 1, compression='none')
    print(json.dumps({'error': None}))
except BagDiskError as exc:
    print(json.dumps({'error': str(exc), 'messages': exc.messages}))
"""


def listing(root: Path) -> dict[str, int]:
    """Every file under root (relative name: size)."""
    return {str(p.relative_to(root)): p.stat().st_size for p in root.rglob('*') if p.is_file()}


def test_the_writer_closes_a_readable_bag_when_the_disk_fills(small_filesystem, tmp_path):
    disk = small_filesystem('1m')
    script = tmp_path / 'write.py'
    script.write_text(WRITE)
    out = tmp_path / 'out'
    done = disk.run(
        f'"{sys.executable}" "{script}" "{disk.mountpoint}/bag"; '
        f'cp -a "{disk.mountpoint}/bag" "{out}"'
    )
    assert done.returncode == 0, done.stderr
    outcome = json.loads(done.stdout)
    assert 'No space left on device' in outcome['error'], outcome
    assert 'recording stopped; the bag is closed with' in outcome['error']
    assert '\n' not in outcome['error'] and 'Traceback' not in done.stderr
    assert set(listing(out)) == {'bag.mcap', 'metadata.yaml'}  # no .tmp, nothing empty
    reader = BagReader(out)
    total = sum(reader.counts.values())
    assert total == outcome['messages'] > 20
    assert not reader.damage and not reader.warnings  # ended: a complete MCAP file
    with (out / 'bag.mcap').open('rb') as stream:  # and so for the mcap library too
        assert sum(1 for _ in NonSeekingReader(stream).iter_messages()) == total
    info = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == total and info['files'][0]['message_count'] == total
    assert {
        t['topic_metadata']['name']: t['message_count'] for t in info['topics_with_message_count']
    } == reader.counts
    # What it holds is the flight's beginning, message for message.
    write_flight(str(tmp_path / 'whole'), 20.0, 1, compression='none')
    recorded = [(m.topic, m.log_time_ns, m.data) for m in BagReader(tmp_path / 'whole').messages()]
    assert [(m.topic, m.log_time_ns, m.data) for m in reader.messages()] == recorded[:total]


def test_the_writer_leaves_nothing_on_a_disk_full_from_the_start(small_filesystem, tmp_path):
    disk = small_filesystem('256k')
    script = tmp_path / 'write.py'
    script.write_text(WRITE)
    done = disk.run(
        FILL.format(mount=disk.mountpoint)
        + f'; "{sys.executable}" "{script}" "{disk.mountpoint}/bag"; ls -A "{disk.mountpoint}"'
    )
    assert done.returncode == 0, done.stderr
    first, names = done.stdout.split('\n', 1)
    outcome = json.loads(first)
    assert outcome['messages'] == 0
    assert 'nothing was recorded, the bag was removed' in outcome['error']
    assert names.split() == ['filler']  # no bag directory, no .mcap, no metadata.yaml.tmp


def record_command(disk, tmp_path: Path, fill: bool) -> list[str]:
    """The recorder on the small disk; its status, log and bag copied out afterwards."""
    ament = pytest.importorskip('ament_index_python.packages')
    record = (
        Path(ament.get_package_prefix('delfly_sim_bridge')) / 'lib/delfly_sim_bridge/record_node'
    )
    out = tmp_path / 'out'
    out.mkdir()
    script = (
        (FILL.format(mount=disk.mountpoint) + '; ' if fill else '')
        + f'"{record}" --ros-args -p output:="{disk.mountpoint}/bag" -p topics:="[chatter]"'
        + f' -p compression:=none > "{out}/log" 2>&1; echo $? > "{out}/status"; '
        + f'ls -A "{disk.mountpoint}" > "{out}/names"; '
        + f'cp -a "{disk.mountpoint}/bag" "{out}/bag" 2>/dev/null; true'
    )
    return disk.command(script)


def run_recorder(context, command: list[str], out: Path, publish: bool) -> float:
    """Publish 4 kB strings at ~500 Hz until the recorder ends by itself; its run time."""
    import subprocess

    import rclpy
    from delfly_runtime.qos import RELIABLE
    from std_msgs.msg import String

    env = dict(os.environ, RCUTILS_LOGGING_BUFFERED_STREAM='0', PYTHONUNBUFFERED='1')
    node = rclpy.create_node('chatter_source', context=context)
    publisher = node.create_publisher(String, 'chatter', RELIABLE)
    started = time.monotonic()
    proc = subprocess.Popen(command, env=env)
    try:
        index = 0
        while proc.poll() is None and time.monotonic() - started < 90:
            if publish:
                publisher.publish(String(data=f'{index:06d}' + 'x' * 4000))
                index += 1
            time.sleep(0.002)
        assert proc.poll() is not None, 'the recorder kept running on a full disk'
        return time.monotonic() - started
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        node.destroy_node()


def reader_first(reader: BagReader) -> bytes:
    return next(reader.messages()).data


def test_the_recorder_stops_at_once_when_the_disk_fills(context, small_filesystem, tmp_path):
    disk = small_filesystem('1m')
    out = tmp_path / 'out'
    run_recorder(context, record_command(disk, tmp_path, fill=False), out, publish=True)
    log = (out / 'log').read_text()
    assert int((out / 'status').read_text()) == EXIT_WRITE_FAILED, log
    errors = [line for line in log.splitlines() if 'ERROR' in line]
    assert len(errors) == 1 and 'No space left on device' in errors[0], log
    assert 'recording stopped; the bag is closed with' in errors[0]
    assert 'Traceback' not in log
    assert (out / 'names').read_text().split() == ['bag']
    assert set(listing(out / 'bag')) == {'bag.mcap', 'metadata.yaml'}
    reader = BagReader(out / 'bag')
    counted = int(errors[0].split('closed with ')[1].split()[0])
    assert reader.counts == {'/chatter': counted} and counted > 100
    assert not reader.damage
    # CDR: the encapsulation, the length, then the text: in order, none twice, all whole.
    datas = [m.data[8:14] for m in reader.messages()]
    assert datas == sorted(datas) and len(set(datas)) == len(datas)
    assert Counter(len(m.data) for m in reader.messages()) == {len(reader_first(reader)): counted}


def test_the_recorder_started_on_a_full_disk_exits_in_one_line(
    context, small_filesystem, tmp_path
):
    disk = small_filesystem('256k')
    out = tmp_path / 'out'
    run_recorder(context, record_command(disk, tmp_path, fill=True), out, publish=False)
    log = (out / 'log').read_text()
    assert int((out / 'status').read_text()) == EXIT_WRITE_FAILED, log
    assert [line for line in log.splitlines() if 'ERROR' in line and 'No space' in line]
    assert len([line for line in log.splitlines() if line.strip()]) == 1, log
    assert 'Traceback' not in log and 'nothing was recorded, the bag was removed' in log
    assert (out / 'names').read_text().split() == ['filler']  # no empty .mcap, no .tmp
