"""ROS 2 node around the simulator core: sensors out, cmd_vel in, /clock when it drives time.

Without cmd_vel (or when none arrived for `cmd_vel_timeout` sim seconds) the autopilot
flies the paper's data-collection pattern; the switch is logged and in diagnostics.
`real_time_factor` <= 0 runs as fast as possible; downstream nodes use use_sim_time.
"""

from __future__ import annotations

import math
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, Range

from delfly_sim_bridge.executor import callback_faults
from delfly_sim_bridge.process import run_node
from delfly_sim_bridge.qos import CLOCK_QOS, RELIABLE_QOS, SENSOR_QOS
from delfly_sim_bridge.sim import SimConfig, SimConfigError, SimFrame, Simulator
from delfly_sim_bridge.sim.config import SURFACES
from delfly_sim_bridge.sim.rooms import ROOMS, room

SIM_PARAMETERS = (
    ('room_width', 4.0, 'room x extent, m'),
    ('room_depth', 4.0, 'room y extent, m'),
    ('room_height', 2.5, 'room height, m'),
    ('image_width', 128, 'camera image width, px'),
    ('image_height', 96, 'camera image height, px'),
    ('hfov_deg', 60.0, 'horizontal field of view, degrees'),
    ('camera_yaw_offset_deg', 15.0, 'camera yaw left of the flight direction, degrees'),
    ('camera_height', 1.0, 'camera height above the floor, m'),
    ('speed', 0.55, 'autopilot forward speed, m/s'),
    ('frame_rate', 10.0, 'frames per sim second'),
    ('proximity_max_range', 0.6, 'IR sensor max range, m (+inf beyond)'),
    ('autopilot_trigger_range', 0.5, 'autopilot turns when proximity <= this, m'),
    ('altitude_std', 0.0, 'altitude variation std, m'),
    ('heading_noise_std', 0.0, 'heading random walk, rad/sqrt(s)'),
    ('vibration_std_deg', 0.0, 'per-frame camera jitter std, degrees'),
    ('image_noise_std', 0.0, 'image noise std, grey levels'),
)
LIVE_PARAMETERS = ('real_time_factor', 'cmd_vel_timeout')
ROOM_SIZE = ('room_width', 'room_depth', 'room_height')


def room_values(name: str, values: dict[str, Any]) -> dict[str, Any]:
    """The simulator values with the named room's size and textures (sim/rooms.py); a
    texture_* parameter still wins for its surface. A size set beside a room is refused, so
    neither silently loses."""
    chosen = room(name)
    defaults = {key: default for key, default, _ in SIM_PARAMETERS}
    clashing = [key for key in ROOM_SIZE if values[key] != defaults[key]]
    if clashing:
        raise SimConfigError(f'room {name!r} sets the size: leave {", ".join(clashing)} unset')
    config = chosen.config()
    result = {key: value for key, value in values.items() if key != 'textures'}
    result.update({key: getattr(config, key) for key in ROOM_SIZE})
    result['wall_texture_scale_m'] = config.wall_texture_scale_m
    result['textures'] = {**config.textures, **values.get('textures', {})}
    return result


