"""Room files (sim/room_file.py): a furnished room the user describes, read and checked, and
every mistake refused with a RoomFileError that names the file and the entry (no rclpy)."""

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from delfly_sim_bridge.sim.config import SimConfigError
from delfly_sim_bridge.sim.obstacles import Box, Pillar
from delfly_sim_bridge.sim.room_file import (
    RoomFileError,
    is_room_file,
    load_room_file,
    resolve_room,
)
from delfly_sim_bridge.sim.rooms import REPORTING, room
from delfly_sim_bridge.sim.simulator import Simulator

pytestmark = pytest.mark.unit

EXAMPLE = Path(__file__).resolve().parents[1] / 'config' / 'rooms' / 'furnished_lab.yaml'


def base_room() -> dict:
    return {
        'size': {'width': 5.0, 'depth': 4.0, 'height': 2.5},
        'textures': {'west': 'procedural:bricks:1', 'floor': '#806040'},
        'start': {'x': 1.0, 'y': 1.0, 'yaw': 0.5},
        'obstacles': [
            {
                'type': 'box',
                'name': 'table',
                'x': 2.5,
                'y': 2.0,
                'size': [1.2, 0.8],
                'height': 0.75,
                'texture': 'procedural:marble:3',
            },
            {'type': 'pillar', 'x': 4.0, 'y': 3.0, 'radius': 0.2, 'texture': '#c0c0c0'},
        ],
    }


def write(folder: Path, data: dict, name: str = 'lab.yaml') -> Path:
    path = folder / name
    path.write_text(yaml.safe_dump(data), encoding='utf-8')
    return path


def test_a_room_file_gives_its_size_textures_start_and_furniture(tmp_path):
    photos = tmp_path / 'photos'
    photos.mkdir()
    photo = np.zeros((20, 30, 3), np.uint8)
    photo[:, :, 2] = 200  # red in OpenCV's BGR
    cv2.imwrite(str(photos / 'east.png'), photo)
    data = base_room()
    data['textures']['east'] = 'photos/east.png'
    data['obstacles'][1]['texture'] = 'photos/east.png#808080'
    loaded = load_room_file(write(tmp_path, data))
    assert loaded.name == 'lab' and loaded.role == REPORTING
    assert (loaded.width, loaded.depth, loaded.height) == (5.0, 4.0, 2.5)
    # Image paths are made absolute against the room file's folder (the tint kept).
    assert loaded.textures['east'] == str(photos / 'east.png')
    assert loaded.obstacles == (
        Box(2.5, 2.0, 1.2, 0.8, 0.75, 'procedural:marble:3', 1.0, 'table'),
        Pillar(4.0, 3.0, 0.2, f'{photos / "east.png"}#808080', 1.0, ''),
    )
    config = loaded.config()
    assert (config.start_x, config.start_y, config.start_yaw) == (1.0, 1.0, 0.5)
    assert config.textures['west'] == 'procedural:bricks:1'
    assert config.textures['north'] == room('paper').config().textures['north']  # default
    simulator = Simulator(config, seed=1)
    frame = simulator.step()
    assert frame.image is not None and (frame.x, frame.y) != (1.0, 1.0)
    # A room file given where a room name may be: resolve_room tells them apart.
    assert is_room_file('lab.yaml') and is_room_file('rooms/lab') and not is_room_file('paper')
    assert resolve_room(str(tmp_path / 'lab.yaml')) == loaded
    assert resolve_room('paper') == room('paper')


def test_the_example_room_file_is_furnished_and_flies():
    example = load_room_file(EXAMPLE)
    kinds = [type(item).__name__ for item in example.obstacles]
    assert kinds.count('Box') >= 2 and 'Pillar' in kinds
    simulator = Simulator(example.config(), seed=2)
    frames = [simulator.step() for _ in range(200)]
    assert all(frame.image is not None for frame in frames)


def error_of(tmp_path: Path, data) -> RoomFileError:
    path = tmp_path / 'bad.yaml'
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data), encoding='utf-8')
    with pytest.raises(RoomFileError) as caught:
        load_room_file(path)
    assert str(path) in str(caught.value)  # every message names the file
    assert isinstance(caught.value, SimConfigError)  # the sim node's start error
    return caught.value


