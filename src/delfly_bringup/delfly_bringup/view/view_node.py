"""ROS 2 node: the live view of a running graph over the Foxglove WebSocket protocol.

Serves (foxglove-sdk) the graph's own topics by their ROS names with their ROS message
definitions (ros2msg schemas, CDR data, as in the recorded MCAP), plus what is made for
looking at, in Foxglove schemas (protobuf):

    <ns>/camera/annotations   foxglove.ImageAnnotations  region split + each region's estimate
    <ns>/view/scene           foxglove.SceneUpdate       room, trajectory, estimate rays, NCs
    <ns>/view/events          foxglove.Log               near collisions, controller mode

and a ground-station page (tools/web, built by tools/setup) on `http_port`. With `markers`
on it also publishes `view/markers` (visualization_msgs/MarkerArray) for RViz, only while
someone subscribes.

Clients come through the gate (gate.py, docs/trust.md): Host, Origin and an optional token
are checked, both names of the protocol (foxglove.websocket.v1, foxglove.sdk.v1) are taken,
and each client has a bounded send queue; the SDK's server listens on 127.0.0.1 behind it.
The graph's parameters and services are served as foxglove_bridge serves them, and clients
may publish on `client_topics` when `client_publish` is on (bridge.py).

Cheap without a client: a topic is subscribed over DDS only while a WebSocket client (or,
for the markers, an RViz) wants it or something drawn from it, except `odom` and
`near_collision`, which the scene keeps as history for the client that connects later, and
`diagnostics` until the simulator's diagnostics have said which room it flies; and nothing
is serialized or built for a channel nobody subscribes to.

The room (walls and furniture) comes from the simulator's diagnostics (`room_width`,
`room_depth`, `room_height`, `obstacles`): its parameters keep their defaults when it flies a
named room or a room file. A simulator whose diagnostics do not give the size is asked for its
parameters instead; `room_source` in the view's diagnostics says which one drew the room.
"""

from __future__ import annotations

import ipaddress
import math
import sys
import threading
from pathlib import Path
from typing import Any

import foxglove
from delfly_runtime.diagnostics import OK, WARN, DiagnosticsReporter
from delfly_runtime.entry import run_node
from delfly_runtime.params import (
    ParameterTable,
    ParamSpec,
    at_least,
    non_empty,
    positive,
)
from delfly_runtime.qos import DIAGNOSTICS, RELIABLE, SENSOR_DATA, STATUS
from delfly_runtime.rejections import RejectionCounter
from delfly_ssl_learner.core.errors import ConfigurationError
from diagnostic_msgs.msg import DiagnosticArray
from foxglove.channels import ImageAnnotationsChannel, LogChannel, SceneUpdateChannel
from foxglove.websocket import Capability, ServerListener, StatusLevel
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image, Range

from delfly_bringup.errors import BringupError
from delfly_bringup.view.access import AccessRules
from delfly_bringup.view.bridge import BridgeError, GraphBridge
from delfly_bringup.view.foxglove_messages import event_log, image_annotations, scene_update
from delfly_bringup.view.gate import Gate, GateSettings
from delfly_bringup.view.geometry import (
    ROOM_KEYS,
    CameraGeometry,
    ModeTracker,
    SceneModel,
    ViewInputError,
    controller_mode,
    image_header_from_cdr,
    image_plan,
    near_collision_text,
    odom_pose_from_cdr,
    room_from_diagnostics,
)
from delfly_bringup.view.schemas import ros2msg_schema, typename
from delfly_bringup.view.web import PageServer
from delfly_ssl_msgs.msg import DistanceEstimateArray, LearnerStatus, NearCollision


class ViewStartError(BringupError, ConfigurationError):
    """The view cannot serve (port in use, bad address): the node ends with this reason."""


def _split(value: Any) -> str | None:
    if isinstance(value, float) and 0.0 < value < 1.0:
        return None
    return f'must be within (0, 1), got {value}'


def _port(value: Any) -> str | None:
    if isinstance(value, int) and -1 <= value <= 65535:
        return None
    return f'must be a port 0..65535 (0: any free port; -1: off for http_port), got {value}'


def _origins(value: Any) -> str | None:
    bad = [o for o in value if o and o != 'null' and '://' not in o]
    return f'must be origins like https://app.foxglove.dev, got {bad}' if bad else None


