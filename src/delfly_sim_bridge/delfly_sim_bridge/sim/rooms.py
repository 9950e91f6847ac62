"""Named simulated rooms: sizes and wall textures that differ, for a learner that must work
in rooms it was never tuned on.

Each room has a role. Rooms for *choosing* are the ones settings may be tuned on; rooms for
*reporting* are flown only to report how the chosen settings generalise, never to choose
them (docs/results.md reports on them alone). `paper` is the default room of SimConfig, the
paper's 4 × 4 m test room lined with photographs; the room every earlier setting was fitted
to, so it is a choosing room. `lounge` (choosing) and `office` (reporting) are furnished:
boxes and pillars (sim/obstacles.py), some lower than the camera and flown over.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from delfly_sim_bridge.sim.config import DEFAULT_TEXTURES, SimConfig, SimConfigError
from delfly_sim_bridge.sim.obstacles import Box, Obstacle, Pillar

CHOOSING = 'choosing'
REPORTING = 'reporting'


@dataclass(frozen=True)
class Room:
    """A room's size, textures, furniture and role (choosing or reporting)."""

    name: str
    role: str
    description: str
    width: float
    depth: float
    textures: dict[str, str] = field(default_factory=dict)
    height: float = 2.5
    wall_texture_scale_m: float = 1.25
    obstacles: tuple[Obstacle, ...] = ()
    start: tuple[float, float, float] | None = None  # x, y, yaw; None: SimConfig's
    floor_texture_scale_m: float | None = None  # None: SimConfig's
    ceiling_texture_scale_m: float | None = None

    def values(self) -> dict[str, Any]:
        """The simulator values this room sets (size, textures, furniture, start)."""
        values: dict[str, Any] = {
            'room_width': self.width,
            'room_depth': self.depth,
            'room_height': self.height,
            'wall_texture_scale_m': self.wall_texture_scale_m,
            'textures': {**DEFAULT_TEXTURES, **self.textures},
        }
        if self.obstacles:
            values['obstacles'] = tuple(self.obstacles)
        if self.start is not None:
            values['start_x'], values['start_y'], values['start_yaw'] = self.start
        for name in ('floor_texture_scale_m', 'ceiling_texture_scale_m'):
            if getattr(self, name) is not None:
                values[name] = getattr(self, name)
        return values

    def config(self, **overrides: Any) -> SimConfig:
        """The SimConfig of this room, with any other simulator parameters overridden."""
        return SimConfig.from_dict({**self.values(), **overrides})