def stamp_msg(seconds: float) -> Time:
    """Sim seconds to a builtin_interfaces/Time."""
    nanoseconds = round(seconds * 1e9)
    return Time(sec=nanoseconds // 10**9, nanosec=nanoseconds % 10**9)


class SimNode(Node):
    """Publishes camera/image_raw, proximity, odom, ground_truth/*, /clock; obeys cmd_vel."""

    def __init__(self, **kwargs: Any) -> None:  # forwarded to rclpy's Node
        super().__init__('delfly_sim', **kwargs)
        values: dict[str, Any] = {}
        for name, default, text in SIM_PARAMETERS:
            values[name] = self.declare_parameter(
                name, default, ParameterDescriptor(description=text)
            ).value
        for surface in SURFACES:
            source = self.declare_parameter(
                f'texture_{surface}',
                '',
                ParameterDescriptor(description=f'{surface} texture source; empty: default'),
            ).value
            if source:
                values.setdefault('textures', {})[surface] = source
        room_name = self.declare_parameter(
            'room',
            '',
            ParameterDescriptor(
                description=f'a named room ({", ".join(ROOMS)}): its size and textures; '
                'empty: room_width/depth/height and the texture_* parameters'
            ),
        ).value
        seed = self.declare_parameter(
            'seed', 1, ParameterDescriptor(description='random seed (deterministic runs)')
        ).value
        self.real_time_factor: float = self.declare_parameter(
            'real_time_factor',
            1.0,
            ParameterDescriptor(description='sim speed vs wall clock; <= 0: as fast as possible'),
        ).value
        self.cmd_vel_timeout = self.declare_parameter(
            'cmd_vel_timeout',
            0.5,
            ParameterDescriptor(description='sim seconds without cmd_vel before the autopilot'),
        ).value
        self.publish_clock = self.declare_parameter(
            'publish_clock', True, ParameterDescriptor(description='publish /clock')
        ).value
        self.max_sim_time = self.declare_parameter(
            'max_sim_time',
            0.0,
            ParameterDescriptor(
                description='end the flight (and the node) at this sim time, s; 0: never'
            ),
        ).value
        self.finished = False
        self.frames: dict[str, str] = {}
        for key, frame_default in (
            ('camera_frame', 'camera'),
            ('proximity_frame', 'proximity'),
            ('base_frame', 'base_link'),
            ('odom_frame', 'odom'),
            ('map_frame', 'map'),
        ):
            self.frames[key] = self.declare_parameter(
                key, frame_default, ParameterDescriptor(description=f'frame id: {key}')
            ).value
        try:
            if room_name:
                values = room_values(room_name, values)
            elif values.get('textures'):
                values['textures'] = {**SimConfig().textures, **values['textures']}
            self.config = SimConfig.from_dict(values)
            self.sim = Simulator(self.config, int(seed))
        except (SimConfigError, ValueError) as exc:
            raise SimConfigError(f'bad simulator parameters: {exc}') from exc
        # Everything declared so far but the live parameters is read at start only (the node
        # runtime's own `executor` parameter comes later and is read-only itself).
        self._start_only = set(self.get_parameters_by_prefix('')) - set(LIVE_PARAMETERS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.pub_image = self.create_publisher(Image, 'camera/image_raw', SENSOR_QOS)
        self.pub_proximity = self.create_publisher(Range, 'proximity', SENSOR_QOS)
        self.pub_odom = self.create_publisher(Odometry, 'odom', SENSOR_QOS)
        self.pub_gt_range = self.create_publisher(Range, 'ground_truth/range', SENSOR_QOS)
        self.pub_gt_odom = self.create_publisher(Odometry, 'ground_truth/odom', SENSOR_QOS)
        self.pub_clock = self.create_publisher(Clock, '/clock', CLOCK_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, 'diagnostics', RELIABLE_QOS)
        self.create_subscription(Twist, 'cmd_vel', self._on_cmd_vel, RELIABLE_QOS)
        self.command: tuple[float, float] | None = None
        self.command_time = -math.inf
        self.rejected_commands = 0
        self.autopilot_active = True
        self.frame_count = 0
        self.timer = self.create_timer(self._period(), self._tick)
        self.diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info('simulator running; autopilot flies until cmd_vel arrives')

    def _period(self) -> float:
        if self.real_time_factor <= 0:
            return 0.0
        return 1.0 / (self.config.frame_rate * self.real_time_factor)

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name in self._start_only:
                return SetParametersResult(
                    successful=False, reason=f'{param.name} is read at start only'
                )
            if param.name not in LIVE_PARAMETERS:
                continue
            if not isinstance(param.value, int | float) or not math.isfinite(param.value):
                return SetParametersResult(successful=False, reason=f'{param.name}: a number')
            if param.name == 'cmd_vel_timeout' and param.value <= 0:
                return SetParametersResult(successful=False, reason='cmd_vel_timeout > 0')
        for param in params:
            if param.name not in LIVE_PARAMETERS:
                continue
            setattr(self, param.name, float(param.value))
            if param.name == 'real_time_factor':
                self.timer.cancel()
                self.timer = self.create_timer(self._period(), self._tick)
        return SetParametersResult(successful=True)

    def _on_cmd_vel(self, msg: Twist) -> None:
        speed, yaw_rate = msg.linear.x, msg.angular.z
        if not (math.isfinite(speed) and math.isfinite(yaw_rate)):
            self.rejected_commands += 1
            self.get_logger().warning('non-finite cmd_vel rejected', throttle_duration_sec=5.0)
            return
        self.command = (speed, yaw_rate)
        self.command_time = self.sim.time

    def _tick(self) -> None:
        if self.finished:
            return
        if 0 < self.max_sim_time <= self.sim.time + 1e-9:
            self.finished = True
            self.timer.cancel()
            self.get_logger().info(
                f'flight ended at sim time {self.sim.time:.1f} s (max_sim_time): '
                f'{self.frame_count} frames, {self.sim.collisions} wall contacts'
            )
            return
        controlled = self.sim.time - self.command_time <= self.cmd_vel_timeout
        if controlled == self.autopilot_active:
            self.autopilot_active = not controlled
            state = 'autopilot (no cmd_vel)' if self.autopilot_active else 'cmd_vel control'
            self.get_logger().info(f'switched to {state} at sim time {self.sim.time:.1f} s')
        frame = self.sim.step(command=self.command if controlled else None)
        self.frame_count += 1
        self._publish(frame)

    def _range(self, frame_id: str, stamp: Time, value: float, lo: float, hi: float) -> Range:
        msg = Range()
        msg.header.stamp = stamp
        msg.header.frame_id = frame_id
        msg.radiation_type = Range.INFRARED
        msg.field_of_view = math.radians(self.config.proximity_fov_deg)
        msg.min_range, msg.max_range, msg.range = float(lo), float(hi), float(value)
        return msg

    def _odom(self, frame: SimFrame, stamp: Time, parent: str) -> Odometry:
        msg = Odometry()
        msg.header.stamp = stamp
        msg.header.frame_id = parent
        msg.child_frame_id = self.frames['base_frame']
        msg.pose.pose.position.x, msg.pose.pose.position.y = frame.x, frame.y
        msg.pose.pose.position.z = frame.z
        msg.pose.pose.orientation.z = math.sin(0.5 * frame.yaw)
        msg.pose.pose.orientation.w = math.cos(0.5 * frame.yaw)
        msg.twist.twist.linear.x = frame.forward_speed
        msg.twist.twist.angular.z = frame.yaw_rate
        return msg

    def _publish(self, frame: SimFrame) -> None:
        stamp = stamp_msg(frame.stamp)
        if self.publish_clock:
            self.pub_clock.publish(Clock(clock=stamp))
        assert frame.image is not None, 'the node steps the simulator with rendering on'
        image = Image()
        image.header.stamp = stamp
        image.header.frame_id = self.frames['camera_frame']
        image.height, image.width = frame.image.shape[:2]
        image.encoding = 'rgb8'
        image.step = image.width * 3
        image.data = frame.image.tobytes()
        self.pub_image.publish(image)
        cfg = self.config
        self.pub_proximity.publish(
            self._range(
                self.frames['proximity_frame'],
                stamp,
                frame.proximity_range,
                cfg.proximity_min_range,
                cfg.proximity_max_range,
            )
        )
        self.pub_odom.publish(self._odom(frame, stamp, self.frames['odom_frame']))
        self.pub_gt_range.publish(
            self._range(self.frames['base_frame'], stamp, frame.ground_truth_range, 0.0, 100.0)
        )
        self.pub_gt_odom.publish(self._odom(frame, stamp, self.frames['map_frame']))

    def _publish_diagnostics(self) -> None:
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK,
            name=f'{self.get_name()}: simulator',
            message='autopilot' if self.autopilot_active else 'cmd_vel control',
        )
        status.values = [
            KeyValue(key='sim_time', value=f'{self.sim.time:.2f}'),
            KeyValue(key='frames', value=str(self.frame_count)),
            KeyValue(key='collisions', value=str(self.sim.collisions)),
            KeyValue(key='heading_changes', value=str(self.sim.heading_changes)),
            KeyValue(key='rejected_cmd_vel', value=str(self.rejected_commands)),
            # The room's size, so a recorded flight's report can draw its walls.
            KeyValue(key='room_width', value=f'{self.config.room_width:g}'),
            KeyValue(key='room_depth', value=f'{self.config.room_depth:g}'),
        ]
        faults = callback_faults(self)
        if faults.total:
            status.level = DiagnosticStatus.WARN
            status.values += [
                KeyValue(key=key, value=str(n)) for key, n in faults.diagnostic_values().items()
            ]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(msg)


def main(args: list[str] | None = None) -> int:
    """Fly until max_sim_time (if set) or SIGINT/SIGTERM."""
    return run_node(SimNode, args, done=lambda node: node.finished, start_errors=(SimConfigError,))
