"""Malformed CDR on the learner's histogram topic: one line in its log, with a count.

The learner runs as a process of its own (the project's launcher). This process publishes
serialized TextonHistogramArray messages whose `histograms` sequence claims a million
entries: the middleware's C type support refuses each before any Python code sees it, and
writes `sequence size exceeds remaining buffer` with fprintf for every one (issue 20: 1,605
lines). The node runtime's stderr throttle (delfly_runtime.native_stderr) lets the first
through and sums the repeats up in one line; the learner still estimates good frames.
"""

from __future__ import annotations

import pytest
from builtin_interfaces.msg import Time
from delfly_runtime.qos import RELIABLE
from graph_helpers import Probe, RunningGraph
from rclpy.serialization import serialize_message

from delfly_ssl_msgs.msg import DistanceEstimateArray, TextonHistogram, TextonHistogramArray

pytestmark = pytest.mark.integration

FLOOD = 1000
DICTIONARY = '0123456789abcdef'
LINE = 'sequence size exceeds remaining buffer'


def malformed() -> bytes:
    """A histogram array whose sequence length (bytes 28..31 of its CDR) says 1,000,000."""
    msg = TextonHistogramArray(dictionary_id='x')
    msg.histograms = [TextonHistogram(region='front', num_patches=1, bins=[0.5, 0.5])]
    raw = bytearray(serialize_message(msg))
    assert raw[28:32] == (1).to_bytes(4, 'little')  # encapsulation, header, id, then the length
    raw[28:32] = (1_000_000).to_bytes(4, 'little')
    return bytes(raw)


def good(stamp: int) -> TextonHistogramArray:
    msg = TextonHistogramArray(dictionary_id=DICTIONARY)
    msg.header.stamp = Time(sec=stamp)
    msg.histograms = [TextonHistogram(region='front', num_patches=2, bins=[0.5, 0.5])]
    return msg


def test_a_flood_of_malformed_cdr_is_one_line_with_a_count(tmp_path) -> None:
    processes = [
        {
            'name': 'learner',
            'package': 'delfly_ssl_learner',
            'executable': 'learner_node',
            'parameters': {
                'model_directory': str(tmp_path / 'models'),
                'dictionary_id': DICTIONARY,
            },
        }
    ]
    probe = Probe()
    histograms = probe.node.create_publisher(TextonHistogramArray, 'textons/histograms', RELIABLE)
    estimates = probe.collect(DistanceEstimateArray, 'distance/estimates', RELIABLE)
    try:
        with RunningGraph(processes, tmp_path / 'logs') as graph:
            assert probe.spin_until(lambda: histograms.get_subscription_count() > 0, 60)
            bad = malformed()
            for index in range(FLOOD):
                histograms.publish(bad)
                if index % 100 == 0:
                    probe.spin_for(0.01)
            for second in range(1, 6):
                histograms.publish(good(second))
            assert probe.spin_until(lambda: len(estimates) == 5, timeout=30), graph.log()
            assert graph.alive('learner')
        log = (tmp_path / 'logs' / 'learner.log').read_text()
        lines = log.splitlines()
        plain = [line for line in lines if line == LINE]
        summaries = [line for line in lines if line.startswith('[delfly_runtime]')]
        print(f'{FLOOD} malformed messages: {len(plain)} plain lines, summaries {summaries}')
        assert len(plain) == 1, log[-2000:]
        assert len(summaries) == 1 and LINE in summaries[0], summaries
        left_out = int(summaries[0].split()[1])
        assert FLOOD // 2 <= left_out <= FLOOD - 1  # the middleware may drop some itself
    finally:
        probe.close()