def _names(value: Any) -> str | None:
    bad = [n for n in value if n and ('/' in n or ' ' in n)]
    return f'must be host names or addresses (no scheme, no path), got {bad}' if bad else None


PARAMS = (
    ParamSpec('host', '127.0.0.1', 'address the servers bind to (0.0.0.0: all)', non_empty, True),
    ParamSpec('port', 8765, 'Foxglove WebSocket port (0: any free port)', _port, True),
    ParamSpec('http_port', 8080, 'ground-station page port (0: any free, -1: off)', _port, True),
    ParamSpec('web_root', '', 'folder of the built page; empty: share/.../web', None, True),
    ParamSpec(
        'allowed_hosts',
        [''],
        'names the view may be reached under besides localhost and host (the Host header)',
        _names,
        True,
    ),
    ParamSpec(
        'allowed_origins',
        [''],
        'web origins allowed besides the allowed hosts, exactly (https://app.foxglove.dev)',
        _origins,
        True,
    ),
    ParamSpec('token', '', 'secret every client must give (?token=); empty: none', None, True),
    ParamSpec(
        'client_queue_bytes',
        1_000_000,
        'message data queued per client; beyond it the oldest is dropped',
        at_least(1),
        True,
    ),
    ParamSpec(
        'slow_client_timeout',
        5.0,
        'a client whose socket takes nothing this long is sent away, s',
        positive,
        True,
    ),
    ParamSpec('max_clients', 64, 'WebSocket clients served at once', at_least(1), True),
    ParamSpec('parameters', True, "serve the graph's parameters (get, set, updates)", None, True),
    ParamSpec('services', ['*'], "the graph's services served (patterns; ['']: none)", None, True),
    ParamSpec('client_publish', False, 'let clients publish on client_topics', None, True),
    ParamSpec('client_topics', ['cmd_vel'], 'topics clients may publish on', None, True),
    ParamSpec(
        'call_timeout', 5.0, 'wait for a node answering through the view, s', positive, True
    ),
    ParamSpec('front_split', 0.5, 'where left ends, front begins (histogram.yaml)', _split, True),
    ParamSpec('full_scale', 3.0, 'estimate shown as a full bar on the image, m', positive),
    ParamSpec('scene_period', 0.5, 'scene and marker update period, s', positive, True),
    ParamSpec('scene_frame', 'odom', 'frame of the scene and markers (the odometry frame)'),
    ParamSpec('max_trajectory', 5000, 'trajectory points kept', at_least(2), True),
    ParamSpec('markers', False, 'publish view/markers (MarkerArray) for RViz', None, True),
    ParamSpec(
        'sim_node',
        'sim',
        'simulator node whose diagnostics (or parameters) give the room; empty: none',
        None,
        True,
    ),
    ParamSpec('diagnostics_period', 1.0, 'diagnostics publish period, s', positive, True),
)

# ROS topics forwarded as they are (relative name, message class, QoS). The camera and the
# odometry arrive as the bytes DDS delivered (raw): the view reads what it needs from them.
FORWARDED = (
    ('distance/estimates', DistanceEstimateArray, RELIABLE),
    ('ground_truth/range', Range, SENSOR_DATA),
    ('odom', Odometry, SENSOR_DATA),
    ('near_collision', NearCollision, RELIABLE),
    ('learner/status', LearnerStatus, STATUS),
    ('diagnostics', DiagnosticArray, DIAGNOSTICS),
)
IMAGE_TOPIC = 'camera/image_raw'
RAW_INPUTS = ('odom',)
# Besides a client of the topic itself, who needs it subscribed: the view's own channels drawn
# from it ('markers': an RViz subscribed to view/markers). None: always (the scene's history).
NEEDED_BY = {
    IMAGE_TOPIC: ('camera/annotations',),  # the annotations need the image size
    'distance/estimates': ('camera/annotations', 'view/scene', 'markers'),
    # Controller mode changes, and the room kept current (also while the simulator's is awaited).
    'diagnostics': ('view/events', 'view/scene', 'markers'),
    'ground_truth/range': (),
    'learner/status': (),
    'odom': None,
    'near_collision': None,
}
UPSTREAM_BACKLOG = 64  # messages the SDK queues for the gate (which reads them at once)
SERVICE_REFRESH_S = 2.0  # how often the graph's services are looked for
SIM_GEOMETRY = ('room_width', 'room_depth', 'room_height', 'hfov_deg', 'camera_yaw_offset_deg')


