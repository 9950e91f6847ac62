"""Sample bag replay, loop time jumps, truncation, SIGKILL and record->read round trips."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from delfly_sim_bridge.bag import (
    BagReader,
    BagReadError,
    BagWriteError,
    BagWriter,
    ReplayConfigError,
    make_typestore,
    parse_remaps,
    playback_events,
    select_topics,
)
from delfly_sim_bridge.bag.sample import write_flight
from rosbags.highlevel import AnyReader

SAMPLE = Path(__file__).resolve().parents[3] / 'bags' / 'sim_flight_40s'


@pytest.fixture(scope='module')
def sample_reader():
    return BagReader(SAMPLE)


@pytest.mark.unit
def test_sample_bag_replays_message_for_message(sample_reader, tmp_path):
    # The committed bag is what the documented command regenerates, byte for byte.
    regenerated = tmp_path / 'again'
    write_flight(str(regenerated), 40.0, seed=1)
    replayed = list(playback_events(sample_reader, rate=1.0))
    expected = list(BagReader(regenerated).messages())
    assert len(replayed) == len(expected) == 5 * 400
    for event, message in zip(replayed, expected, strict=True):
        assert event.topic == message.topic.lstrip('/')
        assert event.clock_ns == message.log_time_ns
        assert event.data == message.data
    assert not sample_reader.truncated


@pytest.mark.unit
def test_sample_bag_content(sample_reader):
    store = make_typestore()
    images = [m for m in sample_reader.messages(['/camera/image_raw'])]
    image = store.deserialize_cdr(images[0].data, 'sensor_msgs/msg/Image')
    assert (image.width, image.height, image.encoding) == (128, 96, 'rgb8')
    ranges = [
        store.deserialize_cdr(m.data, 'sensor_msgs/msg/Range').range
        for m in sample_reader.messages(['/proximity'])
    ]
    assert np.isinf(ranges).any() and np.isfinite(ranges).any()  # REP-117 and near collisions


@pytest.mark.unit
def test_timing_rate_offset_selection_remap(sample_reader):
    events = list(
        playback_events(
            sample_reader,
            rate=2.0,
            start_offset_s=10.0,
            topics=['proximity'],
            remaps=parse_remaps(['/proximity:=ir/range']),
        )
    )
    assert {e.topic for e in events} == {'ir/range'}
    first = events[0].clock_ns
    assert first - sample_reader.start_ns == pytest.approx(10e9, abs=1e8)
    for event in events:
        assert event.due_s == pytest.approx((event.clock_ns - first) / 1e9 / 2.0)
    with pytest.raises(ReplayConfigError):
        parse_remaps(['no-separator'])
    with pytest.raises(ReplayConfigError):
        next(playback_events(sample_reader, rate=0.0))


@pytest.mark.unit
def test_loop_jumps_clock_back(sample_reader):
    events = list(playback_events(sample_reader, loop=True, max_loops=3, topics=['proximity']))
    jumps = [b for a, b in zip(events, events[1:], strict=False) if b.clock_ns < a.clock_ns]
    assert len(jumps) == 2
    assert all(j.clock_ns == sample_reader.start_ns for j in jumps)
    dues = [e.due_s for e in events]
    assert dues == sorted(dues)  # wall time keeps going forward
    assert {e.loop for e in events} == {0, 1, 2}


@pytest.mark.unit
def test_truncated_file_reads_up_to_the_damage(sample_reader, tmp_path):
    full = list(sample_reader.messages())
    source = SAMPLE / 'sim_flight_40s.mcap'
    cut = tmp_path / 'cut.mcap'
    data = source.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    reader = BagReader(cut)
    assert reader.truncated and reader.warnings
    partial = list(reader.messages())
    assert 0 < len(partial) < len(full)
    assert [m.data for m in partial] == [m.data for m in full[: len(partial)]]


@pytest.mark.unit
def test_garbage_is_a_clear_error(tmp_path):
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all' * 10)
    with pytest.raises(BagReadError):
        BagReader(junk)
    with pytest.raises(BagReadError):
        BagReader(tmp_path / 'missing')


def custom_messages(store):
    t = store.types
    stamp = t['builtin_interfaces/msg/Time'](sec=12, nanosec=500)
    header = t['std_msgs/msg/Header'](stamp=stamp, frame_id='camera')
    hist = t['delfly_ssl_msgs/msg/TextonHistogram'](
        region='front', num_patches=35, bins=np.full(24, 1 / 24, dtype=np.float32)
    )
    array = t['delfly_ssl_msgs/msg/TextonHistogramArray'](
        header=header, dictionary_id='abc123', histograms=[hist]
    )
    near = t['delfly_ssl_msgs/msg/NearCollision'](header=header, trigger_distance=0.5, speed=0.55)
    return array, near


@pytest.mark.unit
def test_record_read_round_trip_through_second_readers(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    store = make_typestore()
    array, near = custom_messages(store)
    bag = tmp_path / 'rec'
    with BagWriter(bag, store) as writer:
        writer.add_topic('/textons/histograms', 'delfly_ssl_msgs/msg/TextonHistogramArray')
        writer.add_topic('/near_collision', 'delfly_ssl_msgs/msg/NearCollision')
        for i in range(20):
            writer.write_message('/textons/histograms', 10**9 + i * 10**8, array)
            writer.write_message('/near_collision', 10**9 + i * 10**8 + 1, near)
    # rosbags (metadata.yaml + summary), message for message
    with AnyReader([bag], default_typestore=store) as reader:
        decoded = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert len(decoded) == 40
    assert decoded[0].histograms[0].region == 'front'
    assert decoded[1].trigger_distance == pytest.approx(0.5)
    # Foxglove's ros2msg/CDR decoder via the mcap library's own reader
    with (bag / 'rec.mcap').open('rb') as stream:
        items = list(
            make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
        )
    assert len(items) == 40
    _, channel, _, first = items[0]
    assert channel.topic == '/textons/histograms'
    assert first.dictionary_id == 'abc123'
    assert list(first.histograms[0].bins) == pytest.approx([1 / 24] * 24)
    assert items[1].decoded_message.speed == pytest.approx(0.55)


KILL_SCRIPT = """
import sys, time
sys.path.insert(0, {src!r})
from delfly_sim_bridge.bag import BagWriter
w = BagWriter({path!r}, chunk_size=4096)
w.add_topic('/blob', 'std_msgs/msg/String')
from delfly_sim_bridge.bag import make_typestore
store = w.typestore
i = 0
while True:
    w.write_message('/blob', i * 1000, store.types['std_msgs/msg/String'](data='x' * 500 + str(i)))
    i += 1
    if i == 200:
        print('ready', flush=True)
    if i > 200:
        time.sleep(0.001)
