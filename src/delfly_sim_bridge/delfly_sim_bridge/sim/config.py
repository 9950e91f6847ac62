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


class SimConfigError(ValueError):
    """A simulator parameter is out of its valid range."""


@dataclass
class SimConfig:
    """All simulator parameters, with the paper's setup (section IV-V) as defaults."""

    room_width: float = 4.0  # x extent, m
    room_depth: float = 4.0  # y extent, m
    room_height: float = 2.5  # m
    image_width: int = 128
    image_height: int = 96
    hfov_deg: float = 60.0
    camera_yaw_offset_deg: float = 15.0  # camera looks this far left of the flight direction
    camera_height: float = 1.0  # m above the floor
    speed: float = 0.55  # m/s, autopilot forward speed
    frame_rate: float = 10.0  # Hz, default step
    max_speed: float = 2.0  # commands are clamped to [0, max_speed]
    max_yaw_rate: float = 3.0  # rad/s, commands are clamped to +-max_yaw_rate
    collision_radius: float = 0.1  # m; the vehicle stops this far from a wall (contact)
    proximity_max_range: float = 0.6  # m; IR sees ~0.5 m, +inf reported beyond this
    proximity_min_range: float = 0.02  # m; -inf reported below this (REP-117)
    proximity_fov_deg: float = 10.0
    proximity_noise_std: float = 0.0  # m, gaussian
    autopilot_trigger_range: float = 0.5  # m; autopilot turns when proximity <= this
    autopilot_min_clearance: float = 1.0  # m; a new heading must have this much free space
    start_x: float = math.nan  # NaN: room centre
    start_y: float = math.nan
    start_yaw: float = 0.0
    textures: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_TEXTURES))
    wall_texture_scale_m: float = 1.25  # metres covered by one texture image (its width)
    floor_texture_scale_m: float = 0.8
    ceiling_texture_scale_m: float = 1.0
    # disturbances (all off by default)
    altitude_std: float = 0.0  # m, stationary std of the altitude deviation
    altitude_tau: float = 3.0  # s, correlation time of the altitude deviation
    heading_noise_std: float = 0.0  # rad/sqrt(s), random walk of the true heading
    vibration_std_deg: float = 0.0  # per-frame camera roll/pitch/yaw jitter
    image_noise_std: float = 0.0  # grey levels, gaussian per pixel and channel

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
        )
        for name in non_negative:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise SimConfigError(f'{name} must be a finite number >= 0, got {value!r}')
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

    def start_position(self) -> tuple[float, float]:
        """Start (x, y): the configured point, or the room centre where it is NaN."""
        x = 0.5 * self.room_width if math.isnan(self.start_x) else float(self.start_x)
        y = 0.5 * self.room_depth if math.isnan(self.start_y) else float(self.start_y)
        r = self.collision_radius
        if not (r <= x <= self.room_width - r and r <= y <= self.room_depth - r):
            raise SimConfigError(f'start position ({x}, {y}) is outside the room')
        return x, y

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> SimConfig:
        """Build from a flat dict (e.g. ROS parameters); unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise SimConfigError(f'unknown simulator parameters {sorted(unknown)}')
        return cls(**values)
