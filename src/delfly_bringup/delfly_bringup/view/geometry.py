"""What the live view draws, as plain numbers: no rclpy, no Foxglove, unit-tested directly.

The view node feeds this module with what arrives (image size, estimates, poses, near
collisions, diagnostics) and renders the result twice: as Foxglove messages for the WebSocket
server (view.foxglove_messages) and as visualization_msgs markers for RViz (view.markers).
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from delfly_sim_bridge.sim.obstacles import (
    Box,
    Obstacle,
    ObstacleError,
    check_layout,
    parse_described,
    top,
)
from delfly_ssl_learner.core.heading import yaw_from_quaternion
from delfly_ssl_learner.core.histogram import default_regions

from delfly_bringup.errors import BringupError

# Regions the learner estimates and the avoidance controller steers by (core.histogram).
DRAWN_REGIONS = ('front', 'left')
REGION_COLOURS = {'front': (0.10, 0.65, 1.00), 'left': (1.00, 0.60, 0.10)}
NEAR_COLOUR = (0.95, 0.15, 0.15)
OBSTACLE_COLOURS = {'box': (0.70, 0.50, 0.30), 'pillar': (0.60, 0.60, 0.68)}
OBSTACLE_ALPHA = 0.6  # the trajectory behind a cupboard stays visible
# The simulator's diagnostics (sim_node) that give its room; `obstacles` only in a furnished one.
ROOM_KEYS = ('room_width', 'room_depth', 'room_height')
MAX_OBSTACLES = 256  # a longer list is refused, not cut short: the view draws the whole room


class ViewInputError(BringupError, ValueError):
    """A message the view cannot draw (it is counted and dropped, the view keeps running)."""


# -- the camera image -----------------------------------------------------------------------------


@dataclass(frozen=True)
class RegionLabel:
    """One region's box on the image and the estimate written in it (pixels, top-left origin)."""

    region: str
    x0: float
    x1: float
    height: float
    distance: float  # m; NaN while the learner has no samples
    text: str
    bar: float  # fraction 0..1 of the region's width: the estimate against `full_scale`


@dataclass(frozen=True)
class ImagePlan:
    """The region split line and each region's label, for an image of width × height pixels."""

    width: int
    height: int
    split_x: float
    labels: tuple[RegionLabel, ...]


def estimate_text(region: str, distance: float) -> str:
    """'front 1.23 m', or 'front: no samples yet' while the learner returns NaN."""
    if not math.isfinite(distance):
        return f'{region}: no samples yet'
    return f'{region} {distance:.2f} m'


def image_plan(
    width: int,
    height: int,
    estimates: Mapping[str, float],
    front_split: float = 0.5,
    full_scale: float = 3.0,
) -> ImagePlan:
    """Where the front/left split and the estimates go on a width × height camera image.

    The regions are the histogram node's (core.histogram.default_regions), so the drawn split
    is the one the learner's inputs were made with.
    """
    if width <= 0 or height <= 0:
        raise ViewInputError(f'image size must be positive, got {width}×{height}')
    if not full_scale > 0:
        raise ViewInputError(f'full_scale must be > 0, got {full_scale}')
    regions = {spec.name: spec for spec in default_regions(front_split)}
    labels = []
    for name in DRAWN_REGIONS:
        spec = regions[name]
        distance = float(estimates.get(name, math.nan))
        bar = min(max(distance / full_scale, 0.0), 1.0) if math.isfinite(distance) else 0.0
        labels.append(
            RegionLabel(
                region=name,
                x0=spec.x_start * width,
                x1=spec.x_end * width,
                height=float(height),
                distance=distance,
                text=estimate_text(name, distance),
                bar=bar,
            )
        )
    return ImagePlan(int(width), int(height), front_split * width, tuple(labels))


def image_header_from_cdr(data: bytes | memoryview) -> tuple[int, int, int, str]:
    """(stamp ns, width, height, encoding) of a serialized sensor_msgs/Image, without copying.

    The view forwards camera images as the bytes DDS delivered; it needs only their size and
    stamp, so it reads them from the CDR layout (encapsulation header, Header, height, width,
    encoding) instead of deserializing 37 kB per frame.
    """
    buffer = memoryview(data)
    try:
        if bytes(buffer[:2]) not in (b'\x00\x01', b'\x00\x00'):
            raise ViewInputError('not little- or big-endian plain CDR')
        order = '<' if buffer[1] == 1 else '>'
        offset = 4
        sec, nanosec, frame_len = struct.unpack_from(f'{order}iII', buffer, offset)
        offset += 12 + frame_len
        offset += -(offset - 4) % 4  # CDR aligns from the end of the encapsulation header
        height, width, encoding_len = struct.unpack_from(f'{order}III', buffer, offset)
        offset += 12
        encoding = bytes(buffer[offset : offset + encoding_len]).rstrip(b'\x00').decode()
    except (struct.error, UnicodeDecodeError, IndexError) as exc:
        raise ViewInputError(f'not a serialized sensor_msgs/Image: {exc}') from exc
    if encoding_len == 0 or offset + encoding_len > len(buffer):
        raise ViewInputError('not a serialized sensor_msgs/Image: truncated encoding')
    return sec * 1_000_000_000 + nanosec, int(width), int(height), encoding


