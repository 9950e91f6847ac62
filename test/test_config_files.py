"""Each shipped config file of every node holds exactly the node's parameter table (names,
defaults and their types), and its node key matches a namespaced node through the real
--params-file path (one value changed)."""

import dataclasses
import socket
from pathlib import Path

import pytest
import yaml
from delfly_bringup.view import view_node
from delfly_sim_bridge.sim import SimConfig
from delfly_ssl_learner.core.avoidance import AvoidanceConfig
from delfly_ssl_learner.core.proximity import NearCollisionDetector

from delfly_hw_bridge import bridge_node
from delfly_sim_bridge import record_node, replay_node, sim_node
from delfly_ssl_learner import avoidance_node, histogram_node, learner_node, proximity_node

pytestmark = pytest.mark.node

SRC = Path(__file__).resolve().parents[1] / 'src'
LEARNER = SRC / 'delfly_ssl_learner' / 'config'
SIM = SRC / 'delfly_sim_bridge' / 'config'
BRINGUP = SRC / 'delfly_bringup' / 'config'
HW = SRC / 'delfly_hw_bridge' / 'config'
SAMPLE_BAG = Path(__file__).resolve().parents[1] / 'bags' / 'sim_flight_40s'

CASES = [
    # (node module, node class, config file, parameter, shipped text, changed text)
    (avoidance_node, 'AvoidanceNode', LEARNER / 'avoidance.yaml', 'front_threshold', '1.5', '1.3'),
    (
        proximity_node,
        'ProximityNode',
        LEARNER / 'proximity.yaml',
        'trigger_distance',
        '0.5',
        '0.6',
    ),
    (histogram_node, 'HistogramNode', LEARNER / 'histogram.yaml', 'front_split', '0.5', '0.4'),
    (learner_node, 'LearnerNode', LEARNER / 'learner.yaml', 'default_speed', '0.55', '0.6'),
    (view_node, 'ViewNode', BRINGUP / 'view.yaml', 'full_scale', '3.0', '3.5'),
    (sim_node, 'SimNode', SIM / 'sim.yaml', 'speed', '0.55', '0.5'),
    (replay_node, 'ReplayNode', SIM / 'replay.yaml', 'rate', '1.0', '2.0'),
    (record_node, 'RecordNode', SIM / 'record.yaml', 'max_bag_duration', '0.0', '1.5'),
    (bridge_node, 'MavlinkBridgeNode', HW / 'bridge.yaml', 'heartbeat_timeout', '2.0', '2.5'),
]


