"""Inbound MAVLink messages → ROS-free samples with ROS units and frames (REP-103/105/117).

MAVLink uses NED world and FRD body axes, centimetres for DISTANCE_SENSOR; ROS uses ENU and
FLU, metres. These functions are the only place that converts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import HwBridgeError
from .dialect import DEBUG_FLOAT_ARRAY_LEN, mavlink2

# MAV_DISTANCE_SENSOR → sensor_msgs/Range radiation type (ULTRASOUND=0, INFRARED=1).
_RADIATION = {
    mavlink2.MAV_DISTANCE_SENSOR_ULTRASOUND: 0,
    mavlink2.MAV_DISTANCE_SENSOR_INFRARED: 1,
    mavlink2.MAV_DISTANCE_SENSOR_LASER: 1,
}
HISTOGRAM_PREFIX = 'tx:'
# DEBUG_FLOAT_ARRAY layout for a texton histogram:
#   [num_patches, bin_count, bins..., fp0, fp1, fp2, fp3, 0...]
# fp0..fp3 are the camera board's 64-bit dictionary fingerprint (16 hex characters, as
# delfly_ssl_learner's compute_dictionary_id makes it) in four 16-bit words, most significant
# first; a float32 holds each word exactly. All four zero: the board sent no fingerprint.
FINGERPRINT_WORDS = 4
MAX_HISTOGRAM_BINS = DEBUG_FLOAT_ARRAY_LEN - 2 - FINGERPRINT_WORDS
# Frequencies must sum to 1 within this (float32 rounding of 56 bins stays far below it).
HISTOGRAM_SUM_TOLERANCE = 1e-3


class MappingError(HwBridgeError, ValueError):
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


def distance_sensor_to_range(
    message: mavlink2.MAVLink_distance_sensor_message, default_fov: float
) -> RangeSample:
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


ODOM_SOURCES = ('local_position', 'vfr_hud', 'attitude')


@dataclass(frozen=True)
class OdometrySample:
    """Pose in an ENU odom frame and twist in the FLU body frame, as nav_msgs/Odometry wants.

    source says which message drove it: 'local_position' (LOCAL_POSITION_NED: measured
    position and velocity), 'vfr_hud' (fallback: forward speed = groundspeed, position dead
    reckoned from groundspeed and heading, z = 0, position_known False) or 'attitude'
    (fallback: orientation and body rates only; position and linear velocity are NaN, so no
    consumer can take them for a measured zero speed, and both *_known are False).
    """

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # x, y, z, w
    linear: tuple[float, float, float]
    angular: tuple[float, float, float]
    time_boot_ms: int | None  # None: the message has no time of its own (VFR_HUD)
    source: str = 'local_position'
    position_known: bool = True
    linear_known: bool = True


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
    """Builds odometry from the best source the vehicle sends, with fallbacks.

    LOCAL_POSITION_NED drives odom while it arrives; when none came for `fallback_after`
    seconds (or ever), VFR_HUD drives it, and when that is absent too, ATTITUDE does. Each
    message returns a sample only when its source is the active one, so odom never mixes
    two sources at double rate. `now` is the host's monotonic arrival time.
    """

    def __init__(self, fallback_after: float = 1.0) -> None:
        if not fallback_after > 0:
            raise ValueError('fallback_after must be positive')
        self.fallback_after = fallback_after
        self._attitude: mavlink2.MAVLink_attitude_message | None = None
        self._last_seen: dict[str, float] = {}
        self._dead_reckoned = (0.0, 0.0)  # east, north (m)
        self._last_hud: float | None = None
        self.source_counts: dict[str, int] = dict.fromkeys(ODOM_SOURCES, 0)

    def active_source(self, now: float) -> str:
        """The source that drives odom at time now."""
        for source in ODOM_SOURCES[:-1]:
            seen = self._last_seen.get(source)
            if seen is not None and now - seen <= self.fallback_after:
                return source
        return 'attitude'

    def _arrived(self, source: str, now: float) -> bool:
        self._last_seen[source] = now
        if self.active_source(now) != source:
            return False
        self.source_counts[source] += 1
        return True

    def attitude(
        self, message: mavlink2.MAVLink_attitude_message, now: float = 0.0
    ) -> OdometrySample | None:
        """Remember roll/pitch/yaw and body rates; a sample when ATTITUDE is the only source."""
        for value in (message.roll, message.pitch, message.yaw):
            if not math.isfinite(value):
                raise MappingError('non-finite attitude')
        self._attitude = message
        if not self._arrived('attitude', now):
            return None
        unknown = (math.nan, math.nan, math.nan)
        return OdometrySample(
            position=unknown,
            orientation=self._orientation(),
            linear=unknown,
            angular=self._rates(),
            time_boot_ms=message.time_boot_ms,
            source='attitude',
            position_known=False,
            linear_known=False,
        )

    def vfr_hud(
        self, message: mavlink2.MAVLink_vfr_hud_message, now: float = 0.0
    ) -> OdometrySample | None:
        """VFR_HUD groundspeed (m/s) and heading (deg, NED) → fallback sample, dead reckoned."""
        if not (math.isfinite(message.groundspeed) and message.groundspeed >= 0):
            raise MappingError('non-finite or negative groundspeed')
        if not 0 <= message.heading <= 360:
            raise MappingError(f'heading {message.heading} out of 0..360 degrees')
        heading = math.radians(message.heading)
        # VFR_HUD has no time field: dead reckoning integrates over arrival times.
        if self._last_hud is not None and 0 < now - self._last_hud < 2.0:
            dt = now - self._last_hud
            east, north = self._dead_reckoned
            self._dead_reckoned = (
                east + message.groundspeed * math.sin(heading) * dt,
                north + message.groundspeed * math.cos(heading) * dt,
            )
        self._last_hud = now
        if not self._arrived('vfr_hud', now):
            return None
        att = self._attitude
        roll, pitch = (att.roll, att.pitch) if att is not None else (0.0, 0.0)
        east, north = self._dead_reckoned
        return OdometrySample(
            position=(east, north, 0.0),
            # The HUD heading is the heading: it wins over a stale or missing ATTITUDE yaw.
            orientation=quaternion_from_euler(*ned_frd_to_enu_flu(roll, pitch, heading)),
            linear=(float(message.groundspeed), 0.0, 0.0),
            angular=self._rates(),
            time_boot_ms=None,
            source='vfr_hud',
            position_known=False,
        )

    def local_position(
        self, message: mavlink2.MAVLink_local_position_ned_message, now: float = 0.0
    ) -> OdometrySample | None:
        """Position and NED velocity + the latest attitude → one odometry sample."""
        values = (message.x, message.y, message.z, message.vx, message.vy, message.vz)
        if not all(math.isfinite(v) for v in values):
            raise MappingError('non-finite local position')
        if not self._arrived('local_position', now):
            return None
        att = self._attitude
        roll, pitch, yaw = (att.roll, att.pitch, att.yaw) if att is not None else (0.0, 0.0, 0.0)
        # World velocity NED → body FRD (transpose of the ZYX rotation), then FRD → FLU.
        body = _ned_to_body(roll, pitch, yaw, (message.vx, message.vy, message.vz))
        return OdometrySample(
            position=(message.y, message.x, -message.z),
            orientation=self._orientation(),
            linear=(body[0], -body[1], -body[2]),
            angular=self._rates(),
            time_boot_ms=message.time_boot_ms,
        )

    def _orientation(self) -> tuple[float, float, float, float]:
        att = self._attitude
        roll, pitch, yaw = (att.roll, att.pitch, att.yaw) if att is not None else (0.0, 0.0, 0.0)
        return quaternion_from_euler(*ned_frd_to_enu_flu(roll, pitch, yaw))

    def _rates(self) -> tuple[float, float, float]:
        att = self._attitude
        if att is None:
            return (0.0, 0.0, 0.0)
        return (float(att.rollspeed), -float(att.pitchspeed), -float(att.yawspeed))


class BootTimeMapper:
    """Maps the vehicle's time_boot_ms onto the host clock, consistently for all messages.

    offset = the smallest (arrival - boot time) seen so far, i.e. the sample with the least
    transport delay; stamp = boot time + offset. Stamps are therefore monotonic with the
    vehicle's own clock (no arrival jitter) and never later than arrival. A time_boot_ms
    that goes back by more than `reboot_jump` s means the vehicle rebooted: start over.
    The offset may also creep up by `drift` s per s so a slower vehicle clock is followed.
    """

    def __init__(self, reboot_jump: float = 1.0, drift: float = 1e-3) -> None:
        self.reboot_jump = reboot_jump
        self.drift = drift
        self._offset: float | None = None
        self._last_boot: float | None = None
        self._last_arrival = 0.0
        self.resets = 0

    def to_host(self, time_boot_ms: int, arrival: float) -> float:
        """Host time (same clock as arrival) at which the vehicle stamped the message."""
        boot = time_boot_ms / 1000.0
        if self._last_boot is not None and boot < self._last_boot - self.reboot_jump:
            self._offset = None
            self.resets += 1
        candidate = arrival - boot
        if self._offset is None:
            self._offset = candidate
        else:
            crept = self._offset + self.drift * max(0.0, arrival - self._last_arrival)
            self._offset = min(crept, candidate)
        self._last_boot = boot
        self._last_arrival = arrival
        return boot + self._offset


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
    dictionary_id: str = ''  # '' when the board sent no fingerprint


@dataclass(frozen=True)
class HistogramSample:
    """All regions of one camera frame (array_id is the board's frame counter)."""

    frame_id: int
    time_usec: int
    regions: tuple[RegionHistogram, ...]
    complete: bool
    dictionary_id: str = ''  # the board's fingerprint, '' when it sent none


def fingerprint_to_words(dictionary_id: str) -> list[float]:
    """16 hex characters → four 16-bit words as floats ('' → zeros: no fingerprint)."""
    if not dictionary_id:
        return [0.0] * FINGERPRINT_WORDS
    try:
        value = int(dictionary_id, 16)
    except ValueError as exc:
        raise MappingError(f'dictionary_id {dictionary_id!r} is not hexadecimal') from exc
    if len(dictionary_id) != 4 * FINGERPRINT_WORDS or value == 0:
        raise MappingError(f'dictionary_id {dictionary_id!r} must be 16 non-zero hex characters')
    return [float((value >> (16 * (3 - i))) & 0xFFFF) for i in range(FINGERPRINT_WORDS)]


def words_to_fingerprint(words: list[float]) -> str:
    """Inverse of fingerprint_to_words; raises MappingError on words that are not uint16."""
    value = 0
    for word in words:
        if not (math.isfinite(word) and word == int(word) and 0 <= word <= 0xFFFF):
            raise MappingError('dictionary fingerprint word is not a 16-bit integer')
        value = (value << 16) | int(word)
    return f'{value:016x}' if value else ''


def encode_histogram(
    region: str, num_patches: int, bins: list[float], dictionary_id: str = ''
) -> tuple[bytes, list[float]]:
    """Camera-board side: name and 58-float payload of one region's DEBUG_FLOAT_ARRAY."""
    name = (HISTOGRAM_PREFIX + region).encode('ascii')
    if len(name) > 10:
        raise MappingError(f'region name {region!r} too long for DEBUG_FLOAT_ARRAY (7 chars)')
    if len(bins) > MAX_HISTOGRAM_BINS:
        raise MappingError(f'{len(bins)} bins exceed the {MAX_HISTOGRAM_BINS} that fit')
    data = [
        float(num_patches),
        float(len(bins)),
        *map(float, bins),
        *fingerprint_to_words(dictionary_id),
    ]
    return name, data + [0.0] * (DEBUG_FLOAT_ARRAY_LEN - len(data))


def decode_histogram(message: mavlink2.MAVLink_debug_float_array_message) -> RegionHistogram:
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
    if num_patches > 0 and abs(sum(bins) - 1.0) > HISTOGRAM_SUM_TOLERANCE:
        raise MappingError(f'histogram frequencies sum to {sum(bins):.4f}, not 1')
    fingerprint = words_to_fingerprint(data[2 + count : 2 + count + FINGERPRINT_WORDS])
    return RegionHistogram(
        name[len(HISTOGRAM_PREFIX) :], int(num_patches), tuple(bins), fingerprint
    )


class HistogramAssembler:
    """Groups regions by frame; emits when all expected regions are in or a new frame starts."""

    def __init__(self, expected_regions: list[str]) -> None:
        self.expected = set(expected_regions)
        self._frame: int | None = None
        self._time = 0
        self._regions: dict[str, RegionHistogram] = {}
        self.incomplete = 0

    def add(self, message: mavlink2.MAVLink_debug_float_array_message) -> list[HistogramSample]:
        """Add one DEBUG_FLOAT_ARRAY; returns the samples completed by it (0, 1 or 2)."""
        region = decode_histogram(message)
        out: list[HistogramSample] = []
        if self._frame is not None and message.array_id != self._frame:
            out.append(self._flush(complete=False))
        if self._regions and region.dictionary_id != self._dictionary_id():
            raise MappingError('regions of one frame carry different dictionary fingerprints')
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
            self._frame or 0,
            self._time,
            tuple(self._regions.values()),
            complete,
            self._dictionary_id(),
        )
        self._frame = None
        self._regions = {}
        return sample

    def _dictionary_id(self) -> str:
        return next(iter(self._regions.values())).dictionary_id if self._regions else ''
