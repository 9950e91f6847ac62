"""The damaged-bag corpus: for any single damaged byte range, every intact chunk is read
(>= 99 % of the messages in chunks the damage does not touch), no message that differs from
the recorded one is passed on, and the skipped chunks are reported; for zstd, lz4 and
uncompressed chunks. Also through repair_bag and the replay node's diagnostics."""

import os
import time
from collections import Counter

import pytest
from delfly_sim_bridge.bag import BagReader, BagReadError
from delfly_sim_bridge.bag.damage import KINDS, crashed_copy, layout_of, random_range, score
from delfly_sim_bridge.bag.mcap_scan import ZSTD_ERRORS
from delfly_sim_bridge.bag.repair import main as repair_main
from delfly_sim_bridge.bag.sample import write_flight
from rosbags.rosbag2 import Reader

pytestmark = pytest.mark.node

COMPRESSIONS = ('zstd', 'lz4', 'none')
RANDOM_SEEDS = range(8)


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp('corpus')
    made = {}
    for compression in COMPRESSIONS:
        made[compression] = root / compression
        write_flight(str(made[compression]), duration=10.0, seed=1, compression=compression)
    return made


def check(result, summary_intact: bool) -> None:
    assert result.corrupted == 0, 'a damaged message was passed on'
    assert result.intact > 0
    assert result.fraction >= 0.99, f'{result.recovered}/{result.intact} intact recovered'
    if summary_intact:  # the chunk index says exactly which chunks were lost
        assert result.skipped_chunks == result.damaged_chunks
    elif result.damaged_chunks:
        assert result.skipped_chunks >= 1
    if result.damaged_chunks:
        assert any('skipped' in w for w in result.warnings), result.warnings


@pytest.mark.parametrize('compression', COMPRESSIONS)
@pytest.mark.parametrize('kind', sorted(KINDS))
def test_every_intact_chunk_is_recovered_and_nothing_corrupted(bags, tmp_path, compression, kind):
    result = score(bags[compression], KINDS[kind], tmp_path)
    check(result, summary_intact=kind not in ('truncated at 60 %',))
    assert result.warnings, 'damage was not reported'
    if kind in (
        'bit flip in a chunk',
        'bad byte in a chunk',
        'chunk length field',
        'chunk opcode zeroed',
    ):
        assert result.damaged_chunks == 1 and result.skipped_chunks == 1


@pytest.mark.parametrize('compression', COMPRESSIONS)
@pytest.mark.parametrize('seed', RANDOM_SEEDS)
def test_random_damage_anywhere(bags, tmp_path, compression, seed):
    layout = layout_of(next(bags[compression].glob('*.mcap')))
    result = score(bags[compression], random_range(seed), tmp_path)
    # a random range may hit the summary; then the chunk index cannot be used
    check(result, summary_intact=False)
    assert layout.chunks  # the corpus has chunks to lose


def test_an_intact_bag_reports_nothing(bags):
    for bag in bags.values():
        reader = BagReader(bag)
        assert not reader.truncated and not reader.warnings
        assert reader.skipped_chunks == 0 and reader.lost_messages == 0
        assert sum(reader.counts.values()) == 500


def test_both_zstd_bindings_errors_are_caught():
    import zstandard

    # the mcap library's binding raises zstandard.backend_c.ZstdError (the crash)
    assert any(issubclass(zstandard.ZstdError, error) for error in ZSTD_ERRORS)


def bad_byte_copy(bags, tmp_path, compression='zstd'):
    return score(bags[compression], KINDS['bad byte in a chunk'], tmp_path), tmp_path / compression


