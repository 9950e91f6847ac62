"""Repair tool: a SIGKILLed recording becomes a bag rosbags and the mcap reader accept."""

import pytest
from delfly_sim_bridge.bag import BagReader, BagWriter, make_typestore
from delfly_sim_bridge.bag.repair import main, repair
from mcap.exceptions import McapError
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

# Writes two topics (one custom type) without pause until killed; small chunks so that many
# are complete and one is open at the kill.
KILL_SCRIPT = """
import sys
sys.path.insert(0, {src!r})
from delfly_sim_bridge.bag import BagWriter
w = BagWriter({path!r}, chunk_size=2048)
w.add_topic('/text', 'std_msgs/msg/String')
w.add_topic('/near_collision', 'delfly_ssl_msgs/msg/NearCollision')
t = w.typestore.types
i = 0
while True:
    w.write_message('/text', i * 1000, t['std_msgs/msg/String'](data='m' * 300 + str(i)))
    near = t['delfly_ssl_msgs/msg/NearCollision'](
        header=t['std_msgs/msg/Header'](
            stamp=t['builtin_interfaces/msg/Time'](sec=i, nanosec=7), frame_id='ir'
        ),
        trigger_distance=0.5,
        speed=0.01 * i,
    )
    w.write_message('/near_collision', i * 1000 + 1, near)
    i += 1
    if i == 300:
        print('ready', flush=True)
"""


@pytest.fixture(scope='module')
def killed_bag(tmp_path_factory, killed_writer):
    # Killed mid-way: the writer never pauses.
    return killed_writer(KILL_SCRIPT, tmp_path_factory.mktemp('kill') / 'killed')


@pytest.mark.integration
def test_killed_bag_needs_repair(killed_bag):
    # The premise: only BagReader reads the killed bag; the other readers need the end.
    assert BagReader(killed_bag).truncated
    with pytest.raises(ReaderError), Reader(killed_bag) as reader:
        list(reader.messages())
    with (killed_bag / 'killed.mcap').open('rb') as stream, pytest.raises(McapError):
        list(make_reader(stream).iter_messages())


@pytest.mark.integration
def test_repaired_bag_equals_readable_prefix(killed_bag, tmp_path, capsys):
    damaged = BagReader(killed_bag)
    prefix = list(damaged.messages())
    assert len(prefix) >= 550  # 600 written at "ready", minus the open chunk (~12)
    out = tmp_path / 'repaired'
    assert main([str(killed_bag), str(out)]) == 0
    text = capsys.readouterr().out
    counts = {t: sum(m.topic == t for m in prefix) for t in ('/text', '/near_collision')}
    assert f'/text [std_msgs/msg/String]: {counts["/text"]} messages' in text
    assert 'damage in killed.mcap: readable up to byte' in text

    store = make_typestore()
    # rosbags: metadata.yaml + summary, deserialised with the typestore
    with Reader(out) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == damaged.topics
        assert reader.message_count == len(prefix)
        got = list(reader.messages())
    assert len(got) == len(prefix)
    for (connection, stamp, raw), want in zip(got, prefix, strict=True):
        assert (connection.topic, stamp, bytes(raw)) == (want.topic, want.log_time_ns, want.data)
        msg = store.deserialize_cdr(raw, connection.msgtype)
        expected = store.deserialize_cdr(want.data, want.typename)
        if connection.topic == '/text':
            assert msg.data == expected.data
        else:
            assert (msg.header.stamp.sec, msg.header.frame_id, msg.speed) == (
                expected.header.stamp.sec,
                'ir',
                expected.speed,
            )
    # the mcap library's summary-based reader, same messages and the recorded schemas
    with (out / 'repaired.mcap').open('rb') as stream:
        mcap = make_reader(stream)
        summary = mcap.get_summary()
        assert summary is not None and summary.statistics.message_count == len(prefix)
        items = list(mcap.iter_messages(log_time_order=False))
    assert [(c.topic, m.log_time, m.data) for _, c, m in items] == [
        (p.topic, p.log_time_ns, p.data) for p in prefix
    ]
    assert {s.name: (s.encoding, s.data) for s in summary.schemas.values()} == damaged.schemas
    # and the repaired bag is not damaged any more
    assert not BagReader(out).truncated


@pytest.mark.unit
def test_undamaged_bag_is_copied_and_errors_are_clear(tmp_path, capsys):
    store = make_typestore()
    source = tmp_path / 'good'
    with BagWriter(source, store) as writer:
        writer.add_topic('/a', 'std_msgs/msg/String')
        for i in range(5):
            writer.write_message('/a', 10 + i, store.types['std_msgs/msg/String'](data=str(i)))
    report = repair(source, tmp_path / 'copy')
    assert report.counts == {'/a': 5} and report.damage == []
    assert 'not damaged' in report.summary()
    assert main([str(source), str(tmp_path / 'copy')]) == 1  # refuses to overwrite
    assert main([str(tmp_path / 'missing'), str(tmp_path / 'other')]) == 1
    assert 'repair failed' in capsys.readouterr().err