def _cdr_string_end(buffer: memoryview, offset: int, order: str) -> int:
    """Offset after a CDR string that starts (aligned to 4) at `offset`."""
    offset += -(offset - 4) % 4
    (length,) = struct.unpack_from(f'{order}I', buffer, offset)
    end: int = offset + 4 + length
    if end > len(buffer):
        raise ViewInputError('truncated string')
    return end


def odom_pose_from_cdr(data: bytes | memoryview) -> Pose2D:
    """The pose of a serialized nav_msgs/Odometry, read from its CDR layout.

    The scene needs only the position and yaw of each odometry message, and reading them
    from the bytes DDS delivered avoids deserializing two 36-element covariances per message
    in Python, which is most of what the idle view costs.
    """
    buffer = memoryview(data)
    try:
        if bytes(buffer[:2]) not in (b'\x00\x01', b'\x00\x00'):
            raise ViewInputError('not little- or big-endian plain CDR')
        order = '<' if buffer[1] == 1 else '>'
        offset = _cdr_string_end(buffer, 12, order)  # after stamp: header.frame_id
        offset = _cdr_string_end(buffer, offset, order)  # child_frame_id
        offset += -(offset - 4) % 8  # doubles align to 8 from the end of the encapsulation
        x, y, z, qx, qy, qz, qw = struct.unpack_from(f'{order}7d', buffer, offset)
    except (struct.error, IndexError, ViewInputError) as exc:
        raise ViewInputError(f'not a serialized nav_msgs/Odometry: {exc}') from exc
    return Pose2D(x, y, z, yaw_from_quaternion(qz, qw, qx, qy))


# -- the 3D scene --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Pose2D:
    """Position (m) and yaw (rad) of the vehicle in the odometry frame."""

    x: float
    y: float
    z: float
    yaw: float


@dataclass(frozen=True)
class Ray:
    """An estimated distance drawn from the vehicle along its region's bearing."""

    region: str
    yaw: float  # world yaw of the ray, rad
    length: float  # m; the estimate


@dataclass(frozen=True)
class CameraGeometry:
    """Where the regions look: the simulator's hfov and camera yaw offset (left of flight)."""

    hfov_deg: float = 60.0
    yaw_offset_deg: float = 15.0
    front_split: float = 0.5

    def bearing(self, region: str) -> float:
        """Yaw (rad, left positive) of a region's centre column relative to the flight axis."""
        regions = {spec.name: spec for spec in default_regions(self.front_split)}
        if region not in regions:
            raise ViewInputError(f'unknown region {region!r}')
        spec = regions[region]
        centre = 0.5 * (spec.x_start + spec.x_end)
        half_width = math.tan(0.5 * math.radians(self.hfov_deg))
        return math.radians(self.yaw_offset_deg) + math.atan((1.0 - 2.0 * centre) * half_width)


def _check_room(width: float, depth: float, height: float) -> None:
    sizes = (width, depth, height)
    if not all(math.isfinite(v) and v > 0 for v in sizes):
        raise ViewInputError(f'room size must be positive, got {width}×{depth}×{height}')


def room_edges(
    width: float, depth: float, height: float
) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """The 12 edges of the simulator's room, the box [0, width] × [0, depth] × [0, height]."""
    _check_room(width, depth, height)
    corners = [(x, y, z) for z in (0.0, height) for y in (0.0, depth) for x in (0.0, width)]
    edges = []
    for i, a in enumerate(corners):
        for b in corners[i + 1 :]:
            if sum(1 for p, q in zip(a, b, strict=True) if p != q) == 1:
                edges.append((a, b))
    return edges


def room_from_diagnostics(
    values: Mapping[str, str],
) -> tuple[tuple[float, float, float], tuple[Obstacle, ...]] | None:
    """The room size and furniture in the simulator's diagnostics values, or None when they do
    not give the whole size (a simulator from before `room_height`: the view asks its
    parameters instead). ViewInputError for a size or obstacles the view cannot draw.

    The simulator's parameters keep their defaults when it flies a named room or a room file,
    so only its diagnostics say which room it really flies.
    """
    if not all(key in values for key in ROOM_KEYS):
        return None
    try:
        width, depth, height = (float(values[key]) for key in ROOM_KEYS)
    except ValueError as exc:
        raise ViewInputError(f'the room size is not numbers: {exc}') from exc
    _check_room(width, depth, height)
    text = values.get('obstacles', '')
    if not text:
        return (width, depth, height), ()
    try:
        obstacles = parse_described(text)
        if len(obstacles) > MAX_OBSTACLES:
            raise ViewInputError(f'{len(obstacles)} obstacles, more than {MAX_OBSTACLES}')
        check_layout(obstacles, width, depth, height)
    except ObstacleError as exc:
        raise ViewInputError(f'the obstacles cannot be drawn: {exc}') from exc
    return (width, depth, height), obstacles


