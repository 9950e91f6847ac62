"""Simulator configuration: one validated dataclass shared by the core, the node and tools.

Coordinates (all in metres, radians): the room is the box [0, room_width] x [0, room_depth]
x [0, room_height] in the `map` frame, x east, y north, z up. Yaw is measured from +x,
counter-clockwise (left) positive, as in REP-103.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from delfly_runtime.fields import described

from delfly_sim_bridge.errors import SimBridgeError
from delfly_sim_bridge.sim.obstacles import (
    Obstacle,
    ObstacleError,
    blocking_at,
    check_layout,
    label,
)

SURFACES = ('west', 'east', 'south', 'north', 'floor', 'ceiling')
"""Surface order used everywhere: index = 2 * axis + (1 if the upper bound else 0)."""

DEFAULT_TEXTURES = {
    'west': 'skimage:chelsea',
    'east': 'skimage:brick#d08060',
    'south': 'skimage:coffee',
    'north': 'skimage:astronaut',
    'floor': 'skimage:gravel#a89070',
    'ceiling': 'skimage:grass#d8d8d8',
}
"""Photographs bundled with scikit-image; every wall differs, as in the paper's test room."""


PROXIMITY_KINDS = ('ir', 'tof', 'ultrasonic')
"""Range sensor shapes: the IR's narrow beam, a time-of-flight or an ultrasonic cone."""


class SimConfigError(SimBridgeError, ValueError):
    """A simulator parameter is out of its valid range."""


