"""Furniture in the simulator (sim/obstacles.py): the range rays, the vehicle's contacts, the
range sensor and the camera see boxes and pillars; a room without them is as before."""

import hashlib
import math

import numpy as np
import pytest
from delfly_sim_bridge.sim.config import SimConfig, SimConfigError
from delfly_sim_bridge.sim.obstacles import (
    Box,
    Pillar,
    check_layout,
    ray_distance,
    sweep_distance,
)
from delfly_sim_bridge.sim.render import RoomRenderer
from delfly_sim_bridge.sim.rooms import ROOMS, room
from delfly_sim_bridge.sim.simulator import Simulator

pytestmark = pytest.mark.unit

FLAT_WALLS = {
    surface: '#202020' for surface in ('west', 'east', 'south', 'north', 'floor', 'ceiling')
}
RED, GREEN = (255, 0, 0), (0, 255, 0)
CUPBOARD = Box(3.0, 2.0, 0.4, 1.0, 2.0, '#ff0000', name='cupboard')  # x 2.8..3.2, y 1.5..2.5
PILLAR = Pillar(1.0, 3.2, 0.2, '#00ff00', name='pillar')


def furnished(**kwargs) -> SimConfig:
    values = {
        'textures': dict(FLAT_WALLS),
        'obstacles': (CUPBOARD, PILLAR),
        'camera_yaw_offset_deg': 0.0,
        'start_x': 1.0,
        'start_y': 2.0,
        **kwargs,
    }
    return SimConfig(**values)


def test_a_ray_meets_a_box_face_at_its_distance():
    obstacles = (CUPBOARD,)
    assert ray_distance(obstacles, (1.0, 2.0, 1.0), (1.0, 0.0, 0.0), 2.5) == pytest.approx(1.8)
    # Obliquely onto the west face: the distance along the ray.
    direction = (math.cos(0.2), math.sin(0.2), 0.0)
    expected = 1.8 / math.cos(0.2)
    assert 1.5 <= 2.0 + expected * math.sin(0.2) <= 2.5  # it does land on the west face
    assert ray_distance(obstacles, (1.0, 2.0, 1.0), direction, 2.5) == pytest.approx(expected)
    # From the north, onto the north face; from beside the box, a miss.
    assert ray_distance(obstacles, (3.0, 3.5, 1.0), (0, -2.0, 0), 2.5) == pytest.approx(1.0)
    assert ray_distance(obstacles, (1.0, 3.0, 1.0), (1.0, 0.0, 0.0), 2.5) == math.inf
    # A box lower than the ray is flown over; a ray from inside sees it at once.
    table = (Box(3.0, 2.0, 0.4, 1.0, 0.75),)
    assert ray_distance(table, (1.0, 2.0, 1.0), (1.0, 0.0, 0.0), 2.5) == math.inf
    assert ray_distance(table, (1.0, 2.0, 0.5), (1.0, 0.0, 0.0), 2.5) == pytest.approx(1.8)
    assert ray_distance(obstacles, (3.0, 2.0, 1.0), (1.0, 0.0, 0.0), 2.5) == 0.0
    # A ray looking down onto the table's top.
    down = ray_distance(table, (3.0, 2.0, 1.0), (0.0, 0.0, -1.0), 2.5)
    assert down == pytest.approx(0.25)


def test_a_ray_meets_a_pillar_at_its_distance():
    obstacles = (PILLAR,)
    assert ray_distance(obstacles, (1.0, 1.0, 1.0), (0.0, 1.0, 0.0), 2.5) == pytest.approx(2.0)
    # Off the axis by 0.1 m: the chord's near end, sqrt(0.2² - 0.1²) before the centre line.
    off = ray_distance(obstacles, (1.1, 1.0, 1.0), (0.0, 1.0, 0.0), 2.5)
    assert off == pytest.approx(2.2 - math.sqrt(0.04 - 0.01))
    assert ray_distance(obstacles, (1.25, 1.0, 1.0), (0.0, 1.0, 0.0), 2.5) == math.inf
    # Pillars reach the ceiling: a ray upwards at a slant still meets one.
    slant = (0.0, 1.0, 1.0)
    assert ray_distance(obstacles, (1.0, 2.0, 1.0), slant, 2.5) == pytest.approx(math.sqrt(2))


