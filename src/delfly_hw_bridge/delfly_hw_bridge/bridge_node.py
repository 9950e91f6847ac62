"""ROS 2 node: the MAVLink link to the DelFly, converted to and from the project's topics.

The topics are those of the design document (DESIGN.md section 4, kept beside the repository,
not in it; the README's "The ROS interface" and this package's README list them).

All socket/serial I/O runs on the link's own thread (delfly_hw_bridge.mavlink.link); this
node only converts messages and owns publishers, the cmd_vel subscription and parameters.
Parameters come from one table (`parameters.PARAMS`), received frames go through
another (message id -> handler, `_handlers`), so a new message is one entry, not a branch.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from delfly_runtime.diagnostics import diagnostic_status
from delfly_runtime.entry import run_node
from delfly_runtime.executor import callback_faults
from delfly_runtime.latched import RepeatedAnnouncement
from delfly_runtime.params import ParameterTable
from delfly_runtime.qos import DIAGNOSTICS, DICTIONARY, RELIABLE, SENSOR_DATA
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Image, Range
from std_msgs.msg import Header

from .errors import BridgeConfigError, HwBridgeError
from .mavlink.command import (
    ATTITUDE_TYPE_MASK,
    CommandLimits,
    CommandShaper,
    Setpoint,
    to_attitude_target,
    to_manual_control,
)
from .mavlink.dialect import mavlink2
from .mavlink.framing import Frame
from .mavlink.image_transfer import DecodedImage, ImageReassembler
from .mavlink.link import MavlinkLink
from .mavlink.mapping import (
    BootTimeMapper,
    HistogramAssembler,
    HistogramSample,
    OdometryAssembler,
    OdometrySample,
    distance_sensor_to_range,
)
from .mavlink.signing import key_is_private, load_signing_key
from .mavlink.supervision import LinkEvent, LinkState
from .messages import ExpectedDictionary, dictionary_to_msg, histograms_to_msg
from .parameters import PARAMS, check_parameters, command_limits, link_config

__all__ = ['NOT_MEASURED', 'BridgeConfigError', 'MavlinkBridgeNode', 'main']


# Covariance diagonal entry for a quantity the source does not measure (sensor_msgs style).
NOT_MEASURED = -1.0


def _not_measured(covariance: Any) -> list[float]:
    """A 6x6 covariance with the x, y, z diagonal marked as not measured."""
    values = list(covariance)
    for i in (0, 7, 14):
        values[i] = NOT_MEASURED
    return values


_LINK_STATS = (
    'foreign_system',
    'reopens',
    'transport_errors',
    'handler_errors',
    'packets_sent',
    'send_failures',
    'losses',
    'recoveries',
    'shed_reads',
)
_IMAGE_COUNTERS = ('completed', 'incomplete', 'decode_failed', 'orphan_packets', 'bad_handshakes')
_LEVELS = {
    'connected': DiagnosticStatus.OK,
    'waiting': DiagnosticStatus.WARN,
    'reconnecting': DiagnosticStatus.WARN,
}


class MavlinkBridgeNode(Node):
    """Publishes camera/image_raw, proximity, odom, textons/histograms; commands from cmd_vel."""

    def __init__(self, **kwargs: Any) -> None:  # forwarded to rclpy Node
        super().__init__('mavlink_bridge', **kwargs)
        self.params = ParameterTable(
            self, PARAMS, check=check_parameters, apply=self._apply_limits
        )
        p = self.params
        self._expected = ExpectedDictionary.configured(
            str(p['dictionary_id']), p['dictionary_file']
        )
        key = self._signing_key()
        self._shaper_lock = threading.Lock()
        self._shaper = CommandShaper(command_limits(p.values()))
        self._images = ImageReassembler(timeout=p['image_timeout'])
        self._odometry = OdometryAssembler(fallback_after=p['odom_fallback_after'])
        self._boot_time = BootTimeMapper()
        self._histograms = HistogramAssembler(list(p['histogram_regions']))
        self._handlers = self._message_handlers()
        self._rejected: dict[str, int] = {}
        self._published: dict[str, int] = {}
        self._create_publishers()
        self.create_subscription(Twist, 'cmd_vel', self._on_cmd_vel, RELIABLE)
        self.link = MavlinkLink(
            link_config(p.values(), key), on_frame=self._on_frame, on_event=self._on_link_event
        )
        self.link.add_periodic(1.0 / p['command_rate_hz'], self._send_command)
        self.create_timer(1.0, self._publish_diagnostics)
        self.link.start()
        self.get_logger().info(
            f'MAVLink bridge on {p["link"]}, vehicle {p["target_system"]}, '
            f'signing {"on" if key else "off"}, commands as {p["command_mode"]}'
        )

    # -- start ----------------------------------------------------------------------------------

    def _signing_key(self) -> bytes | None:
        path = self.params['signing_key_file']
        if not path:
            return None
        key = load_signing_key(path)
        if not key_is_private(path):
            self.get_logger().warning('signing key file is readable by group or others')
        return key

    def _create_publishers(self) -> None:
        self._pub_image = self.create_publisher(Image, 'camera/image_raw', SENSOR_DATA)
        self._pub_range = self.create_publisher(Range, 'proximity', SENSOR_DATA)
        self._pub_odom = self.create_publisher(Odometry, 'odom', SENSOR_DATA)
        self._pub_diag = self.create_publisher(DiagnosticArray, 'diagnostics', DIAGNOSTICS)
        self._pub_hist = None
        try:
            from delfly_ssl_msgs.msg import TextonHistogramArray

            self._pub_hist = self.create_publisher(
                TextonHistogramArray, 'textons/histograms', RELIABLE
            )
        except ImportError:
            self.get_logger().warning(
                'delfly_ssl_msgs not found: on-board histograms are not published'
            )
        path = self.params['dictionary_file']
        if path:  # announced latched (and repeated): learners expect the board's one
            announcement = dictionary_to_msg(path, self._header(''), self._expected.dictionary_id)
            if announcement is not None:
                self._announcement = RepeatedAnnouncement(
                    self,
                    self.create_publisher(type(announcement), 'textons/dictionary', DICTIONARY),
                    self.params['announce_period'],
                )
                self._announcement.publish(announcement)

    def _message_handlers(self) -> dict[int, Callable[[Any], None]]:
        """MAVLink message id -> what the node does with it (other ids are ignored)."""
        odometry, images, clock = self._odometry, self._images, self.link_clock
        return {
            mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR: self._publish_range,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE: lambda m: self._publish_odom(
                odometry.attitude(m, clock())
            ),
            mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lambda m: self._publish_odom(
                odometry.local_position(m, clock())
            ),
            mavlink2.MAVLINK_MSG_ID_VFR_HUD: lambda m: self._publish_odom(
                odometry.vfr_hud(m, clock())
            ),
            mavlink2.MAVLINK_MSG_ID_DATA_TRANSMISSION_HANDSHAKE: lambda m: images.handshake(
                m, clock()
            ),
            mavlink2.MAVLINK_MSG_ID_ENCAPSULATED_DATA: lambda m: self._publish_image(
                images.chunk(m, clock())
            ),
            mavlink2.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: self._publish_histogram_samples,
        }

    # -- parameters -----------------------------------------------------------------------------

    def _apply_limits(self, values: dict[str, Any]) -> None:
        """New command limits take effect at the next setpoint (validated by the table)."""
        limits = command_limits(values)
        with self._shaper_lock:
            self._shaper.limits = limits

    # -- outbound -------------------------------------------------------------------------------

    def _on_cmd_vel(self, msg: Twist) -> None:
        now = self.link_clock()
        with self._shaper_lock:
            if not self._shaper.set_target(msg.linear.x, msg.angular.z, now):
                self._count_rejected('cmd_vel_non_finite')

    @staticmethod
    def link_clock() -> float:
        """The link's clock (monotonic), so cmd_vel age and link ticks compare."""
        return time.monotonic()

    def _send_command(self, now: float) -> None:
        # Runs on the link's I/O thread right after supervision: a loss seen in this turn
        # already stops commanding here (only the safe stop's neutral setpoints go out).
        link_up = self.link.connected
        with self._shaper_lock:
            setpoint = self._shaper.tick(now, link_up)
            limits = self._shaper.limits
        if setpoint is None:
            return
        self._transmit(setpoint, limits)

    def _transmit(self, setpoint: Setpoint, limits: CommandLimits) -> None:
        target = self.params['target_system']
        if self.params['command_mode'] == 'manual_control':
            x, y, z, r = to_manual_control(setpoint, limits)
            sent = self.link.send(lambda c: c.manual_control_encode(target, x, y, z, r, 0))
        else:
            q, yaw_rate, thrust = to_attitude_target(setpoint, limits)
            sent = self.link.send(
                lambda c: c.set_attitude_target_encode(
                    0, target, 0, ATTITUDE_TYPE_MASK, q, 0.0, 0.0, yaw_rate, thrust
                )
            )
        key = 'setpoints_neutral' if setpoint.neutral else 'setpoints'
        self._count(key if sent else key + '_unsent')

    def _on_link_event(self, event: LinkEvent) -> None:
        if event.state is LinkState.LOST:
            with self._shaper_lock:
                self._shaper.link_lost(self.link_clock())
            self.get_logger().error(
                f'MAVLink link lost: no heartbeat for {event.since_heartbeat:.2f} s; '
                'commanding stopped (safe stop, then silence), reconnecting'
            )
        else:
            self.get_logger().info('MAVLink link connected')

    # -- inbound --------------------------------------------------------------------------------

    def _on_frame(self, frame: Frame) -> None:
        message = frame.message
        handler = self._handlers.get(message.get_msgId())
        if handler is None:
            return
        try:
            handler(message)
        except HwBridgeError as exc:  # a message the mapping or image decoder refuses
            self._count_rejected(type(exc).__name__ + ':' + message.get_type())
            self.get_logger().warning(
                f'rejected {message.get_type()}: {exc}', throttle_duration_sec=5.0
            )

    def _header(self, frame_id: str, time_boot_ms: int | None = None) -> Header:
        """Arrival time, or the vehicle's time_boot_ms mapped to ROS time (stamp_source)."""
        now = self.get_clock().now()
        if time_boot_ms is None or self.params['stamp_source'] == 'arrival':
            return Header(stamp=now.to_msg(), frame_id=frame_id)
        host = self._boot_time.to_host(time_boot_ms, now.nanoseconds * 1e-9)
        seconds = math.floor(host)
        header = Header(frame_id=frame_id)
        header.stamp.sec = int(seconds)
        header.stamp.nanosec = min(int((host - seconds) * 1e9), 999_999_999)
        return header

    def _publish_range(self, message: Any) -> None:
        sample = distance_sensor_to_range(message, self.params['proximity_fov'])
        msg = Range()
        msg.header = self._header(self.params['proximity_frame_id'], sample.time_boot_ms)
        msg.radiation_type = sample.radiation_type
        msg.field_of_view = float(sample.field_of_view)
        msg.min_range = float(sample.min_range)
        msg.max_range = float(sample.max_range)
        msg.range = float(sample.range)
        self._pub_range.publish(msg)
        self._count('proximity')

    def _publish_odom(self, sample: OdometrySample | None) -> None:
        if sample is None:
            return  # another, better source drives odom now
        msg = Odometry()
        msg.header = self._header(self.params['odom_frame_id'], sample.time_boot_ms)
        msg.child_frame_id = self.params['base_frame_id']
        pose = msg.pose.pose
        pose.position.x, pose.position.y, pose.position.z = sample.position
        o = pose.orientation
        o.x, o.y, o.z, o.w = sample.orientation
        t = msg.twist.twist
        t.linear.x, t.linear.y, t.linear.z = sample.linear
        t.angular.x, t.angular.y, t.angular.z = sample.angular
        if not sample.position_known:
            msg.pose.covariance = _not_measured(msg.pose.covariance)
        if not sample.linear_known:
            msg.twist.covariance = _not_measured(msg.twist.covariance)
        self._pub_odom.publish(msg)
        self._count('odom')
        self._count('odom_' + sample.source)

    def _publish_image(self, image: DecodedImage | None) -> None:
        if image is None:
            return  # the transfer is not complete yet
        msg = Image()
        msg.header = self._header(self.params['camera_frame_id'])
        msg.height, msg.width = int(image.pixels.shape[0]), int(image.pixels.shape[1])
        msg.encoding = image.encoding
        msg.is_bigendian = 0
        channels = 3 if image.encoding == 'rgb8' else 1
        msg.step = msg.width * channels
        msg.data = image.pixels.tobytes()
        self._pub_image.publish(msg)
        self._count('images')

    def _publish_histogram_samples(self, message: Any) -> None:
        for sample in self._histograms.add(message):
            self._publish_histograms(sample)

    def _publish_histograms(self, sample: HistogramSample) -> None:
        if self._pub_hist is None:
            self._count_rejected('histograms_without_msgs')
            return
        refusal = self._expected.refusal(sample)
        if refusal is not None:
            key, reason = refusal
            self._count_rejected(key)
            self.get_logger().warning(f'histograms refused: {reason}', throttle_duration_sec=5.0)
            return
        header = self._header(self.params['camera_frame_id'])
        self._pub_hist.publish(
            histograms_to_msg(sample, header, self._expected.published_id(sample))
        )
        self._count('histograms')

    # -- diagnostics ----------------------------------------------------------------------------

    def _count(self, key: str) -> None:
        self._published[key] = self._published.get(key, 0) + 1

    def _count_rejected(self, key: str) -> None:
        self._rejected[key] = self._rejected.get(key, 0) + 1

    def diagnostic_values(self) -> dict[str, str]:
        """Every counter as strings, for diagnostics and tests."""
        stats = self.link.stats()
        # connected only while heartbeats arrive and the transport is up (else reconnecting).
        values = {'link_state': stats.summary, 'transport_state': stats.transport_state}
        since = stats.since_heartbeat
        values['since_heartbeat_s'] = 'never' if since is None else f'{since:.3f}'
        values.update({k: str(v) for k, v in stats.counters.items()})
        values.update({name: str(getattr(stats, name)) for name in _LINK_STATS})
        # UDP: datagrams the kernel dropped (SO_RXQ_OVFL); TCP and serial cannot tell.
        drops = stats.receive_drops
        values['receive_drops'] = 'not measurable' if drops is None else str(drops)
        if stats.last_loss_detection is not None:
            values['last_loss_detection_s'] = f'{stats.last_loss_detection:.3f}'
        images = self._images.counters
        values.update({f'images_{n}': str(getattr(images, n)) for n in _IMAGE_COUNTERS})
        values['histograms_incomplete'] = str(self._histograms.incomplete)
        values['dictionary_id'] = self._expected.dictionary_id or '(from the camera board)'
        values['odom_source'] = self._odometry.active_source(self.link_clock())
        values['boot_time_resets'] = str(self._boot_time.resets)
        with self._shaper_lock:
            values['cmd_vel_rejected'] = str(self._shaper.rejected)
            values['safe_stops'] = str(self._shaper.stops)
        values.update({f'published_{k}': str(v) for k, v in self._published.items()})
        values.update({f'rejected_{k}': str(v) for k, v in self._rejected.items()})
        values.update({k: str(v) for k, v in callback_faults(self).diagnostic_values().items()})
        return values

    def _publish_diagnostics(self) -> None:
        values = self.diagnostic_values()
        state = values['link_state']
        level = _LEVELS.get(state, DiagnosticStatus.ERROR)
        name = f'{self.get_name()}: mavlink link'
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [
            diagnostic_status(name, level, f'link {state}', values, self.params['link'])
        ]
        self._pub_diag.publish(array)

    def destroy_node(self) -> None:
        """Stop the link thread before the node goes away."""
        self.link.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point `mavlink_bridge_node`: a configuration error ends it with one line and
    status EXIT_CONFIG (78), which the launcher does not respawn."""
    sys.exit(run_node(MavlinkBridgeNode, args, start_errors=(HwBridgeError,)))
