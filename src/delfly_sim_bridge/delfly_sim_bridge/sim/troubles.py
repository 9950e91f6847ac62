"""The troubles of a real camera and a real range sensor, as the simulator adds them.

A learner that only ever saw clean renderings loses most of what it learned in the first
real room: exposure drifts as the camera turns from a bright wall to a dark one and steps when
a light is switched, the light is uneven and coloured, frames are blurred and compressed by the
video link, the vehicle's speed changes from leg to leg while its odometry is noisy, and the
range sensor misses approaches and fires at reflections. Each trouble here is a SimConfig
field, off by default, with a strength (sim/config.py), and draws from its own random stream
(Simulator spawns one per trouble), so switching one on never changes another's draws. The
image troubles never change the path flown; the speed and range troubles do, because the
vehicle reacts to them as a real one would (the autopilot turns at a false reading).

The presets live here, in one place, for every tool that flies (`--trouble NAME[,NAME...]`):
one per trouble (`light`, `blur`, `noise`, `jpeg`, `speed`, `range`, `tof`) and the
realistic mix `real` (all but `tof`, which is another sensor rather than a fault).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from delfly_sim_bridge.sim.config import SimConfig, SimConfigError

LIGHT_FIELDS = (
    'light_gain',
    'light_drift_std',
    'light_drift_tau',
    'light_step_interval',
    'light_step_std',
    'light_gradient',
    'light_gradient_deg',
    'colour_temperature_k',
    'auto_exposure_tau',
)
TROUBLE_FIELDS = (
    *LIGHT_FIELDS,
    'motion_blur_fraction',
    'motion_blur_px',
    'jpeg_quality',
    'image_noise_std',
    'speed_leg_std',
    'odometry_noise',
    'range_miss_prob',
    'range_false_rate',
    'proximity_noise_std',
    'proximity_kind',
    'proximity_max_range',
    'proximity_fov_deg',
)
"""The SimConfig fields a trouble preset may set (the sim node declares every one)."""

TROUBLES: dict[str, dict[str, Any]] = {
    # Auto-exposure that follows the mean brightness with a lag, a gain that drifts slowly
    # and steps about once a minute, light falling off by 40 % across the room, a warm lamp.
    'light': {
        'light_drift_std': 0.3,
        'light_drift_tau': 20.0,
        'light_step_interval': 60.0,
        'light_step_std': 0.4,
        'light_gradient': 0.4,
        'light_gradient_deg': 30.0,
        'colour_temperature_k': 4500.0,
        'auto_exposure_tau': 1.0,
    },
    # A third of the frames blurred by the flapping wings, streaks of up to 4 px.
    'blur': {'motion_blur_fraction': 0.33, 'motion_blur_px': 4.0},
    # Sensor noise of a small CMOS camera (the disturbed flights' level).
    'noise': {'image_noise_std': 6.0},
    # The JPEG quality of a low-rate digital video link.
    'jpeg': {'jpeg_quality': 50},
    # Each leg 15 % faster or slower, odometry with 8 % noise.
    'speed': {'speed_leg_std': 0.15, 'odometry_noise': 0.08},
    # The IR sensor misses 15 % of the approaches and fires falsely about once a minute.
    'range': {'range_miss_prob': 0.15, 'range_false_rate': 1.0, 'proximity_noise_std': 0.02},
    # Another sensor's shape: a time-of-flight ranger (2 m, a 25 degree cone).
    'tof': {
        'proximity_kind': 'tof',
        'proximity_max_range': 2.0,
        'proximity_fov_deg': 25.0,
        'proximity_noise_std': 0.02,
    },
}
MIXES: dict[str, tuple[str, ...]] = {
    'real': ('light', 'blur', 'noise', 'jpeg', 'speed', 'range'),
}
"""Named mixes of troubles; `real` is what a real flight has all at once."""

OTHER_LIGHT: dict[str, Any] = {
    'light_gain': 0.6,
    'light_gradient': 0.4,
    'light_gradient_deg': 210.0,
    'colour_temperature_k': 3200.0,
}
"""Another light than a flight learned under (dimmer, a lamp, the gradient from the other
side), for the cross-lighting held-out flight: what a room looks like in the evening. The
camera is the same (no auto-exposure, as in the clean flights): the light changes, not the
camera."""

NEUTRAL_KELVIN = 6500.0
AUTO_EXPOSURE_TARGET = 110.0  # grey levels the auto-exposure brings the mean brightness to
AUTO_EXPOSURE_LIMIT = 2.5  # natural-log units: the exposure stays within e^-2.5 .. e^2.5


def trouble_names(spec: str | Iterable[str]) -> tuple[str, ...]:
    """The single troubles a spec names: `real`, `light,blur`, ['light', 'jpeg'], '' (none).

    Raises SimConfigError naming the known troubles for an unknown name."""
    parts = spec.split(',') if isinstance(spec, str) else list(spec)
    names: list[str] = []
    for part in (p.strip() for p in parts):
        if not part or part == 'none':
            continue
        if part in MIXES:
            names.extend(MIXES[part])
        elif part in TROUBLES:
            names.append(part)
        else:
            known = ', '.join([*MIXES, *TROUBLES])
            raise SimConfigError(f'unknown trouble {part!r} (one of: {known}, none)')
    return tuple(dict.fromkeys(names))


def trouble_values(spec: str | Iterable[str]) -> dict[str, Any]:
    """SimConfig values of the troubles a spec names (later names win where they overlap)."""
    values: dict[str, Any] = {}
    for name in trouble_names(spec):
        values.update(TROUBLES[name])
    return values


def troubles_on(config: SimConfig) -> dict[str, Any]:
    """The trouble fields of a config that differ from SimConfig's defaults (for a report)."""
    default = SimConfig()
    return {
        name: getattr(config, name)
        for name in TROUBLE_FIELDS
        if getattr(config, name) != getattr(default, name)
    }


