"""The troubles of a real camera and range sensor: each does what it says, is off by default,
draws from its own stream (switching one on changes no other draw) and is deterministic per
seed; the presets parse and bad values are refused."""

import math

import numpy as np
import pytest
from delfly_sim_bridge.sim import SimConfig, SimConfigError, Simulator
from delfly_sim_bridge.sim.troubles import (
    MIXES,
    TROUBLE_FIELDS,
    TROUBLES,
    blur_kernel,
    colour_gains,
    jpeg_round_trip,
    trouble_names,
    trouble_values,
    troubles_on,
)

pytestmark = pytest.mark.unit

GREY = {name: '#808080' for name in ('west', 'east', 'south', 'north', 'floor', 'ceiling')}


def flight(steps: int, seed: int = 3, render: bool = True, **values):
    sim = Simulator(SimConfig.from_dict(values), seed)
    return sim, [sim.step(render=render) for _ in range(steps)]


def test_every_trouble_is_off_by_default():
    assert troubles_on(SimConfig()) == {}
    sim, frames = flight(5)
    renderer = sim.renderer
    for frame in frames:  # the camera delivers the rendering itself
        expected = renderer.render(frame.x, frame.y, frame.z, frame.camera_yaw)
        assert np.array_equal(frame.image, expected)
        assert frame.odometry_speed == frame.forward_speed
    for name, values in TROUBLES.items():
        assert set(values) <= set(TROUBLE_FIELDS), name
        assert troubles_on(SimConfig.from_dict(values)), name


def test_presets_parse_and_unknown_names_are_refused():
    assert trouble_names('real') == MIXES['real']
    assert trouble_names('light, jpeg') == ('light', 'jpeg')
    assert trouble_names(['blur', 'blur']) == ('blur',)
    assert trouble_names('') == trouble_names('none') == ()
    assert trouble_values('jpeg') == {'jpeg_quality': 50}
    real = trouble_values('real')
    for name in MIXES['real']:
        assert TROUBLES[name].items() <= real.items()
    with pytest.raises(SimConfigError, match='unknown trouble .fog.*light'):
        trouble_names('light,fog')


@pytest.mark.parametrize(
    ('values', 'field'),
    [
        ({'light_gain': 0.0}, 'light_gain'),
        ({'light_gradient': 1.0}, 'light_gradient'),
        ({'light_drift_std': -0.1}, 'light_drift_std'),
        ({'colour_temperature_k': 500.0}, 'colour_temperature_k'),
        ({'motion_blur_fraction': 1.5}, 'motion_blur_fraction'),
        ({'jpeg_quality': 101}, 'jpeg_quality'),
        ({'jpeg_quality': 50.0}, 'jpeg_quality'),
        ({'speed_leg_std': 0.9}, 'speed_leg_std'),
        ({'range_miss_prob': -0.1}, 'range_miss_prob'),
        ({'range_false_rate': math.inf}, 'range_false_rate'),
        ({'proximity_kind': 'radar'}, 'proximity_kind'),
    ],
)
def test_bad_trouble_values_are_refused(values, field):
    with pytest.raises(SimConfigError, match=field):
        SimConfig.from_dict(values)


def test_a_global_gain_scales_the_image():
    _, clean = flight(3)
    _, dim = flight(3, light_gain=0.5)
    for a, b in zip(clean, dim, strict=True):
        ratio = b.image.astype(float).sum() / a.image.astype(float).sum()
        assert ratio == pytest.approx(0.5, abs=0.01)
        assert (a.x, a.yaw) == (b.x, b.yaw)


def test_the_gain_drifts_and_steps():
    sim, _ = flight(0, light_drift_std=0.3, light_drift_tau=5.0)
    gains = []
    for _ in range(3000):
        sim.step(render=False)
        gains.append(math.log(sim.image_troubles.scene_gain))
    assert np.std(gains) == pytest.approx(0.3, rel=0.4)
    sim, _ = flight(0, light_step_interval=10.0, light_step_std=0.4)
    levels = []
    for _ in range(3000):  # 300 s: about 30 steps
        sim.step(render=False)
        levels.append(sim.image_troubles.step_level)
    steps = np.count_nonzero(np.diff(levels))
    assert 15 <= steps <= 50
    assert np.std(levels) == pytest.approx(0.4, rel=0.4)


