"""The dictionary made in flight, end to end: simulator, histogram, proximity and learner as
separate processes over real DDS (the project's launcher).

The histogram node runs in its default mode: it learns its dictionary from the first seconds
of the simulated room's images, saves it, announces it on `textons/dictionary`, and only
then publishes histograms; the learner trains on them, and its status ends up carrying the
in-flight dictionary's id with training samples.
"""

from __future__ import annotations

import pytest
from delfly_runtime.qos import DICTIONARY, STATUS
from delfly_ssl_learner.core.textons import IN_FLIGHT_FILE, load_dictionary
from graph_helpers import Probe, RunningGraph

from delfly_ssl_msgs.msg import LearnerStatus, TextonDictionary

pytestmark = pytest.mark.integration

SECONDS = 3.0  # of image stamps the dictionary is learned from


def test_the_learner_trains_with_the_dictionary_learned_in_flight(tmp_path) -> None:
    config = '$(find-pkg-share delfly_ssl_learner)/config'
    processes = [
        {
            'name': 'histogram',
            'package': 'delfly_ssl_learner',
            'executable': 'histogram_node',
            'parameters': [
                f'{config}/histogram.yaml',
                {'dictionary_directory': str(tmp_path / 'models'), 'in_flight_seconds': SECONDS},
            ],
        },
        {
            'name': 'proximity',
            'package': 'delfly_ssl_learner',
            'executable': 'proximity_node',
            'parameters': f'{config}/proximity.yaml',
        },
        {
            'name': 'learner',
            'package': 'delfly_ssl_learner',
            'executable': 'learner_node',
            'parameters': [
                f'{config}/learner.yaml',
                {'model_directory': str(tmp_path / 'models')},
            ],
        },
        {
            'name': 'sim',
            'package': 'delfly_sim_bridge',
            'executable': 'sim_node',
            'parameters': {'use_sim_time': False, 'real_time_factor': 4.0, 'seed': 3},
        },
    ]
    probe = Probe()
    statuses = probe.collect(LearnerStatus, 'learner/status', STATUS)
    dictionaries = probe.collect(TextonDictionary, 'textons/dictionary', DICTIONARY)
    try:
        with RunningGraph(processes, tmp_path / 'logs', use_sim_time=True) as graph:
            assert probe.spin_until(lambda: dictionaries, timeout=90), graph.log()
            announced = dictionaries[-1]
            assert announced.source == 'in_flight' and announced.num_textons == 48

            def trained() -> bool:
                return bool(
                    statuses
                    and statuses[-1].dictionary_id == announced.dictionary_id
                    and statuses[-1].training_samples > 0
                )

            assert probe.spin_until(trained, timeout=120), (
                [(s.dictionary_id, s.training_samples) for s in statuses[-3:]],
                graph.log(),
            )
            assert all(graph.alive(name) for name in ('histogram', 'proximity', 'learner'))
        saved = load_dictionary(tmp_path / 'models' / 'default' / IN_FLIGHT_FILE)
        assert saved.dictionary_id == announced.dictionary_id
        assert saved.parameters['seconds'] == SECONDS and saved.method == 'kmeans'
        log = (tmp_path / 'logs' / 'histogram.log').read_text()
        assert 'LEARNING a new in-flight dictionary' in log
        assert f'dictionary {saved.dictionary_id}: LEARNED in flight and frozen' in log
    finally:
        probe.close()