def test_the_vehicles_body_does_not_graze_a_pillar_and_can_always_leave():
    # The flight line passes 0.15 m beside the pillar's surface... 0.05 m: the 0.1 m body
    # touches it, where the centre line's ray misses.
    x = 1.0 + 0.2 + 0.05
    assert ray_distance((PILLAR,), (x, 1.0, 1.0), (0.0, 1.0, 0.0), 2.5) == math.inf
    touch = sweep_distance((PILLAR,), x, 1.0, 1.0, math.pi / 2, 0.1)
    assert touch == pytest.approx(2.2 - math.sqrt(0.3**2 - 0.25**2))
    # Stopped at the pillar: flying on into it is refused, flying away is free.
    y = 3.2 - 0.3
    assert sweep_distance((PILLAR,), 1.0, y, 1.0, math.pi / 2, 0.1) == pytest.approx(0.0)
    assert sweep_distance((PILLAR,), 1.0, y + 1e-12, 1.0, math.pi / 2, 0.1) == 0.0
    assert sweep_distance((PILLAR,), 1.0, y + 1e-12, 1.0, -math.pi / 2, 0.1) == math.inf
    # A box: its sides grow by the body's radius; sunk below a table's top, out by a side.
    assert sweep_distance((CUPBOARD,), 1.0, 2.0, 1.0, 0.0, 0.1) == pytest.approx(1.7)
    table = (Box(3.0, 2.0, 0.4, 1.0, 0.75),)
    assert sweep_distance(table, 1.0, 2.0, 1.0, 0.0, 0.1) == math.inf
    assert sweep_distance(table, 3.1, 2.0, 0.7, 0.0, 0.1) == math.inf  # out through the east
    assert sweep_distance(table, 3.1, 2.0, 0.7, math.pi, 0.1) == 0.0


def test_the_simulator_stops_at_an_obstacle_and_counts_the_contact():
    simulator = Simulator(furnished(), seed=1)
    assert simulator.forward_distance() == pytest.approx(1.8)
    assert simulator.forward_distance(math.pi / 2) == pytest.approx(1.2 - 0.2 + 0.0)
    frames = [simulator.step(command=(0.5, 0.0)) for _ in range(60)]
    last = frames[-1]
    assert last.x == pytest.approx(2.8 - 0.1) and last.in_contact
    assert last.collisions == 1 and simulator.obstacle_contacts == 1
    assert last.ground_truth_range == pytest.approx(0.1)
    # Turned away, it flies on; into the east wall the contact is a wall's.
    simulator.yaw = math.pi / 2
    frames = [simulator.step(command=(0.5, 0.0)) for _ in range(60)]
    assert frames[-1].y == pytest.approx(4.0 - 0.1)
    assert frames[-1].collisions == 2 and simulator.obstacle_contacts == 1


