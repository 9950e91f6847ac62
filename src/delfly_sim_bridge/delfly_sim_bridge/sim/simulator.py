"""Vehicle kinematics, sensors, disturbances and the data-collection autopilot.

`Simulator(config, seed).step(dt, command)` advances time and returns a `SimFrame`.

Order inside one step (so that the learner sees the reading that caused a turn):
  1. autopilot only: if the previous frame's proximity reading was <= the trigger range,
     turn instantly to a new random heading that has at least `autopilot_min_clearance`
     of free space ahead (the paper's "heading changed instantly with a random offset
     such that it continues flying within the test room"); the frame gets
     `heading_changed=True`;
  2. move: forward speed and yaw rate (command, or the autopilot's constant speed),
     plus heading noise; altitude follows an Ornstein-Uhlenbeck deviation;
  3. contact: the vehicle never passes a wall or an obstacle. If a move would bring it
     closer than `collision_radius` to a wall along its flight direction (or its body, a
     disc of that radius, into an obstacle: sim/obstacles.py), it stops at that distance
     (an obstacle touched at a glance: it slides along it with the rest of the step)
     (forward speed of the frame becomes the distance actually travelled / dt) and a
     collision is counted once per contact (again only after it has left contact);
  4. sense: ground-truth range along the flight direction (walls and obstacles),
     proximity (REP-117: +inf beyond max range, -inf below min range; its shape, noise,
     misses and false readings: sim/troubles.py), odometry (the speed flown, with its
     noise), camera image (vibration jitter, light, motion blur, image noise, the link's
     JPEG).

The autopilot also turns when the vehicle touches a wall (a missed approach: the paper's
simulation turned "each time the vehicle hits a wall"); a clean sensor always fires first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from delfly_sim_bridge.errors import SimBridgeError
from delfly_sim_bridge.sim.config import SimConfig
from delfly_sim_bridge.sim.obstacles import contact_normal, ray_distance, sweep_hit
from delfly_sim_bridge.sim.obstacles import label as obstacle_label
from delfly_sim_bridge.sim.render import RoomRenderer, ray_box_hit
from delfly_sim_bridge.sim.troubles import ImageTroubles, RangeTroubles, SpeedTroubles

AUTOPILOT_HEADING_TRIES = 200
YAW_RATE_TURNING = 1e-3  # rad/s: commanded rates above this mark the frame heading_changed


class SimError(SimBridgeError, ValueError):
    """A step was requested with an invalid time step or command."""


@dataclass(frozen=True)
class SimFrame:
    """Everything the simulator knows at one instant (sim time `stamp`, seconds)."""

    stamp: float
    image: np.ndarray | None  # HxWx3 uint8 RGB, None when rendering was skipped
    proximity_range: float  # m, REP-117 (+inf: nothing within max range)
    ground_truth_range: float  # m, true distance to the wall along the flight direction
    x: float
    y: float
    z: float  # camera height above the floor, m
    yaw: float  # flight direction, rad, wrapped to (-pi, pi]
    camera_yaw: float  # yaw of the camera axis including offset and jitter
    forward_speed: float  # m/s actually flown during the last step
    yaw_rate: float  # rad/s actually turned during the last step (noise included)
    heading_changed: bool  # autopilot turn, or a commanded yaw rate, in the last step
    collisions: int  # wall and obstacle contacts so far
    in_contact: bool  # the vehicle is stopped at a wall or an obstacle
    autopilot: bool  # the last step was flown by the autopilot
    odometry_speed: float  # m/s the odometry reports (forward_speed with odometry_noise)


def wrap_angle(angle: float) -> float:
    """Wrap to (-pi, pi]."""
    wrapped = math.atan2(math.sin(angle), math.cos(angle))
    return math.pi if wrapped == -math.pi else wrapped


class Simulator:
    """Deterministic for a given (config, seed): same steps, same frames, bit for bit."""

    def __init__(
        self,
        config: SimConfig | None = None,
        seed: int = 0,
        textures: dict[str, np.ndarray] | None = None,
    ) -> None:
        self.config = config or SimConfig()
        self.config.validate()
        self.seed = int(seed)
        streams = [np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(9)]
        # Separate streams: switching a disturbance or a trouble on does not change another's
        # draws, nor the autopilot's turns (the first four are those of before the troubles).
        self._rng_autopilot, self._rng_motion, self._rng_vibration, self._rng_image = streams[:4]
        self.image_troubles = ImageTroubles(self.config, streams[4], streams[5])
        self.speed_troubles = SpeedTroubles(self.config, streams[6], streams[7])
        self.range_troubles = RangeTroubles(self.config, streams[8])
        self.renderer = RoomRenderer(self.config, textures)
        self.x, self.y = self.config.start_position()
        self.yaw = wrap_angle(self.config.start_yaw)
        self.altitude_deviation = 0.0
        self.time = 0.0
        self.collisions = 0  # contacts with walls and obstacles
        self.obstacle_contacts = 0  # of which with obstacles
        self.last_contact = ''  # what the newest contact touched: 'wall' or an obstacle's label
        self.in_contact = False
        self.heading_changes = 0
        self._last_proximity = math.inf

    @property
    def z(self) -> float:
        """Camera height, kept at least 5 cm inside floor and ceiling."""
        cfg = self.config
        return float(
            np.clip(cfg.camera_height + self.altitude_deviation, 0.05, cfg.room_height - 0.05)
        )

    def forward_distance(self, yaw: float | None = None) -> float:
        """True horizontal distance to a wall or an obstacle along `yaw` (default: flight
        direction)."""
        heading = self.yaw if yaw is None else yaw
        return self.ray_distance((math.cos(heading), math.sin(heading), 0.0))

    def ray_distance(self, direction: tuple[float, float, float]) -> float:
        """Distance from the camera along a (unit) direction to the nearest wall, floor,
        ceiling or obstacle: what a range sensor's ray sees."""
        cfg = self.config
        origin = (self.x, self.y, self.z)
        _, dist = ray_box_hit(origin, direction, (cfg.room_width, cfg.room_depth, cfg.room_height))
        if cfg.obstacles:
            dist = min(dist, ray_distance(cfg.obstacles, origin, direction, cfg.room_height))
        return dist

    def _wall_clearance(self, x: float, y: float, yaw: float) -> float:
        """How far the vehicle at (x, y) can fly along yaw before a wall: the range ahead less
        collision_radius."""
        cfg = self.config
        heading = (math.cos(yaw), math.sin(yaw), 0.0)
        _, wall = ray_box_hit(
            (x, y, self.z), heading, (cfg.room_width, cfg.room_depth, cfg.room_height)
        )
        return wall - cfg.collision_radius

    def _clearance(self) -> tuple[float, int | None]:
        """How far the vehicle can fly ahead before it touches something, and the index of
        the obstacle it touches there (None: a wall, or nothing; an obstacle: the sweep of the
        vehicle's body, so that it does not graze a pillar's side)."""
        cfg = self.config
        clearance = self._wall_clearance(self.x, self.y, self.yaw)
        if not cfg.obstacles:
            return clearance, None
        sweep, index = sweep_hit(
            cfg.obstacles, self.x, self.y, self.z, self.yaw, cfg.collision_radius
        )
        return (sweep, index) if sweep < clearance else (clearance, None)

    def _slide(self, index: int, remaining: float) -> tuple[float, float]:
        """The displacement along an obstacle the vehicle touched at a glance: what is left of
        the step, projected on the obstacle's tangent, up to a wall or another obstacle.

        A wall is always in the range sensor's beam when the vehicle meets it; an obstacle
        the body brushes may not be, and a vehicle held there would be held for good."""
        cfg = self.config
        dx, dy = math.cos(self.yaw), math.sin(self.yaw)
        nx, ny = contact_normal(cfg.obstacles[index], self.x, self.y)
        along = dx * nx + dy * ny
        tx, ty = dx - along * nx, dy - along * ny
        length = remaining * math.hypot(tx, ty)
        if length <= 1e-9:
            return 0.0, 0.0
        yaw = math.atan2(ty, tx)
        free, _ = sweep_hit(
            cfg.obstacles, self.x, self.y, self.z, yaw, cfg.collision_radius, skip=index
        )
        length = max(0.0, min(length, free, self._wall_clearance(self.x, self.y, yaw)))
        return length * math.cos(yaw), length * math.sin(yaw)

    def _autopilot_new_heading(self) -> float:
        """A random heading with enough free space ahead; the freest sampled one otherwise."""
        cfg = self.config
        best_yaw, best_clearance = self.yaw, -1.0
        for _ in range(AUTOPILOT_HEADING_TRIES):
            candidate = float(self._rng_autopilot.uniform(-math.pi, math.pi))
            clearance = self.forward_distance(candidate)
            if clearance >= cfg.autopilot_min_clearance:
                return candidate
            if clearance > best_clearance:
                best_yaw, best_clearance = candidate, clearance
        return best_yaw

    def _proximity(self, true_range: float, heading_changed: bool) -> float:
        cfg = self.config
        sensor = self.range_troubles
        seen = sensor.clean_range(self, true_range)
        reading = sensor.read(seen, self.in_contact, heading_changed)
        if reading > cfg.proximity_max_range:
            return math.inf
        if reading < cfg.proximity_min_range:
            return -math.inf
        return reading

    def step(
        self,
        dt: float | None = None,
        command: tuple[float, float] | None = None,
        render: bool = True,
    ) -> SimFrame:
        """Advance by dt seconds (default 1/frame_rate) and return the new frame.

        command: (forward speed m/s, yaw rate rad/s, left positive), clamped to
        [0, max_speed] and +-max_yaw_rate; None lets the autopilot fly.
        """
        cfg = self.config
        if dt is None:
            dt = 1.0 / cfg.frame_rate
        if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
            raise SimError(f'dt must be a finite number > 0, got {dt!r}')
        heading_changed = False
        if command is None:
            speed, yaw_rate = cfg.speed, 0.0
            if self._last_proximity <= cfg.autopilot_trigger_range or self.in_contact:
                self.yaw = wrap_angle(self._autopilot_new_heading())
                heading_changed = True
        else:
            try:
                speed, yaw_rate = (float(command[0]), float(command[1]))
            except (TypeError, ValueError, IndexError) as exc:
                raise SimError(f'command must be (speed, yaw_rate), got {command!r}') from exc
            if not (math.isfinite(speed) and math.isfinite(yaw_rate)):
                raise SimError(f'command must be finite, got {command!r}')
            speed = min(max(speed, 0.0), cfg.max_speed)
            yaw_rate = min(max(yaw_rate, -cfg.max_yaw_rate), cfg.max_yaw_rate)
            heading_changed = abs(yaw_rate) > YAW_RATE_TURNING
        speed = min(self.speed_troubles.flown(speed, heading_changed), cfg.max_speed)
        yaw_before = self.yaw
        turn = yaw_rate * dt
        if cfg.heading_noise_std > 0:
            turn += float(self._rng_motion.normal(0.0, cfg.heading_noise_std * math.sqrt(dt)))
        self.yaw = wrap_angle(self.yaw + turn)
        if cfg.altitude_std > 0:
            decay = math.exp(-dt / cfg.altitude_tau)
            kick = cfg.altitude_std * math.sqrt(1.0 - decay * decay)
            self.altitude_deviation = decay * self.altitude_deviation + kick * float(
                self._rng_motion.normal()
            )
        travel = speed * dt
        clearance, obstacle = self._clearance()
        contact = travel > 0 and travel >= clearance
        remaining = 0.0
        if contact:
            remaining = travel - max(clearance, 0.0)
            travel = clearance if clearance > 1e-9 else 0.0  # no float creep into walls
            if not self.in_contact:
                self.collisions += 1
                self.obstacle_contacts += int(obstacle is not None)
                self.last_contact = (
                    'wall' if obstacle is None else obstacle_label(cfg.obstacles, obstacle)
                )
        self.in_contact = contact
        self.x += travel * math.cos(self.yaw)
        self.y += travel * math.sin(self.yaw)
        if obstacle is not None and remaining > 0:  # a glancing touch slides along it
            slide_x, slide_y = self._slide(obstacle, remaining)
            self.x += slide_x
            self.y += slide_y
            travel += math.hypot(slide_x, slide_y)
        self.time += dt
        if heading_changed:
            self.heading_changes += 1
        true_range = self.forward_distance()
        proximity = self._proximity(true_range, heading_changed)
        self._last_proximity = proximity
        self.image_troubles.advance(dt)
        camera_yaw = self.yaw + math.radians(cfg.camera_yaw_offset_deg)
        image = None
        if cfg.vibration_std_deg > 0:
            jitter = np.radians(self._rng_vibration.normal(0.0, cfg.vibration_std_deg, 3))
        else:
            jitter = np.zeros(3)
        camera_yaw += float(jitter[2])
        if render:
            image = self._image(camera_yaw, jitter, dt)
        return SimFrame(
            stamp=self.time,
            image=image,
            proximity_range=proximity,
            ground_truth_range=true_range,
            x=self.x,
            y=self.y,
            z=self.z,
            yaw=self.yaw,
            camera_yaw=wrap_angle(camera_yaw),
            forward_speed=travel / dt,
            yaw_rate=wrap_angle(self.yaw - yaw_before) / dt,
            heading_changed=heading_changed,
            collisions=self.collisions,
            in_contact=self.in_contact,
            autopilot=command is None,
            odometry_speed=self.speed_troubles.measured(travel / dt),
        )

    def _image(self, camera_yaw: float, jitter: np.ndarray, dt: float) -> np.ndarray:
        """The camera's frame: rendering, light and blur, sensor noise, the link's JPEG."""
        cfg = self.config
        troubles = self.image_troubles
        pose = (self.x, self.y, self.z, camera_yaw, float(jitter[1]), float(jitter[0]))
        if troubles.lit or troubles.blurs:
            rendered, points = self.renderer.render_with_points(*pose)
            values = troubles.light(rendered, points if troubles.needs_points else None, dt)
            if cfg.image_noise_std > 0:
                values = values + self._rng_image.normal(0.0, cfg.image_noise_std, values.shape)
            image = np.clip(values, 0, 255).astype(np.uint8)
        else:  # exactly as before the troubles: the disturbed flights' images are unchanged
            image = self.renderer.render(*pose)
            if cfg.image_noise_std > 0:
                noise = self._rng_image.normal(0.0, cfg.image_noise_std, image.shape)
                image = np.clip(image + noise, 0, 255).astype(np.uint8)
        return troubles.compress(image)
