"""The learner as a process: it keeps what it learned across a kill and a restart.

Learner node in its own process (started by the project's launcher, respawned when it
dies); this test process feeds it histograms and a near collision over DDS, then kills it
with SIGKILL and checks that the respawned process reports the same training, loaded from
its autosave; a model saved under a name is loaded into a fresh process by the service.
Two namespaced learners sharing one model directory keep two models, each restarted from
its own.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from delfly_runtime.qos import DICTIONARY, RELIABLE, STATUS
from delfly_ssl_learner.core.textons import TextonDictionary as CoreTextonDictionary
from graph_helpers import Probe, RunningGraph
from std_srvs.srv import Trigger

from delfly_ssl_msgs.msg import (
    DistanceEstimateArray,
    LearnerStatus,
    NearCollision,
    TextonDictionary,
    TextonHistogram,
    TextonHistogramArray,
)
from delfly_ssl_msgs.srv import LoadModel, SaveModel

pytestmark = pytest.mark.integration

FRAMES = 30


def stamp(seconds: float) -> Time:
    return Time(sec=int(seconds), nanosec=int(round((seconds % 1) * 1e9)) % 1_000_000_000)


def histogram_array(
    seconds: float, distance: float, dictionary_id: str = 'integration-test'
) -> TextonHistogramArray:
    share = min(distance / 4.0, 1.0)
    bins = (1 - share) * np.linspace(1, 2, 8) + share * np.linspace(2, 1, 8)
    bins = (bins / bins.sum()).tolist()
    msg = TextonHistogramArray(dictionary_id=dictionary_id)
    msg.header.stamp = stamp(seconds)
    msg.histograms = [TextonHistogram(region='front', num_patches=70, bins=bins)]
    return msg


def estimates_pub_seen(probe: Probe) -> bool:
    """The learner's estimates publisher has matched this process's subscription."""
    return probe.node.count_publishers('distance/estimates') > 0


def learner_graph(tmp_path):
    return RunningGraph(
        [
            {
                'name': 'learner',
                'package': 'delfly_ssl_learner',
                'executable': 'learner_node',
                'parameters': {
                    'model_directory': str(tmp_path / 'models'),
                    'dictionary_id': 'integration-test',
                    'autosave_period': 0.5,
                    'status_period': 0.2,
                },
                'respawn': True,
                'respawn_delay': 0.5,
                'respawn_max': 2,
            }
        ],
        tmp_path / 'logs',
    )


def test_a_killed_learner_restarts_from_its_autosave(tmp_path) -> None:
    probe = Probe()
    statuses = probe.collect(LearnerStatus, 'learner/status', STATUS)
    histograms = probe.node.create_publisher(TextonHistogramArray, 'textons/histograms', RELIABLE)
    near = probe.node.create_publisher(NearCollision, 'near_collision', RELIABLE)
    estimates = probe.collect(DistanceEstimateArray, 'distance/estimates', RELIABLE)
    try:
        with learner_graph(tmp_path) as graph:
            assert probe.spin_until(lambda: histograms.get_subscription_count() > 0)
            assert probe.spin_until(lambda: near.get_subscription_count() > 0)
            # Volatile reliable topics only deliver once both ends have matched.
            assert probe.spin_until(lambda: estimates_pub_seen(probe), timeout=30)
            probe.spin_for(1.0)
            for index in range(FRAMES):  # a 20 Hz camera
                histograms.publish(histogram_array(1.0 + 0.1 * index, 2.1 - 0.055 * index))
                probe.spin_for(0.05)
            # Persistence is under test here, not delivery: whatever the learner received
            # (nearly all of it) is what it must still have after the kill.
            assert probe.spin_until(lambda: len(estimates) >= FRAMES - 10), len(estimates)
            probe.spin_for(0.5)
            collision = NearCollision(trigger_distance=0.5, speed=0.55)
            collision.header.stamp = stamp(3.95)
            near.publish(collision)
            assert probe.spin_until(
                lambda: statuses and statuses[-1].training_samples == len(estimates)
            ), ([s.training_samples for s in statuses[-3:]], len(estimates))
            learned = len(estimates)
            model = tmp_path / 'models' / 'default' / 'knn_clustered-integration-test.json'
            assert probe.spin_until(model.exists, timeout=10), 'no autosave'
            time.sleep(0.2)

            saved = probe.call(SaveModel, 'learner/save', SaveModel.Request(path='named.json'))
            assert saved.success, saved.message
            first_pid = graph.pid('learner')
            os.kill(first_pid, signal.SIGKILL)
            statuses.clear()
            assert probe.spin_until(
                lambda: graph.alive('learner') and graph.pid('learner') != first_pid
            ), graph.log()
            # The respawned process loaded the autosave: same samples, same near collisions.
            assert probe.spin_until(
                lambda: statuses and statuses[-1].training_samples == learned
            ), graph.log()
            assert statuses[-1].near_collisions == 1
            assert statuses[-1].dictionary_id == 'integration-test'

            reset = probe.call(Trigger, 'learner/reset', Trigger.Request())
            assert reset.success
            assert probe.spin_until(lambda: statuses and statuses[-1].training_samples == 0)
            loaded = probe.call(LoadModel, 'learner/load', LoadModel.Request(path='named.json'))
            assert loaded.success, loaded.message
            assert probe.spin_until(lambda: statuses and statuses[-1].training_samples == learned)
            refused = probe.call(LoadModel, 'learner/load', LoadModel.Request(path='../x.json'))
            assert not refused.success
        assert graph.status == 0, graph.log()
    finally:
        probe.close()


def announcement() -> TextonDictionary:
    """A real 8-texton dictionary, announced the way the histogram node does."""
    rng = np.random.default_rng(3)
    dictionary = CoreTextonDictionary(rng.integers(0, 256, (8, 5, 5, 3)).astype(np.float32))
    return TextonDictionary(
        dictionary_id=dictionary.dictionary_id,
        method='kmeans',
        source='in_flight',
        num_textons=8,
        patch_size=5,
        textons=dictionary.textons.ravel().tolist(),
    )


def two_vehicle_graph(tmp_path):
    return RunningGraph(
        [
            {
                'name': f'learner_{vehicle}',
                'package': 'delfly_ssl_learner',
                'executable': 'learner_node',
                'namespace': vehicle,
                'parameters': {
                    'model_directory': str(tmp_path / 'models'),  # one directory for both
                    'autosave_period': 0.5,
                    'status_period': 0.2,
                },
                'respawn': True,
                'respawn_delay': 0.5,
                'respawn_max': 2,
            }
            for vehicle in ('delfly1', 'delfly2')
        ],
        tmp_path / 'logs',
    )


def test_two_namespaced_learners_keep_two_models_and_restart_from_their_own(tmp_path) -> None:
    """Both learn from the latched textons/dictionary of their own namespace; /delfly1
    learns from 30 frames, /delfly2 from 16; each autosaves into its own vehicle folder, and
    a killed /delfly1 comes back with its own 30 samples, not the 16 of the other."""
    dictionary = announcement()
    frames = {'delfly1': 30, 'delfly2': 16}
    probe = Probe()
    io = {}
    for vehicle in frames:
        announce = probe.node.create_publisher(
            TextonDictionary, f'/{vehicle}/textons/dictionary', DICTIONARY
        )
        announce.publish(dictionary)  # latched: the learners start later and still get it
        io[vehicle] = {
            'announce': announce,
            'histograms': probe.node.create_publisher(
                TextonHistogramArray, f'/{vehicle}/textons/histograms', RELIABLE
            ),
            'near': probe.node.create_publisher(
                NearCollision, f'/{vehicle}/near_collision', RELIABLE
            ),
            'status': probe.collect(LearnerStatus, f'/{vehicle}/learner/status', STATUS),
        }
    models = {
        vehicle: tmp_path / 'models' / vehicle / f'knn_clustered-{dictionary.dictionary_id}.json'
        for vehicle in frames
    }

    def latest(vehicle):
        statuses = io[vehicle]['status']
        return statuses[-1] if statuses else None

    try:
        with two_vehicle_graph(tmp_path) as graph:
            for vehicle, count in frames.items():
                pubs = io[vehicle]
                assert probe.spin_until(lambda p=pubs: p['histograms'].get_subscription_count())
                assert probe.spin_until(lambda p=pubs: p['near'].get_subscription_count())
                assert probe.spin_until(
                    lambda v=vehicle: (
                        latest(v) and latest(v).dictionary_id == dictionary.dictionary_id
                    )
                ), graph.log()
                probe.spin_for(0.5)
                for index in range(count):
                    pubs['histograms'].publish(
                        histogram_array(
                            1.0 + 0.1 * index, 2.1 - 0.055 * index, dictionary.dictionary_id
                        )
                    )
                    probe.spin_for(0.05)
                probe.spin_for(0.5)
                collision = NearCollision(trigger_distance=0.5, speed=0.55)
                collision.header.stamp = stamp(1.0 + 0.1 * count)
                pubs['near'].publish(collision)
            learned = {}
            for vehicle in frames:
                assert probe.spin_until(
                    lambda v=vehicle: latest(v) and latest(v).training_samples > 0
                ), graph.log()
                learned[vehicle] = latest(vehicle).training_samples
                assert probe.spin_until(models[vehicle].exists, timeout=10), graph.log()
            # Delivery over DDS may drop a frame or two, never make the two equal.
            assert learned['delfly1'] > learned['delfly2'] >= 10, learned
            time.sleep(0.3)
            first_pid = graph.pid('learner_delfly1')
            os.kill(first_pid, signal.SIGKILL)
            io['delfly1']['status'].clear()
            assert probe.spin_until(
                lambda: (
                    graph.alive('learner_delfly1') and graph.pid('learner_delfly1') != first_pid
                )
            ), graph.log()
            assert probe.spin_until(
                lambda: (
                    latest('delfly1') and latest('delfly1').training_samples == learned['delfly1']
                )
            ), graph.log()
            assert latest('delfly1').dictionary_id == dictionary.dictionary_id
            # Its own autosave (the killed learner's folder lock died with it).
            own = f'REUSED the model this vehicle learned before, {models["delfly1"]}'
            assert probe.spin_until(lambda: own in graph.log(), timeout=5), graph.log()
            assert latest('delfly2').training_samples == learned['delfly2']
        assert graph.status == 0, graph.log()
    finally:
        probe.close()
    assert sorted(p.relative_to(tmp_path / 'models').as_posix() for p in models.values()) == [
        f'{vehicle}/knn_clustered-{dictionary.dictionary_id}.json' for vehicle in frames
    ]
    assert not list((tmp_path / 'models').rglob('*.refused-*'))
    assert 'ERROR' not in graph.log(), graph.log()
