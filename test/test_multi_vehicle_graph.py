"""Three vehicles in one graph: the installed graphs/multi_vehicle.yaml, every node a process of
its own over real DDS (the project's launcher).

Each DelFly (delfly1-3, three rooms) learns its own dictionary, trains its own learner and
gets estimates on its own namespaced topics; each simulator's time stays on its vehicle's
`clock` (nothing on /clock); each learner writes its model under its vehicle's folder, made
with that vehicle's dictionary.
"""

from __future__ import annotations

import math

import pytest
from delfly_bringup.graph import find_graph, load_graph
from delfly_runtime.qos import CLOCK, DICTIONARY, RELIABLE, STATUS
from delfly_ssl_learner.core.model_file import load_model
from delfly_ssl_learner.core.textons import IN_FLIGHT_FILE, load_dictionary
from graph_helpers import Probe, RunningGraph
from rosgraph_msgs.msg import Clock

from delfly_ssl_msgs.msg import DistanceEstimateArray, LearnerStatus, TextonDictionary

pytestmark = pytest.mark.integration

VEHICLES = ('delfly1', 'delfly2', 'delfly3')


def test_three_vehicles_learn_estimate_and_save_each_on_their_own(tmp_path) -> None:
    models, dictionaries = tmp_path / 'models', tmp_path / 'dictionaries'
    graph = load_graph(
        find_graph('multi_vehicle'),
        {
            'model_directory': str(models),
            'dictionary_directory': str(dictionaries),
            'in_flight_seconds': '2.0',
            'rate': '1.5',
        },
    )
    probe = Probe()
    estimates = {
        v: probe.collect(DistanceEstimateArray, f'/{v}/distance/estimates', RELIABLE)
        for v in VEHICLES
    }
    statuses = {v: probe.collect(LearnerStatus, f'/{v}/learner/status', STATUS) for v in VEHICLES}
    announced = {
        v: probe.collect(TextonDictionary, f'/{v}/textons/dictionary', DICTIONARY)
        for v in VEHICLES
    }
    clocks = {v: probe.collect(Clock, f'/{v}/clock', CLOCK) for v in VEHICLES}
    shared_clock = probe.collect(Clock, '/clock', CLOCK)

    def trained(vehicle: str) -> bool:
        return bool(
            announced[vehicle]
            and statuses[vehicle]
            and statuses[vehicle][-1].dictionary_id == announced[vehicle][-1].dictionary_id
            and statuses[vehicle][-1].training_samples > 0
            and any(
                math.isfinite(e.distance) for msg in estimates[vehicle][-3:] for e in msg.estimates
            )
        )

    try:
        with RunningGraph(graph, tmp_path / 'logs') as running:
            ok = probe.spin_until(lambda: all(trained(v) for v in VEHICLES), timeout=70)
            assert ok, (
                {
                    v: (len(estimates[v]), [s.training_samples for s in statuses[v][-1:]])
                    for v in VEHICLES
                },
                running.log()[-4000:],
            )
            assert all(running.alive(p.name) for p in graph.processes), running.log()[-4000:]
        log = running.log()
    finally:
        probe.close()
    assert running.status == 0, log[-3000:]
    # Each vehicle ran on its own clock; nothing published the shared /clock.
    assert not shared_clock
    assert all(len(clocks[v]) > 20 for v in VEHICLES)
    # Three rooms, three dictionaries, three models, each in its vehicle's folder.
    ids = {v: announced[v][-1].dictionary_id for v in VEHICLES}
    assert len(set(ids.values())) == 3
    for vehicle in VEHICLES:
        assert {msg.learner for msg in estimates[vehicle]} == {'knn_clustered'}
        saved = load_dictionary(dictionaries / vehicle / IN_FLIGHT_FILE)
        assert saved.dictionary_id == ids[vehicle]
        model_path = models / vehicle / f'knn_clustered-{ids[vehicle]}.json'
        assert model_path.is_file(), (sorted(map(str, models.rglob('*'))), log[-3000:])
        model = load_model(model_path)
        assert model.dictionary_id == ids[vehicle]
        assert min(learner.training_samples for learner in model.learners.values()) > 0
    assert sorted(p.name for p in models.iterdir()) == list(VEHICLES)  # nothing else, no default