def _loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == 'localhost'


def default_web_root() -> Path | None:
    """The installed page (share/delfly_bringup/web), or None when it was not built."""
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        root = Path(get_package_share_directory('delfly_bringup')) / 'web'
    except PackageNotFoundError:
        return None
    return root if (root / 'index.html').is_file() else None


class _Listener(ServerListener):
    """foxglove-sdk server listener (called on its threads): counts subscribers per channel and
    hands parameters and client publishing to the bridge."""

    def __init__(self, bridge: GraphBridge) -> None:
        self.lock = threading.Lock()
        self.subscribers: dict[str, int] = {}
        self.bridge = bridge

    def _failed(self, what: str, exc: BridgeError) -> list[Any]:
        self.bridge.rejections.reject(what, str(exc))
        if self.bridge.server is not None:
            self.bridge.server.publish_status(f'{what}: {exc}', StatusLevel.Error)
        return []

    def on_get_parameters(
        self, client: Any, param_names: list[str], request_id: str | None = None
    ) -> list[Any]:
        try:
            return self.bridge.get_parameters(param_names)
        except BridgeError as exc:
            return self._failed('get_parameters', exc)

    def on_set_parameters(
        self, client: Any, parameters: list[Any], request_id: str | None = None
    ) -> list[Any]:
        try:
            return self.bridge.set_parameters(parameters)
        except BridgeError as exc:
            return self._failed('set_parameters', exc)

    def on_parameters_subscribe(self, param_names: list[str]) -> None:
        self.bridge.watch_parameters(param_names, True)

    def on_parameters_unsubscribe(self, param_names: list[str]) -> None:
        self.bridge.watch_parameters(param_names, False)

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        self.bridge.client_advertise(client.id, channel)

    def on_client_unadvertise(self, client: Any, client_channel_id: int) -> None:
        self.bridge.client_unadvertise(client.id, client_channel_id)

    def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
        self.bridge.client_message(client.id, client_channel_id, data)

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.subscribers[channel.topic] = self.subscribers.get(channel.topic, 0) + 1

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.subscribers[channel.topic] = max(self.subscribers.get(channel.topic, 0) - 1, 0)

    def wanted(self, *topics: str) -> bool:
        with self.lock:
            return any(self.subscribers.get(topic, 0) > 0 for topic in topics)