def changed(edit) -> dict:
    data = base_room()
    edit(data)
    return data


def test_a_file_that_cannot_be_read_or_is_not_yaml_is_refused(tmp_path):
    with pytest.raises(RoomFileError, match='cannot be read') as caught:
        load_room_file(tmp_path / 'absent.yaml')
    assert isinstance(caught.value.__cause__, OSError)
    error = error_of(tmp_path, 'size: [1, 2\n')
    assert 'not valid YAML' in str(error) and isinstance(error.__cause__, yaml.YAMLError)
    assert 'must be a mapping' in str(error_of(tmp_path, '- 1\n- 2\n'))


def test_a_missing_image_is_refused(tmp_path):
    data = changed(lambda d: d['textures'].update(north='photos/north.jpg'))
    error = error_of(tmp_path, data)
    assert 'textures.north' in str(error) and 'no image file' in str(error)
    assert str(tmp_path / 'photos' / 'north.jpg') in str(error)


def test_an_unreadable_image_is_refused(tmp_path):
    (tmp_path / 'broken.png').write_bytes(b'not a png at all')
    data = changed(lambda d: d['obstacles'][0].update(texture='broken.png'))
    error = error_of(tmp_path, data)
    assert "obstacles[0] ('table').texture" in str(error) and 'cannot read' in str(error)
    assert error.__cause__ is not None  # the texture loader's own error, chained


@pytest.mark.parametrize(
    ('texture', 'message'),
    [
        ('procedural:lava:1', "unknown procedural texture 'lava'"),
        ('procedural:noise:x', 'seed must be an integer'),
        ('skimage:no_such_photo', "no image 'no_such_photo'"),
        ('#12345', 'bad colour'),
        ('procedural:noise:1#zzzzzz', 'bad colour'),
        ('', 'expected a texture'),
        (3, 'expected a texture'),
    ],
)
def test_an_unknown_texture_is_refused(tmp_path, texture, message):
    error = error_of(tmp_path, changed(lambda d: d['textures'].update(ceiling=texture)))
    assert 'textures.ceiling' in str(error) and message in str(error)


def test_an_unknown_surface_or_key_is_refused(tmp_path):
    error = error_of(tmp_path, changed(lambda d: d['textures'].update(roof='#ffffff')))
    assert 'unknown key(s) roof' in str(error)
    error = error_of(tmp_path, changed(lambda d: d.update(furniture=[])))
    assert 'unknown key(s) furniture' in str(error)
    error = error_of(tmp_path, changed(lambda d: d['obstacles'][0].update(colour='red')))
    assert 'obstacles[0]' in str(error) and 'unknown key(s) colour' in str(error)
    error = error_of(tmp_path, changed(lambda d: d['obstacles'][1].update(type='sofa')))
    assert "obstacles[1]: type must be one of ('box', 'pillar'), got 'sofa'" in str(error)
    error = error_of(tmp_path, changed(lambda d: d['obstacles'][1].pop('radius')))
    assert 'obstacles[1]: missing radius' in str(error)


def test_overlapping_obstacles_are_refused(tmp_path):
    def overlap(data):
        data['obstacles'].append(
            {
                'type': 'pillar',
                'name': 'lamp',
                'x': 3.15,
                'y': 2.3,
                'radius': 0.1,
                'texture': '#fff000',
            }
        )

    error = error_of(tmp_path, changed(overlap))
    assert "obstacles[2] (pillar 'lamp') overlaps obstacles[0] (box 'table')" in str(error)
    error = error_of(
        tmp_path,
        changed(lambda d: d['obstacles'][1].update(x=3.2, y=2.0)),  # the pillar in the table
    )
    assert 'obstacles[1] (pillar) overlaps obstacles[0]' in str(error)
    # Touching is allowed: a cupboard beside a shelf.
    data = base_room()
    data['obstacles'].append(
        {'type': 'box', 'x': 3.6, 'y': 2.0, 'size': 1.0, 'height': 2.0, 'texture': '#202020'}
    )
    assert len(load_room_file(write(tmp_path, data)).obstacles) == 3


