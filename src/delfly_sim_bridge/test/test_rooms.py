"""The named rooms and the procedural textures they use (no rclpy)."""

import numpy as np
import pytest
from delfly_sim_bridge.sim import textures as texture_module
from delfly_sim_bridge.sim.config import SimConfig, SimConfigError
from delfly_sim_bridge.sim.rooms import CHOOSING, REPORTING, ROOMS, room, rooms_for
from delfly_sim_bridge.sim.simulator import Simulator
from delfly_sim_bridge.sim.textures import (
    PLAIN_SKIMAGE_PNGS,
    PROCEDURAL_KINDS,
    TextureError,
    _to_rgb,
    load_texture,
    procedural_texture,
)

pytestmark = pytest.mark.unit


@pytest.mark.parametrize('kind', sorted(PROCEDURAL_KINDS))
def test_procedural_textures_are_deterministic_rgb_images_that_differ_by_seed(kind):
    first = load_texture(f'procedural:{kind}:3')
    assert first.shape == (512, 512, 3) and first.dtype == np.uint8
    np.testing.assert_array_equal(first, procedural_texture(f'{kind}:3'))
    assert not np.array_equal(first, procedural_texture(f'{kind}:4'))
    assert first.std() > 1.0  # even a plain wall is not one flat colour


def test_procedural_textures_take_a_tint_and_refuse_bad_specs():
    plain = load_texture('procedural:noise:1')
    tinted = load_texture('procedural:noise:1#ff0000')
    assert tinted[:, :, 1].max() == 0 and tinted[:, :, 0].mean() == pytest.approx(
        plain[:, :, 0].mean(), abs=1
    )
    for bad in ('procedural:', 'procedural:lava', 'procedural:noise:x', 'procedural:noise:-1'):
        with pytest.raises(TextureError):
            load_texture(bad)


def test_rooms_differ_in_size_and_textures_and_have_both_roles():
    choosing, reporting = rooms_for(CHOOSING), rooms_for(REPORTING)
    assert len(choosing) >= 3 and len(reporting) >= 3
    assert len({(r.width, r.depth) for r in ROOMS.values()}) == len(ROOMS)
    walls = [
        {r.config().textures[s] for s in ('west', 'east', 'south', 'north')}
        for r in ROOMS.values()
    ]
    for index, textures in enumerate(walls):  # no two rooms share a wall texture
        for other in walls[index + 1 :]:
            assert not textures & other
    sources = ' '.join(' '.join(r.textures.values()) for r in reporting)
    assert 'skimage:' in sources and 'procedural:' in sources and 'plain' in sources
    assert room('paper').config() == ROOMS['paper'].config()
    with pytest.raises(SimConfigError, match='unknown room'):
        room('attic')


def test_each_role_has_a_furnished_room_with_boxes_and_pillars():
    for role in (CHOOSING, REPORTING):
        furnished = [r for r in rooms_for(role) if r.obstacles]
        assert furnished, role
        kinds = {item.kind for r in furnished for item in r.obstacles}
        assert kinds == {'box', 'pillar'}
        # Something stands at the camera's height (a range sensor sees it), something lower.
        config = furnished[0].config()
        heights = [getattr(item, 'height', config.room_height) for item in config.obstacles]
        assert max(heights) > config.camera_height > min(heights)


@pytest.mark.parametrize('name', sorted(ROOMS))
def test_every_room_flies_with_the_autopilot(name):
    simulator = Simulator(room(name).config(), seed=1)
    frames = [simulator.step() for _ in range(60)]
    config = simulator.config
    assert all(f.image.shape == (96, 128, 3) for f in frames)
    assert all(0 < f.x < config.room_width and 0 < f.y < config.room_depth for f in frames)
    assert max(f.image.std() for f in frames) > 5


@pytest.mark.parametrize('name', sorted(PLAIN_SKIMAGE_PNGS))
def test_skimage_textures_read_without_skimage_are_the_images_skimage_gives(name):
    skimage_data = pytest.importorskip('skimage.data')
    np.testing.assert_array_equal(
        load_texture(f'skimage:{name}'), _to_rgb(np.asarray(getattr(skimage_data, name)()))
    )


def test_the_default_room_is_built_without_importing_scikit_image(monkeypatch):
    """scikit-image's import brings scipy, PIL and imageio into every simulator (memory per
    vehicle); the default room's textures are read from its data folder instead."""

    def refuse(name: str) -> np.ndarray:
        raise AssertionError(f'skimage imported for {name}')

    monkeypatch.setattr(texture_module, '_skimage_image', refuse)
    Simulator(SimConfig(), 1).step()
    with pytest.raises(AssertionError, match='rocket'):
        load_texture('skimage:rocket')  # a JPEG: read by scikit-image (its decoder)