def test_the_light_gradient_darkens_one_side_of_the_room():
    # Brightness falls towards +x: the east wall is darker than the west wall.
    common = {'textures': dict(GREY), 'start_x': 2.0, 'start_y': 2.0, 'camera_yaw_offset_deg': 0.0}
    east = Simulator(SimConfig(**common, light_gradient=0.6, start_yaw=0.0), 0).step(
        command=(0.0, 0.0)
    )
    west = Simulator(SimConfig(**common, light_gradient=0.6, start_yaw=math.pi), 0).step(
        command=(0.0, 0.0)
    )
    assert west.image.mean() > 110 and east.image.mean() < 70
    assert west.image.mean() == pytest.approx(128, abs=8)


def test_colour_temperature_tints_a_grey_wall():
    gains = colour_gains(3000.0)
    assert gains[0] > 1.0 > gains[2]
    assert float(np.dot([0.299, 0.587, 0.114], gains)) == pytest.approx(1.0, abs=1e-5)
    assert np.allclose(colour_gains(6500.0), 1.0)
    frame = flight(1, textures=dict(GREY), colour_temperature_k=3000.0)[1][0]
    red, _, blue = frame.image.reshape(-1, 3).mean(0)
    assert red > 1.5 * blue


def test_auto_exposure_brings_a_dark_scene_back():
    _, frames = flight(60, light_gain=0.3, auto_exposure_tau=0.5)
    assert frames[0].image.mean() < 40  # before the exposure has reacted
    assert np.mean([f.image.mean() for f in frames[-10:]]) == pytest.approx(110, abs=15)


def test_motion_blur_smooths_a_share_of_the_frames():
    _, clean = flight(300, render=True)
    sim, blurred = flight(300, motion_blur_fraction=0.33, motion_blur_px=4.0)
    changed = [not np.array_equal(a.image, b.image) for a, b in zip(clean, blurred, strict=True)]
    assert 0.22 < np.mean(changed) < 0.45

    def detail(image):
        return np.abs(np.diff(image.astype(float), axis=1)).mean()

    for a, b, was in zip(clean, blurred, changed, strict=True):
        assert (a.x, a.y, a.yaw) == (b.x, b.y, b.yaw)  # the path is the same
        if was:
            assert detail(b.image) < detail(a.image)
    kernel = blur_kernel(4.0, 0.3)
    assert kernel.sum() == pytest.approx(1.0) and kernel.shape == (5, 5)


def test_jpeg_is_the_links_round_trip():
    _, clean = flight(2)
    _, compressed = flight(2, jpeg_quality=30)
    for a, b in zip(clean, compressed, strict=True):
        assert not np.array_equal(a.image, b.image)
        assert np.array_equal(b.image, jpeg_round_trip(a.image, 30))
        error = np.sqrt(np.mean((a.image.astype(float) - b.image) ** 2))
        assert 2.0 < error < 25.0


def test_speed_changes_per_leg_and_odometry_is_noisy():
    _, frames = flight(3000, render=False, speed_leg_std=0.2, odometry_noise=0.08)
    legs, current = [], []
    for frame in frames:
        if frame.heading_changed and current:
            legs.append(current)
            current = []
        if not frame.in_contact:
            current.append(frame.forward_speed)
    speeds = [np.median(leg) for leg in legs if len(leg) > 3]
    assert len(speeds) > 20
    for leg in legs:
        if len(leg) > 3:
            assert np.ptp(leg[1:]) < 1e-9  # one speed a leg
    assert np.std(speeds) / 0.55 == pytest.approx(0.2, rel=0.4)
    ratio = np.array([f.odometry_speed / f.forward_speed for f in frames if f.forward_speed > 0])
    assert np.std(ratio) == pytest.approx(0.08, rel=0.2)


def test_the_range_sensor_misses_approaches_and_the_autopilot_turns_at_the_wall():
    sim, frames = flight(6000, render=False, range_miss_prob=0.3)
    turns = sum(f.heading_changed for f in frames)
    missed = sim.range_troubles.missed_approaches
    assert 0.15 < missed / turns < 0.45
    assert sim.collisions == missed  # every missed approach ends at the wall
    for previous, frame in zip(frames, frames[1:], strict=False):
        if frame.heading_changed:  # the autopilot turned at a reading or at the wall
            assert previous.proximity_range <= 0.5 or previous.in_contact


