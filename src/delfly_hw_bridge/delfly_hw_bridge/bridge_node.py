"""ROS 2 node: the MAVLink link to the DelFly, converted to and from the topics of DESIGN §4.

All socket/serial I/O runs on the link's own thread (delfly_hw_bridge.mavlink.link); this
node only converts messages and owns publishers, the cmd_vel subscription and parameters.
"""

from __future__ import annotations

import math
import sys
import threading
import time

from delfly_ssl_learner.runtime.entry import run_node
from delfly_ssl_learner.runtime.executor import callback_faults
from delfly_ssl_learner.runtime.qos import DIAGNOSTICS, DICTIONARY, RELIABLE, SENSOR_DATA
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import Image, Range
from std_msgs.msg import Header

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
from .mavlink.image_transfer import DecodedImage, ImageDecodeError, ImageReassembler
from .mavlink.link import LinkConfig, MavlinkLink
from .mavlink.mapping import (
    BootTimeMapper,
    HistogramAssembler,
    HistogramSample,
    MappingError,
    OdometryAssembler,
    OdometrySample,
    distance_sensor_to_range,
)
from .mavlink.signing import SigningKeyError, key_is_private, load_signing_key
from .mavlink.supervision import LinkEvent, LinkState

_LIMIT_PARAMS = {
    'min_linear_x': (0.0, 'lowest forward speed commanded, m/s (the DelFly cannot reverse)'),
    'max_linear_x': (1.0, 'cmd_vel linear.x is clamped to this, m/s; full stick/pitch here'),
    'max_angular_z': (1.5, 'cmd_vel angular.z is clamped to +-this, rad/s; full yaw stick'),
    'max_linear_accel': (2.0, 'slew limit of the forward speed setpoint, m/s^2'),
    'max_angular_accel': (6.0, 'slew limit of the yaw rate setpoint, rad/s^2'),
    'cmd_timeout': (0.5, 'cmd_vel older than this (s) is stale: safe stop, then silence'),
    'hover_thrust': (0.5, 'thrust 0..1 sent with every setpoint and the safe stop'),
    'max_pitch': (0.35, 'nose-down pitch (rad) at max_linear_x in attitude_target mode'),
}


class BridgeConfigError(Exception):
    """A parameter combination the bridge cannot start with (e.g. an unreadable dictionary)."""


# Covariance diagonal entry for a quantity the source does not measure (sensor_msgs style).
NOT_MEASURED = -1.0


def read_dictionary_fingerprint(path: str) -> tuple[str, int]:
    """(dictionary_id, number of bins) of a delfly_ssl_learner texton dictionary file."""
    try:
        from delfly_ssl_learner.core.errors import DictionaryError
        from delfly_ssl_learner.core.textons import load_dictionary
    except ImportError as exc:
        raise BridgeConfigError('dictionary_file needs delfly_ssl_learner installed') from exc
    try:
        dictionary = load_dictionary(path)
    except (DictionaryError, OSError) as exc:
        raise BridgeConfigError(f'cannot read texton dictionary {path!r}: {exc}') from exc
    return dictionary.dictionary_id, dictionary.num_textons


def histograms_to_msg(sample: HistogramSample, header, dictionary_id: str):  # noqa: ANN001, ANN201
    """The one place that needs delfly_ssl_msgs; imported lazily so the rest runs without it."""
    from delfly_ssl_msgs.msg import TextonHistogram, TextonHistogramArray

    msg = TextonHistogramArray()
    msg.header = header
    msg.dictionary_id = dictionary_id
    msg.histograms = [
        TextonHistogram(region=r.region, num_patches=r.num_patches, bins=list(r.bins))
        for r in sample.regions
    ]
    return msg


def dictionary_to_msg(path: str, header, expected_id: str):  # noqa: ANN001, ANN201
    """The latched textons/dictionary announcement of the board's dictionary file, so a
    learner expects what the on-board histograms are made with (None without the msgs)."""
    try:
        from delfly_ssl_learner.core.errors import DictionaryError
        from delfly_ssl_learner.core.textons import load_dictionary

        from delfly_ssl_msgs.msg import TextonDictionary
    except ImportError:
        return None
    try:
        dictionary = load_dictionary(path)
    except (DictionaryError, OSError) as exc:
        raise BridgeConfigError(f'cannot read texton dictionary {path!r}: {exc}') from exc
    if dictionary.dictionary_id != expected_id:
        raise BridgeConfigError(f'{path} changed while the bridge started')
    return TextonDictionary(
        header=header,
        dictionary_id=dictionary.dictionary_id,
        method=dictionary.method,
        source=path,
        num_textons=dictionary.num_textons,
        patch_size=dictionary.patch_size,
        textons=dictionary.textons.ravel().tolist(),
    )


