"""Each shipped config file holds exactly the node's declared defaults, and its node key
matches a namespaced node through the real --params-file path (one value changed)."""

from pathlib import Path

import pytest
import yaml

from delfly_ssl_learner import avoidance_node, histogram_node, learner_node, proximity_node

CONFIG = Path(__file__).resolve().parents[1] / 'config'

CASES = [
    # (node module, node class, file and node name, parameter, shipped text, changed text)
    (avoidance_node, 'AvoidanceNode', 'avoidance', 'front_threshold', '1.2', '1.3'),
    (proximity_node, 'ProximityNode', 'proximity', 'trigger_distance', '0.5', '0.6'),
    (histogram_node, 'HistogramNode', 'histogram', 'front_split', '0.5', '0.4'),
    (learner_node, 'LearnerNode', 'learner', 'default_speed', '0.55', '0.6'),
]


@pytest.mark.parametrize(('module', 'cls', 'name', 'param', 'shipped', 'changed'), CASES)
def test_config_file_lists_every_parameter_and_loads_under_a_namespace(
    context, tmp_path, module, cls, name, param, shipped, changed
):
    text = (CONFIG / f'{name}.yaml').read_text()
    listed = yaml.safe_load(text)[f'/**/{name}']['ros__parameters']
    assert listed == {p.name: p.default for p in module.PARAMS}
    assert f'{param}: {shipped}' in text
    edited = tmp_path / f'{name}.yaml'
    edited.write_text(text.replace(f'{param}: {shipped}', f'{param}: {changed}'))
    args = ['--ros-args', '--params-file', str(edited)]
    if name == 'learner':  # keep the test's model files out of the home folder
        args += ['-p', f'model_directory:={tmp_path}']
    if name == 'histogram':  # and its in-flight dictionaries
        args += ['-p', f'dictionary_directory:={tmp_path}']
    node = getattr(module, cls)(context=context, namespace='/delfly1', cli_args=args)
    try:
        assert node.get_parameter(param).value == float(changed)
    finally:
        node.destroy_node()
