"""The sim node describes its parameters as SimConfig does (test/test_config_files.py checks
the table's defaults and types against it), and a bad parameter ends the installed sim_node
through the node runtime: one line on stderr and status EXIT_CONFIG (78), which the launcher
does not respawn."""

import subprocess
from pathlib import Path

import pytest

ament_index = pytest.importorskip('ament_index_python.packages')
from delfly_runtime.exit_status import EXIT_CONFIG  # noqa: E402
from delfly_sim_bridge.sim import SimConfig  # noqa: E402
from delfly_sim_bridge.sim_node import SIM_FIELDS, SimNode  # noqa: E402


@pytest.mark.node
def test_the_running_node_describes_its_parameters_as_simconfig_does(ros_context):
    node = SimNode(context=ros_context)
    try:
        for name in SIM_FIELDS:
            described = node.describe_parameter(name).description
            assert described == SimConfig.__dataclass_fields__[name].metadata['description']
        assert node.get_parameter('room_width').value == SimConfig().room_width
    finally:
        node.destroy_node()


def sim_node(*params: str) -> subprocess.CompletedProcess:
    prefix = ament_index.get_package_prefix('delfly_sim_bridge')
    executable = Path(prefix) / 'lib' / 'delfly_sim_bridge' / 'sim_node'
    args = [str(executable), '--ros-args']
    for param in params:
        args += ['-p', param]
    return subprocess.run(args, capture_output=True, text=True, timeout=60)


@pytest.mark.integration
@pytest.mark.parametrize(
    ('param', 'reason'),
    [
        ('image_width:=1', 'image_width'),  # refused by SimConfig.validate
        ('speed:=1', 'speed'),  # an integer for a double parameter
        ('cmd_vel_timeout:=0.0', 'cmd_vel_timeout'),  # refused by the table's validator
        ('jpeg_quality:=120', 'jpeg_quality'),  # the troubles (sim/troubles.py)
        ('proximity_kind:=radar', 'proximity_kind'),
        ('light_gradient:=1.5', 'light_gradient'),
        ('range_miss_prob:=1', 'range_miss_prob'),  # an integer for a double parameter
    ],
)
def test_a_bad_sim_parameter_is_one_line_and_the_configuration_status(param, reason):
    result = sim_node(param)
    assert result.returncode == EXIT_CONFIG, result
    output = (result.stdout + result.stderr).strip().splitlines()
    assert len(output) == 1 and 'cannot start' in output[0] and reason in output[0], output
    assert 'Traceback' not in result.stderr
