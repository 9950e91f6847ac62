"""Kinematics, proximity sensor, autopilot, contacts, determinism and disturbances."""

import math

import numpy as np
import pytest
from delfly_sim_bridge.sim import SimConfig, SimConfigError, SimError, Simulator

pytestmark = pytest.mark.unit

FLAT = {name: '#808080' for name in ('west', 'east', 'south', 'north', 'floor', 'ceiling')}


def fly_east(config: SimConfig, steps: int) -> list:
    sim = Simulator(config, seed=0)
    return [sim.step(0.1, command=(0.55, 0.0), render=False) for _ in range(steps)]


def test_proximity_fires_at_the_right_place():
    config = SimConfig(textures=dict(FLAT), start_x=2.0, start_y=2.0, start_yaw=0.0)
    frames = fly_east(config, 60)
    fired = [f for f in frames if math.isfinite(f.proximity_range)]
    assert fired, 'the sensor never fired'
    first = fired[0]
    # Hand computation: x = 2 + 0.055 k, the wall at x = 4, max range 0.6 m:
    # first k with 4 - (2 + 0.055 k) <= 0.6 is k = 26 -> x = 3.43, range 0.57
    assert first.x == pytest.approx(2.0 + 0.055 * 26)
    assert first.proximity_range == pytest.approx(0.57)
    for frame in frames:
        assert frame.ground_truth_range == pytest.approx(4.0 - frame.x)
        if frame.ground_truth_range > config.proximity_max_range:
            assert frame.proximity_range == math.inf
        else:
            assert frame.proximity_range == pytest.approx(frame.ground_truth_range)


def test_contact_stops_at_wall_and_counts_once():
    config = SimConfig(textures=dict(FLAT), start_x=2.0, start_y=2.0, start_yaw=0.0)
    frames = fly_east(config, 60)
    last = frames[-1]
    assert last.x == pytest.approx(4.0 - config.collision_radius)
    assert last.in_contact and last.forward_speed == 0.0
    assert last.collisions == 1


def test_autopilot_turns_after_trigger_and_stays_in_room():
    config = SimConfig(textures=dict(FLAT), start_yaw=0.4)
    sim = Simulator(config, seed=5)
    previous = None
    turns = 0
    for _ in range(1500):
        frame = sim.step(render=False)
        assert 0.0 < frame.x < 4.0 and 0.0 < frame.y < 4.0  # a point vehicle: may graze
        if frame.heading_changed:
            turns += 1
            assert previous.proximity_range <= config.autopilot_trigger_range
        elif previous is not None and previous.proximity_range <= config.autopilot_trigger_range:
            pytest.fail('no turn after a near collision')
        previous = frame
    assert turns >= 10
    assert frame.collisions == 0


def test_room_size_parameter():
    sim = Simulator(SimConfig(room_width=6.0, room_depth=6.0, textures=dict(FLAT)), seed=0)
    frame = sim.step(render=False)
    assert frame.ground_truth_range == pytest.approx(3.0 - 0.055)


def test_deterministic_for_a_seed():
    config = SimConfig(
        altitude_std=0.1, heading_noise_std=0.05, vibration_std_deg=1.0, image_noise_std=4.0
    )
    a, b, c = Simulator(config, 7), Simulator(config, 7), Simulator(config, 8)
    for _ in range(30):
        fa, fb, fc = a.step(), b.step(), c.step()
        assert np.array_equal(fa.image, fb.image)
        assert (fa.x, fa.y, fa.z, fa.yaw) == (fb.x, fb.y, fb.z, fb.yaw)
    assert not np.array_equal(fa.image, fc.image)


def test_disturbances_change_what_they_should():
    base = SimConfig(start_yaw=0.3)
    plain = Simulator(base, 2)
    altitude = Simulator(SimConfig(start_yaw=0.3, altitude_std=0.1, altitude_tau=1.0), 2)
    heading = Simulator(SimConfig(start_yaw=0.3, heading_noise_std=0.1), 2)
    vibration = Simulator(SimConfig(start_yaw=0.3, vibration_std_deg=2.0), 2)
    noise = Simulator(SimConfig(start_yaw=0.3, image_noise_std=5.0), 2)
    heights = []
    for _ in range(20):
        fp, fa, fh, fv, fn = (s.step() for s in (plain, altitude, heading, vibration, noise))
        heights.append(fa.z)
        assert fp.z == 1.0 and fh.z == 1.0
        assert (fv.x, fv.y, fv.yaw) == (fp.x, fp.y, fp.yaw)  # jitter moves only the camera
        assert not np.array_equal(fv.image, fp.image)
        diff = fn.image.astype(float) - fp.image
        assert 3.0 < diff.std() < 6.0
    assert fh.yaw != fp.yaw and not fh.heading_changed
    assert np.std(heights) > 0.02
    for _ in range(2000):
        altitude.step(render=False)
        heights.append(altitude.z)
    assert np.std(heights) == pytest.approx(0.1, rel=0.35)


def test_bad_input_is_refused_clearly():
    with pytest.raises(SimConfigError, match='room_width'):
        SimConfig(room_width=-1.0)
    with pytest.raises(SimConfigError, match='camera_height'):
        SimConfig(camera_height=3.0)
    with pytest.raises(SimConfigError, match='unknown'):
        SimConfig.from_dict({'room_widht': 4.0})
    sim = Simulator(SimConfig(textures=dict(FLAT)))
    with pytest.raises(SimError):
        sim.step(dt=0.0)
    with pytest.raises(SimError):
        sim.step(command=(float('nan'), 0.0))
    with pytest.raises(SimError):
        sim.step(command='fast')
    frame = sim.step(command=(99.0, -99.0), render=False)  # clamped, not refused
    assert frame.forward_speed <= sim.config.max_speed
    assert frame.yaw_rate == pytest.approx(-sim.config.max_yaw_rate)