class ViewNode(Node):
    """Subscribes the graph's topics, serves them and the view's own over Foxglove WebSocket."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('view', **kwargs)
        self.params = ParameterTable(self, PARAMS)
        p = self.params
        self.rejections = RejectionCounter(self.get_logger())
        self.counts = {'images': 0, 'estimates': 0, 'scene_updates': 0, 'markers': 0}
        self.scene = SceneModel(max_trajectory=p['max_trajectory'])
        self.scene.camera = CameraGeometry(front_split=p['front_split'])
        self.modes = ModeTracker()
        self.image_size: tuple[int, int] | None = None
        self._input_subs: dict[str, Any] = {}
        self.sim_geometry: dict[str, float] | None = None
        # Whose diagnostics give the room (the simulator's status is named after the node).
        self._sim_name = (
            self.resolve_topic_name(p['sim_node']).lstrip('/') if p['sim_node'] else ''
        )
        self.room_source = 'none'  # then 'parameters' or 'diagnostics'
        self._sim_room: tuple[str | None, ...] | None = None  # the values the room was taken from

        self._channels: dict[str, foxglove.Channel] = {}
        for relative, message_class, _ in (*FORWARDED, (IMAGE_TOPIC, Image, None)):
            topic = self.resolve_topic_name(relative)
            name = typename(message_class)
            msgdef = ros2msg_schema(name)
            self._channels[relative] = foxglove.Channel(
                topic,
                message_encoding='cdr',
                schema=foxglove.Schema(name=name, encoding='ros2msg', data=msgdef.encode()),
            )
        self._annotations = ImageAnnotationsChannel(self.resolve_topic_name('camera/annotations'))
        self._scene_channel = SceneUpdateChannel(self.resolve_topic_name('view/scene'))
        self._events = LogChannel(self.resolve_topic_name('view/events'))

        self.bridge = GraphBridge(
            self,
            self.rejections,
            p['call_timeout'],
            p['services'],
            [t for t in p['client_topics'] if t] if p['client_publish'] else None,
        )
        self.listener = _Listener(self.bridge)
        self.server, self.gate, self.page = start_serving(self, self.listener)
        self.bridge.server = self.server

        handlers = {
            'distance/estimates': self._on_estimates,
            'odom': self._on_odom,
            'near_collision': self._on_near_collision,
            'diagnostics': self._on_diagnostics,
        }
        # relative name: (a function making its DDS subscription, the topics that want it)
        self._inputs: dict[str, tuple[Any, tuple[str, ...] | None]] = {}
        for relative, message_class, qos in FORWARDED:
            handler = handlers.get(relative)
            self._inputs[relative] = (
                lambda c=message_class, r=relative, h=handler, q=qos: self.create_subscription(
                    c, r, lambda m: self._on(r, m, h), q, raw=r in RAW_INPUTS
                ),
                self._wanting(relative),
            )
        self._inputs[IMAGE_TOPIC] = (
            lambda: self.create_subscription(
                Image, IMAGE_TOPIC, self._on_image, SENSOR_DATA, raw=True
            ),
            self._wanting(IMAGE_TOPIC),
        )
        self.marker_pub: Publisher | None = None
        if p['markers']:
            from visualization_msgs.msg import MarkerArray

            self.marker_pub = self.create_publisher(MarkerArray, 'view/markers', RELIABLE)
        self._reconcile_subscriptions()
        self.create_timer(0.2, self._reconcile_subscriptions)
        self.create_timer(p['scene_period'], self._publish_scene)
        self._geometry_client = None
        if p['sim_node']:
            self._geometry_client = self.create_client(
                GetParameters, f'{p["sim_node"]}/get_parameters'
            )
            self._geometry_timer = self.create_timer(1.0, self._ask_sim_geometry)
        if self.bridge.service_patterns:
            self.create_timer(SERVICE_REFRESH_S, self.bridge.refresh_services)
        self.diagnostics = DiagnosticsReporter(self, self._diagnostics, p['diagnostics_period'])
        page = f', page http://{p["host"]}:{self.page.port}/' if self.page else ''
        token = '?token=…' if p['token'] else ''
        self.get_logger().info(
            f'live view on ws://{p["host"]}:{self.gate.port}{token}{page} '
            '(Foxglove: open connection)'
        )

    # -- inputs ---------------------------------------------------------------------------------

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on(self, relative: str, msg: Any, handler: Any) -> None:
        channel = self._channels[relative]
        if channel.has_sinks():
            data = bytes(msg) if isinstance(msg, bytes | memoryview) else serialize_message(msg)
            channel.log(data, log_time=self._now_ns())
        if handler is not None:
            try:
                handler(msg)
            except ViewInputError as exc:
                self.rejections.reject(relative, str(exc))

    def _on_image(self, data: bytes) -> None:
        try:
            _, width, height, _ = image_header_from_cdr(data)
        except ViewInputError as exc:
            self.rejections.reject(IMAGE_TOPIC, str(exc))
            return
        self.counts['images'] += 1
        self.image_size = (width, height)
        channel = self._channels[IMAGE_TOPIC]
        if channel.has_sinks():
            channel.log(bytes(data), log_time=self._now_ns())

    def _on_estimates(self, msg: DistanceEstimateArray) -> None:
        self.counts['estimates'] += 1
        estimates = {e.region: float(e.distance_filtered) for e in msg.estimates}
        self.scene.set_estimates(estimates)
        if self.image_size is not None and self._annotations.has_sinks():
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            plan = image_plan(
                *self.image_size,
                estimates,
                front_split=self.params['front_split'],
                full_scale=self.params['full_scale'],
            )
            self._annotations.log(image_annotations(plan, stamp), log_time=self._now_ns())

    def _on_odom(self, data: bytes) -> None:
        self.scene.add_pose(odom_pose_from_cdr(data))

    def _on_near_collision(self, msg: NearCollision) -> None:
        self.scene.add_near_collision()
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        text = near_collision_text(stamp * 1e-9, msg.trigger_distance, msg.speed)
        self._log_event(text, stamp, 'near_collision', warning=True)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        statuses = [(s.name, {kv.key: kv.value for kv in s.values}) for s in msg.status]
        change = self.modes.update(controller_mode(statuses))
        if change is not None:
            self._log_event(change, self._now_ns(), 'avoidance')
        for name, values in statuses:
            if self._sim_name and (
                name == self._sim_name or name.startswith(self._sim_name + ':')
            ):
                self._take_sim_room(values)

    def _take_sim_room(self, values: dict[str, str]) -> None:
        """The room the simulator's diagnostics give; bad values are counted, the room drawn
        before is kept. The same values again are not read again."""
        key = tuple(values.get(k) for k in (*ROOM_KEYS, 'obstacles'))
        if key == self._sim_room:
            return
        try:
            room = room_from_diagnostics(values)
            if room is None:  # a simulator that does not say: its parameters draw the room
                return
            self.scene.set_room(*room)
        except ViewInputError as exc:
            self.rejections.reject('sim_room', str(exc))
            return
        self._sim_room = key
        self.room_source = 'diagnostics'
        self.get_logger().info(
            f'room from the simulator: {self.scene.room}, {len(self.scene.obstacles)} obstacles'
        )

    def _log_event(self, text: str, stamp_ns: int, name: str, warning: bool = False) -> None:
        if self._events.has_sinks():
            self._events.log(event_log(text, stamp_ns, name, warning), log_time=self._now_ns())

    # -- timers ---------------------------------------------------------------------------------

    def _wanting(self, relative: str) -> tuple[str, ...] | None:
        """The resolved topics whose clients want this input (None: always subscribed)."""
        needers = NEEDED_BY[relative]
        if needers is None:
            return None
        return tuple(
            n if n == 'markers' else self.resolve_topic_name(n) for n in (relative, *needers)
        )

    def _wanted_marker_pub(self) -> Publisher | None:
        """The marker publisher while something (an RViz) subscribes to it, else None."""
        publisher = self.marker_pub
        return publisher if publisher is not None and publisher.get_subscription_count() else None

    def _reconcile_subscriptions(self) -> None:
        """Subscribe each input while someone wants it, unsubscribe when nobody does."""
        for relative, (subscribe, wanting) in self._inputs.items():
            wanted = wanting is None or self.listener.wanted(*wanting)
            if relative == 'diagnostics' and self._sim_name and self._sim_room is None:
                wanted = True  # the simulator's room, awaited
            if not wanted and wanting is not None and 'markers' in wanting:
                wanted = self._wanted_marker_pub() is not None
            subscription = self._input_subs.get(relative)
            if wanted and subscription is None:
                self._input_subs[relative] = subscribe()
            elif not wanted and subscription is not None:
                self.destroy_subscription(self._input_subs.pop(relative))

    def _publish_scene(self) -> None:
        stamp = self._now_ns()
        frame = self.params['scene_frame']
        if self._scene_channel.has_sinks():
            self._scene_channel.log(scene_update(self.scene, stamp, frame), log_time=stamp)
            self.counts['scene_updates'] += 1
        if (publisher := self._wanted_marker_pub()) is not None:
            from delfly_bringup.view.markers import scene_markers

            publisher.publish(scene_markers(self.scene, stamp, frame))
            self.counts['markers'] += 1

    def _ask_sim_geometry(self) -> None:
        """The room and camera from the simulator's parameters, once it answers (never blocks)."""
        client = self._geometry_client
        if self.sim_geometry is not None or client is None or not client.service_is_ready():
            return
        self._geometry_timer.cancel()
        future = client.call_async(GetParameters.Request(names=list(SIM_GEOMETRY)))
        future.add_done_callback(self._on_sim_geometry)

    def _on_sim_geometry(self, future: Any) -> None:
        response = future.result()
        values = {}
        for name, value in zip(SIM_GEOMETRY, response.values if response else [], strict=False):
            if value.type == ParameterType.PARAMETER_DOUBLE and math.isfinite(value.double_value):
                values[name] = value.double_value
        if len(values) != len(SIM_GEOMETRY):
            self.get_logger().warning(f'the simulator did not give its room size: {values}')
            return
        self.sim_geometry = values
        self.scene.camera = CameraGeometry(
            values['hfov_deg'], values['camera_yaw_offset_deg'], self.params['front_split']
        )
        if self.room_source == 'diagnostics':  # they say which room it really flies
            return
        try:
            self.scene.set_room(
                (values['room_width'], values['room_depth'], values['room_height'])
            )
        except ViewInputError as exc:
            self.rejections.reject('sim_geometry', str(exc))
            return
        self.room_source = 'parameters'
        self.get_logger().info(f"room from the simulator's parameters: {self.scene.room}")

    def _diagnostics(self) -> tuple[int, str, dict[str, Any]]:
        with self.listener.lock:
            subscribed = sum(1 for n in self.listener.subscribers.values() if n)
        values: dict[str, Any] = {
            'port': self.gate.port,
            'http_port': self.page.port if self.page else -1,
            'channels_subscribed': subscribed,
            'inputs_subscribed': ' '.join(sorted(self._input_subs)),
            'room_known': self.scene.room is not None,
            'room_source': self.room_source,
            'obstacles_drawn': len(self.scene.obstacles),
            **self.counts,
            **self.bridge.counts,
            **{f'ws_{k}': v for k, v in self.gate.counters.snapshot().items()},
        }
        values.update({f'rejected_{k}': v for k, v in self.rejections.counts.items()})
        if self.rejections.total:
            return WARN, f'{self.rejections.total} inputs rejected', values
        return OK, f'serving ws://{self.params["host"]}:{self.gate.port}', values

    def close(self) -> None:
        """Stop the servers (before the node is destroyed)."""
        if self.page is not None:
            self.page.close()
        self.gate.close()  # first: its clients get a close, the server behind it sees them go
        self.server.stop()
        self.close_channels()

    def close_channels(self) -> None:
        """Unadvertise: the channels live in foxglove-sdk's process-wide context."""
        for channel in self._channels.values():
            channel.close()
        self._annotations.close()
        self._scene_channel.close()
        self._events.close()


