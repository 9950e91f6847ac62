"""Inbound MAVLink messages → ROS-free samples with ROS units and frames (REP-103/105/117).

MAVLink uses NED world and FRD body axes, centimetres for DISTANCE_SENSOR; ROS uses ENU and
FLU, metres. These functions are the only place that converts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .dialect import DEBUG_FLOAT_ARRAY_LEN, MAVLinkMessage, mavlink2

# MAV_DISTANCE_SENSOR → sensor_msgs/Range radiation type (ULTRASOUND=0, INFRARED=1).
_RADIATION = {
    mavlink2.MAV_DISTANCE_SENSOR_ULTRASOUND: 0,
    mavlink2.MAV_DISTANCE_SENSOR_INFRARED: 1,
    mavlink2.MAV_DISTANCE_SENSOR_LASER: 1,
}
HISTOGRAM_PREFIX = 'tx:'
# DEBUG_FLOAT_ARRAY layout for a texton histogram: [num_patches, bin_count, bins...].
MAX_HISTOGRAM_BINS = DEBUG_FLOAT_ARRAY_LEN - 2


class MappingError(ValueError):
    """A message that is well formed but cannot be mapped (counted, then ignored)."""


@dataclass(frozen=True)
class RangeSample:
    """Forward proximity reading in metres, REP-117 (+inf: nothing within max_range)."""

    range: float
    min_range: float
    max_range: float
    radiation_type: int
    field_of_view: float
    time_boot_ms: int


def distance_sensor_to_range(message: MAVLinkMessage, default_fov: float) -> RangeSample:
    """DISTANCE_SENSOR (cm) → Range sample; only forward-facing sensors are accepted."""
    if message.orientation != mavlink2.MAV_SENSOR_ROTATION_NONE:
        raise MappingError(f'sensor orientation {message.orientation} is not forward')
    min_range = message.min_distance / 100.0
    max_range = message.max_distance / 100.0
    if max_range <= min_range:
        raise MappingError(f'bad sensor limits {min_range}..{max_range} m')
    current = message.current_distance
    if current >= message.max_distance:
        value = math.inf
    elif current < message.min_distance:
        value = -math.inf
    else:
        value = current / 100.0
    fov = float(getattr(message, 'horizontal_fov', 0.0) or 0.0)
    return RangeSample(
        range=value,
        min_range=min_range,
        max_range=max_range,
        radiation_type=_RADIATION.get(message.type, 1),
        field_of_view=fov if fov > 0 else default_fov,
        time_boot_ms=message.time_boot_ms,
    )


def range_to_centimetres(distance: float, min_cm: int, max_cm: int) -> int:
    """Encoder side of the same convention: +inf/NaN → max (nothing seen), clamped."""
    if not math.isfinite(distance):
        return max_cm if distance != -math.inf else 0
    return int(min(max(round(distance * 100.0), 0), max_cm))


@dataclass(frozen=True)
class OdometrySample:
    """Pose in an ENU odom frame and twist in the FLU body frame, as nav_msgs/Odometry wants."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # x, y, z, w
    linear: tuple[float, float, float]
    angular: tuple[float, float, float]
    time_boot_ms: int


def quaternion_from_euler(
    roll: float, pitch: float, yaw: float
) -> tuple[float, float, float, float]:
    """ZYX Euler angles → quaternion (x, y, z, w)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def ned_frd_to_enu_flu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """Attitude of an FRD body in NED → attitude of the FLU body in ENU (roll, pitch, yaw)."""
    yaw_enu = math.pi / 2 - yaw
    yaw_enu = math.atan2(math.sin(yaw_enu), math.cos(yaw_enu))
    return roll, -pitch, yaw_enu


class OdometryAssembler:
    """Keeps the latest ATTITUDE and emits a sample on every LOCAL_POSITION_NED."""

    def __init__(self) -> None:
        self._attitude: MAVLinkMessage | None = None

    def attitude(self, message: MAVLinkMessage) -> None:
        """Remember roll/pitch/yaw and body rates."""
        for value in (message.roll, message.pitch, message.yaw):
            if not math.isfinite(value):
                raise MappingError('non-finite attitude')
        self._attitude = message

    def local_position(self, message: MAVLinkMessage) -> OdometrySample:
        """Position and NED velocity + the latest attitude → one odometry sample."""
        values = (message.x, message.y, message.z, message.vx, message.vy, message.vz)
        if not all(math.isfinite(v) for v in values):
            raise MappingError('non-finite local position')
        att = self._attitude
        roll, pitch, yaw = (att.roll, att.pitch, att.yaw) if att is not None else (0.0, 0.0, 0.0)
        rates = (att.rollspeed, att.pitchspeed, att.yawspeed) if att is not None else (0, 0, 0)
        # World velocity NED → body FRD (transpose of the ZYX rotation), then FRD → FLU.
        body = _ned_to_body(roll, pitch, yaw, (message.vx, message.vy, message.vz))
        return OdometrySample(
            position=(message.y, message.x, -message.z),
            orientation=quaternion_from_euler(*ned_frd_to_enu_flu(roll, pitch, yaw)),
            linear=(body[0], -body[1], -body[2]),
            angular=(float(rates[0]), -float(rates[1]), -float(rates[2])),
            time_boot_ms=message.time_boot_ms,
        )


def _ned_to_body(
    roll: float, pitch: float, yaw: float, v: tuple[float, float, float]
) -> tuple[float, float, float]:
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    # Rows of R_body_from_ned = R_ned_from_body transposed (ZYX convention).
    r = (
        (cp * cy, cp * sy, -sp),
        (sr * sp * cy - cr * sy, sr * sp * sy + cr * cy, sr * cp),
        (cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp),
    )
    return tuple(sum(r[i][j] * v[j] for j in range(3)) for i in range(3))  # type: ignore[return-value]


@dataclass(frozen=True)
class RegionHistogram:
    """One region's texton histogram as the camera board computed it."""

    region: str
    num_patches: int
    bins: tuple[float, ...]