@dataclass
class SimConfig:
    """All simulator parameters, with the paper's setup (section IV-V) as defaults.

    Each field says what it is (`described`): the sim node's parameter table is made from them.
    """

    room_width: float = described(4.0, 'room x extent, m')
    room_depth: float = described(4.0, 'room y extent, m')
    room_height: float = described(2.5, 'room height, m')
    image_width: int = described(128, 'camera image width, px')
    image_height: int = described(96, 'camera image height, px')
    hfov_deg: float = described(60.0, 'horizontal field of view, degrees')
    camera_yaw_offset_deg: float = described(
        15.0, 'camera yaw left of the flight direction, degrees'
    )
    camera_height: float = described(1.0, 'camera height above the floor, m')
    speed: float = described(0.55, 'autopilot forward speed, m/s')
    frame_rate: float = described(10.0, 'frames per sim second (the default step)')
    max_speed: float = described(2.0, 'commands are clamped to [0, max_speed], m/s')
    max_yaw_rate: float = described(3.0, 'commands are clamped to +-max_yaw_rate, rad/s')
    collision_radius: float = described(0.1, 'the vehicle stops this far from a wall (contact), m')
    proximity_max_range: float = described(0.6, 'IR sensor max range, m (+inf beyond)')
    proximity_min_range: float = described(0.02, 'IR sensor min range, m (-inf below, REP-117)')
    proximity_fov_deg: float = described(10.0, 'IR sensor field of view, degrees')
    proximity_noise_std: float = described(0.0, 'IR sensor gaussian noise std, m')
    autopilot_trigger_range: float = described(0.5, 'autopilot turns when proximity <= this, m')
    autopilot_min_clearance: float = described(
        1.0, 'a new autopilot heading must have this much free space, m'
    )
    start_x: float = described(math.nan, 'start x, m; NaN: room centre')
    start_y: float = described(math.nan, 'start y, m; NaN: room centre')
    start_yaw: float = described(0.0, 'start heading from +x, rad')
    textures: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_TEXTURES))
    # Furniture (sim/obstacles.py): boxes and pillars, each with its own texture; none in the
    # named empty rooms. Set by a room (sim/rooms.py) or a room file (sim/room_file.py).
    obstacles: tuple[Obstacle, ...] = ()
    wall_texture_scale_m: float = described(1.25, 'metres covered by one wall texture image')
    floor_texture_scale_m: float = described(0.8, 'metres covered by one floor texture image')
    ceiling_texture_scale_m: float = described(1.0, 'metres covered by one ceiling texture image')
    # disturbances (all off by default)
    altitude_std: float = described(0.0, 'altitude variation std, m')
    altitude_tau: float = described(3.0, 'correlation time of the altitude variation, s')
    heading_noise_std: float = described(0.0, 'heading random walk, rad/sqrt(s)')
    vibration_std_deg: float = described(0.0, 'per-frame camera jitter std, degrees')
    image_noise_std: float = described(0.0, 'image noise std, grey levels')
    # The troubles of a real camera and range sensor (all off by default; sim/troubles.py
    # has the presets, e.g. the realistic mix `real`). Each draws from its own random stream.
    light_gain: float = described(1.0, 'scene brightness factor (1: the textures as they are)')
    light_drift_std: float = described(
        0.0, 'std of the slow drift of the camera gain, natural-log units (0.3: about +-35 %)'
    )
    light_drift_tau: float = described(20.0, 'correlation time of the gain drift, s')
    light_step_interval: float = described(
        0.0, 'mean seconds between sudden gain steps (a light switched, a cloud); 0: none'
    )
    light_step_std: float = described(
        0.4, 'std of the gain level a step jumps to, natural-log units'
    )
    light_gradient: float = described(
        0.0, 'brightness falls by this fraction across the room, in [0, 1) (0: even light)'
    )
    light_gradient_deg: float = described(
        0.0, 'direction the brightness falls towards, degrees from +x (counter-clockwise)'
    )
    colour_temperature_k: float = described(
        6500.0, 'colour temperature of the light, K (6500: neutral, as the textures; 3000: a lamp)'
    )
    auto_exposure_tau: float = described(
        0.0, "time constant of the camera's auto-exposure (mean brightness to 110), s; 0: fixed"
    )
    motion_blur_fraction: float = described(0.0, 'share of the frames with motion blur, [0, 1]')
    motion_blur_px: float = described(
        0.0, 'longest motion-blur streak, px (each blurred frame: up to this, random direction)'
    )
    jpeg_quality: int = described(
        0, "JPEG quality of the video link, 1-100 (0: uncompressed); the node's images too"
    )
    speed_leg_std: float = described(
        0.0, 'relative std of the speed of each straight leg (autopilot or commanded), <= 0.5'
    )
    odometry_noise: float = described(
        0.0, 'relative std of the forward speed that odometry reports, per message'
    )
    range_miss_prob: float = described(
        0.0, 'share of approaches the range sensor misses (reads +inf) until the vehicle touches'
    )
    range_false_rate: float = described(
        0.0, 'false short range readings per minute (reflections), below the autopilot trigger'
    )
    proximity_kind: str = described(
        'ir',
        'range sensor: ir (a narrow beam along the flight direction), tof or ultrasonic (the '
        'nearest surface within proximity_fov_deg)',
    )

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise SimConfigError naming the first bad parameter, so a node can refuse it."""
        positive = (
            'room_width',
            'room_depth',
            'room_height',
            'frame_rate',
            'max_speed',
            'proximity_max_range',
            'wall_texture_scale_m',
            'floor_texture_scale_m',
            'ceiling_texture_scale_m',
            'altitude_tau',
            'light_gain',
            'light_drift_tau',
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise SimConfigError(f'{name} must be a finite number > 0, got {value!r}')
        non_negative = (
            'speed',
            'max_yaw_rate',
            'collision_radius',
            'proximity_min_range',
            'proximity_noise_std',
            'autopilot_trigger_range',
            'autopilot_min_clearance',
            'altitude_std',
            'heading_noise_std',
            'vibration_std_deg',
            'image_noise_std',
            'proximity_fov_deg',
            'light_drift_std',
            'light_step_interval',
            'light_step_std',
            'auto_exposure_tau',
            'motion_blur_px',
            'odometry_noise',
            'range_false_rate',
        )
        for name in non_negative:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise SimConfigError(f'{name} must be a finite number >= 0, got {value!r}')
        for name, high in (
            ('light_gradient', 0.95),
            ('motion_blur_fraction', 1.0),
            ('range_miss_prob', 1.0),
            ('speed_leg_std', 0.5),
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0.0 <= value <= high):
                raise SimConfigError(f'{name} must be a number in [0, {high:g}], got {value!r}')
        if not math.isfinite(self.light_gradient_deg):
            raise SimConfigError('light_gradient_deg must be finite')
        if not 1000.0 <= self.colour_temperature_k <= 40000.0:
            raise SimConfigError(
                f'colour_temperature_k must be in [1000, 40000], got {self.colour_temperature_k!r}'
            )
        if not (isinstance(self.jpeg_quality, int) and 0 <= self.jpeg_quality <= 100):
            raise SimConfigError(
                f'jpeg_quality must be an integer in [0, 100], got {self.jpeg_quality!r}'
            )
        if self.proximity_kind not in PROXIMITY_KINDS:
            raise SimConfigError(
                f'proximity_kind must be one of {PROXIMITY_KINDS}, got {self.proximity_kind!r}'
            )
        for name in ('image_width', 'image_height'):
            value = getattr(self, name)
            if not isinstance(value, int) or not 2 <= value <= 4096:
                raise SimConfigError(f'{name} must be an integer in [2, 4096], got {value!r}')
        if not 1.0 <= self.hfov_deg <= 170.0:
            raise SimConfigError(f'hfov_deg must be in [1, 170], got {self.hfov_deg!r}')
        if not math.isfinite(self.camera_yaw_offset_deg):
            raise SimConfigError('camera_yaw_offset_deg must be finite')
        if not 0 < self.camera_height < self.room_height:
            raise SimConfigError(
                f'camera_height must be inside (0, room_height), got {self.camera_height!r}'
            )
        half_min = 0.5 * min(self.room_width, self.room_depth)
        if self.collision_radius >= half_min:
            raise SimConfigError('collision_radius must be less than half the room size')
        if self.proximity_min_range >= self.proximity_max_range:
            raise SimConfigError('proximity_min_range must be below proximity_max_range')
        if self.autopilot_trigger_range <= self.collision_radius:
            raise SimConfigError('autopilot_trigger_range must exceed collision_radius')
        if self.speed > self.max_speed:
            raise SimConfigError('speed must not exceed max_speed')
        for name, value in (('start_x', self.start_x), ('start_y', self.start_y)):
            if not isinstance(value, int | float):
                raise SimConfigError(f'{name} must be a number, got {value!r}')
        if not math.isfinite(self.start_yaw):
            raise SimConfigError('start_yaw must be finite')
        unknown = set(self.textures) - set(SURFACES)
        if unknown:
            raise SimConfigError(f'unknown texture surfaces {sorted(unknown)}; use {SURFACES}')
        if self.obstacles:
            try:
                check_layout(self.obstacles, self.room_width, self.room_depth, self.room_height)
            except ObstacleError as exc:
                raise SimConfigError(str(exc)) from exc

    def start_position(self) -> tuple[float, float]:
        """Start (x, y): the configured point, or the room centre where it is NaN."""
        x = 0.5 * self.room_width if math.isnan(self.start_x) else float(self.start_x)
        y = 0.5 * self.room_depth if math.isnan(self.start_y) else float(self.start_y)
        r = self.collision_radius
        if not (r <= x <= self.room_width - r and r <= y <= self.room_depth - r):
            raise SimConfigError(f'start position ({x}, {y}) is outside the room')
        inside = blocking_at(self.obstacles, x, y, r)
        if inside is not None:
            raise SimConfigError(
                f'start position ({x:g}, {y:g}) is inside {label(self.obstacles, inside)} '
                f'(or closer to it than collision_radius {r:g} m)'
            )
        return x, y

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> SimConfig:
        """Build from a flat dict (e.g. ROS parameters); unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise SimConfigError(f'unknown simulator parameters {sorted(unknown)}')
        return cls(**values)
