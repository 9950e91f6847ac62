"""A running learning graph survives the SIGKILL of any one of its nodes.

Simulator, histogram, proximity, learner and avoidance run as separate processes (the
project's launcher, every node `respawn: true`); this process kills each node once with
SIGKILL, in a seeded random order and at seeded random moments, and checks after each kill
that the killed node came back (a new pid that publishes its diagnostics again), that every
other node survived (same pid), and that the loop still runs end to end: histograms from the
simulator's images, estimates from the learner, cmd_vel from avoidance.
"""

from __future__ import annotations

import os
import random
import signal

import pytest
from delfly_runtime.qos import DIAGNOSTICS, RELIABLE
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from graph_helpers import Probe, RunningGraph

from delfly_ssl_msgs.msg import DistanceEstimateArray, TextonHistogramArray

pytestmark = pytest.mark.integration

SEED = 10
NODES = ('sim', 'histogram', 'proximity', 'learner', 'avoidance')


def processes(tmp_path) -> list[dict]:
    fast = {'diagnostics_period': 0.5}
    entries = [
        {
            'name': 'sim',
            'package': 'delfly_sim_bridge',
            'executable': 'sim_node',
            'parameters': {'use_sim_time': False, 'real_time_factor': 1.0, 'seed': 1},
        },
        {
            'name': 'histogram',
            'package': 'delfly_ssl_learner',
            'executable': 'histogram_node',
            'parameters': {'dictionary_directory': str(tmp_path / 'models')},
        },
        {'name': 'proximity', 'package': 'delfly_ssl_learner', 'executable': 'proximity_node'},
        {
            'name': 'learner',
            'package': 'delfly_ssl_learner',
            'executable': 'learner_node',
            'parameters': {'model_directory': str(tmp_path / 'models'), 'autosave_period': 0.5},
        },
        {
            'name': 'avoidance',
            'package': 'delfly_ssl_learner',
            'executable': 'avoidance_node',
            'parameters': {'vision_start_time': 0.0},
        },
    ]
    for entry in entries:
        if entry['name'] != 'sim':
            entry['parameters'] = {**fast, **entry.get('parameters', {})}
        entry.update(respawn=True, respawn_delay=0.5, respawn_max=2)
    return entries


def test_each_node_killed_at_a_random_moment_comes_back_and_the_others_survive(tmp_path):
    rng = random.Random(SEED)
    order = rng.sample(NODES, len(NODES))
    probe = Probe()
    histograms = probe.collect(TextonHistogramArray, 'textons/histograms', RELIABLE)
    estimates = probe.collect(DistanceEstimateArray, 'distance/estimates', RELIABLE)
    commands = probe.collect(Twist, 'cmd_vel', RELIABLE)
    diagnostics = probe.collect(DiagnosticArray, 'diagnostics', DIAGNOSTICS)

    def reporting(name: str) -> bool:
        return any(
            status.name.split(':')[0].strip('/') == name
            for array in diagnostics
            for status in array.status
        )

    def loop_runs() -> bool:
        """Fresh output at each stage of the loop since the lists were last cleared."""
        return len(histograms) >= 3 and len(estimates) >= 3 and len(commands) >= 3

    def clear() -> None:
        for received in (histograms, estimates, commands, diagnostics):
            received.clear()

    try:
        with RunningGraph(processes(tmp_path), tmp_path / 'logs', use_sim_time=True) as graph:
            assert probe.spin_until(
                lambda: loop_runs() and all(reporting(n) for n in NODES), timeout=60
            ), graph.log()
            for victim in order:
                probe.spin_for(rng.uniform(0.2, 2.0))  # a random moment of the flight
                pids = {name: graph.pid(name) for name in NODES}
                os.kill(pids[victim], signal.SIGKILL)
                assert probe.spin_until(
                    lambda v=victim, p=pids[victim]: graph.alive(v) and graph.pid(v) != p,
                    timeout=30,
                ), graph.log()
                clear()
                assert probe.spin_until(
                    lambda v=victim: reporting(v) and loop_runs(), timeout=60
                ), (victim, len(histograms), len(estimates), len(commands), graph.log())
                survivors = {n: graph.pid(n) for n in NODES if n != victim}
                assert survivors == {n: pids[n] for n in NODES if n != victim}, graph.log()
                assert all(graph.alive(n) for n in NODES), graph.log()
        assert graph.status == 0, graph.log()
    finally:
        probe.close()
