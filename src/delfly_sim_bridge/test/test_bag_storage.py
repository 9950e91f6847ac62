"""rosbag2's storage forms: MCAP (the project's writer, and rosbags'), sqlite3, and zstd file
or message compression (rosbags' writer, an independent implementation), each read message
for message as the same flight; storage_identifier decides; what is not supported is one
line; damage in the compressed forms is counted, never passed on. Also the replay plan,
repair and the replay node over them."""

import os
import shutil
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml
from delfly_sim_bridge.bag import BagReader, BagReadError, playback_events, unplayable
from delfly_sim_bridge.bag.repair import main as repair_main
from delfly_sim_bridge.bag.sample import write_flight
from rosbags.rosbag2 import Reader, Writer
from rosbags.typesys import Stores, get_typestore

FORMS = {  # name: (storage, compression mode, writer)
    'ours': ('mcap', 'none', 'project'),
    'mcap': ('mcap', 'none', 'rosbags'),
    'mcap-file': ('mcap', 'file', 'rosbags'),
    'mcap-message': ('mcap', 'message', 'rosbags'),
    'sqlite3': ('sqlite3', 'none', 'rosbags'),
    'sqlite3-file': ('sqlite3', 'file', 'rosbags'),
    'sqlite3-message': ('sqlite3', 'message', 'rosbags'),
}


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    """The same 4 s flight (200 messages) in every form."""
    root = tmp_path_factory.mktemp('forms')
    for name, (storage, mode, writer) in FORMS.items():
        write_flight(
            str(root / name), 4.0, 3, storage=storage, compression_mode=mode, writer=writer
        )
    return {name: root / name for name in FORMS}


def keys(reader: BagReader) -> Counter:
    return Counter((m.topic, m.typename, m.log_time_ns, m.data) for m in reader.messages())


@pytest.mark.node
@pytest.mark.parametrize('name', sorted(FORMS))
def test_every_form_reads_as_the_same_flight(flights, name):
    """Before: every form but MCAP refused ('does not start with the MCAP magic'), and a
    message-compressed MCAP passed on its compressed bytes as messages."""
    storage, mode, _ = FORMS[name]
    with BagReader(flights['ours']) as ours, BagReader(flights[name]) as reader:
        assert keys(reader) == keys(ours) and sum(keys(ours).values()) == 200
        assert (reader.storage, reader.compression_mode) == (
            storage,
            '' if mode == 'none' else mode,
        )
        assert reader.counts == ours.counts and reader.topics == ours.topics
        assert (reader.start_ns, reader.end_ns) == (ours.start_ns, ours.end_ns)
        assert set(reader.formats.values()) == {'cdr'}
        assert reader.ros_distro == ('jazzy' if name == 'ours' else 'rosbags')
        assert not reader.damage and not reader.warnings and reader.lost_messages == 0
        # schemas come with the bag (sqlite3: its message_definitions table)
        assert set(reader.schemas) == set(ours.schemas)


@pytest.mark.node
def test_a_file_compressed_bag_is_decompressed_into_a_private_folder_and_removed(flights):
    reader = BagReader(flights['sqlite3-file'])
    (copy,) = reader._storage_files
    assert copy.is_file() and copy.name == 'sqlite3-file.db3'
    assert copy.parent != flights['sqlite3-file']
    reader.close()
    assert not copy.parent.exists()


@pytest.mark.node
def test_bare_storage_files_are_read_by_their_first_bytes(flights, tmp_path):
    for name, pattern in (('sqlite3', '*.db3'), ('mcap-file', '*.zstd'), ('ours', '*.mcap')):
        (file,) = flights[name].glob(pattern)
        bare = tmp_path / file.name
        shutil.copy(file, bare)
        with BagReader(bare) as reader, BagReader(flights['ours']) as ours:
            assert keys(reader) == keys(ours), name


def rewrite_metadata(bag: Path, target: Path, **changes) -> Path:
    shutil.copytree(bag, target)
    path = target / 'metadata.yaml'
    info = yaml.safe_load(path.read_text())
    info['rosbag2_bagfile_information'].update(changes)
    path.write_text(yaml.safe_dump(info))
    return target


@pytest.mark.node
def test_storage_identifier_decides_and_unsupported_forms_are_one_line(flights, tmp_path):
    cases = {
        'storage': ({'storage_identifier': 'hdf5'}, "storage 'hdf5' is not supported"),
        'lz4': (
            {'compression_mode': 'FILE', 'compression_format': 'lz4'},
            "compression format 'lz4' is not supported",
        ),
        'mode': ({'compression_mode': 'STORAGE'}, "compression mode 'storage' is not supported"),
        'says sqlite3': ({'storage_identifier': 'sqlite3'}, 'not a readable sqlite3 bag'),
    }
    for name, (changes, message) in cases.items():
        bag = rewrite_metadata(flights['ours'], tmp_path / name, **changes)
        with pytest.raises(BagReadError, match=message) as caught:
            BagReader(bag)
        assert '\n' not in str(caught.value), name


