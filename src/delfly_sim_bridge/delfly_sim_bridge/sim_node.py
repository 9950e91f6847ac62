"""ROS 2 node around the simulator core: sensors out, cmd_vel in, /clock when it drives time.

Without cmd_vel (or when none arrived for `cmd_vel_timeout` sim seconds) the autopilot
flies the paper's data-collection pattern; the switch is logged and in diagnostics.
`real_time_factor` <= 0 runs as fast as possible; downstream nodes use use_sim_time.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

from builtin_interfaces.msg import Time
from delfly_runtime.diagnostics import OK, DiagnosticsReporter
from delfly_runtime.entry import NodeEntry
from delfly_runtime.local import hand_off_publisher
from delfly_runtime.params import (
    ParameterTable,
    ParamSpec,
    config_specs,
    defaults,
    finite,
    non_negative,
    positive,
)
from delfly_runtime.qos import CLOCK, RELIABLE, SENSOR_DATA
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, Range

from delfly_sim_bridge.sim import SimConfig, SimConfigError, SimFrame, Simulator
from delfly_sim_bridge.sim.config import SURFACES
from delfly_sim_bridge.sim.lockstep import LockstepWait
from delfly_sim_bridge.sim.obstacles import describe
from delfly_sim_bridge.sim.room_file import load_room_file
from delfly_sim_bridge.sim.rooms import ROOMS, Room, room
from delfly_sim_bridge.sim.troubles import TROUBLE_FIELDS

# The SimConfig fields the node exposes as parameters: default, type and description are the
# dataclass's own (sim/config.py), so the node and the simulator cannot drift apart. Every
# trouble field (sim/troubles.py) is one.
_ROOM_AND_FLIGHT_FIELDS = (
    'room_width',
    'room_depth',
    'room_height',
    'image_width',
    'image_height',
    'hfov_deg',
    'camera_yaw_offset_deg',
    'camera_height',
    'speed',
    'frame_rate',
    'proximity_max_range',
    'autopilot_trigger_range',
    'altitude_std',
    'heading_noise_std',
    'vibration_std_deg',
    'image_noise_std',
)
SIM_FIELDS = (
    *_ROOM_AND_FLIGHT_FIELDS,
    *(name for name in TROUBLE_FIELDS if name not in _ROOM_AND_FLIGHT_FIELDS),
)
SIM_SPECS = config_specs(SimConfig, SIM_FIELDS)
FRAMES = (
    ('camera_frame', 'camera'),
    ('proximity_frame', 'proximity'),
    ('base_frame', 'base_link'),
    ('odom_frame', 'odom'),
    ('map_frame', 'map'),
)
PARAMS = (
    *SIM_SPECS,
    *(
        ParamSpec(f'texture_{surface}', '', f'{surface} texture source; empty: default')
        for surface in SURFACES
    ),
    ParamSpec(
        'room',
        '',
        f'a named room ({", ".join(ROOMS)}): its size and textures; '
        'empty: room_width/depth/height and the texture_* parameters',
    ),
    ParamSpec(
        'room_file',
        '',
        'a room file (YAML: size, textures, boxes and pillars; sim/room_file.py) instead of '
        '`room`; empty: none',
    ),
    ParamSpec('seed', 1, 'random seed (deterministic runs)'),
    ParamSpec(
        'real_time_factor', 1.0, 'sim speed vs wall clock; <= 0: as fast as possible', finite
    ),
    ParamSpec(
        'cmd_vel_timeout', 0.5, 'sim seconds without cmd_vel before the autopilot', positive
    ),
    ParamSpec('publish_clock', True, 'publish /clock'),
    ParamSpec(
        'lockstep',
        False,
        'step the next frame only once the controller has answered the last one on '
        "cmd_vel_stamped (TwistStamped, the frame's stamp; cmd_vel is then not obeyed), or "
        'after lockstep_timeout: a seed flies the same on any load (docs/lockstep.md)',
    ),
    ParamSpec(
        'lockstep_timeout',
        10.0,
        'wall seconds to wait for an answer before stepping anyway (counted): a graph that '
        'stopped; the in-flight dictionary is learned while the simulator waits',
        positive,
    ),
    ParamSpec(
        'max_sim_time',
        0.0,
        'end the flight (and the node) at this sim time, s; 0: never',
        non_negative,
    ),
    *(ParamSpec(key, default, f'frame id: {key}') for key, default in FRAMES),
)
LIVE_PARAMETERS = ('real_time_factor', 'cmd_vel_timeout', 'lockstep_timeout')
# Lockstep starts once the graph is there (these topics matched), and this long after: the
# first frames must not be lost to discovery still under way in the graph.
LOCKSTEP_READERS = ('camera/image_raw', 'proximity')
LOCKSTEP_SETTLE = 2.0  # s, wall
# As fast as possible in lockstep: the answers step the simulator; this timer only checks the
# timeout.
LOCKSTEP_WATCH_PERIOD = 0.005  # s
ROOM_SIZE = ('room_width', 'room_depth', 'room_height')


def room_values(chosen: str | Room, values: dict[str, Any]) -> dict[str, Any]:
    """The simulator values with a room's size, textures and furniture (a name of
    sim/rooms.py, or the Room of a room file); a texture_* parameter still wins for its
    surface. A size set beside a room is refused, so neither silently loses."""
    if isinstance(chosen, str):
        chosen = room(chosen)
    default = defaults(SIM_SPECS)
    clashing = [key for key in ROOM_SIZE if values[key] != default[key]]
    if clashing:
        raise SimConfigError(
            f'room {chosen.name!r} sets the size: leave {", ".join(clashing)} unset'
        )
    result = {key: value for key, value in values.items() if key != 'textures'}
    given = chosen.values()
    result.update({key: value for key, value in given.items() if key != 'textures'})
    result['textures'] = {**given['textures'], **values.get('textures', {})}
    return result


def stamp_ns(seconds: float) -> int:
    """Sim seconds to the integer nanoseconds of its stamp."""
    return round(seconds * 1e9)


def stamp_msg(seconds: float) -> Time:
    """Sim seconds to a builtin_interfaces/Time."""
    nanoseconds = stamp_ns(seconds)
    return Time(sec=nanoseconds // 10**9, nanosec=nanoseconds % 10**9)


class SimNode(Node):
    """Publishes camera/image_raw, proximity, odom, ground_truth/*, /clock; obeys cmd_vel."""

    def __init__(self, **kwargs: Any) -> None:  # forwarded to rclpy's Node
        super().__init__('delfly_sim', **kwargs)
        # Everything but the live parameters is read at start only (the node runtime's own
        # `executor` parameter comes later and is read-only itself).
        start_only = {spec.name for spec in PARAMS} - set(LIVE_PARAMETERS) | {'use_sim_time'}
        self.params = ParameterTable(self, PARAMS, apply=self._apply, start_only=start_only)
        p = self.params
        values = {name: p[name] for name in SIM_FIELDS}
        for surface in SURFACES:
            if source := p[f'texture_{surface}']:
                values.setdefault('textures', {})[surface] = source
        self.real_time_factor: float = p['real_time_factor']
        self.cmd_vel_timeout = p['cmd_vel_timeout']
        self.publish_clock = p['publish_clock']
        self.max_sim_time = p['max_sim_time']
        self.lockstep = LockstepWait() if p['lockstep'] else None
        self.lockstep_timeout = p['lockstep_timeout']
        self._graph_up_at: float | None = None  # lockstep: when the graph was first seen
        self.finished = False
        self.frames = {key: p[key] for key, _ in FRAMES}
        try:
            if p['room'] and p['room_file']:
                raise SimConfigError(
                    f'room {p["room"]!r} and room_file {p["room_file"]!r} are both set: '
                    'set one (the other empty)'
                )
            if p['room_file']:
                values = room_values(load_room_file(p['room_file']), values)
            elif p['room']:
                values = room_values(p['room'], values)
            elif values.get('textures'):
                values['textures'] = {**SimConfig().textures, **values['textures']}
            self.config = SimConfig.from_dict(values)
            self.sim = Simulator(self.config, int(p['seed']))
        except (SimConfigError, ValueError) as exc:
            raise SimConfigError(f'bad simulator parameters: {exc}') from exc
        # Straight to a histogram node in the same process too (a composed vehicle: local.py).
        self.pub_image = hand_off_publisher(self, Image, 'camera/image_raw', SENSOR_DATA)
        self.pub_proximity = self.create_publisher(Range, 'proximity', SENSOR_DATA)
        self.pub_odom = self.create_publisher(Odometry, 'odom', SENSOR_DATA)
        self.pub_gt_range = self.create_publisher(Range, 'ground_truth/range', SENSOR_DATA)
        self.pub_gt_odom = self.create_publisher(Odometry, 'ground_truth/odom', SENSOR_DATA)
        self.pub_clock = self.create_publisher(Clock, '/clock', CLOCK)
        self.create_subscription(Twist, 'cmd_vel', self._on_cmd_vel, RELIABLE)
        if self.lockstep is not None:
            self.create_subscription(TwistStamped, 'cmd_vel_stamped', self._on_answer, RELIABLE)
        self.command: tuple[float, float] | None = None
        self.command_time = -math.inf
        self.rejected_commands = 0
        self.autopilot_active = True
        self.switched_at = 0.0
        self.frame_count = 0
        self.timer = self.create_timer(self._period(), self._tick)
        self.diagnostics = DiagnosticsReporter(self, self._diagnostics, 1.0, label='simulator')
        self.get_logger().info('simulator running; autopilot flies until cmd_vel arrives')

    def _period(self) -> float:
        if self.real_time_factor <= 0:
            return LOCKSTEP_WATCH_PERIOD if self.lockstep is not None else 0.0
        return 1.0 / (self.config.frame_rate * self.real_time_factor)

    def _apply(self, values: dict[str, Any]) -> None:
        self.cmd_vel_timeout = values['cmd_vel_timeout']
        self.lockstep_timeout = values['lockstep_timeout']
        if values['real_time_factor'] != self.real_time_factor:
            self.real_time_factor = values['real_time_factor']
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(self._period(), self._tick)

    def _on_cmd_vel(self, msg: Twist) -> None:
        if self.lockstep is None:  # in lockstep only the answers steer
            self._take_command(msg)

    def _take_command(self, msg: Twist) -> bool:
        speed, yaw_rate = msg.linear.x, msg.angular.z
        if not (math.isfinite(speed) and math.isfinite(yaw_rate)):
            self.rejected_commands += 1
            self.get_logger().warning('non-finite cmd_vel rejected', throttle_duration_sec=5.0)
            return False
        self.command = (speed, yaw_rate)
        self.command_time = self.sim.time
        return True

    def _on_answer(self, msg: TwistStamped) -> None:
        assert self.lockstep is not None, 'subscribed in lockstep only'
        stamp = int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
        if self.lockstep.answered(stamp) and self._take_command(msg.twist):
            if self.real_time_factor <= 0:  # as fast as the graph answers
                self._tick()

    def _graph_ready(self) -> bool:
        """Lockstep: whether the controller and the sensors' readers are up (and settled)."""
        if self._graph_up_at is None:
            if self.count_publishers('cmd_vel_stamped') == 0 or any(
                self.count_subscribers(topic) == 0 for topic in LOCKSTEP_READERS
            ):
                return False
            self._graph_up_at = time.monotonic()
            self.get_logger().info('lockstep: the graph is up; flying in lockstep')
        return time.monotonic() - self._graph_up_at >= LOCKSTEP_SETTLE

    def _tick(self) -> None:
        if self.finished:
            return
        if self.lockstep is not None and self.frame_count == 0 and not self._graph_ready():
            return
        if self.lockstep is not None and self.lockstep.frame is not None:
            if not self.lockstep.timed_out(self.lockstep_timeout):
                return
            self.get_logger().warning(
                f'lockstep: no answer within {self.lockstep_timeout:g} s; stepping on',
                throttle_duration_sec=5.0,
            )
        if 0 < self.max_sim_time <= self.sim.time + 1e-9:
            self.finished = True
            self.timer.cancel()
            self.get_logger().info(
                f'flight ended at sim time {self.sim.time:.1f} s (max_sim_time): '
                f'{self.frame_count} frames, {self.sim.collisions} wall and obstacle contacts'
                f' ({self.sim.obstacle_contacts} with obstacles)'
            )
            return
        controlled = self.sim.time - self.command_time <= self.cmd_vel_timeout
        if controlled == self.autopilot_active:
            self.autopilot_active = not controlled
            self.switched_at = self.sim.time  # sim time of the last switch, for tests and logs
            state = 'autopilot (no cmd_vel)' if self.autopilot_active else 'cmd_vel control'
            self.get_logger().info(f'switched to {state} at sim time {self.sim.time:.1f} s')
        frame = self.sim.step(command=self.command if controlled else None)
        self.frame_count += 1
        self._publish(frame)
        if self.lockstep is not None:
            self.lockstep.start(stamp_ns(frame.stamp))

    def _range(
        self,
        frame_id: str,
        stamp: Time,
        value: float,
        lo: float,
        hi: float,
        radiation: int = Range.INFRARED,
    ) -> Range:
        msg = Range()
        msg.header.stamp = stamp
        msg.header.frame_id = frame_id
        msg.radiation_type = radiation
        msg.field_of_view = math.radians(self.config.proximity_fov_deg)
        msg.min_range, msg.max_range, msg.range = float(lo), float(hi), float(value)
        return msg

    def _odom(self, frame: SimFrame, stamp: Time, parent: str, speed: float) -> Odometry:
        msg = Odometry()
        msg.header.stamp = stamp
        msg.header.frame_id = parent
        msg.child_frame_id = self.frames['base_frame']
        msg.pose.pose.position.x, msg.pose.pose.position.y = frame.x, frame.y
        msg.pose.pose.position.z = frame.z
        msg.pose.pose.orientation.z = math.sin(0.5 * frame.yaw)
        msg.pose.pose.orientation.w = math.cos(0.5 * frame.yaw)
        msg.twist.twist.linear.x = speed
        msg.twist.twist.angular.z = frame.yaw_rate
        return msg

    def _publish(self, frame: SimFrame) -> None:
        # In the in-process loop's order (odometry, image, ground truth, range): a node that
        # reads the latest odom at a reading (the proximity node's speed) reads this frame's.
        stamp = stamp_msg(frame.stamp)
        if self.publish_clock:
            self.pub_clock.publish(Clock(clock=stamp))
        # odom is what the vehicle measures (odometry_noise); ground truth what it flew.
        odom = self._odom(frame, stamp, self.frames['odom_frame'], frame.odometry_speed)
        self.pub_odom.publish(odom)
        assert frame.image is not None, 'the node steps the simulator with rendering on'
        image = Image()
        image.header.stamp = stamp
        image.header.frame_id = self.frames['camera_frame']
        image.height, image.width = frame.image.shape[:2]
        image.encoding = 'rgb8'
        image.step = image.width * 3
        image.data = frame.image.tobytes()
        self.pub_image.publish(image)
        self.pub_gt_range.publish(
            self._range(self.frames['base_frame'], stamp, frame.ground_truth_range, 0.0, 100.0)
        )
        truth = self._odom(frame, stamp, self.frames['map_frame'], frame.forward_speed)
        self.pub_gt_odom.publish(truth)
        cfg = self.config
        self.pub_proximity.publish(
            self._range(
                self.frames['proximity_frame'],
                stamp,
                frame.proximity_range,
                cfg.proximity_min_range,
                cfg.proximity_max_range,
                Range.ULTRASOUND if cfg.proximity_kind == 'ultrasonic' else Range.INFRARED,
            )
        )

    def _diagnostics(self) -> tuple[int, str, dict[str, Any]]:
        values = {
            'sim_time': f'{self.sim.time:.2f}',
            'frames': self.frame_count,
            'collisions': self.sim.collisions,
            'heading_changes': self.sim.heading_changes,
            'rejected_cmd_vel': self.rejected_commands,
            'missed_approaches': self.sim.range_troubles.missed_approaches,
            'false_range_readings': self.sim.range_troubles.false_readings,
            **(self.lockstep.figures() if self.lockstep is not None else {}),
            # The room's size (12 digits: an obstacle that touches a wall stays inside), so a
            # recorded flight's report and the live view draw its walls.
            'room_width': f'{self.config.room_width:.12g}',
            'room_depth': f'{self.config.room_depth:.12g}',
            'room_height': f'{self.config.room_height:.12g}',
        }
        if self.config.obstacles:  # and its furniture, as JSON (sim/obstacles.py: describe)
            values['obstacles'] = describe(self.config.obstacles)
            values['obstacle_contacts'] = self.sim.obstacle_contacts
        return OK, 'autopilot' if self.autopilot_active else 'cmd_vel control', values


ENTRY = NodeEntry(SimNode, done=lambda node: node.finished, start_errors=(SimConfigError,))


def main(args: list[str] | None = None) -> None:
    """Fly until max_sim_time (if set) or SIGINT/SIGTERM."""
    sys.exit(ENTRY.run(args))