@dataclass(frozen=True)
class Solid:
    """An obstacle as a 3D panel draws it: a box or an upright cylinder given by its centre and
    its extent along x, y and z (m), as Foxglove's primitives and RViz's markers both take."""

    kind: str  # 'box' or 'pillar'
    name: str
    centre: tuple[float, float, float]
    size: tuple[float, float, float]


def obstacle_solids(obstacles: Iterable[Obstacle], room_height: float) -> list[Solid]:
    """Each obstacle at its footprint and height: a box from the floor to its top, a pillar
    from the floor to the ceiling (sim/obstacles.py)."""
    solids = []
    for item in obstacles:
        height = float(top(item, room_height))
        if isinstance(item, Box):
            size = (float(item.width), float(item.depth), height)
        else:
            size = (2.0 * item.radius, 2.0 * item.radius, height)
        centre = (float(item.x), float(item.y), 0.5 * height)
        solids.append(Solid(item.kind, item.name, centre, size))
    return solids


@dataclass
class SceneModel:
    """What the 3D scene shows, updated as messages arrive; bounded in memory."""

    max_trajectory: int = 5000
    min_step: float = 0.02  # m; closer trajectory points are not kept
    room: tuple[float, float, float] | None = None
    obstacles: tuple[Obstacle, ...] = ()  # the room's furniture (only with a room)
    pose: Pose2D | None = None
    rays: dict[str, Ray] = field(default_factory=dict)
    camera: CameraGeometry = field(default_factory=CameraGeometry)
    trajectory: deque[tuple[float, float, float]] = field(init=False)
    near_collisions: deque[tuple[float, float, float]] = field(init=False)

    def __post_init__(self) -> None:
        self.trajectory = deque(maxlen=self.max_trajectory)
        self.near_collisions = deque(maxlen=500)

    def set_room(
        self, size: tuple[float, float, float], obstacles: tuple[Obstacle, ...] = ()
    ) -> None:
        """The room's walls and furniture; ViewInputError (and the old room kept) for a size
        that cannot be drawn."""
        _check_room(*size)
        self.room, self.obstacles = size, obstacles

    def solids(self) -> list[Solid]:
        """The furniture to draw (none while the room is unknown)."""
        return obstacle_solids(self.obstacles, self.room[2]) if self.room is not None else []

    def add_pose(self, pose: Pose2D) -> None:
        values = (pose.x, pose.y, pose.z, pose.yaw)
        if not all(math.isfinite(v) for v in values):
            raise ViewInputError(f'non-finite pose {values}')
        self.pose = pose
        if self.trajectory:
            last = self.trajectory[-1]
            if math.dist(last, (pose.x, pose.y, pose.z)) < self.min_step:
                return
        self.trajectory.append((pose.x, pose.y, pose.z))

    def set_estimates(self, estimates: Mapping[str, float]) -> None:
        """Rays from the current pose; a region without a finite estimate has no ray."""
        if self.pose is None:
            return
        self.rays = {}
        for region in DRAWN_REGIONS:
            distance = float(estimates.get(region, math.nan))
            if math.isfinite(distance) and distance > 0:
                yaw = self.pose.yaw + self.camera.bearing(region)
                self.rays[region] = Ray(region, yaw, distance)

    def add_near_collision(self) -> tuple[float, float, float] | None:
        """Mark where the vehicle is now; None before the first pose."""
        if self.pose is None:
            return None
        point = (self.pose.x, self.pose.y, self.pose.z)
        self.near_collisions.append(point)
        return point


def ray_end(pose: Pose2D, ray: Ray) -> tuple[float, float, float]:
    """The far end of a ray drawn from the pose (horizontal, at the camera height)."""
    return (
        pose.x + ray.length * math.cos(ray.yaw),
        pose.y + ray.length * math.sin(ray.yaw),
        pose.z,
    )


# -- events --------------------------------------------------------------------------------------


def controller_mode(statuses: Iterable[tuple[str, Mapping[str, str]]]) -> str | None:
    """The avoidance controller's mode from a DiagnosticArray's (name, values), if it is there."""
    for name, values in statuses:
        if 'avoidance' in name and 'mode' in values:
            return values['mode']
    return None


class ModeTracker:
    """Reports the controller mode only when it changes (events, not a stream)."""

    def __init__(self) -> None:
        self.mode: str | None = None

    def update(self, mode: str | None) -> str | None:
        """An event text when the mode changed, else None."""
        if mode is None or mode == self.mode:
            return None
        previous, self.mode = self.mode, mode
        if previous is None:
            return f'controller mode: {mode}'
        return f'controller mode: {previous} -> {mode}'


def near_collision_text(stamp_s: float, trigger: float, speed: float) -> str:
    return f'near collision at t = {stamp_s:.1f} s (trigger {trigger:.2f} m, {speed:.2f} m/s)'