ROOMS: dict[str, Room] = {
    room.name: room
    for room in (
        Room(
            'paper',
            CHOOSING,
            "the paper's 4 x 4 m room, photographs on every wall (SimConfig's default)",
            4.0,
            4.0,
        ),
        Room(
            'studio',
            CHOOSING,
            '6 x 6 m, other photographs, a tinted grey brick and a coin wall',
            6.0,
            6.0,
            {
                'west': 'skimage:rocket',
                'east': 'skimage:coins#c0b090',
                'south': 'skimage:immunohistochemistry',
                'north': 'skimage:brick#9090c0',
                'floor': 'skimage:gravel#8080a0',
                'ceiling': 'skimage:grass#e0e0e0',
            },
            wall_texture_scale_m=1.6,
        ),
        Room(
            'workshop',
            CHOOSING,
            '3 x 3.5 m, generated textures: bricks, stripes, noise and a plain wall',
            3.0,
            3.5,
            {
                'west': 'procedural:bricks:11',
                'east': 'procedural:stripes:12',
                'south': 'procedural:noise:13',
                'north': 'procedural:plain:14',
                'floor': 'procedural:noise:15#a09080',
                'ceiling': 'procedural:plain:16#f0f0f0',
            },
        ),
        Room(
            'gallery',
            REPORTING,
            '5 x 3.5 m, photographs none of the choosing rooms use (space, an eye, text, a clock)',
            5.0,
            3.5,
            {
                'west': 'skimage:hubble_deep_field',
                'east': 'skimage:retina',
                'south': 'skimage:page#d0c8b0',
                'north': 'skimage:clock#b0c0d0',
                'floor': 'skimage:moon#a08060',
                'ceiling': 'skimage:camera#e8e8e8',
            },
            wall_texture_scale_m=1.4,
        ),
        Room(
            'tiled',
            REPORTING,
            '4.5 x 3 m, generated tiles, marble, dots and bricks; no photograph',
            4.5,
            3.0,
            {
                'west': 'procedural:tiles:21',
                'east': 'procedural:marble:22',
                'south': 'procedural:dots:23',
                'north': 'procedural:bricks:24',
                'floor': 'procedural:tiles:25#b0a090',
                'ceiling': 'procedural:plain:26#f0f0f0',
            },
            wall_texture_scale_m=1.0,
        ),
        Room(
            'hall',
            REPORTING,
            '7 x 5 m, two plain painted walls, one busy text wall, one marble wall',
            7.0,
            5.0,
            {
                'west': 'procedural:plain:31',
                'east': 'skimage:text#c0d0c0',
                'south': 'procedural:plain:33',
                'north': 'procedural:marble:34',
                'floor': 'skimage:gravel#706050',
                'ceiling': 'procedural:plain:36#f0f0f0',
            },
            wall_texture_scale_m=1.8,
        ),
        Room(
            'lounge',
            CHOOSING,
            '5.5 x 4.5 m, furnished: a sofa and a table (flown over), a bookshelf, a pillar',
            5.5,
            4.5,
            {
                'west': 'procedural:stripes:51',
                'east': 'procedural:tiles:52',
                'south': 'procedural:marble:53',
                'north': 'procedural:bricks:54',
                'floor': 'procedural:noise:55#908070',
                'ceiling': 'procedural:plain:56#f0f0f0',
            },
            wall_texture_scale_m=1.3,
            obstacles=(
                Box(1.5, 0.45, 1.8, 0.8, 0.8, 'procedural:noise:57#c09080', 0.8, 'sofa'),
                Box(2.75, 2.2, 1.0, 0.6, 0.45, 'procedural:marble:58#b08060', 0.6, 'table'),
                Box(5.3, 2.5, 0.4, 1.6, 2.0, 'procedural:stripes:59#d0c0a0', 0.8, 'bookshelf'),
                Pillar(1.2, 3.4, 0.2, 'procedural:plain:60#e0e0e0', name='pillar'),
            ),
            start=(2.75, 3.5, 0.0),
        ),
        Room(
            'office',
            REPORTING,
            '6.5 x 4 m, furnished: a desk (flown over), a cupboard, a filing cabinet, two pillars',
            6.5,
            4.0,
            {
                'west': 'procedural:dots:61',
                'east': 'procedural:plain:62',
                'south': 'procedural:stripes:63',
                'north': 'procedural:tiles:64',
                'floor': 'procedural:tiles:65#a0a0a0',
                'ceiling': 'procedural:plain:66#f0f0f0',
            },
            wall_texture_scale_m=1.5,
            obstacles=(
                Box(1.5, 3.65, 1.4, 0.7, 0.75, 'procedural:marble:67', 0.8, 'desk'),
                Box(6.2, 1.0, 0.6, 1.2, 1.8, 'procedural:bricks:68#c0c0d0', 1.0, 'cupboard'),
                Box(3.5, 0.3, 0.5, 0.6, 1.3, 'procedural:plain:69#8090a0', 1.0, 'cabinet'),
                Pillar(2.5, 2.0, 0.18, 'procedural:noise:70', name='pillar west'),
                Pillar(4.5, 2.2, 0.18, 'procedural:noise:71', name='pillar east'),
            ),
            start=(1.0, 1.0, 0.0),
        ),
    )
}


def room(name: str) -> Room:
    """The room called `name`; SimConfigError naming the known rooms otherwise."""
    try:
        return ROOMS[name]
    except KeyError:
        raise SimConfigError(f'unknown room {name!r} (one of {sorted(ROOMS)})') from None


def rooms_for(role: str) -> list[Room]:
    """The rooms of one role, in a fixed order."""
    return [entry for entry in ROOMS.values() if entry.role == role]