def test_a_glancing_touch_slides_the_vehicle_along_the_obstacle():
    # Flying north 0.05 m inside the pillar's reach: the IR beam misses the pillar, the body
    # brushes it. The vehicle is not held there for good: it slides round the pillar and
    # flies on north; the touch is one contact, an obstacle's.
    config = furnished(start_x=1.25, start_y=2.6, start_yaw=math.pi / 2, obstacles=(PILLAR,))
    simulator = Simulator(config, seed=1)
    frames = [simulator.step(command=(0.5, 0.0)) for _ in range(16)]
    assert all(frame.proximity_range == math.inf for frame in frames)  # the wall: far yet
    assert any(frame.in_contact for frame in frames) and not frames[-1].in_contact
    assert frames[-1].y > 3.2 and frames[-1].x > 1.3
    assert simulator.collisions == 1 and simulator.obstacle_contacts == 1
    for frame in frames:
        assert PILLAR.gap(frame.x, frame.y) >= config.collision_radius - 1e-9
    # Head on, it stops (and the beam sees the pillar).
    config = furnished(start_x=1.0, start_y=2.6, start_yaw=math.pi / 2, obstacles=(PILLAR,))
    simulator = Simulator(config, seed=1)
    frames = [simulator.step(command=(0.5, 0.0)) for _ in range(30)]
    assert frames[-1].in_contact and frames[-1].y == pytest.approx(3.2 - 0.3)
    assert frames[-1].proximity_range == pytest.approx(0.1)


@pytest.mark.parametrize('kind', ['ir', 'tof', 'ultrasonic'])
def test_the_proximity_sensor_fires_in_front_of_a_box(kind):
    # 0.4 m before the cupboard's west face, looking at it; the walls are far.
    config = furnished(start_x=2.4, start_y=2.0, proximity_kind=kind, proximity_fov_deg=30.0)
    frame = Simulator(config, seed=1).step(command=(0.0, 0.0))
    assert frame.proximity_range == pytest.approx(0.4, abs=1e-9)
    assert frame.ground_truth_range == pytest.approx(0.4)
    # The same place without the cupboard: nothing within the sensor's range.
    bare = furnished(start_x=2.4, start_y=2.0, proximity_kind=kind, obstacles=(PILLAR,))
    assert Simulator(bare, seed=1).step(command=(0.0, 0.0)).proximity_range == math.inf


def test_a_cone_sensor_sees_a_box_beside_the_beam():
    # The cupboard's corner 14 degrees off the flight line: the IR beam misses it, a 40
    # degree time-of-flight cone (its 20 degree ray) sees it.
    start = {'start_x': 2.4, 'start_y': 1.4}
    ir = Simulator(furnished(**start), seed=1).step(command=(0.0, 0.0))
    cone = furnished(**start, proximity_kind='tof', proximity_fov_deg=40.0)
    tof = Simulator(cone, seed=1).step(command=(0.0, 0.0))
    assert ir.proximity_range == math.inf
    assert 0.4 <= tof.proximity_range <= 0.5


