"""Rendering geometry against hand-computed pinhole expectations."""

import math

import numpy as np
import pytest
from delfly_sim_bridge.sim import RenderError, RoomRenderer, SimConfig
from delfly_sim_bridge.sim.config import SURFACES
from delfly_sim_bridge.sim.render import camera_rotation, ray_box_hit

pytestmark = pytest.mark.unit

FLAT = {
    'west': '#ffffff',
    'east': '#00ff00',
    'south': '#ffff00',
    'north': '#00ffff',
    'floor': '#ff0000',
    'ceiling': '#0000ff',
}


def flat_renderer(**kwargs) -> RoomRenderer:
    return RoomRenderer(SimConfig(textures=dict(FLAT), camera_yaw_offset_deg=0.0, **kwargs))


@pytest.mark.parametrize('distance', [0.8, 1.3, 2.1])
def test_wall_at_known_distance_fills_expected_rows(distance):
    renderer = flat_renderer()
    cfg = renderer.config
    image = renderer.render(cfg.room_width - distance, 2.0, 1.0, 0.0)
    fy, cy = renderer.fy, cfg.image_height / 2
    for row in range(cfg.image_height):
        elevation = -(row + 0.5 - cy) / fy  # tan of the ray's elevation
        height_at_wall = 1.0 + elevation * distance
        if height_at_wall < 0:
            expected = (255, 0, 0)  # floor
        elif height_at_wall > cfg.room_height:
            expected = (0, 0, 255)  # ceiling
        else:
            expected = (0, 255, 0)  # east wall
        assert (image[row] == expected).all(), (row, height_at_wall)
    wall_rows = int((image[:, 0] == (0, 255, 0)).all(axis=1).sum())
    # Hand count: the wall spans heights 0..2.5 m, i.e. fy * 2.5 / d pixel rows (clipped)
    assert abs(wall_rows - min(cfg.image_height, fy * cfg.room_height / distance)) <= 2


def test_vectorised_trace_matches_scalar_reference():
    renderer = flat_renderer()
    size = tuple(renderer.size)
    surface, distance = renderer.surface_map(1.1, 2.7, 0.9, 2.3, pitch=0.1, roll=-0.05)
    rays = renderer.camera_rays.reshape(*surface.shape, 3)
    rotation = camera_rotation(2.3, 0.1, -0.05)
    rng = np.random.default_rng(3)
    for _ in range(50):
        r, c = rng.integers(0, surface.shape[0]), rng.integers(0, surface.shape[1])
        ref_surface, ref_distance = ray_box_hit(
            (1.1, 2.7, 0.9), tuple(rotation @ rays[r, c]), size
        )
        assert surface[r, c] == ref_surface
        assert distance[r, c] == pytest.approx(ref_distance, rel=1e-9)


def test_surfaces_seen_in_all_directions():
    renderer = flat_renderer()
    seen = set()
    for yaw in np.linspace(-math.pi, math.pi, 8, endpoint=False):
        for pitch in (-0.7, 0.7):  # the ceiling is 1.5 m up: look up to see it
            surface = renderer.surface_map(2.0, 2.0, 1.0, yaw, pitch=pitch)[0]
            seen |= set(np.unique(surface).tolist())
    assert seen == set(range(len(SURFACES)))


def test_texture_scale_shrinks_with_distance():
    stripes = np.array([[[0, 0, 0], [255, 255, 255]]], dtype=np.uint8)  # 1x2: 0.1 m each
    config = SimConfig(camera_yaw_offset_deg=0.0, wall_texture_scale_m=0.2)

    def transitions(distance: float) -> int:
        renderer = RoomRenderer(config, {'east': stripes})
        row = renderer.render(config.room_width - distance, 2.0, 1.0, 0.0)[48, :, 0]
        return int(np.count_nonzero(np.diff(row.astype(int))))

    near, far = transitions(1.0), transitions(2.0)
    width_at = 2 * math.tan(math.radians(30))  # metres of wall per metre of distance
    assert abs(near - width_at * 1.0 / 0.1) <= 2
    assert abs(far - width_at * 2.0 / 0.1) <= 2


def test_real_photographs_differ_per_wall():
    renderer = RoomRenderer(SimConfig())
    means = [
        renderer.texels[renderer.level_offset[s, 0] : renderer.level_offset[s, 0] + 64].mean()
        for s in range(4)
    ]
    assert len({round(m, 1) for m in means}) == 4
    assert renderer.level_count.min() > 3  # photos, not flat colours


def test_camera_outside_room_is_refused():
    renderer = flat_renderer()
    with pytest.raises(RenderError):
        renderer.render(5.0, 2.0, 1.0, 0.0)
    with pytest.raises(RenderError):
        renderer.render(float('nan'), 2.0, 1.0, 0.0)
