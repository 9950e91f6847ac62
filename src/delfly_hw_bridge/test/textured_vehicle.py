"""A vehicle model for the bridge's tests that needs no simulator (the hw bridge depends on
none): a unicycle in a square room whose camera sees a seeded random texture that slides with
its heading, and whose IR sensor measures the distance to the wall ahead. The emulator speaks
MAVLink for it exactly as for the simulator (delfly_bringup's SimulatorVehicle)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Frame:
    """What the emulator reads of a step (its VehicleFrame protocol)."""

    image: np.ndarray
    proximity_range: float
    x: float
    y: float
    z: float
    yaw: float
    forward_speed: float
    yaw_rate: float


class TexturedVehicle:
    """Flies straight at `speed` and turns while the wall ahead is within `trigger` m (the
    on-board autopilot), or flies the commanded (speed, yaw rate)."""

    def __init__(
        self,
        seed: int = 0,
        width: int = 128,
        height: int = 96,
        room: float = 4.0,
        speed: float = 0.55,
        trigger: float = 0.5,
        max_range: float = 0.6,
    ) -> None:
        rng = np.random.default_rng(seed)
        # Blocks of random colour, so patches differ in more than noise (textons to learn).
        blocks = rng.integers(0, 256, (height // 8, 4 * width // 8, 3), dtype=np.uint8)
        self.texture = np.repeat(np.repeat(blocks, 8, axis=0), 8, axis=1)
        self.width = width
        self.room = room
        self.speed = speed
        self.trigger = trigger
        self.max_range = max_range
        self.x = self.y = room / 2
        self.yaw = 0.0

    def wall_distance(self) -> float:
        """Distance from the vehicle to the wall straight ahead."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        along_x = ((self.room if c > 0 else 0.0) - self.x) / c if abs(c) > 1e-9 else math.inf
        along_y = ((self.room if s > 0 else 0.0) - self.y) / s if abs(s) > 1e-9 else math.inf
        return max(0.0, min(along_x, along_y))

    def step(self, dt: float, command: tuple[float, float] | None) -> Frame:
        ahead = self.wall_distance()
        if command is None:
            speed, yaw_rate = (0.0, 2.0) if ahead <= self.trigger else (self.speed, 0.0)
        else:
            speed, yaw_rate = command
        self.yaw = (self.yaw + yaw_rate * dt + math.pi) % (2 * math.pi) - math.pi
        step = min(speed * dt, max(0.0, ahead - 0.1))  # stops short of the wall
        self.x += step * math.cos(self.yaw)
        self.y += step * math.sin(self.yaw)
        shift = int(self.yaw / (2 * math.pi) * self.texture.shape[1])
        image = np.ascontiguousarray(np.roll(self.texture, shift, axis=1)[:, : self.width])
        ahead = self.wall_distance()
        return Frame(
            image=image,
            proximity_range=ahead if ahead <= self.max_range else math.inf,
            x=self.x,
            y=self.y,
            z=1.0,
            yaw=self.yaw,
            forward_speed=speed,
            yaw_rate=yaw_rate,
        )
