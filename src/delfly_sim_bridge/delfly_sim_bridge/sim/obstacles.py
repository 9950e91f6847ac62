"""Furniture in a room: axis-aligned boxes standing on the floor and floor-to-ceiling pillars.

Plain geometry (no rclpy): the layout checks a room's obstacles must pass, the horizontal
distance a ray travels before it meets one (ground truth and the range sensor), the sweep the
vehicle's body makes towards one (contacts) and the per-pixel intersections the renderer
uses. The room is the box [0, width] x [0, depth] x [0, height] of sim/config.py.

A box lower than the vehicle is flown over (a table under a camera at 1 m): only what stands
at the vehicle's height stops it or is seen by its range sensor. The simulator moves the
vehicle horizontally only, so a vehicle that sinks below a box's top from above is not
stopped by the top (it leaves through the nearest side; see `sweep_distance`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from delfly_sim_bridge.errors import SimBridgeError

MIN_OBSTACLE_SIZE = 0.05  # m: the smallest box side, box height or pillar radius
OBSTACLE_TYPES = ('box', 'pillar')


class ObstacleError(SimBridgeError, ValueError):
    """An obstacle is out of range, outside the room or overlaps another one."""


@dataclass(frozen=True)
class Box:
    """An axis-aligned box on the floor: centre (x, y), footprint width (x) by depth (y),
    height from the floor; one texture on its four sides and its top."""

    x: float
    y: float
    width: float
    depth: float
    height: float
    texture: str = '#806040'
    texture_scale_m: float = 1.0
    name: str = ''

    kind: ClassVar[str] = 'box'

    def bounds(self, grow: float = 0.0) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the footprint, grown by `grow` on every side."""
        hw, hd = 0.5 * self.width + grow, 0.5 * self.depth + grow
        return self.x - hw, self.y - hd, self.x + hw, self.y + hd

    def gap(self, x: float, y: float) -> float:
        """Horizontal distance from (x, y) to the footprint (0 inside)."""
        x0, y0, x1, y1 = self.bounds()
        return math.hypot(max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1))


