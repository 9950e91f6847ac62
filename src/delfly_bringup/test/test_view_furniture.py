"""The room the live view draws: its size and furniture as the simulator's diagnostics give
them (sim_node: room_width, room_depth, room_height, obstacles), refused when they cannot be
drawn, and drawn in both outputs (Foxglove SceneUpdate, RViz MarkerArray; no rclpy node)."""

from __future__ import annotations

import json
import re

import pytest
from delfly_bringup.view.foxglove_messages import scene_update
from delfly_bringup.view.geometry import (
    MAX_OBSTACLES,
    SceneModel,
    Solid,
    ViewInputError,
    obstacle_solids,
    room_from_diagnostics,
)
from delfly_bringup.view.markers import scene_markers
from delfly_sim_bridge.sim.obstacles import Box, Pillar
from delfly_sim_bridge.sim.rooms import ROOMS
from sim_room_values import sim_room_values
from visualization_msgs.msg import Marker

pytestmark = pytest.mark.unit

LOUNGE = ROOMS['lounge']  # furnished: a sofa, a table, a bookshelf and a pillar


def _values(room=LOUNGE, **changes: str) -> dict[str, str]:
    return sim_room_values(room, **changes)


def test_the_room_and_its_furniture_come_from_the_diagnostics() -> None:
    size, obstacles = room_from_diagnostics(_values())
    assert size == (LOUNGE.width, LOUNGE.depth, LOUNGE.height) == (5.5, 4.5, 2.5)
    assert [(o.kind, o.name, o.x, o.y) for o in obstacles] == [
        (o.kind, o.name, o.x, o.y) for o in LOUNGE.obstacles
    ]
    sofa, pillar = obstacles[0], obstacles[3]
    assert isinstance(sofa, Box) and (sofa.width, sofa.depth, sofa.height) == (1.8, 0.8, 0.8)
    assert isinstance(pillar, Pillar) and pillar.radius == 0.2
    # An empty room: no furniture; a simulator that does not give the height: not from here.
    assert room_from_diagnostics(_values(ROOMS['gallery'])) == ((5.0, 3.5, 2.5), ())
    older = _values()
    del older['room_height']
    assert room_from_diagnostics(older) is None
    assert room_from_diagnostics({'frames': '3'}) is None  # another node's status


def _row(**changes: object) -> dict[str, object]:
    return {'type': 'box', 'name': 'crate', 'x': 1.0, 'y': 1.0, 'width': 0.5, 'depth': 0.5,
            'height': 1.0, **changes}  # fmt: skip


@pytest.mark.parametrize(
    ('changes', 'reason'),
    [
        ({'room_width': 'wide'}, 'not numbers'),
        ({'room_depth': '0'}, 'must be positive'),
        ({'room_height': 'nan'}, 'must be positive'),
        ({'obstacles': 'a table'}, 'not a list of obstacles'),
        ({'obstacles': '{"type": "box"}'}, 'not a list of obstacles'),
        ({'obstacles': '[{"type": "box", "x": 1}]'}, 'not a list of obstacles'),
        ({'obstacles': json.dumps([_row(type='sofa')])}, 'unknown obstacle type'),
        ({'obstacles': json.dumps([_row(x=float('nan'))])}, 'finite number'),
        ({'obstacles': json.dumps([_row(x=5.4)])}, 'leaves the 5.5 x 4.5 m room'),
        ({'obstacles': json.dumps([_row(), _row(x=1.2)])}, 'overlaps'),
        ({'obstacles': json.dumps([_row(height=3.0)])}, 'above the ceiling'),
        ({'obstacles': json.dumps([_row()])}, None),
    ],
)
def test_diagnostics_the_view_cannot_draw_are_refused(changes, reason) -> None:
    if reason is None:  # the control: a well-formed row is taken
        assert len(room_from_diagnostics(_values(**changes))[1]) == 1
        return
    with pytest.raises(ViewInputError, match=reason):
        room_from_diagnostics(_values(**changes))


def test_a_room_with_too_many_obstacles_is_refused_not_cut_short() -> None:
    width = 0.1
    rows = [_row(x=0.05 + 0.1 * i, y=0.05, width=width - 0.01, depth=0.05, name=f'b{i}')
            for i in range(MAX_OBSTACLES + 1)]  # fmt: skip
    wide = f'{0.1 * (MAX_OBSTACLES + 2):g}'
    values = _values(room_width=wide, obstacles=json.dumps(rows))
    with pytest.raises(ViewInputError, match=f'more than {MAX_OBSTACLES}'):
        room_from_diagnostics(values)
    values['obstacles'] = json.dumps(rows[:MAX_OBSTACLES])
    assert len(room_from_diagnostics(values)[1]) == MAX_OBSTACLES