def colour_gains(kelvin: float) -> np.ndarray:
    """RGB gains of a light of this colour temperature relative to neutral (6500 K), the
    luminance kept (Tanner Helland's fit of the black-body colours)."""

    def rgb(temperature: float) -> np.ndarray:
        t = temperature / 100.0
        red = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
        if t <= 66:
            green = 99.4708025861 * math.log(t) - 161.1195681661
        else:
            green = 288.1221695283 * (t - 60) ** -0.0755148492
        if t >= 66:
            blue = 255.0
        elif t <= 19:
            blue = 0.0
        else:
            blue = 138.5177312231 * math.log(t - 10) - 305.0447927307
        clipped: np.ndarray = np.clip(np.array([red, green, blue]), 1.0, 255.0)
        return clipped

    gains = rgb(kelvin) / rgb(NEUTRAL_KELVIN)
    luminance = float(np.dot([0.299, 0.587, 0.114], gains))
    result: np.ndarray = (gains / luminance).astype(np.float32)
    return result


def blur_kernel(length: float, angle: float) -> np.ndarray:
    """A normalised line kernel `length` px long at `angle` rad (a motion-blur streak)."""
    import cv2

    radius = max(1, math.ceil(length / 2))
    size = 2 * radius + 1
    kernel = np.zeros((size, size), np.float32)
    shift = 4  # sub-pixel end points, in 1/16 px
    dx, dy = 0.5 * length * math.cos(angle), 0.5 * length * math.sin(angle)
    ends = [
        (round((radius + sx * dx) * 2**shift), round((radius + sx * dy) * 2**shift))
        for sx in (-1.0, 1.0)
    ]
    cv2.line(kernel, ends[0], ends[1], 1.0, 1, cv2.LINE_AA, shift)
    total = float(kernel.sum())
    if total <= 0:
        kernel[radius, radius] = 1.0
        total = 1.0
    normalised: np.ndarray = kernel / total
    return normalised