class MavlinkBridgeNode(Node):
    """Publishes camera/image_raw, proximity, odom, textons/histograms; commands from cmd_vel."""

    def __init__(self, **kwargs) -> None:  # noqa: ANN003 - forwarded to rclpy Node
        super().__init__('mavlink_bridge', **kwargs)
        ro = {'read_only': True}
        self._declare(
            'link',
            'udpin:0.0.0.0:14550',
            'udpin:H:P, udpout:H:P, tcp:H:P, serial:DEVICE:BAUD',
            **ro,
        )
        self._declare('system_id', 255, 'our MAVLink system id', **ro)
        self._declare('component_id', 190, 'our MAVLink component id', **ro)
        self._declare('target_system', 1, 'vehicle system id; other systems are ignored', **ro)
        self._declare(
            'heartbeat_component',
            1,
            'component whose heartbeat supervises the link (0: any component of the vehicle)',
            **ro,
        )
        self._declare(
            'heartbeat_timeout', 2.0, 'link is lost after this long without a heartbeat, s', **ro
        )
        self._declare('reconnect_interval', 1.0, 're-open/re-bind period while lost, s', **ro)
        self._declare(
            'signing_key_file',
            '',
            'file with the 32-byte MAVLink 2 signing key (raw or hex); empty: no signing',
            **ro,
        )
        self._declare('signing_link_id', 0, 'link id used in outbound signatures', **ro)
        self._declare('command_mode', 'manual_control', 'manual_control | attitude_target', **ro)
        self._declare('command_rate_hz', 20.0, 'setpoint send rate, Hz', **ro)
        for name, (default, text) in _LIMIT_PARAMS.items():
            self._declare(name, default, text)
        self._declare('stop_repeats', 5, 'neutral setpoints sent on a safe stop')
        self._declare('camera_frame_id', 'camera', 'frame of camera/image_raw')
        self._declare('proximity_frame_id', 'proximity', 'frame of proximity')
        self._declare('odom_frame_id', 'odom', 'odom header frame (ENU)')
        self._declare('base_frame_id', 'base_link', 'odom child frame (FLU)')
        self._declare('proximity_fov', 0.17, 'field of view when the sensor reports none, rad')
        self._declare(
            'dictionary_file',
            '',
            'texton dictionary file the camera board uses; its fingerprint and bin count are '
            'read at start and every histogram is checked against them',
            **ro,
        )
        self._declare(
            'dictionary_id',
            '',
            'expected dictionary fingerprint when no dictionary_file is given; empty: take '
            'the fingerprint the camera board sends',
            **ro,
        )
        self._declare(
            'odom_fallback_after',
            1.0,
            'no LOCAL_POSITION_NED for this long (s): odom from VFR_HUD, then ATTITUDE only',
            **ro,
        )
        self._declare(
            'stamp_source',
            'vehicle',
            'vehicle: odom/proximity stamped from time_boot_ms mapped to ROS time; '
            'arrival: stamped on arrival',
            **ro,
        )
        self._declare(
            'histogram_regions',
            ['full', 'front', 'left'],
            'regions the camera board sends per frame',
            **ro,
        )
        self._declare(
            'image_timeout', 1.0, 'an image transfer older than this is dropped, s', **ro
        )

        p = self._p
        if p('command_mode') not in ('manual_control', 'attitude_target'):
            raise BridgeConfigError('command_mode must be manual_control or attitude_target')
        if p('stamp_source') not in ('vehicle', 'arrival'):
            raise BridgeConfigError('stamp_source must be vehicle or arrival')
        self._expected_dictionary = str(p('dictionary_id'))
        self._expected_bins: int | None = None
        if p('dictionary_file'):
            file_id, self._expected_bins = read_dictionary_fingerprint(p('dictionary_file'))
            if self._expected_dictionary and self._expected_dictionary != file_id:
                raise BridgeConfigError(
                    f'dictionary_id {self._expected_dictionary} contradicts dictionary_file '
                    f'{p("dictionary_file")} ({file_id})'
                )
            self._expected_dictionary = file_id
        key = None
        if p('signing_key_file'):
            key = load_signing_key(p('signing_key_file'))
            if not key_is_private(p('signing_key_file')):
                self.get_logger().warning('signing key file is readable by group or others')
        self._shaper_lock = threading.Lock()
        self._shaper = CommandShaper(self._limits_from({}))
        self._images = ImageReassembler(timeout=p('image_timeout'))
        self._odometry = OdometryAssembler(fallback_after=p('odom_fallback_after'))
        self._boot_time = BootTimeMapper()
        self._histograms = HistogramAssembler(list(p('histogram_regions')))
        self._rejected: dict[str, int] = {}
        self._published: dict[str, int] = {}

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
        self.create_subscription(Twist, 'cmd_vel', self._on_cmd_vel, RELIABLE)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if p('dictionary_file'):  # announced once, latched: learners expect the board's one
            announcement = dictionary_to_msg(
                p('dictionary_file'), self._header(''), self._expected_dictionary
            )
            if announcement is not None:
                self._pub_dictionary = self.create_publisher(
                    type(announcement), 'textons/dictionary', DICTIONARY
                )
                self._pub_dictionary.publish(announcement)

        self.link = MavlinkLink(
            LinkConfig(
                url=p('link'),
                system_id=p('system_id'),
                component_id=p('component_id'),
                target_system=p('target_system'),
                heartbeat_component=p('heartbeat_component'),
                heartbeat_timeout=p('heartbeat_timeout'),
                reconnect_interval=p('reconnect_interval'),
                signing_key=key,
                signing_link_id=p('signing_link_id'),
            ),
            on_frame=self._on_frame,
            on_event=self._on_link_event,
        )
        self.link.add_periodic(1.0 / p('command_rate_hz'), self._send_command)
        self.create_timer(1.0, self._publish_diagnostics)
        self.link.start()
        self.get_logger().info(
            f'MAVLink bridge on {p("link")}, vehicle {p("target_system")}, '
            f'signing {"on" if key else "off"}, commands as {p("command_mode")}'
        )

    # -- parameters -----------------------------------------------------------------------------

    def _declare(self, name: str, default, description: str, read_only: bool = False) -> None:  # noqa: ANN001
        self.declare_parameter(
            name, default, ParameterDescriptor(description=description, read_only=read_only)
        )

    def _p(self, name: str):  # noqa: ANN202
        return self.get_parameter(name).value

    def _limits_from(self, overrides: dict) -> CommandLimits:
        values = {name: float(self._p(name)) for name in _LIMIT_PARAMS}
        values['stop_repeats'] = int(self._p('stop_repeats'))
        values.update(overrides)
        limits = CommandLimits(**values)
        limits.validate()
        return limits

    def _on_set_parameters(self, params) -> SetParametersResult:  # noqa: ANN001
        overrides = {}
        for param in params:
            if param.name in _LIMIT_PARAMS:
                overrides[param.name] = float(param.value)
            elif param.name == 'stop_repeats':
                overrides[param.name] = int(param.value)
        if not overrides:
            return SetParametersResult(successful=True)
        try:
            limits = self._limits_from(overrides)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self._shaper_lock:
            self._shaper.limits = limits
        return SetParametersResult(successful=True)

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
        target = self._p('target_system')
        if self._p('command_mode') == 'manual_control':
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
        msg_id = message.get_msgId()
        try:
            if msg_id == mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR:
                self._publish_range(message)
            elif msg_id == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
                self._publish_odom(self._odometry.attitude(message, self.link_clock()))
            elif msg_id == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                self._publish_odom(self._odometry.local_position(message, self.link_clock()))
            elif msg_id == mavlink2.MAVLINK_MSG_ID_VFR_HUD:
                self._publish_odom(self._odometry.vfr_hud(message, self.link_clock()))
            elif msg_id == mavlink2.MAVLINK_MSG_ID_DATA_TRANSMISSION_HANDSHAKE:
                self._images.handshake(message, self.link_clock())
            elif msg_id == mavlink2.MAVLINK_MSG_ID_ENCAPSULATED_DATA:
                image = self._images.chunk(message, self.link_clock())
                if image is not None:
                    self._publish_image(image)
            elif msg_id == mavlink2.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY:
                for sample in self._histograms.add(message):
                    self._publish_histograms(sample)
        except (MappingError, ImageDecodeError) as exc:
            self._count_rejected(type(exc).__name__ + ':' + message.get_type())
            self.get_logger().warning(
                f'rejected {message.get_type()}: {exc}', throttle_duration_sec=5.0
            )

    def _header(self, frame_id: str, time_boot_ms: int | None = None) -> Header:
        """Arrival time, or the vehicle's time_boot_ms mapped to ROS time (stamp_source)."""
        now = self.get_clock().now()
        if time_boot_ms is None or self._p('stamp_source') == 'arrival':
            return Header(stamp=now.to_msg(), frame_id=frame_id)
        host = self._boot_time.to_host(time_boot_ms, now.nanoseconds * 1e-9)
        seconds = math.floor(host)
        header = Header(frame_id=frame_id)
        header.stamp.sec = int(seconds)
        header.stamp.nanosec = min(int((host - seconds) * 1e9), 999_999_999)
        return header

    def _publish_range(self, message) -> None:  # noqa: ANN001
        sample = distance_sensor_to_range(message, self._p('proximity_fov'))
        msg = Range()
        msg.header = self._header(self._p('proximity_frame_id'), sample.time_boot_ms)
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
        msg.header = self._header(self._p('odom_frame_id'), sample.time_boot_ms)
        msg.child_frame_id = self._p('base_frame_id')
        pose = msg.pose.pose
        pose.position.x, pose.position.y, pose.position.z = sample.position
        o = pose.orientation
        o.x, o.y, o.z, o.w = sample.orientation
        t = msg.twist.twist
        t.linear.x, t.linear.y, t.linear.z = sample.linear
        t.angular.x, t.angular.y, t.angular.z = sample.angular
        if not sample.position_known:
            pose_cov = list(msg.pose.covariance)
            for i in (0, 7, 14):
                pose_cov[i] = NOT_MEASURED
            msg.pose.covariance = pose_cov
        if not sample.linear_known:
            twist_cov = list(msg.twist.covariance)
            for i in (0, 7, 14):
                twist_cov[i] = NOT_MEASURED
            msg.twist.covariance = twist_cov
        self._pub_odom.publish(msg)
        self._count('odom')
        self._count('odom_' + sample.source)

    def _publish_image(self, image: DecodedImage) -> None:
        msg = Image()
        msg.header = self._header(self._p('camera_frame_id'))
        msg.height, msg.width = int(image.pixels.shape[0]), int(image.pixels.shape[1])
        msg.encoding = image.encoding
        msg.is_bigendian = 0
        channels = 3 if image.encoding == 'rgb8' else 1
        msg.step = msg.width * channels
        msg.data = image.pixels.tobytes()
        self._pub_image.publish(msg)
        self._count('images')

    def _publish_histograms(self, sample: HistogramSample) -> None:
        if self._pub_hist is None:
            self._count_rejected('histograms_without_msgs')
            return
        dictionary_id = self._check_dictionary(sample)
        if dictionary_id is None:
            return
        msg = histograms_to_msg(sample, self._header(self._p('camera_frame_id')), dictionary_id)
        self._pub_hist.publish(msg)
        self._count('histograms')

    def _check_dictionary(self, sample: HistogramSample) -> str | None:
        """The dictionary_id to publish, or None (counted, logged) when it must be refused.

        The expected id comes from dictionary_file (or dictionary_id); the camera board sends
        its own fingerprint with every region. Both present and different: the board uses
        another dictionary than the graph expects, and a learner fed those bins would learn
        nonsense, so the frame is refused. Neither present: nobody can tell, refused too.
        """
        sent, expected = sample.dictionary_id, self._expected_dictionary
        reason = None
        if sent and expected and sent != expected:
            reason = f'dictionary mismatch: camera board sends {sent}, expected {expected}'
            key = 'dictionary_mismatch'
        elif not (sent or expected):
            reason = 'no dictionary fingerprint: set dictionary_file or dictionary_id'
            key = 'dictionary_unknown'
        elif self._expected_bins is not None and any(
            len(r.bins) != self._expected_bins for r in sample.regions
        ):
            reason = f'histogram length differs from the dictionary ({self._expected_bins})'
            key = 'histogram_length'
        if reason is None:
            return expected or sent
        self._count_rejected(key)
        self.get_logger().warning(f'histograms refused: {reason}', throttle_duration_sec=5.0)
        return None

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
        for name in (
            'foreign_system',
            'reopens',
            'transport_errors',
            'handler_errors',
            'packets_sent',
            'send_failures',
            'losses',
            'recoveries',
            'shed_reads',
        ):
            values[name] = str(getattr(stats, name))
        # UDP: datagrams the kernel dropped (SO_RXQ_OVFL); TCP and serial cannot tell.
        drops = stats.receive_drops
        values['receive_drops'] = 'not measurable' if drops is None else str(drops)
        if stats.last_loss_detection is not None:
            values['last_loss_detection_s'] = f'{stats.last_loss_detection:.3f}'
        images = self._images.counters
        for name in (
            'completed',
            'incomplete',
            'decode_failed',
            'orphan_packets',
            'bad_handshakes',
        ):
            values[f'images_{name}'] = str(getattr(images, name))
        values['histograms_incomplete'] = str(self._histograms.incomplete)
        values['dictionary_id'] = self._expected_dictionary or '(from the camera board)'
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
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: mavlink link'
        status.hardware_id = self._p('link')
        status.level = {
            'connected': DiagnosticStatus.OK,
            'waiting': DiagnosticStatus.WARN,
            'reconnecting': DiagnosticStatus.WARN,
        }.get(state, DiagnosticStatus.ERROR)
        status.message = f'link {state}'
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self._pub_diag.publish(array)

    def destroy_node(self) -> None:
        """Stop the link thread before the node goes away."""
        self.link.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point `mavlink_bridge_node`: a configuration error ends it with status 1."""
    sys.exit(run_node(MavlinkBridgeNode, args, start_errors=(SigningKeyError, BridgeConfigError)))
