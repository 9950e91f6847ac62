"""The installed mavlink_bridge_node: a configuration error ends it with one line and status
EXIT_CONFIG (78), which the launcher does not respawn.

It used to print the reason and exit 0, so a launcher could not tell a refused start from a
clean stop.
"""

import subprocess
from pathlib import Path

import pytest

ament_index = pytest.importorskip('ament_index_python.packages')

pytestmark = pytest.mark.integration
EXIT_CONFIG = pytest.importorskip('delfly_runtime.exit_status').EXIT_CONFIG


def test_a_configuration_error_is_one_line_and_the_configuration_status():
    prefix = ament_index.get_package_prefix('delfly_hw_bridge')
    executable = Path(prefix) / 'lib' / 'delfly_hw_bridge' / 'mavlink_bridge_node'
    result = subprocess.run(
        [str(executable), '--ros-args', '-p', 'stamp_source:=bogus'],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == EXIT_CONFIG, result  # not respawned by the launcher
    output = (result.stdout + result.stderr).strip().splitlines()
    assert len(output) == 1 and 'cannot start: stamp_source' in output[0], output
    assert 'Traceback' not in result.stderr