def free_udp_port() -> int:
    """A UDP port nothing listens on now (the bridge binds its own, not the shipped 14550)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(('127.0.0.1', 0))
        return int(probe.getsockname()[1])


def start_arguments(cls: str, tmp_path: Path) -> list[str]:
    """What a node needs besides its file to start here: its files in tmp_path, no fixed ports."""
    return {
        # keep the test's model files and in-flight dictionaries out of the home folder
        'LearnerNode': ['-p', f'model_directory:={tmp_path}'],
        'HistogramNode': ['-p', f'dictionary_directory:={tmp_path}'],
        'ViewNode': ['-p', 'port:=0', '-p', 'http_port:=-1', '-p', "sim_node:=''"],
        'ReplayNode': ['-p', f'bag:={SAMPLE_BAG}'],
        'RecordNode': ['-p', f'output:={tmp_path / "bag"}', '-p', 'topics:=[odom]'],
        'MavlinkBridgeNode': ['-p', f'link:=udpin:127.0.0.1:{free_udp_port()}'],
    }.get(cls, [])


@pytest.mark.parametrize(
    ('module', 'cls', 'path', 'param', 'shipped', 'changed'),
    CASES,
    ids=[case[2].stem for case in CASES],
)
def test_config_file_lists_every_parameter_and_loads_under_a_namespace(
    ros_context, tmp_path, module, cls, path, param, shipped, changed
):
    text = path.read_text()
    # One node key: /**/<node name>, /** (any name), or /** holding <node name> (bridge.yaml).
    (key,) = document = yaml.safe_load(text)
    section = document[key]
    if 'ros__parameters' not in section:
        (name,) = section
        key, section = f'{key}/{name}', section[name]
    listed = section['ros__parameters']
    table = {p.name: p.default for p in module.PARAMS}
    assert listed == table
    assert {k: type(v) for k, v in listed.items()} == {k: type(v) for k, v in table.items()}
    assert f'{param}: {shipped}' in text
    edited = tmp_path / path.name
    edited.write_text(text.replace(f'{param}: {shipped}', f'{param}: {changed}'))
    args = ['--ros-args', '--params-file', str(edited), *start_arguments(cls, tmp_path)]
    node = getattr(module, cls)(context=ros_context, namespace='/delfly1', cli_args=args)
    try:
        if key != '/**':
            assert key == f'/**/{node.get_name()}'
        assert node.get_parameter(param).value == float(changed)
    finally:
        if cls in ('RecordNode', 'ViewNode'):
            node.close()  # the bag's summary; the view's servers
        node.destroy_node()


def test_the_paper_preset_names_table_parameters_with_their_types():
    """experiments/operating_point.py's paper preset holds no parameters of its own: each of
    its values is a parameter of the node's table, of the table's type, passes the table's
    validator, and differs from the default (the defaults are the measured ones)."""
    from delfly_bringup.experiments.operating_point import paper_parameters

    tables = {
        'histogram': histogram_node.PARAMS,
        'avoidance': avoidance_node.PARAMS,
        'learner': learner_node.PARAMS,
    }
    preset = paper_parameters()
    assert set(preset) <= set(tables)
    assert preset['avoidance'] == {
        'front_threshold': 1.2,
        'left_threshold': 1.5,
        'evasive_direction': 'random',
        'vision_turn_extra_deg': 0.0,
        'evasive_speed': 0.2,
    }
    assert preset['histogram']['in_flight_textons'] == 24
    assert (preset['histogram']['grid_columns'], preset['histogram']['grid_rows']) == (10, 7)
    for process, values in preset.items():
        specs = {spec.name: spec for spec in tables[process]}
        for name, value in values.items():
            spec = specs[name]  # KeyError: not a parameter of the node
            assert type(value) is type(spec.default), (process, name, value)
            assert spec.validate is None or spec.validate(value) is None, (process, name)
            assert value != spec.default, (process, name)


CORE_TABLES = [
    # (node module, core config dataclass, the fields the node exposes)
    (avoidance_node, AvoidanceConfig, [f.name for f in dataclasses.fields(AvoidanceConfig)]),
    (proximity_node, NearCollisionDetector, proximity_node.DETECTOR_PARAMS),
    (sim_node, SimConfig, sim_node.SIM_FIELDS),
]


@pytest.mark.parametrize(
    ('module', 'config', 'names'), CORE_TABLES, ids=[c[1].__name__ for c in CORE_TABLES]
)
def test_a_node_table_takes_defaults_types_and_descriptions_from_its_core_config(
    module, config, names
):
    fields = {f.name: f for f in dataclasses.fields(config)}
    specs = {spec.name: spec for spec in module.PARAMS}
    core = config()
    for name in names:
        spec, default = specs[name], getattr(core, name)
        assert spec.default == default and type(spec.default) is type(default), name
        assert spec.description == fields[name].metadata['description'], name


def test_the_learner_nodes_learner_parameters_are_the_core_learner_table():
    """core.learners.LEARNER_PARAMETERS is the one table: the node declares each parameter
    with its default, type, description and range, and passes each kind exactly its own
    (learner.yaml lists the node's table: test_config_file_lists_every_parameter_...), read-only
    exactly where the table says a parameter cannot change while the learner runs."""
    from delfly_ssl_learner.core.learners import ALL_LEARNER_PARAMETERS, LEARNER_PARAMETERS

    specs = {spec.name: spec for spec in learner_node.PARAMS}
    for parameter in ALL_LEARNER_PARAMETERS:
        spec = specs[parameter.name]
        assert spec.default == parameter.default, parameter.name
        assert type(spec.default) is type(parameter.default), parameter.name
        assert spec.description == parameter.description, parameter.name
        # Settable while running where the learner can apply it (k, label_weight, ...).
        assert spec.read_only is not parameter.run_time, parameter.name
        assert spec.validate == parameter.problem, parameter.name
    defaults = {spec.name: spec.default for spec in learner_node.PARAMS}
    for kind, table in LEARNER_PARAMETERS.items():
        config = learner_node.online_config({**defaults, 'learner': kind})
        assert config.learner_parameters == {p.name: p.default for p in table}, kind
    # The kind's own range, not only the widest one the shared parameter declares.
    with pytest.raises(Exception, match='capacity must lie within 2'):
        learner_node.online_config({**defaults, 'capacity': 1})
    assert learner_node.online_config({**defaults, 'learner': 'knn_fifo', 'capacity': 1})