@pytest.mark.node
def test_damage_in_the_compressed_forms_is_counted_never_passed_on(flights, tmp_path):
    with BagReader(flights['ours']) as ours:
        recorded = keys(ours)
    # A zstd-compressed MCAP file cut short (its first chunk, of rosbags' 1 MB, is whole).
    cut = shutil.copytree(flights['mcap-file'], tmp_path / 'cut')
    (file,) = cut.glob('*.zstd')
    file.write_bytes(file.read_bytes()[: file.stat().st_size * 9 // 10])
    with BagReader(cut) as reader:
        got = keys(reader)
        assert 0 < sum(got.values()) < 200 and not got - recorded
        assert reader.damage and any('zstd stream' in w for w in reader.warnings)
    # One message of a message-compressed bag damaged: that one refused and counted.
    bad = shutil.copytree(flights['sqlite3-message'], tmp_path / 'bad')
    (db,) = bad.glob('*.db3')
    import sqlite3

    with sqlite3.connect(db) as connection:
        connection.execute("UPDATE messages SET data = x'28b52ffd0000ffff' WHERE id = 7")
    with BagReader(bad) as reader:
        got = keys(reader)
        assert sum(got.values()) == 199 and not got - recorded
        assert reader.lost_messages == 1
    # A truncated database: a clear error, or the rows before the damage.
    broken = shutil.copytree(flights['sqlite3'], tmp_path / 'broken')
    (db,) = broken.glob('*.db3')
    db.write_bytes(db.read_bytes()[: db.stat().st_size // 3])
    try:
        reader = BagReader(broken)
    except BagReadError as exc:
        assert 'not a readable sqlite3 bag' in str(exc) and '\n' not in str(exc)
    else:
        got = keys(reader)
        assert not got - recorded and reader.damage


@pytest.mark.node
def test_repair_writes_any_readable_form_as_a_complete_mcap_bag(flights, tmp_path):
    for name in ('sqlite3', 'sqlite3-file', 'mcap-message'):
        out = tmp_path / name
        assert repair_main([str(flights[name]), str(out), '--quiet']) == 0
        with BagReader(out) as repaired, BagReader(flights['ours']) as ours:
            assert repaired.storage == 'mcap' and keys(repaired) == keys(ours)
        with Reader(out) as rosbags:
            assert rosbags.message_count == 200


@pytest.mark.node
def test_topics_of_another_serialization_format_are_not_played(tmp_path):
    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(tmp_path / 'mixed', version=9) as bag:  # sqlite3
        cdr = bag.add_connection('/a', 'std_msgs/msg/String', typestore=store)
        other = bag.add_connection(
            '/b', 'std_msgs/msg/String', typestore=store, serialization_format='wrong_format'
        )
        message = store.serialize_cdr(
            store.types['std_msgs/msg/String'](data='x'), 'std_msgs/msg/String'
        )
        for stamp in range(5):
            bag.write(cdr, stamp, message)
            bag.write(other, stamp, b'not cdr')
    with BagReader(tmp_path / 'mixed') as reader:
        assert reader.formats == {'/a': 'cdr', '/b': 'wrong_format'}
        assert unplayable(reader) == {'/b': 'wrong_format'}
        assert [e.topic for e in playback_events(reader)] == ['a'] * 5


@pytest.mark.node
@pytest.mark.parametrize('name', ['sqlite3', 'sqlite3-file', 'mcap-file', 'mcap-message'])
def test_the_replay_node_plays_every_form(flights, name):
    rclpy = pytest.importorskip('rclpy')
    from delfly_runtime.qos import SENSOR_DATA
    from delfly_sim_bridge.replay_node import ReplayNode
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Range

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=100 + (os.getpid() + 53) % 100)
    executor = SingleThreadedExecutor(context=ctx)
    try:
        probe = rclpy.create_node('probe', context=ctx)
        ranges = []
        probe.create_subscription(Range, 'proximity', ranges.append, SENSOR_DATA)
        replay = ReplayNode(
            context=ctx,
            parameter_overrides=[
                Parameter('bag', value=str(flights[name])),
                Parameter('rate', value=4.0),
                Parameter('delay', value=1.0),  # the probe matches first
            ],
        )
        executor.add_node(probe)
        executor.add_node(replay)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and replay.pending is not None:
            executor.spin_once(timeout_sec=0.02)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        assert replay.pending is None and replay.published == 200
        assert len(ranges) >= 35  # 40 recorded; best effort
        assert ranges[0].header.frame_id == 'proximity'  # decoded: CDR, not zstd bytes
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=ctx)