def start_serving(node: ViewNode, listener: ServerListener) -> tuple[Any, Gate, PageServer | None]:
    """The Foxglove server on loopback, the gate in front of it (the address users reach) and
    the ground-station page; a ViewStartError, with what was started stopped again, when one
    cannot start."""
    p = node.params
    capabilities = [Capability.Services]
    if p['parameters']:
        capabilities.append(Capability.Parameters)
    if p['client_publish']:
        capabilities.append(Capability.ClientPublish)
    try:  # behind the gate, on loopback: only the gate reaches it
        server = foxglove.start_server(
            name=f'delfly view {node.get_namespace()}',
            host='127.0.0.1',
            port=0,
            capabilities=capabilities,
            server_listener=listener,
            supported_encodings=['cdr', 'protobuf', 'json'],
            message_backlog_size=UPSTREAM_BACKLOG,
        )
    except RuntimeError as exc:
        node.close_channels()
        raise ViewStartError(f'cannot start the Foxglove server: {exc}') from exc
    rules = AccessRules.build(p['host'], p['allowed_hosts'], p['allowed_origins'], p['token'])
    try:
        gate = Gate(
            GateSettings(
                p['host'],
                p['port'],
                server.port,
                rules,
                queue_bytes=p['client_queue_bytes'],
                stall_timeout=p['slow_client_timeout'],
                max_clients=p['max_clients'],
            ),
            log=node.get_logger().info,
            refuse=node.rejections.reject,
        )
    except OSError as exc:  # address in use, bad host
        server.stop()
        node.close_channels()
        raise ViewStartError(f'cannot serve on {p["host"]}:{p["port"]}: {exc}') from exc
    if not p['token'] and not _loopback(p['host']):
        node.get_logger().warning(
            f'the view listens on {p["host"]} with no token: anyone who reaches port '
            f'{gate.port} can watch, set parameters and call services (give the view a '
            'token: docs/trust.md)'
        )
    page: PageServer | None = None
    if p['http_port'] >= 0:
        root = Path(p['web_root']) if p['web_root'] else default_web_root()
        if root is not None and not (root / 'index.html').is_file():
            root = None
        if root is None:
            node.get_logger().warning(
                'the ground-station page is not built (tools/setup builds it with npm)'
            )
        try:
            page = PageServer(
                p['host'],
                p['http_port'],
                root,
                {'host': p['host'], 'port': gate.port},
                rules,
            )
        except OSError as exc:
            gate.close()
            server.stop()
            node.close_channels()
            raise ViewStartError(f'cannot serve the page: {exc}') from exc

    return server, gate, page


def main(args: list[str] | None = None) -> None:
    """Run the view until Ctrl-C or shutdown."""
    sys.exit(run_node(ViewNode, args, before_exit=lambda node: node.close()))


if __name__ == '__main__':
    main()