@pytest.mark.parametrize(
    ('edit', 'message'),
    [
        ({'x': 0.5}, "obstacles[0] (box 'table'): it leaves the 5 x 4 m room"),
        ({'y': 3.7}, "obstacles[0] (box 'table'): it leaves the 5 x 4 m room"),
        ({'height': 2.6}, 'height 2.6 m is above the ceiling (2.5 m)'),
    ],
)
def test_an_obstacle_that_leaves_the_room_is_refused(tmp_path, edit, message):
    error = error_of(tmp_path, changed(lambda d: d['obstacles'][0].update(edit)))
    assert message in str(error)
    assert isinstance(error.__cause__, SimConfigError)


def test_a_pillar_that_leaves_the_room_is_refused(tmp_path):
    error = error_of(tmp_path, changed(lambda d: d['obstacles'][1].update(x=4.9)))
    assert 'obstacles[1] (pillar): it leaves the 5 x 4 m room' in str(error)


def test_a_start_inside_an_obstacle_is_refused(tmp_path):
    error = error_of(tmp_path, changed(lambda d: d['start'].update(x=2.6, y=2.1)))
    assert "start position (2.6, 2.1) is inside obstacles[0] (box 'table')" in str(error)
    # Closer to a pillar than the vehicle's collision radius is inside too.
    error = error_of(tmp_path, changed(lambda d: d['start'].update(x=4.0, y=2.75)))
    assert 'inside obstacles[1] (pillar)' in str(error)
    # Without a start the vehicle starts in the centre: in the table here.
    error = error_of(tmp_path, changed(lambda d: d.pop('start')))
    assert 'start position (2.5, 2) is inside obstacles[0]' in str(error)
    error = error_of(tmp_path, changed(lambda d: d['start'].update(x=9.0)))
    assert 'outside the room' in str(error)
    error = error_of(tmp_path, changed(lambda d: d['start'].pop('y')))
    assert 'start: give x and y' in str(error)


@pytest.mark.parametrize(
    ('edit', 'message'),
    [
        (lambda d: d['size'].update(width=0.5), 'size.width must be in [1, 50], got 0.5'),
        (lambda d: d['size'].update(depth=80.0), 'size.depth must be in [1, 50], got 80'),
        (lambda d: d['size'].update(height=1.0), 'size.height must be in [1.2, 10], got 1'),
        (lambda d: d['size'].update(height='tall'), 'size.height must be a finite number'),
        (lambda d: d['size'].update(width=float('nan')), 'size.width must be a finite number'),
        (lambda d: d['size'].pop('depth'), 'size: missing depth'),
        (lambda d: d.pop('size'), 'size: missing'),
        (lambda d: d['obstacles'][0].update(size=[0.01, 0.5]), 'width must be at least 0.05'),
        (lambda d: d['obstacles'][0].update(size=[0.5, 9.0]), 'size[1] must be in [0, 5]'),
        (lambda d: d['obstacles'][0].update(size=[0.5]), 'size must be [width, depth]'),
        (lambda d: d['obstacles'][0].update(height=0.0), 'height must be at least 0.05'),
        (lambda d: d['obstacles'][1].update(radius=-0.2), 'radius must be in [0, 5]'),
        (lambda d: d['obstacles'][1].update(radius=0.01), 'radius must be at least 0.05'),
        (lambda d: d['obstacles'][1].update(texture_scale_m=0.0), 'texture_scale_m must be in'),
        (lambda d: d.update(texture_scale_m={'wall': 500.0}), 'texture_scale_m.wall must be'),
        (lambda d: d.update(role='tuning'), 'role must be choosing or reporting'),
        (lambda d: d.update(obstacles={'a': 1}), 'obstacles must be a list'),
    ],
)
def test_sizes_out_of_range_are_refused(tmp_path, edit, message):
    assert message in str(error_of(tmp_path, changed(edit)))