@dataclass(frozen=True)
class HistogramSample:
    """All regions of one camera frame (array_id is the board's frame counter)."""

    frame_id: int
    time_usec: int
    regions: tuple[RegionHistogram, ...]
    complete: bool


def encode_histogram(
    region: str, num_patches: int, bins: list[float]
) -> tuple[bytes, list[float]]:
    """Camera-board side: name and 58-float payload of one region's DEBUG_FLOAT_ARRAY."""
    name = (HISTOGRAM_PREFIX + region).encode('ascii')
    if len(name) > 10:
        raise MappingError(f'region name {region!r} too long for DEBUG_FLOAT_ARRAY (7 chars)')
    if len(bins) > MAX_HISTOGRAM_BINS:
        raise MappingError(f'{len(bins)} bins exceed the {MAX_HISTOGRAM_BINS} that fit')
    data = [float(num_patches), float(len(bins)), *map(float, bins)]
    return name, data + [0.0] * (DEBUG_FLOAT_ARRAY_LEN - len(data))


def decode_histogram(message: MAVLinkMessage) -> RegionHistogram:
    """DEBUG_FLOAT_ARRAY named 'tx:<region>' → one region's histogram, validated."""
    name = message.name
    name = name.decode('ascii', 'replace') if isinstance(name, bytes) else str(name)
    name = name.rstrip('\x00')
    if not name.startswith(HISTOGRAM_PREFIX):
        raise MappingError(f'DEBUG_FLOAT_ARRAY {name!r} is not a texton histogram')
    data = list(message.data)
    num_patches, bin_count = data[0], data[1]
    if not (math.isfinite(bin_count) and bin_count == int(bin_count)):
        raise MappingError('non-integer bin count')
    count = int(bin_count)
    if not 1 <= count <= MAX_HISTOGRAM_BINS:
        raise MappingError(f'bin count {count} out of range')
    bins = data[2 : 2 + count]
    if not all(math.isfinite(b) and b >= 0 for b in bins):
        raise MappingError('negative or non-finite histogram bin')
    if not math.isfinite(num_patches) or num_patches < 0:
        raise MappingError('bad patch count')
    return RegionHistogram(name[len(HISTOGRAM_PREFIX) :], int(num_patches), tuple(bins))


class HistogramAssembler:
    """Groups regions by frame; emits when all expected regions are in or a new frame starts."""

    def __init__(self, expected_regions: list[str]) -> None:
        self.expected = set(expected_regions)
        self._frame: int | None = None
        self._time = 0
        self._regions: dict[str, RegionHistogram] = {}
        self.incomplete = 0

    def add(self, message: MAVLinkMessage) -> list[HistogramSample]:
        """Add one DEBUG_FLOAT_ARRAY; returns the samples completed by it (0, 1 or 2)."""
        region = decode_histogram(message)
        out: list[HistogramSample] = []
        if self._frame is not None and message.array_id != self._frame:
            out.append(self._flush(complete=False))
        self._frame = message.array_id
        self._time = message.time_usec
        self._regions[region.region] = region
        if self.expected and self.expected.issubset(self._regions):
            out.append(self._flush(complete=True))
        return out

    def _flush(self, complete: bool) -> HistogramSample:
        if not complete:
            self.incomplete += 1
        sample = HistogramSample(
            self._frame or 0, self._time, tuple(self._regions.values()), complete
        )
        self._frame = None
        self._regions = {}
        return sample
