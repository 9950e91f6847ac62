"""The emulator's process entry (`delfly_emulator`, bringup's: it flies the simulator) in this
process: its flags, and a short flight on a loopback UDP port that ends at --duration."""

import pytest

pytest.importorskip('delfly_sim_bridge.sim')

from delfly_bringup.emulator import SimulatorVehicle, main  # noqa: E402
from delfly_bringup.packages import executable_path  # noqa: E402

pytestmark = pytest.mark.unit


def test_the_emulator_flies_the_simulator_until_its_duration(capsys):
    with pytest.raises(SystemExit):
        main(['--help'])
    flags = capsys.readouterr().out
    for flag in ('--link', '--rate', '--image-format', '--dictionary', '--odometry', '--seed'):
        assert flag in flags
    assert main(['--link', 'udpin:127.0.0.1:0', '--rate', '20', '--duration', '0.5']) == 0


def test_the_simulator_vehicle_steps_and_renders():
    vehicle = SimulatorVehicle(seed=3)
    frame = vehicle.step(0.1, None)
    assert frame.image is not None and frame.image.shape == (96, 128, 3)
    assert frame.forward_speed > 0


def test_the_emulator_is_an_executable_of_bringup():
    assert executable_path('delfly_bringup', 'delfly_emulator').is_file()