def test_a_missed_approach_does_not_pin_a_commanded_vehicle():
    config = SimConfig(textures=dict(GREY), start_x=2.0, start_y=2.0, range_miss_prob=1.0)
    sim = Simulator(config, 0)
    readings = [sim.step(command=(0.55, 0.0), render=False) for _ in range(50)]
    assert sim.in_contact
    touching = [f for f in readings if f.in_contact]
    assert math.isinf(touching[0].proximity_range)  # blind at the first touch
    assert touching[1].proximity_range <= 0.5 + 1e-9  # then it sees the wall


def test_false_readings_come_about_as_often_as_asked():
    sim, frames = flight(6000, render=False, range_false_rate=2.0)  # 10 min
    count = sim.range_troubles.false_readings
    assert 10 <= count <= 32
    shorts = [
        index
        for index, f in enumerate(frames)
        if f.proximity_range <= 0.5 and f.ground_truth_range > 0.7
    ]
    # Short readings far from any wall are false ones (a few false ones fall near a wall).
    assert 0.8 * count <= len(shorts) <= count
    for index in shorts:  # the autopilot reacts to them as to a wall
        assert frames[index + 1].heading_changed


def test_range_noise_and_a_time_of_flight_cone():
    _, noisy = flight(2000, render=False, proximity_noise_std=0.02)
    errors = [
        f.proximity_range - f.ground_truth_range
        for f in noisy
        if math.isfinite(f.proximity_range) and f.proximity_range > 0.05
    ]
    assert np.std(errors) == pytest.approx(0.02, rel=0.3)
    # An oblique wall: the cone sees it nearer than the beam ahead, and from farther away.
    common = {'textures': dict(GREY), 'start_x': 3.0, 'start_y': 2.0, 'start_yaw': 0.5}
    beam = Simulator(SimConfig(**common, proximity_max_range=2.0), 0)
    cone = Simulator(
        SimConfig(**common, proximity_kind='tof', proximity_max_range=2.0, proximity_fov_deg=25.0),
        0,
    )
    a, b = beam.step(command=(0.0, 0.0)), cone.step(command=(0.0, 0.0))
    assert b.proximity_range < a.proximity_range <= a.ground_truth_range + 1e-9


def test_a_trouble_changes_no_other_stream():
    disturbed = {'vibration_std_deg': 1.0, 'image_noise_std': 4.0, 'heading_noise_std': 0.05}
    _, base = flight(40, **disturbed)
    _, jpeg = flight(40, **disturbed, jpeg_quality=60)
    _, lit = flight(40, **disturbed, light_drift_std=0.3, colour_temperature_k=4000.0)
    for a, b, c in zip(base, jpeg, lit, strict=True):
        assert (a.x, a.y, a.yaw, a.camera_yaw) == (b.x, b.y, b.yaw, b.camera_yaw)
        assert (a.x, a.y, a.yaw, a.camera_yaw) == (c.x, c.y, c.yaw, c.camera_yaw)
    # The light's drift is the same whether or not frames are blurred or rendered.
    one, _ = flight(0, light_drift_std=0.3)
    two, _ = flight(0, light_drift_std=0.3, motion_blur_fraction=0.5, motion_blur_px=3.0)
    for _ in range(30):
        one.step(render=False)
        two.step()
        assert one.image_troubles.scene_gain == two.image_troubles.scene_gain
    # Range troubles do not move the image streams: the same pose renders the same noise.
    quiet, _ = flight(0, image_noise_std=4.0)
    faulty, _ = flight(0, image_noise_std=4.0, range_false_rate=30.0, proximity_noise_std=0.05)
    for _ in range(20):
        fa, fb = quiet.step(), faulty.step()
        if (fa.x, fa.y, fa.yaw) == (fb.x, fb.y, fb.yaw):
            assert np.array_equal(fa.image, fb.image)


def test_the_realistic_mix_is_deterministic_per_seed():
    values = trouble_values('real')
    a, b, c = (Simulator(SimConfig.from_dict(values), seed) for seed in (5, 5, 6))
    differs = False
    for _ in range(40):
        fa, fb, fc = a.step(), b.step(), c.step()
        assert np.array_equal(fa.image, fb.image)
        assert (fa.x, fa.proximity_range, fa.odometry_speed) == (
            fb.x,
            fb.proximity_range,
            fb.odometry_speed,
        )
        differs = differs or not np.array_equal(fa.image, fc.image)
    assert differs
