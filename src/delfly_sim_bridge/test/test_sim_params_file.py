"""config/sim.yaml names only parameters the sim node declares, with the declared types and
defaults, so a user who copies it gets what the file says."""

from pathlib import Path

import pytest
import rclpy
import yaml
from delfly_sim_bridge.sim_node import SimNode
from rclpy.context import Context

pytestmark = pytest.mark.node

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'sim.yaml'


def test_sim_yaml_matches_the_node_declarations() -> None:
    values = yaml.safe_load(CONFIG.read_text())['/**']['ros__parameters']
    context = Context()
    rclpy.init(context=context)
    try:
        node = SimNode(context=context)
        try:
            for name, value in values.items():
                assert node.has_parameter(name), f'{name} is not a sim node parameter'
                declared = node.get_parameter(name).value
                assert type(declared) is type(value), (name, declared, value)
                assert declared == value, f'{name}: file says {value}, node default {declared}'
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