@dataclass(frozen=True)
class Pillar:
    """A vertical cylinder from the floor to the ceiling: centre (x, y) and radius."""

    x: float
    y: float
    radius: float
    texture: str = '#a0a0a0'
    texture_scale_m: float = 1.0
    name: str = ''

    kind: ClassVar[str] = 'pillar'

    def bounds(self, grow: float = 0.0) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the square around the footprint, grown by `grow`."""
        r = self.radius + grow
        return self.x - r, self.y - r, self.x + r, self.y + r

    def gap(self, x: float, y: float) -> float:
        """Horizontal distance from (x, y) to the footprint (0 inside)."""
        return max(math.hypot(x - self.x, y - self.y) - self.radius, 0.0)


Obstacle = Box | Pillar


def describe(obstacles: Sequence[Obstacle]) -> str:
    """The obstacles as compact JSON (the sim node's diagnostics carry it, so that the report
    of a recorded flight can draw them: `parse_described`)."""
    rows: list[dict[str, object]] = []
    for item in obstacles:
        row: dict[str, object] = {'type': item.kind, 'name': item.name, 'x': item.x, 'y': item.y}
        if isinstance(item, Box):
            row.update(width=item.width, depth=item.depth, height=item.height)
        else:
            row['radius'] = item.radius
        rows.append(row)
    return json.dumps(rows, separators=(',', ':'))


def parse_described(text: str) -> tuple[Obstacle, ...]:
    """The obstacles `describe` wrote (textures are not carried); ObstacleError otherwise."""
    try:
        rows = json.loads(text)
        result: list[Obstacle] = []
        for row in rows:
            x, y, name = float(row['x']), float(row['y']), str(row['name'])
            if row['type'] == 'box':
                width, depth = float(row['width']), float(row['depth'])
                result.append(Box(x, y, width, depth, float(row['height']), name=name))
            elif row['type'] == 'pillar':
                result.append(Pillar(x, y, float(row['radius']), name=name))
            else:
                raise ObstacleError(f'unknown obstacle type {row["type"]!r}')
    except (ValueError, TypeError, KeyError) as exc:
        raise ObstacleError(f'not a list of obstacles: {text[:80]!r} ({exc})') from exc
    return tuple(result)


def label(obstacles: Sequence[Obstacle], index: int) -> str:
    """How errors name an obstacle: its place in the list, its kind and its name."""
    item = obstacles[index]
    named = f' {item.name!r}' if item.name else ''
    return f'obstacles[{index}] ({item.kind}{named})'


def top(obstacle: Obstacle, room_height: float) -> float:
    """The height an obstacle reaches (a pillar: the ceiling)."""
    return obstacle.height if isinstance(obstacle, Box) else room_height


def _overlap(a: Obstacle, b: Obstacle) -> bool:
    """The footprints share some area (touching is allowed: a cupboard beside a shelf)."""
    if isinstance(a, Pillar) and isinstance(b, Pillar):
        return math.hypot(a.x - b.x, a.y - b.y) < a.radius + b.radius - 1e-9
    if isinstance(a, Pillar):
        a, b = b, a
    if isinstance(b, Pillar):  # a is a box
        return a.gap(b.x, b.y) < b.radius - 1e-9
    ax0, ay0, ax1, ay1 = a.bounds()
    bx0, by0, bx1, by1 = b.bounds()
    return min(ax1, bx1) - max(ax0, bx0) > 1e-9 and min(ay1, by1) - max(ay0, by0) > 1e-9


def check_layout(obstacles: Sequence[Obstacle], width: float, depth: float, height: float) -> None:
    """ObstacleError naming the first obstacle out of range, outside the room or overlapping
    another: a room the simulator can fly."""
    for index, item in enumerate(obstacles):
        name = label(obstacles, index)
        if not isinstance(item, Box | Pillar):
            raise ObstacleError(f'obstacles[{index}] is not a Box or a Pillar: {item!r}')
        numbers = {'x': item.x, 'y': item.y, 'texture_scale_m': item.texture_scale_m}
        if isinstance(item, Box):
            numbers.update(width=item.width, depth=item.depth, height=item.height)
        else:
            numbers['radius'] = item.radius
        for key, value in numbers.items():
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise ObstacleError(f'{name}: {key} must be a finite number, got {value!r}')
        sizes = {k: v for k, v in numbers.items() if k in ('width', 'depth', 'height', 'radius')}
        for key, value in sizes.items():
            if value < MIN_OBSTACLE_SIZE:
                raise ObstacleError(
                    f'{name}: {key} must be at least {MIN_OBSTACLE_SIZE} m, got {value!r}'
                )
        if item.texture_scale_m <= 0:
            raise ObstacleError(f'{name}: texture_scale_m must be > 0')
        if isinstance(item, Box) and item.height > height:
            raise ObstacleError(
                f'{name}: height {item.height:g} m is above the ceiling ({height:g} m)'
            )
        x0, y0, x1, y1 = item.bounds()
        if x0 < -1e-9 or y0 < -1e-9 or x1 > width + 1e-9 or y1 > depth + 1e-9:
            raise ObstacleError(
                f'{name}: it leaves the {width:g} x {depth:g} m room (its footprint spans '
                f'x {x0:g}..{x1:g}, y {y0:g}..{y1:g} m)'
            )
        for other in range(index):
            if _overlap(obstacles[other], item):
                raise ObstacleError(f'{name} overlaps {label(obstacles, other)}')


def blocking_at(obstacles: Sequence[Obstacle], x: float, y: float, margin: float) -> int | None:
    """Index of the first obstacle whose footprint is within `margin` of (x, y), or None."""
    for index, item in enumerate(obstacles):
        if item.gap(x, y) < margin:
            return index
    return None


def _ray_box_2d(
    x0: float, y0: float, x1: float, y1: float, ox: float, oy: float, dx: float, dy: float
) -> tuple[float, float]:
    """(t_near, t_far) of a 2-D ray against a rectangle (t_near > t_far: a miss)."""
    t_near, t_far = -math.inf, math.inf
    for o, d, lo, hi in ((ox, dx, x0, x1), (oy, dy, y0, y1)):
        if d == 0.0:
            if not lo <= o <= hi:
                return math.inf, -math.inf
            continue
        ta, tb = (lo - o) / d, (hi - o) / d
        t_near, t_far = max(t_near, min(ta, tb)), min(t_far, max(ta, tb))
    return t_near, t_far


def _ray_circle_2d(
    cx: float, cy: float, r: float, ox: float, oy: float, dx: float, dy: float
) -> tuple[float, float]:
    """(t_near, t_far) of a 2-D ray against a circle; (inf, -inf) when it misses."""
    a = dx * dx + dy * dy
    if a == 0.0:
        inside = math.hypot(ox - cx, oy - cy) <= r
        return (-math.inf, math.inf) if inside else (math.inf, -math.inf)
    px, py = ox - cx, oy - cy
    b = px * dx + py * dy
    c = px * px + py * py - r * r
    disc = b * b - a * c
    if disc < 0:
        return math.inf, -math.inf
    root = math.sqrt(disc)
    return (-b - root) / a, (-b + root) / a


def ray_distance(
    obstacles: Sequence[Obstacle],
    origin: tuple[float, float, float],
    direction: tuple[float, float, float],
    room_height: float,
) -> float:
    """Distance along the unit-normalised ray to the nearest obstacle surface (inf: none).

    A ray that starts inside an obstacle sees it at 0.
    """
    norm = math.sqrt(sum(c * c for c in direction))
    if not norm > 0:
        raise ObstacleError('ray direction must be non-zero')
    ox, oy, oz = origin
    dx, dy, dz = (c / norm for c in direction)
    best = math.inf
    for item in obstacles:
        if isinstance(item, Box):
            t_near, t_far = _ray_box_2d(*item.bounds(), ox, oy, dx, dy)
            z_lo, z_hi = 0.0, item.height
        else:
            t_near, t_far = _ray_circle_2d(item.x, item.y, item.radius, ox, oy, dx, dy)
            z_lo, z_hi = 0.0, room_height
        if dz != 0.0:  # the slab of the obstacle's height
            ta, tb = (z_lo - oz) / dz, (z_hi - oz) / dz
            t_near, t_far = max(t_near, min(ta, tb)), min(t_far, max(ta, tb))
        elif not z_lo <= oz <= z_hi:
            continue
        if t_near <= t_far and t_far >= 0.0:
            best = min(best, max(t_near, 0.0))
    return best


def sweep_distance(
    obstacles: Sequence[Obstacle], x: float, y: float, z: float, yaw: float, radius: float
) -> float:
    """How far the vehicle (a disc of `radius` at height z) can fly along yaw before its body
    meets an obstacle that stands at its height (inf: none).

    A vehicle already within `radius` of an obstacle (stopped at it, or sunk below a box's top
    from above) is stopped only when it flies towards the obstacle: it can always leave.
    """
    return sweep_hit(obstacles, x, y, z, yaw, radius)[0]


def contact_normal(obstacle: Obstacle, x: float, y: float) -> tuple[float, float]:
    """The outward horizontal unit normal of an obstacle seen from (x, y) outside it: from
    the nearest point of its footprint (a box's corners are round, as its grown shape)."""
    if isinstance(obstacle, Box):
        x0, y0, x1, y1 = obstacle.bounds()
        nx, ny = x - min(max(x, x0), x1), y - min(max(y, y0), y1)
    else:
        nx, ny = x - obstacle.x, y - obstacle.y
    norm = math.hypot(nx, ny)
    if norm == 0.0:
        return 0.0, 0.0
    return nx / norm, ny / norm


def sweep_hit(
    obstacles: Sequence[Obstacle],
    x: float,
    y: float,
    z: float,
    yaw: float,
    radius: float,
    skip: int | None = None,
) -> tuple[float, int | None]:
    """sweep_distance and the index of the obstacle met (None: none); `skip` one of them."""
    dx, dy = math.cos(yaw), math.sin(yaw)
    best, which = math.inf, None
    for index, item in enumerate(obstacles):
        if index == skip:
            continue
        if isinstance(item, Box):
            if z >= item.height:
                continue
            x0, y0, x1, y1 = item.bounds(radius)
            t_near, t_far = _ray_box_2d(x0, y0, x1, y1, x, y, dx, dy)
            inside = x0 < x < x1 and y0 < y < y1
            if inside:  # the outward normal of the nearest side of the grown box
                gaps = ((x - x0, -1.0, 0.0), (x1 - x, 1.0, 0.0), (y - y0, 0.0, -1.0))
                _, nx, ny = min((*gaps, (y1 - y, 0.0, 1.0)))
                toward = dx * nx + dy * ny < 0.0
        else:
            t_near, t_far = _ray_circle_2d(item.x, item.y, item.radius + radius, x, y, dx, dy)
            inside = math.hypot(x - item.x, y - item.y) < item.radius + radius
            toward = (x - item.x) * dx + (y - item.y) * dy < 0.0
        if inside:
            if toward and best > 0.0:
                best, which = 0.0, index
            continue
        if t_near <= t_far and 0.0 <= t_near < best:
            best, which = t_near, index
    return best, which


def pixel_hits(
    obstacle: Obstacle, origin: np.ndarray, rays: np.ndarray, room_height: float
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised: (t, face) of every ray against one obstacle (t = inf: a miss).

    rays are (N, 3) and need not be unit length (t is along them). face: a box's side
    0..3 (west, east, south, north, as the walls) or 4 (its top); a pillar's 0.
    """
    with np.errstate(divide='ignore', invalid='ignore'):
        if isinstance(obstacle, Box):
            x0, y0, x1, y1 = obstacle.bounds()
            low = np.array([x0, y0, 0.0])
            high = np.array([x1, y1, obstacle.height])
            ta = (low - origin) / rays
            tb = (high - origin) / rays
            near = np.minimum(ta, tb)
            far = np.maximum(ta, tb)
            # A zero component: inside the slab for ever or never.
            flat = rays == 0
            inside = (origin >= low) & (origin <= high)
            near = np.where(flat, np.where(inside, -np.inf, np.inf), near)
            far = np.where(flat, np.where(inside, np.inf, -np.inf), far)
            axis = np.argmax(near, axis=1)
            t_near = near[np.arange(len(rays)), axis]
            t_far = far.min(axis=1)
            hit = (t_near <= t_far) & (t_near > 0)
            # The face entered: an axis and the side the ray comes from (a ray going -x
            # enters through the east face, +x through the west one; z: only the top).
            going = rays[np.arange(len(rays)), axis]
            face = np.where(axis == 2, 4, 2 * axis + (going < 0))
            return np.where(hit, t_near, np.inf), face
        px, py = origin[0] - obstacle.x, origin[1] - obstacle.y
        a = rays[:, 0] ** 2 + rays[:, 1] ** 2
        b = px * rays[:, 0] + py * rays[:, 1]
        c = px * px + py * py - obstacle.radius**2
        disc = b * b - a * c
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
        z = origin[2] + t * rays[:, 2]
        hit = (disc >= 0) & (a > 0) & (t > 0) & (z >= 0) & (z <= room_height)
        return np.where(hit, t, np.inf), np.zeros(len(rays), dtype=np.int64)
