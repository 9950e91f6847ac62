"""A room the user describes: a YAML room file read into a `Room` (sim/rooms.py), checked
before any simulator starts (no rclpy).

    name: my_lab                  # optional (default: the file's name)
    description: the lab, with its table and pillar
    role: reporting               # choosing or reporting (default: reporting)
    size: {width: 5.0, depth: 4.0, height: 2.5}     # m
    textures:                     # any of the six; the others: the paper room's photographs
      west: photos/west.jpg       # an image file, relative to this file
      east: procedural:bricks:3   # a generated texture (sim/textures.py), skimage:NAME, #rrggbb
      floor: procedural:noise:4#a09080               # any of them may end in a #rrggbb tint
    texture_scale_m: {wall: 1.25, floor: 0.8, ceiling: 1.0}   # optional, m per image
    start: {x: 1.0, y: 1.0, yaw: 0.0}               # optional (default: the centre, heading +x)
    obstacles:                    # boxes stand on the floor; pillars reach the ceiling
      - {type: box, name: table, x: 2.0, y: 1.5, size: [1.2, 0.8], height: 0.75,
         texture: procedural:marble:3}
      - {type: pillar, name: column, x: 4.0, y: 3.0, radius: 0.2, texture: '#c0c0c0'}

x, y are the centre of an obstacle in the room's frame (x east along the south wall, y north,
the origin in the south-west corner); `size` is a box's width along x and depth along y (one
number: a square). An obstacle's `texture_scale_m` (default 1) is the metres one image covers.
Every mistake is a RoomFileError naming the file and the entry.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from delfly_sim_bridge.sim.config import SURFACES, SimConfigError
from delfly_sim_bridge.sim.obstacles import OBSTACLE_TYPES, Box, Obstacle, Pillar
from delfly_sim_bridge.sim.rooms import CHOOSING, REPORTING, Room, room
from delfly_sim_bridge.sim.textures import TextureError, check_texture

ROOM_SIZE_LIMITS = {'width': (1.0, 50.0), 'depth': (1.0, 50.0), 'height': (1.2, 10.0)}
"""Room extents a room file may give, m: the vehicle needs space, the renderer a finite room."""
MAX_OBSTACLES = 100
TEXTURE_SCHEMES = ('procedural:', 'skimage:')
_KEYS = {
    'name',
    'description',
    'role',
    'size',
    'textures',
    'texture_scale_m',
    'start',
    'obstacles',
}
_OBSTACLE_KEYS = {
    'box': {'type', 'name', 'x', 'y', 'size', 'height', 'texture', 'texture_scale_m'},
    'pillar': {'type', 'name', 'x', 'y', 'radius', 'texture', 'texture_scale_m'},
}
_TEXTURE_HELP = (
    'a texture is an image file (relative to the room file), procedural:KIND[:SEED], '
    'skimage:NAME or #rrggbb, optionally followed by a #rrggbb tint'
)


class RoomFileError(SimConfigError):
    """A room file cannot be read or describes a room the simulator cannot fly."""


def _number(value: Any, where: str, low: float = -math.inf, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise RoomFileError(f'{where} must be a finite number, got {value!r}')
    if not low <= value <= high:
        raise RoomFileError(f'{where} must be in [{low:g}, {high:g}], got {value:g}')
    return float(value)


def _mapping(value: Any, where: str, keys: set[str]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise RoomFileError(f'{where} must be a mapping, got {value!r}')
    unknown = sorted(str(key) for key in set(value) - keys)
    if unknown:
        raise RoomFileError(
            f'{where}: unknown key(s) {", ".join(unknown)} (known: {", ".join(sorted(keys))})'
        )
    return value


def resolve_texture(source: Any, folder: Path, where: str) -> str:
    """The texture source with an image file's path made absolute against the room file's
    folder; RoomFileError for a missing or unreadable image or an unknown texture."""
    if not isinstance(source, str) or not source.strip():
        raise RoomFileError(f'{where}: expected a texture, got {source!r} ({_TEXTURE_HELP})')
    base, tint = source, ''
    if '#' in source:
        base, _, colour = source.rpartition('#')
        tint = f'#{colour}'
    resolved = source
    if base and not base.startswith(TEXTURE_SCHEMES):
        path = Path(base).expanduser()
        path = path if path.is_absolute() else folder / path
        if not path.is_file():
            raise RoomFileError(f'{where}: no image file {str(path)!r} ({_TEXTURE_HELP})')
        resolved = f'{path}{tint}'
    try:
        check_texture(resolved)
    except TextureError as exc:
        raise RoomFileError(f'{where}: {exc} ({_TEXTURE_HELP})') from exc
    return resolved


def _size(value: Any) -> tuple[float, float, float]:
    size = _mapping(value, 'size', set(ROOM_SIZE_LIMITS))
    missing = sorted(set(ROOM_SIZE_LIMITS) - set(size))
    if missing:
        raise RoomFileError(f'size: missing {", ".join(missing)} (m)')
    width, depth, height = (
        _number(size[key], f'size.{key}', *ROOM_SIZE_LIMITS[key]) for key in ROOM_SIZE_LIMITS
    )
    return width, depth, height


def _obstacle(entry: Any, index: int, folder: Path, room_size: tuple[float, ...]) -> Obstacle:
    where = f'obstacles[{index}]'
    kind = entry.get('type') if isinstance(entry, Mapping) else None
    if kind not in OBSTACLE_TYPES:
        raise RoomFileError(f'{where}: type must be one of {OBSTACLE_TYPES}, got {kind!r}')
    values = _mapping(entry, where, _OBSTACLE_KEYS[kind])
    name = values.get('name', '')
    if not isinstance(name, str):
        raise RoomFileError(f'{where}: name must be a string, got {name!r}')
    if name:
        where = f'{where} ({name!r})'
    for key in ('x', 'y', 'texture') + (('size', 'height') if kind == 'box' else ('radius',)):
        if key not in values:
            raise RoomFileError(f'{where}: missing {key}')
    largest = max(room_size)
    x = _number(values['x'], f'{where}.x')
    y = _number(values['y'], f'{where}.y')
    texture = resolve_texture(values['texture'], folder, f'{where}.texture')
    scale = _number(values.get('texture_scale_m', 1.0), f'{where}.texture_scale_m', 0.01, 100.0)
    if kind == 'pillar':
        radius = _number(values['radius'], f'{where}.radius', 0.0, largest)
        return Pillar(x, y, radius, texture, scale, name)
    size = values['size']
    if isinstance(size, int | float) and not isinstance(size, bool):
        size = [size, size]
    if not (isinstance(size, list) and len(size) == 2):
        raise RoomFileError(f'{where}.size must be [width, depth] or one number, got {size!r}')
    width = _number(size[0], f'{where}.size[0]', 0.0, largest)
    depth = _number(size[1], f'{where}.size[1]', 0.0, largest)
    height = _number(values['height'], f'{where}.height', 0.0, largest)
    return Box(x, y, width, depth, height, texture, scale, name)


def parse_room(data: Any, folder: Path, default_name: str) -> Room:
    """A Room from a room file's parsed YAML; image paths are relative to `folder`."""
    values = _mapping(data, 'the room file', _KEYS)
    if 'size' not in values:
        raise RoomFileError('size: missing (size: {width: W, depth: D, height: H}, m)')
    width, depth, height = _size(values['size'])
    name = values.get('name', default_name)
    description = values.get('description', f'a room file ({default_name})')
    role = values.get('role', REPORTING)
    for key, text in (('name', name), ('description', description)):
        if not isinstance(text, str) or not text:
            raise RoomFileError(f'{key} must be a non-empty string, got {text!r}')
    if role not in (CHOOSING, REPORTING):
        raise RoomFileError(f'role must be {CHOOSING} or {REPORTING}, got {role!r}')
    textures = {
        str(surface): resolve_texture(source, folder, f'textures.{surface}')
        for surface, source in _mapping(
            values.get('textures', {}), 'textures', set(SURFACES)
        ).items()
    }
    scales = _mapping(
        values.get('texture_scale_m', {}), 'texture_scale_m', {'wall', 'floor', 'ceiling'}
    )
    scale = {
        key: _number(value, f'texture_scale_m.{key}', 0.01, 100.0) for key, value in scales.items()
    }
    start = None
    if 'start' in values:
        given = _mapping(values['start'], 'start', {'x', 'y', 'yaw'})
        if not {'x', 'y'} <= set(given):
            raise RoomFileError('start: give x and y (and yaw, rad, if not 0)')
        start = (
            _number(given['x'], 'start.x'),
            _number(given['y'], 'start.y'),
            _number(given.get('yaw', 0.0), 'start.yaw'),
        )
    obstacles = values.get('obstacles', [])
    if not isinstance(obstacles, list):
        raise RoomFileError(f'obstacles must be a list, got {obstacles!r}')
    if len(obstacles) > MAX_OBSTACLES:
        raise RoomFileError(f'obstacles: at most {MAX_OBSTACLES}, got {len(obstacles)}')
    size = (width, depth, height)
    result = Room(
        name,
        role,
        description,
        width,
        depth,
        textures,
        height=height,
        wall_texture_scale_m=scale.get('wall', 1.25),
        obstacles=tuple(_obstacle(entry, i, folder, size) for i, entry in enumerate(obstacles)),
        start=start,
        floor_texture_scale_m=scale.get('floor'),
        ceiling_texture_scale_m=scale.get('ceiling'),
    )
    try:  # the simulator's own checks: the layout, the start pose
        result.config().start_position()
    except SimConfigError as exc:
        raise RoomFileError(str(exc)) from exc
    return result


def load_room_file(path: str | Path) -> Room:
    """The Room a room file describes; RoomFileError naming the file and what is wrong."""
    path = Path(path).expanduser()
    try:
        text = path.read_text(encoding='utf-8')
    except (OSError, UnicodeDecodeError) as exc:
        where = '' if path.is_absolute() else f' (relative to {Path.cwd()})'
        raise RoomFileError(f'room file {str(path)!r}{where} cannot be read: {exc}') from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RoomFileError(f'room file {str(path)!r} is not valid YAML: {exc}') from exc
    try:
        return parse_room(data, path.resolve().parent, path.stem)
    except RoomFileError as exc:
        raise RoomFileError(f'room file {str(path)!r}: {exc}') from exc


def is_room_file(spec: str) -> bool:
    """Whether a room argument names a file rather than a room of sim/rooms.py."""
    return spec.endswith(('.yaml', '.yml')) or '/' in spec


def resolve_room(spec: str) -> Room:
    """A named room (sim/rooms.py) or, for a path, the room its file describes."""
    return load_room_file(spec) if is_room_file(spec) else room(spec)