def test_solids_stand_on_their_footprint_and_a_pillar_reaches_the_ceiling() -> None:
    solids = obstacle_solids(LOUNGE.obstacles, 2.5)
    assert solids[0] == Solid('box', 'sofa', (1.5, 0.45, 0.4), (1.8, 0.8, 0.8))
    assert solids[3] == Solid('pillar', 'pillar', (1.2, 3.4, 1.25), (0.4, 0.4, 2.5))
    assert obstacle_solids(LOUNGE.obstacles, 3.0)[3].size == (0.4, 0.4, 3.0)


def test_the_scene_takes_a_room_only_when_it_can_be_drawn() -> None:
    scene = SceneModel()
    assert scene.solids() == []  # no room yet
    scene.set_room((5.5, 4.5, 2.5), LOUNGE.obstacles)
    with pytest.raises(ViewInputError, match='room size'):
        scene.set_room((5.5, -1.0, 2.5), ())
    assert scene.room == (5.5, 4.5, 2.5) and scene.obstacles == LOUNGE.obstacles  # kept
    assert [s.kind for s in scene.solids()] == ['box', 'box', 'box', 'pillar']


def _numbers(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in re.findall(r'[xyz]: ([-0-9.e]+)', text))


def _primitives(update_repr: str, kind: str) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
    """(centre, size) of a SceneUpdate's primitives of one kind, read from the SDK's repr (its
    Python messages cannot be read back; the repr lists every field)."""
    pattern = (
        kind + r' \{ pose: Some\(Pose \{ position: Some\(Vector3 \{ ([^}]*) \}\), '
        r'orientation: Some\(Quaternion \{ x: 0.0, y: 0.0, z: 0.0, w: 1.0 \}\) \}\), '
        r'size: Some\(Vector3 \{ ([^}]*) \}\)'
    )
    return [(_numbers(c), _numbers(s)) for c, s in re.findall(pattern, update_repr)]


def test_foxglove_scene_draws_the_furniture_as_one_entity() -> None:
    scene = SceneModel()
    scene.set_room((5.5, 4.5, 2.5), LOUNGE.obstacles)
    text = repr(scene_update(scene, 1, 'odom'))
    assert text.count('id: "obstacles"') == 1
    assert _primitives(text, 'CubePrimitive') == [
        ((1.5, 0.45, 0.4), (1.8, 0.8, 0.8)),
        ((2.75, 2.2, 0.225), (1.0, 0.6, 0.45)),
        ((5.3, 2.5, 1.0), (0.4, 1.6, 2.0)),
    ]
    assert _primitives(text, 'CylinderPrimitive') == [((1.2, 3.4, 1.25), (0.4, 0.4, 2.5))]
    assert 'bottom_scale: 1.0, top_scale: 1.0' in text  # a cylinder, not a cone
    # An empty room still sends the entity, without primitives: it replaces older furniture.
    scene.set_room((5.0, 3.5, 2.5), ())
    text = repr(scene_update(scene, 1, 'odom'))
    assert 'id: "obstacles"' in text
    assert 'CubePrimitive' not in text and 'CylinderPrimitive' not in text
    assert 'obstacles' not in repr(scene_update(SceneModel(), 1, 'odom'))  # no room: nothing


def test_rviz_markers_draw_a_cube_per_box_and_a_cylinder_per_pillar() -> None:
    scene = SceneModel()
    scene.set_room((5.5, 4.5, 2.5), LOUNGE.obstacles)
    markers = [m for m in scene_markers(scene, 3_000_000_000, 'odom').markers]
    furniture = [m for m in markers if m.ns == 'obstacles']
    assert [m.type for m in furniture] == [Marker.CUBE] * 3 + [Marker.CYLINDER]
    assert [m.id for m in furniture] == [0, 1, 2, 3]  # one marker each, replaced by id
    shelf, pillar = furniture[2], furniture[3]
    position = shelf.pose.position
    assert (position.x, position.y, position.z) == (5.3, 2.5, 1.0)
    assert (shelf.scale.x, shelf.scale.y, shelf.scale.z) == (0.4, 1.6, 2.0)
    assert (pillar.scale.x, pillar.scale.y, pillar.scale.z) == (0.4, 0.4, 2.5)
    assert pillar.pose.position.z == 1.25 and pillar.header.frame_id == 'odom'
    assert all(0 < m.color.a < 1 for m in furniture)  # the trajectory behind stays visible
    assert {m.ns for m in markers} == {
        'trajectory',
        'rays',
        'near_collisions',
        'room',
        'obstacles',
    }
    scene.set_room((5.0, 3.5, 2.5), ())
    assert 'obstacles' not in {m.ns for m in scene_markers(scene, 1, 'odom').markers}