def test_repair_copies_every_intact_message_and_says_what_it_skipped(bags, tmp_path, capsys):
    result, damaged = bad_byte_copy(bags, tmp_path / 'in')
    assert result.skipped_chunks == 1
    out = tmp_path / 'repaired'
    assert repair_main([str(damaged), str(out), '--quiet']) == 0
    text = capsys.readouterr().out
    assert '1 damaged chunk(s) skipped' in text and 'messages lost: 35' in text, text
    repaired = BagReader(out)
    assert not repaired.truncated
    assert sum(repaired.counts.values()) == result.recovered == result.intact
    original = {(m.topic, m.log_time_ns): m.data for m in BagReader(bags['zstd']).messages()}
    for message in repaired.messages():
        assert original[(message.topic, message.log_time_ns)] == message.data


def test_replay_node_plays_a_damaged_bag_and_counts_it_in_diagnostics(bags, tmp_path):
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    rclpy = pytest.importorskip('rclpy')
    from delfly_runtime.qos import RELIABLE
    from delfly_sim_bridge.replay_node import ReplayNode
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    result, damaged = bad_byte_copy(bags, tmp_path)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=100 + (os.getpid() + 37) % 100)
    executor = SingleThreadedExecutor(context=ctx)
    try:
        replay = ReplayNode(
            context=ctx,
            parameter_overrides=[
                Parameter('bag', value=str(damaged)),
                Parameter('rate', value=20.0),
            ],
        )
        probe = rclpy.create_node('probe', context=ctx)
        diagnostics = []
        probe.create_subscription(DiagnosticArray, 'diagnostics', diagnostics.append, RELIABLE)
        executor.add_node(replay)
        executor.add_node(probe)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not (replay.pending is None and diagnostics):
            executor.spin_once(timeout_sec=0.02)
        assert replay.pending is None, 'replay did not finish'
        assert replay.published == result.recovered
        values = {kv.key: kv.value for kv in diagnostics[-1].status[0].values}
        assert values['skipped_chunks'] == '1' and values['lost_messages'] == '35'
        assert diagnostics[-1].status[0].level == b'\x01'  # WARN
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=ctx)


def test_a_fifo_or_directory_is_refused_not_waited_on(tmp_path):
    from delfly_sim_bridge.bag import BagReadError

    fifo = tmp_path / 'bag.mcap'
    os.mkfifo(fifo)
    with pytest.raises(BagReadError, match='not a regular file'):
        BagReader(fifo)


@pytest.mark.parametrize('compression', COMPRESSIONS)
def test_a_crashed_bag_with_its_first_chunk_damaged_keeps_every_intact_chunk(
    bags, tmp_path, compression
):
    """Cut short (no summary) and the chunk defining every channel damaged: the channels
    of the recorder's file come from metadata.yaml (its channel ids follow that order).
    Before: 'not a readable MCAP file', 0 messages; repair_bag exit 1."""
    crashed, intact = crashed_copy(bags[compression], tmp_path)
    assert sum(intact.values()) > 200
    reader = BagReader(crashed)
    got = Counter((m.topic, m.log_time_ns, m.data) for m in reader.messages())
    assert got == intact  # every intact message, and nothing else
    assert reader.skipped_chunks >= 1 and reader.lost_messages is None  # no summary to count
    assert any('come from metadata.yaml' in w for w in reader.warnings), reader.warnings
    assert any(d.truncated for d in reader.damage)
    repaired = tmp_path / 'repaired'
    assert repair_main([str(crashed), str(repaired), '--quiet']) == 0
    again = Counter((m.topic, m.log_time_ns, m.data) for m in BagReader(repaired).messages())
    assert again == intact
    with Reader(repaired) as rosbags:  # complete: the summary-based reader reads it
        assert rosbags.message_count == sum(intact.values())


def test_channels_are_taken_from_metadata_only_for_the_projects_writer(bags, tmp_path):
    """Another writer's channel ids need not follow metadata.yaml: left unnamed, counted."""
    crashed, intact = crashed_copy(bags['none'], tmp_path)
    mcap = next(crashed.glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    at = data.index(b'delfly_sim_bridge')
    data[at : at + 17] = b'another_writer_17'
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagReadError, match='not a readable MCAP file'):
        BagReader(crashed)  # no channel record left at all