def test_a_rendered_frame_shows_the_obstacle_where_it_stands():
    renderer = RoomRenderer(furnished())
    cfg = renderer.config
    image = renderer.render(1.0, 2.0, 1.0, 0.0)
    surface, distance = renderer.surface_map(1.0, 2.0, 1.0, 0.0)
    centre = (cfg.image_height // 2, cfg.image_width // 2)
    assert tuple(image[centre]) == RED
    assert distance[centre] == pytest.approx(1.8, abs=0.02)
    # The cupboard is 1 m wide at 1.8 m: it spans this many columns about the centre; beside
    # it the east wall shows (the cupboard occludes the wall behind it).
    half = renderer.fx * 0.5 / 1.8
    row = image[centre[0]]
    columns = np.arange(cfg.image_width) + 0.5 - cfg.image_width / 2
    inside = np.abs(columns) < half - 1
    outside = np.abs(columns) > half + 1
    assert all(tuple(pixel) == RED for pixel in row[inside])
    assert all(tuple(pixel) == (32, 32, 32) for pixel in row[outside])
    # Every pixel's distance is the scalar ray's (the oracle of the ranges).
    rays = renderer.camera_rays
    for index in range(0, len(rays), 97):
        direction = tuple(rays[index] / np.linalg.norm(rays[index]))
        expected = min(
            ray_distance(cfg.obstacles, (1.0, 2.0, 1.0), direction, cfg.room_height),
            Simulator(furnished(), seed=1).ray_distance(direction),
        )
        assert distance.reshape(-1)[index] == pytest.approx(expected, rel=1e-9)
    # Looking north, the pillar (green) in the middle.
    north = renderer.render(1.0, 2.0, 1.0, math.pi / 2)
    assert tuple(north[centre]) == GREEN


def test_a_box_lower_than_the_camera_is_seen_below_the_horizon():
    table = Box(3.0, 2.0, 0.4, 1.0, 0.75, '#ff0000')
    renderer = RoomRenderer(furnished(obstacles=(table,)))
    cfg = renderer.config
    image = renderer.render(1.0, 2.0, 1.0, 0.0)
    column = image[:, cfg.image_width // 2]
    # Below the table's far edge (0.25 m under the camera at 2.2 m) its top and its west side
    # (from the near edge at 1.8 m down) are red; above it the east wall shows.
    far_row = cfg.image_height / 2 + renderer.fy * 0.25 / 2.2
    near_row = cfg.image_height / 2 + renderer.fy * 0.25 / 1.8
    assert all(tuple(p) == RED for p in column[int(far_row) + 1 : int(near_row) + 8])
    assert tuple(column[int(far_row) - 1]) == (32, 32, 32)
    assert tuple(column[cfg.image_height // 2]) == (32, 32, 32)  # over the table: the wall


def test_textured_obstacles_render_their_own_texture():
    cupboard = Box(3.0, 2.0, 0.4, 1.0, 2.0, 'procedural:bricks:5', name='cupboard')
    config = furnished(obstacles=(cupboard, PILLAR))
    image = RoomRenderer(config).render(1.0, 2.0, 1.0, 0.0)
    centre = image[40:56, 56:72].reshape(-1, 3)
    assert len({tuple(p) for p in centre}) > 10  # a texture, not one colour
    plain = RoomRenderer(furnished()).render(1.0, 2.0, 1.0, 0.0)
    assert not np.array_equal(image, plain)


def test_the_autopilot_never_enters_an_obstacle():
    example = SimConfig(
        obstacles=(CUPBOARD, PILLAR, Box(1.0, 0.6, 1.0, 0.5, 2.0)),
        start_x=1.0,
        start_y=2.0,
        altitude_std=0.15,
        heading_noise_std=0.05,
    )
    simulator = Simulator(example, seed=5)
    for _ in range(3000):
        frame = simulator.step(render=False)
        for item in example.obstacles:
            assert item.gap(frame.x, frame.y) >= example.collision_radius - 1e-6
    assert simulator.heading_changes > 20


def test_layout_checks_cover_configs_built_in_code():
    with pytest.raises(SimConfigError, match=r'obstacles\[1\] \(pillar\) overlaps'):
        SimConfig(obstacles=(CUPBOARD, Pillar(3.0, 2.6, 0.2)))
    with pytest.raises(SimConfigError, match='leaves the 4 x 4 m room'):
        SimConfig(obstacles=(Pillar(0.1, 2.0, 0.2),))
    with pytest.raises(SimConfigError, match='is inside obstacles'):
        Simulator(SimConfig(obstacles=(Pillar(2.0, 2.0, 0.2),)))
    check_layout((Box(0.25, 2.0, 0.5, 0.5, 2.0),), 4.0, 4.0, 2.5)  # against a wall: fine


# The frames of the empty rooms as they were before there was furniture (sha256 of 50
# frames, seed 3): an empty room renders and flies exactly as before.
EMPTY_ROOM_FRAMES = {'paper': 'cdcc412d3e57ced6', 'workshop': '393e13b205fee34d'}


@pytest.mark.parametrize('name', sorted(EMPTY_ROOM_FRAMES))
def test_an_empty_room_renders_exactly_as_before(name):
    simulator = Simulator(room(name).config(), 3)
    digest = hashlib.sha256()
    for _ in range(50):
        digest.update(simulator.step().image.tobytes())
    assert digest.hexdigest()[:16] == EMPTY_ROOM_FRAMES[name]
    assert not ROOMS[name].obstacles
