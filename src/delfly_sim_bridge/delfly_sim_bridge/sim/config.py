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

from delfly_sim_bridge.errors import SimBridgeError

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


class SimConfigError(SimBridgeError, ValueError):
    """A simulator parameter is out of its valid range."""


def described(default: Any, description: str) -> Any:
    """A field whose metadata says what it is, as delfly_ssl_learner.core.fields.described
    writes it (that package's cores are not imported here): the sim node's parameter table
    (runtime.params.config_specs) takes default, type and description from it."""
    return field(default=default, metadata={'description': description})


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
    wall_texture_scale_m: float = described(1.25, 'metres covered by one wall texture image')
    floor_texture_scale_m: float = described(0.8, 'metres covered by one floor texture image')
    ceiling_texture_scale_m: float = described(1.0, 'metres covered by one ceiling texture image')
    # disturbances (all off by default)
    altitude_std: float = described(0.0, 'altitude variation std, m')
    altitude_tau: float = described(3.0, 'correlation time of the altitude variation, s')
    heading_noise_std: float = described(0.0, 'heading random walk, rad/sqrt(s)')
    vibration_std_deg: float = described(0.0, 'per-frame camera jitter std, degrees')
    image_noise_std: float = described(0.0, 'image noise std, grey levels')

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
