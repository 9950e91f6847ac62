"""Each region's estimate as a range sensor: the direction and field of view of its strip.

nav2's range layer and RViz take sensor_msgs/Range, whose reading lies along the +x axis of
its frame and spans `field_of_view` about it. A region (core.histogram.RegionSpec) is a
vertical strip of the image, x_start..x_end as fractions of the width, left to right; through
a pinhole camera of horizontal field of view F its edges lie at the angles
atan((0.5 - x) * 2 tan(F / 2)) to the left of the optical axis. So each region is a sensor
of its own, `<camera frame>_<region>`, turned by the angle of its centre about the camera's
z axis (REP-103: x forward, y left, z up; yaw to the left is positive), with the angle its
strip spans as its field of view. The DelFly's split (front = the right half of a camera
yawed 15 degrees left, 60 degree lens) makes `front` look 15 degrees right of the camera
axis, that is straight ahead.

Readings: REP-117 wants a reading within [min_range, max_range]; the learner's estimates
already lie within [0, max_label_distance] (the labels' span; OnlineSelfSupervisedLearner.
clamp_estimate), and an untrained learner's NaN is no reading at all, so nothing is
published for it. No ROS in here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ConfigurationError
from .histogram import RegionSpec, default_regions

DEFAULT_CAMERA_FOV = math.radians(60.0)  # the simulated DelFly camera's horizontal lens


@dataclass(frozen=True)
class RegionView:
    """Where one region looks, in its camera's frame: yaw of its centre (rad, left positive)
    and the horizontal angle it spans (rad), and its frame's name."""

    region: str
    frame_id: str
    yaw: float
    field_of_view: float


def _angle(x: float, camera_fov: float) -> float:
    """Angle (rad, left positive) of the image column at fraction `x` of the width."""
    return math.atan((0.5 - x) * 2.0 * math.tan(camera_fov / 2.0))


def region_view(spec: RegionSpec, camera_fov: float, camera_frame: str) -> RegionView:
    """The view of one region through a pinhole camera of horizontal field `camera_fov`."""
    if not (math.isfinite(camera_fov) and 0.0 < camera_fov < math.pi):
        raise ConfigurationError(f'camera_fov must lie within (0, pi) rad, got {camera_fov}')
    left, right = _angle(spec.x_start, camera_fov), _angle(spec.x_end, camera_fov)
    centre = _angle(0.5 * (spec.x_start + spec.x_end), camera_fov)
    return RegionView(spec.name, range_frame(camera_frame, spec.name), centre, left - right)


def region_views(
    front_split: float, camera_fov: float, camera_frame: str = 'camera'
) -> dict[str, RegionView]:
    """The views of the regions `full`, `front` and `left` of the histogram node's split."""
    return {
        spec.name: region_view(spec, camera_fov, camera_frame)
        for spec in default_regions(front_split)
    }


def range_frame(camera_frame: str, region: str) -> str:
    """The frame a region's Range messages carry: `<camera frame>_<region>`."""
    return f'{camera_frame or "camera"}_{region}'


def range_reading(distance: float, max_range: float) -> float | None:
    """The Range.range of an estimate, or None (publish nothing) when it is no reading."""
    if not math.isfinite(distance):
        return None
    return min(max(distance, 0.0), max_range)
