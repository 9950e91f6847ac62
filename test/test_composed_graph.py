"""A composed vehicle (`delfly launch --compose`): the simulator, histogram, proximity,
learner and avoidance nodes in one process, seen from another over real DDS.

Seen from outside, the ROS graph is the one of separate processes: the same node names,
topics (histograms and estimates still published on DDS, though handed over inside the
process), parameters (from the config files, the graph and --set), services and one
diagnostics status per node; the learner saves its model at shutdown, as alone.
"""

from __future__ import annotations

import math

import pytest
from delfly_bringup.compose import compose_graph
from delfly_bringup.graph import apply_overrides, parse_graph
from delfly_runtime.qos import DIAGNOSTICS, RELIABLE
from diagnostic_msgs.msg import DiagnosticArray
from graph_helpers import Probe, RunningGraph, learning_processes
from rcl_interfaces.srv import GetParameters

from delfly_ssl_msgs.msg import DistanceEstimateArray, TextonHistogramArray
from delfly_ssl_msgs.srv import SaveModel

pytestmark = pytest.mark.integration

NODES = ('histogram', 'proximity', 'learner', 'avoidance')


def test_a_composed_vehicle_is_the_same_graph_from_outside(tmp_path) -> None:
    models = tmp_path / 'models'
    processes = learning_processes(models, {'real_time_factor': 2.0, 'seed': 3})
    processes[0]['parameters'].append({'in_flight_seconds': 3.0})
    processes[2]['respawn'] = True  # as the installed graphs' learner
    graph = parse_graph({'use_sim_time': True, 'processes': processes}, tmp_path / 'g.yaml')
    apply_overrides(graph, ['learner.k=3', 'avoidance.command_on_estimate=true'])
    graph = compose_graph(graph)
    assert [spec.name for spec in graph.processes] == ['vehicle']
    vehicle = graph.process('vehicle')
    assert [m.name for m in vehicle.members] == [*NODES, 'sim']
    assert vehicle.respawn and vehicle.required  # the learner's respawn: the whole vehicle's
    probe = Probe()
    histograms = probe.collect(TextonHistogramArray, 'textons/histograms', RELIABLE)
    estimates = probe.collect(DistanceEstimateArray, 'distance/estimates', RELIABLE)
    diagnostics = probe.collect(DiagnosticArray, 'diagnostics', DIAGNOSTICS)

    def trained() -> bool:
        return any(
            msg.training_samples > 0 and math.isfinite(e.distance)
            for msg in estimates[-3:]
            for e in msg.estimates
        )

    try:
        with RunningGraph(graph, tmp_path / 'logs') as running:
            assert probe.spin_until(trained, timeout=90), running.log()[-4000:]
            names = {
                f'{namespace.rstrip("/")}/{name}'
                for name, namespace in probe.node.get_node_names_and_namespaces()
            }
            assert {f'/{node}' for node in NODES} | {'/sim'} <= names
            reported = {status.name for msg in diagnostics for status in msg.status}
            assert set(NODES) <= reported, reported
            request = GetParameters.Request(names=['k', 'model_directory', 'executor'])
            values = probe.call(GetParameters, '/learner/get_parameters', request).values
            assert values[0].integer_value == 3  # --set, for the composed node too
            assert values[1].string_value == str(models)  # the graph's inline parameter
            assert values[2].string_value == 'group_threads'
            request = GetParameters.Request(names=['command_on_estimate', 'rate'])
            values = probe.call(GetParameters, '/avoidance/get_parameters', request).values
            assert values[0].bool_value and values[1].double_value == 10.0  # config file
            saved = probe.call(SaveModel, '/learner/save', SaveModel.Request(path='by_test.json'))
            assert saved.success, saved.message
            assert running.alive('vehicle'), running.log()[-3000:]
            # Outside subscribers get what the nodes hand each other inside the process.
            stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in histograms}
            assert len(stamps) == len(histograms) > 10
            assert {(m.header.stamp.sec, m.header.stamp.nanosec) for m in estimates} <= stamps
        log = running.log()
    finally:
        probe.close()
    assert running.status == 0, log[-3000:]
    assert (models / 'default' / 'by_test.json').is_file()  # in the vehicle's folder
    autosaved = list((models / 'default').glob('knn_clustered-*.json'))
    assert autosaved, log[-3000:]  # the learner's before_exit ran in the composed process
    assert 'saved' in log and '[vehicle]' in log and '[learner]' in log
