"""cmd_vel → vehicle setpoints: clamped, slew-limited, sent at a fixed rate, stopped safely.

Safe stop (stale cmd_vel or link loss): the next `stop_repeats` setpoints are neutral — zero
forward speed, zero yaw rate, hover thrust, level attitude — then commanding goes silent, so
the autopilot's own command-loss failsafe takes over. Link loss stops commanding at once:
from the tick that sees the link down only the neutral setpoints go out (where the transport
can still send them). After a link loss, nothing is sent until the link is back and a
cmd_vel newer than the loss arrives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .mapping import quaternion_from_euler


@dataclass
class CommandLimits:
    """Clamp and slew limits (SI units) and the safe-stop behaviour."""

    min_linear_x: float = 0.0
    max_linear_x: float = 1.0
    max_angular_z: float = 1.5
    max_linear_accel: float = 2.0
    max_angular_accel: float = 6.0
    cmd_timeout: float = 0.5
    stop_repeats: int = 5
    hover_thrust: float = 0.5
    max_pitch: float = 0.35  # rad of nose-down pitch at max_linear_x (attitude mode)

    def validate(self) -> None:
        """Raise ValueError for limits that cannot be honoured."""
        if not self.min_linear_x <= self.max_linear_x:
            raise ValueError('min_linear_x must not exceed max_linear_x')
        if self.max_linear_x <= 0 and self.min_linear_x >= 0:
            raise ValueError('max_linear_x must be positive')
        for name in ('max_angular_z', 'max_linear_accel', 'max_angular_accel', 'cmd_timeout'):
            if not getattr(self, name) > 0:
                raise ValueError(f'{name} must be positive')
        if not 0.0 <= self.hover_thrust <= 1.0:
            raise ValueError('hover_thrust must be in 0..1')
        if self.stop_repeats < 0:
            raise ValueError('stop_repeats must be >= 0')


@dataclass(frozen=True)
class Setpoint:
    """What the vehicle is told: forward speed (m/s) and yaw rate (rad/s, left positive)."""

    linear_x: float
    angular_z: float
    neutral: bool = False


class CommandShaper:
    """Thread-safe enough for one writer (cmd_vel) and one reader (the I/O thread's tick)."""

    def __init__(self, limits: CommandLimits) -> None:
        limits.validate()
        self.limits = limits
        self._target: tuple[float, float] | None = None
        self._target_time = -math.inf
        self._armed_after = -math.inf
        self._output = (0.0, 0.0)
        self._last_tick: float | None = None
        self._stop_left = 0
        self.rejected = 0
        self.stops = 0

    def set_target(self, linear_x: float, angular_z: float, now: float) -> bool:
        """Accept a new cmd_vel (clamped); non-finite values are refused and counted."""
        if not (math.isfinite(linear_x) and math.isfinite(angular_z)):
            self.rejected += 1
            return False
        lim = self.limits
        self._target = (
            min(max(linear_x, lim.min_linear_x), lim.max_linear_x),
            min(max(angular_z, -lim.max_angular_z), lim.max_angular_z),
        )
        self._target_time = now
        return True

    def link_lost(self, now: float) -> None:
        """Safe stop if we were commanding; after the link returns a fresh cmd_vel is required.

        A safe stop already under way (stale cmd_vel) goes on with the repeats it has left.
        """
        if self._target is not None:
            self._stop_left = self.limits.stop_repeats
            self.stops += 1
        self._target = None
        self._armed_after = now
        self._output = (0.0, 0.0)

    def tick(self, now: float, link_up: bool = True) -> Setpoint | None:
        """The setpoint to send now, or None for silence.

        link_up=False (no heartbeats): only the neutral setpoints of a safe stop under way;
        a target is kept (a first connection may still come) but never flown.
        """
        lim = self.limits
        dt = 0.0 if self._last_tick is None else max(0.0, now - self._last_tick)
        self._last_tick = now
        if not link_up:
            self._output = (0.0, 0.0)
            if self._stop_left > 0:
                self._stop_left -= 1
                return Setpoint(0.0, 0.0, neutral=True)
            return None
        fresh = (
            self._target is not None
            and now - self._target_time <= lim.cmd_timeout
            and self._target_time > self._armed_after
        )
        if not fresh:
            if self._target is not None:
                self._target = None
                self._output = (0.0, 0.0)
                self._stop_left = lim.stop_repeats
                self.stops += 1
            if self._stop_left > 0:
                self._stop_left -= 1
                return Setpoint(0.0, 0.0, neutral=True)
            return None
        self._stop_left = 0
        target_x, target_z = self._target  # type: ignore[misc]
        out_x = _approach(self._output[0], target_x, lim.max_linear_accel * dt)
        out_z = _approach(self._output[1], target_z, lim.max_angular_accel * dt)
        self._output = (out_x, out_z)
        return Setpoint(out_x, out_z)


def _approach(current: float, target: float, step: float) -> float:
    if target > current:
        return min(target, current + step)
    return max(target, current - step)


def to_manual_control(setpoint: Setpoint, limits: CommandLimits) -> tuple[int, int, int, int]:
    """MANUAL_CONTROL x (forward), y (roll), z (thrust 0..1000), r (yaw, right positive)."""
    x = round(1000.0 * setpoint.linear_x / limits.max_linear_x)
    r = round(-1000.0 * setpoint.angular_z / limits.max_angular_z)
    z = round(1000.0 * limits.hover_thrust)
    return _clip(x, -1000, 1000), 0, _clip(z, 0, 1000), _clip(r, -1000, 1000)


def from_manual_control(x: int, r: int, limits: CommandLimits) -> Setpoint:
    """Vehicle side (the emulator): the inverse of to_manual_control."""
    return Setpoint(x / 1000.0 * limits.max_linear_x, -r / 1000.0 * limits.max_angular_z)


def to_attitude_target(
    setpoint: Setpoint, limits: CommandLimits
) -> tuple[tuple[float, float, float, float], float, float]:
    """SET_ATTITUDE_TARGET: quaternion (w, x, y, z; FRD in NED, yaw ignored), yaw rate, thrust.

    Forward speed is flown as nose-down pitch, so pitch = -max_pitch * v / max_linear_x.
    The body yaw rate is FRD (right positive), hence the sign flip of angular.z.
    """
    pitch = -limits.max_pitch * setpoint.linear_x / limits.max_linear_x
    qx, qy, qz, qw = quaternion_from_euler(0.0, pitch, 0.0)
    return (qw, qx, qy, qz), -setpoint.angular_z, limits.hover_thrust


def from_attitude_target(q: list[float], body_yaw_rate: float, limits: CommandLimits) -> Setpoint:
    """Vehicle side: pitch of the quaternion → forward speed; yaw rate FRD → left positive."""
    w, x, y, z = q
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    return Setpoint(-pitch / limits.max_pitch * limits.max_linear_x, -body_yaw_rate)


ATTITUDE_TYPE_MASK = 1 | 2  # ignore body roll and pitch rates; use attitude, yaw rate, thrust


def _clip(value: int, low: int, high: int) -> int:
    return max(low, min(high, value))