def jpeg_round_trip(image: np.ndarray, quality: int) -> np.ndarray:
    """An RGB uint8 image as it comes out of a JPEG link at this quality (4:2:0 chroma)."""
    import cv2

    ok, encoded = cv2.imencode('.jpg', image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise SimConfigError(f'JPEG encoding at quality {quality} failed')
    decoded = cv2.imdecode(encoded, cv2.IMREAD_COLOR)
    if decoded is None:
        raise SimConfigError(f'JPEG decoding at quality {quality} failed')
    result: np.ndarray = np.ascontiguousarray(decoded[:, :, ::-1])
    return result


class ImageTroubles:
    """Light, motion blur and compression of the camera, one frame at a time.

    `advance(dt)` moves the light's drift and steps and draws the frame's blur, every step
    whether or not the frame is rendered (the light at time t does not depend on which frames
    were rendered); `apply` turns a rendering into what the camera delivers. Order, as in a
    camera: the scene's light (gain, gradient, colour), the motion blur of the exposure, the
    auto-exposure's gain, then (the simulator's) sensor noise, and the link's JPEG last.
    """

    def __init__(
        self, config: SimConfig, light_rng: np.random.Generator, blur_rng: np.random.Generator
    ) -> None:
        self.config = config
        self._light_rng = light_rng
        self._blur_rng = blur_rng
        self.drift = 0.0  # log gain
        self.step_level = 0.0  # log gain after the last step
        self.exposure = 0.0  # log gain of the auto-exposure
        self._blur: tuple[float, float] | None = None
        self.colour = colour_gains(config.colour_temperature_k)
        angle = math.radians(config.light_gradient_deg)
        self._gradient_dir = np.array([math.cos(angle), math.sin(angle)])
        corners = np.array(
            [
                [0, 0],
                [config.room_width, 0],
                [0, config.room_depth],
                [config.room_width, config.room_depth],
            ]
        )
        projected = corners @ self._gradient_dir
        self._gradient_span = (float(projected.min()), float(projected.max() - projected.min()))

    @property
    def lit(self) -> bool:
        """Whether the light differs from the textures' own (a gain, gradient or colour)."""
        cfg = self.config
        return (
            cfg.light_gain != 1.0
            or cfg.light_drift_std > 0
            or cfg.light_step_interval > 0
            or cfg.light_gradient > 0
            or cfg.colour_temperature_k != NEUTRAL_KELVIN
            or cfg.auto_exposure_tau > 0
        )

    @property
    def blurs(self) -> bool:
        """Whether some frames are blurred."""
        return self.config.motion_blur_fraction > 0 and self.config.motion_blur_px > 0

    @property
    def needs_points(self) -> bool:
        """Whether `apply` needs the world points each pixel sees (the light gradient)."""
        return self.config.light_gradient > 0

    def advance(self, dt: float) -> None:
        """One step of the light's drift and steps, and this frame's blur draw."""
        cfg = self.config
        if cfg.light_drift_std > 0:
            decay = math.exp(-dt / cfg.light_drift_tau)
            kick = cfg.light_drift_std * math.sqrt(1.0 - decay * decay)
            self.drift = decay * self.drift + kick * float(self._light_rng.normal())
        if cfg.light_step_interval > 0:
            chance = 1.0 - math.exp(-dt / cfg.light_step_interval)
            if float(self._light_rng.random()) < chance:
                self.step_level = float(self._light_rng.normal(0.0, cfg.light_step_std))
        if self.blurs:
            draws = self._blur_rng.random(3)  # always three: the stream stays aligned
            self._blur = None
            if draws[0] < cfg.motion_blur_fraction:
                self._blur = (
                    max(1.0, cfg.motion_blur_px * (0.3 + 0.7 * draws[1])),
                    math.pi * draws[2],
                )

    @property
    def scene_gain(self) -> float:
        """The global gain of the light this frame (before the auto-exposure)."""
        return self.config.light_gain * math.exp(self.drift + self.step_level)

    def light(self, image: np.ndarray, points: np.ndarray | None, dt: float) -> np.ndarray:
        """The rendering under this frame's light and blur, float32 (not yet clipped)."""
        cfg = self.config
        values = image.astype(np.float32)
        if self.lit:
            factor = np.float32(self.scene_gain)
            values *= factor * self.colour
            if cfg.light_gradient > 0:
                if points is None:
                    raise SimConfigError('the light gradient needs the world points of the pixels')
                offset, span = self._gradient_span
                along = (points[:, :2] @ self._gradient_dir - offset) / max(span, 1e-9)
                shade = 1.0 - cfg.light_gradient * np.clip(along, 0.0, 1.0)
                values *= shade.reshape(image.shape[0], image.shape[1], 1).astype(np.float32)
        if self._blur is not None:
            import cv2

            kernel = blur_kernel(*self._blur)
            values = np.asarray(
                cv2.filter2D(values, -1, kernel, borderType=cv2.BORDER_REFLECT), np.float32
            )
        if cfg.auto_exposure_tau > 0:
            values *= np.float32(math.exp(self.exposure))
            # The exposure of the next frame follows this one's brightness, with a lag.
            mean = max(float(values.mean()), 1.0)
            rate = 1.0 - math.exp(-dt / cfg.auto_exposure_tau)
            self.exposure += rate * (math.log(AUTO_EXPOSURE_TARGET) - math.log(mean))
            self.exposure = min(max(self.exposure, -AUTO_EXPOSURE_LIMIT), AUTO_EXPOSURE_LIMIT)
        return values

    def compress(self, image: np.ndarray) -> np.ndarray:
        """The frame after the video link (JPEG at jpeg_quality; unchanged at 0)."""
        if self.config.jpeg_quality <= 0:
            return image
        return jpeg_round_trip(image, self.config.jpeg_quality)


def cone_directions(fov_deg: float, across: int = 5, up: int = 3) -> np.ndarray:
    """Unit ray directions (forward, left, up) sampling a cone of this full angle."""
    half = math.radians(fov_deg) / 2.0
    rays = [(1.0, 0.0, 0.0)]
    for azimuth in np.linspace(-half, half, across):
        for elevation in np.linspace(-half, half, up):
            if math.hypot(azimuth, elevation) <= half + 1e-9:
                rays.append(
                    (
                        math.cos(elevation) * math.cos(azimuth),
                        math.cos(elevation) * math.sin(azimuth),
                        math.sin(elevation),
                    )
                )
    return np.array(rays)


class RangeTroubles:
    """The range sensor's shape, noise, missed approaches and false readings.

    An approach begins when the sensor first sees a surface (a finite reading) and ends when
    it sees none or the heading changes; a missed approach reads +inf until the vehicle has
    touched the wall for a frame (a real vehicle bumps, then its sensor sees the wall), so a
    controller that waits for the trigger is never pinned there. A false reading is a short
    range below the autopilot's trigger at a random time, about `range_false_rate` a minute.
    """

    def __init__(self, config: SimConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._cone = (
            cone_directions(config.proximity_fov_deg) if config.proximity_kind != 'ir' else None
        )
        self._approach = False
        self._missed = False
        self._contact_frames = 0
        self.missed_approaches = 0
        self.false_readings = 0

    def clean_range(self, simulator: Any, true_range: float) -> float:
        """The distance the sensor's shape sees: the beam's (the true range ahead), or the
        nearest surface in the cone."""
        if self._cone is None:
            return true_range
        cy, sy = math.cos(simulator.yaw), math.sin(simulator.yaw)
        nearest = math.inf
        for forward, left, up in self._cone:
            direction = (forward * cy - left * sy, forward * sy + left * cy, up)
            nearest = min(nearest, simulator.ray_distance(direction))
        return nearest

    def read(self, distance: float, in_contact: bool, heading_changed: bool) -> float:
        """The reading of one step (before the REP-117 limits), given what the shape sees."""
        cfg = self.config
        reading = distance
        if cfg.proximity_noise_std > 0:
            reading += float(self._rng.normal(0.0, cfg.proximity_noise_std))
        sees = reading <= cfg.proximity_max_range
        if heading_changed or not sees:
            self._approach = self._missed = False
        if sees and not self._approach:
            self._approach = True
            if cfg.range_miss_prob > 0:
                self._missed = float(self._rng.random()) < cfg.range_miss_prob
                self.missed_approaches += int(self._missed)
        self._contact_frames = self._contact_frames + 1 if in_contact else 0
        if self._missed and self._contact_frames >= 2:
            self._missed = False  # touched the wall: now the sensor sees it
        if self._missed:
            reading = math.inf
        if cfg.range_false_rate > 0:
            chance = 1.0 - math.exp(-cfg.range_false_rate / 60.0 / cfg.frame_rate)
            if float(self._rng.random()) < chance:
                low = cfg.proximity_min_range
                high = max(low, min(cfg.autopilot_trigger_range, cfg.proximity_max_range))
                reading = min(reading, float(self._rng.uniform(low, high)))
                self.false_readings += 1
        return reading


class SpeedTroubles:
    """A speed factor per straight leg, and the noise of the odometry's speed."""

    def __init__(
        self, config: SimConfig, leg_rng: np.random.Generator, odometry_rng: np.random.Generator
    ) -> None:
        self.config = config
        self._leg_rng = leg_rng
        self._odometry_rng = odometry_rng
        self.factor = 1.0
        self._turning = False

    def flown(self, speed: float, heading_changed: bool) -> float:
        """The speed actually flown: a new factor from the first frame of each turn on."""
        std = self.config.speed_leg_std
        if std > 0 and heading_changed and not self._turning:
            self.factor = float(np.clip(1.0 + self._leg_rng.normal(0.0, std), 0.5, 1.5))
        self._turning = heading_changed
        return speed * self.factor

    def measured(self, speed: float) -> float:
        """The forward speed odometry reports."""
        noise = self.config.odometry_noise
        if noise <= 0:
            return speed
        return max(0.0, speed * (1.0 + float(self._odometry_rng.normal(0.0, noise))))


def with_troubles(values: Mapping[str, Any], spec: str | Iterable[str]) -> dict[str, Any]:
    """Simulator values with a trouble spec's values on top (the spec wins)."""
    return {**values, **trouble_values(spec)}
