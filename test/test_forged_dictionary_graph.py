"""A forged `textons/dictionary` announcement does not stop a running learning graph.

Simulator, histogram, proximity and learner nodes run as separate processes (the project's
launcher, the simulator as the clock). Once estimates flow, this process announces a
dictionary of its own: self-consistent (its fingerprint is its textons'), latched, as any
participant of the domain could. Before, the learner switched to it at once and refused
every genuine histogram (estimates fell from 200 per 10 s to 0); the learner now switches
only when histograms of an announced dictionary arrive in numbers while the current one's
stop (docs/trust.md), so the estimates keep flowing and the stranger's message is
counted and said in `diagnostics`.
"""

from __future__ import annotations

import numpy as np
import pytest
from delfly_runtime.qos import DIAGNOSTICS, DICTIONARY, RELIABLE
from delfly_ssl_learner.core.textons import TextonDictionary as CoreDictionary
from diagnostic_msgs.msg import DiagnosticArray
from graph_helpers import CONFIG, Probe, RunningGraph, diagnostic_values

from delfly_ssl_msgs.msg import DistanceEstimateArray, TextonDictionary, TextonHistogramArray

pytestmark = pytest.mark.integration

WINDOW_S = 10.0  # wall seconds of frames counted after the forged announcement


def forged_announcement() -> TextonDictionary:
    """A dictionary nobody in the graph uses, announced the way the histogram node does."""
    textons = np.random.default_rng(7).integers(0, 256, (24, 5, 5, 3)).astype(np.float32)
    forged = CoreDictionary(textons, method='kmeans')
    return TextonDictionary(
        dictionary_id=forged.dictionary_id,
        method='kmeans',
        source='in_flight',
        num_textons=24,
        patch_size=5,
        textons=forged.textons.ravel().tolist(),
    )


def stamp_key(msg: object) -> tuple[int, int]:
    stamp = msg.header.stamp  # type: ignore[attr-defined]
    return stamp.sec, stamp.nanosec


def test_a_forged_announcement_does_not_stop_the_estimates(tmp_path) -> None:
    processes = [
        {
            'name': 'histogram',
            'package': 'delfly_ssl_learner',
            'executable': 'histogram_node',
            'parameters': [f'{CONFIG}/histogram.yaml', {'dictionary_mode': 'file'}],
        },
        {
            'name': 'proximity',
            'package': 'delfly_ssl_learner',
            'executable': 'proximity_node',
            'parameters': f'{CONFIG}/proximity.yaml',
        },
        {
            'name': 'learner',
            'package': 'delfly_ssl_learner',
            'executable': 'learner_node',
            'parameters': [
                f'{CONFIG}/learner.yaml',
                {'model_directory': str(tmp_path / 'models'), 'diagnostics_period': 0.5},
            ],
        },
        {
            'name': 'sim',
            'package': 'delfly_sim_bridge',
            'executable': 'sim_node',
            'parameters': {'use_sim_time': False, 'real_time_factor': 1.0, 'seed': 3},
        },
    ]
    probe = Probe()
    histograms = probe.collect(TextonHistogramArray, 'textons/histograms', RELIABLE)
    estimates = probe.collect(DistanceEstimateArray, 'distance/estimates', RELIABLE)
    diagnostics = probe.collect(DiagnosticArray, 'diagnostics', DIAGNOSTICS)
    announcer = probe.node.create_publisher(TextonDictionary, 'textons/dictionary', DICTIONARY)
    try:
        with RunningGraph(processes, tmp_path / 'logs', use_sim_time=True) as graph:
            assert probe.spin_until(lambda: len(estimates) >= 20, timeout=90), graph.log()
            forged = forged_announcement()
            announcer.publish(forged)
            first = len(histograms)
            probe.spin_for(WINDOW_S)
            window = histograms[first:]
            estimated = {stamp_key(msg) for msg in estimates}
            answered = sum(stamp_key(msg) in estimated for msg in window)
            assert len(window) >= 50, (len(window), graph.log())
            share = answered / len(window)
            print(f'forged announcement: {answered} of {len(window)} frames estimated')
            assert share >= 0.95, (answered, len(window), graph.log())

            def said() -> bool:
                for array in diagnostics:
                    values = diagnostic_values(array).get('learner', {})
                    if int(values.get('dictionary_announcements_held', '0')) >= 1:
                        return True
                return False

            assert probe.spin_until(said, timeout=10), graph.log()
            assert graph.alive('learner')
    finally:
        probe.close()