"""


@pytest.mark.integration
def test_sigkilled_recording_is_readable_up_to_last_chunk(tmp_path, killed_writer):
    bag = killed_writer(KILL_SCRIPT, tmp_path / 'killed', linger=0.2)
    assert (bag / 'metadata.yaml').is_file()
    reader = BagReader(bag)
    assert reader.truncated
    messages = list(reader.messages())
    assert len(messages) >= 150  # everything but the open chunk (~7 messages)
    assert [m.log_time_ns for m in messages] == [i * 1000 for i in range(len(messages))]
    shutil.rmtree(bag)


def _strings(writer: BagWriter, count: int, step_ns: int) -> None:
    string = writer.typestore.types['std_msgs/msg/String']
    writer.add_topic('/blob', 'std_msgs/msg/String')
    for i in range(count):
        writer.write_message('/blob', 10**9 + i * step_ns, string(data=f'{i:05d}' + 'x' * 500))


@pytest.mark.unit
@pytest.mark.parametrize(
    ('limits', 'files'),
    [({'max_bytes': 20_000}, 5), ({'max_duration_ns': 10**9}, 4)],
    ids=['size', 'duration'],
)
def test_a_split_bag_reads_back_whole_in_order(tmp_path, limits, files):
    bag = tmp_path / 'split'
    with BagWriter(bag, compression='none', **limits) as writer:
        _strings(writer, 200, 2 * 10**7)  # 200 messages of ~0.5 kB over 4 s
    names = sorted(p.name for p in bag.glob('*.mcap'))
    assert len(names) >= files and names[0] == 'split_0.mcap', names
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == [f'split_{i}.mcap' for i in range(len(names))]
    assert sum(f['message_count'] for f in info['files']) == 200 == info['message_count']
    if 'max_bytes' in limits:  # each file near the limit: at most one 1/8-size chunk over
        assert all((bag / n).stat().st_size < 20_000 * 1.25 + 2000 for n in names)
    else:  # each file spans less than the duration
        assert all(f['duration']['nanoseconds'] < 10**9 for f in info['files'])
    reader = BagReader(bag)
    store = make_typestore()
    datas = [
        store.deserialize_cdr(m.data, m.typename).data[:5] for m in reader.messages(['/blob'])
    ]
    assert datas == [f'{i:05d}' for i in range(200)]
    with AnyReader([bag], default_typestore=store) as second:  # rosbags reads it too
        assert sum(1 for _ in second.messages()) == 200


@pytest.mark.unit
def test_split_limits_must_not_be_negative(tmp_path):
    with pytest.raises(BagWriteError):
        BagWriter(tmp_path / 'x', max_bytes=-1)


@pytest.mark.unit
def test_topic_selection_plays_the_inputs_and_names_what_it_leaves_out(sample_reader):
    recorded = {**sample_reader.counts, '/near_collision': 12, '/distance/estimates': 300}
    inputs = ['camera/image_raw', 'proximity', 'odom', 'ground_truth/range']
    derived = ['near_collision', 'distance/estimates', 'textons/histograms']
    chosen = select_topics(recorded, inputs, ['camera/image_raw', 'proximity'], derived)
    assert sorted(chosen.played) == sorted(inputs)
    assert chosen.left_out == {
        'ground_truth/odom': 400,
        'near_collision': 12,
        'distance/estimates': 300,
    }
    assert chosen.missing == () and chosen.derived_played == ()
    assert sorted(chosen.wanted()) == sorted(inputs)
    # [all] (or nothing) plays every topic: the derived ones too, which the replay warns of.
    for every in (['all'], [''], []):
        whole = select_topics(recorded, every, ['proximity'], derived)
        assert whole.left_out == {} and whole.wanted() is None
        assert sorted(whole.derived_played) == ['distance/estimates', 'near_collision']
    # A bag without its camera and range sensor (or with them filtered out) lacks them.
    assert select_topics({'/odom': 400}, [], ['camera/image_raw', 'proximity']).missing == (
        'camera/image_raw',
        'proximity',
    )
    assert select_topics(recorded, ['odom'], ['proximity']).missing == ('proximity',)
