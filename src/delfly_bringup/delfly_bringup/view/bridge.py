"""The graph's parameters, services and client publishing for Foxglove panels, as
foxglove_bridge serves them (docs/trust.md says who may use them).

- Parameters are named `<node>.<parameter>` (`/learner.k`). A get or set goes to that node's
  own parameter services, so the node's validation decides and its reason comes back (as a
  status message to the clients, with the value the node kept). Changes reach subscribed
  clients from `/parameter_events`.
- Services of the graph (`/learner/save`, `/learner/load`, `/learner/reset`, ...) are
  advertised with their ros2msg request and response schemas (CDR) and called with the
  request the client sent; the parameter and type-description services are left out (the
  parameters are served as parameters).
- Client publishing, when the view allows it, only on the topics it names (`client_topics`),
  with the topic's ROS type, in CDR or JSON.

The SDK calls the server listener on threads of its own; every rclpy call here runs as a
task on the node's executor, and the SDK thread waits for it at most `timeout` s, so the
executor never waits on a client and a node that does not answer costs a client one error.
"""

from __future__ import annotations

import fnmatch
import json
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

import foxglove
from delfly_runtime.qos import RELIABLE
from delfly_runtime.rejections import RejectionCounter
from foxglove.websocket import ParameterType as FoxgloveType
from foxglove.websocket import (
    Service,
    ServiceRequest,
    ServiceSchema,
    StatusLevel,
    WebSocketServer,
)
from rcl_interfaces.msg import ParameterEvent, ParameterType, ParameterValue
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import qos_profile_parameter_events
from rclpy.serialization import deserialize_message, serialize_message

from delfly_bringup.cli.graph_verbs import TYPE_WORDS
from delfly_bringup.cli.message_fields import MessageFieldError, set_message_fields
from delfly_bringup.cli.ros_tool import RosToolError, interface_class
from delfly_bringup.errors import BringupError
from delfly_bringup.view.schemas import SchemaError, ros2srv_schemas, typename

# Service types not offered as services: the parameters are served as parameters.
HIDDEN_SERVICE_PACKAGES = ('rcl_interfaces/', 'type_description_interfaces/')
READY_POLL_S = 0.02


class BridgeError(BringupError):
    """A parameter, service or publish request through the view cannot be served (the reason
    goes back to the client)."""


def foxglove_parameter(name: str, value: ParameterValue) -> foxglove.Parameter | None:
    """A ROS parameter value as Foxglove's (None for an unset one)."""
    if value.type == ParameterType.PARAMETER_NOT_SET:
        return None
    native = parameter_value_to_python(value)
    if value.type == ParameterType.PARAMETER_DOUBLE:
        return foxglove.Parameter(name, value=float(native), type=FoxgloveType.Float64)
    if value.type == ParameterType.PARAMETER_DOUBLE_ARRAY:
        return foxglove.Parameter(
            name, value=[float(v) for v in native], type=FoxgloveType.Float64Array
        )
    if value.type == ParameterType.PARAMETER_BYTE_ARRAY:
        return foxglove.Parameter(name, value=bytes(native), type=FoxgloveType.ByteArray)
    if isinstance(native, (list, tuple)) or hasattr(native, 'tolist'):
        native = list(native)
    return foxglove.Parameter(name, value=native)


def _number(value: Any, integer: bool, where: str) -> int | float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BridgeError(f'{where}: expected a number, got {value!r}')
    if integer:
        if isinstance(value, float) and not value.is_integer():
            raise BridgeError(f'{where}: expected an integer, got {value!r}')
        return int(value)
    return float(value)


def ros_parameter(name: str, value: Any, kind: int) -> Parameter:
    """A value a client sent, as a ROS parameter of the type the node declared (JSON has one
    kind of number: 3 for a double is 3.0, 3.0 for an integer is 3)."""
    types = Parameter.Type
    if kind == ParameterType.PARAMETER_BOOL and isinstance(value, bool):
        return Parameter(name, types.BOOL, value)
    if kind in (ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_DOUBLE):
        integer = kind == ParameterType.PARAMETER_INTEGER
        return Parameter(
            name, types.INTEGER if integer else types.DOUBLE, _number(value, integer, 'value')
        )
    if kind == ParameterType.PARAMETER_STRING and isinstance(value, str):
        return Parameter(name, types.STRING, value)
    if kind == ParameterType.PARAMETER_BYTE_ARRAY and isinstance(value, bytes):
        return Parameter(name, types.BYTE_ARRAY, [bytes([b]) for b in value])
    if isinstance(value, list):
        if kind == ParameterType.PARAMETER_BOOL_ARRAY and all(isinstance(v, bool) for v in value):
            return Parameter(name, types.BOOL_ARRAY, value)
        if kind in (ParameterType.PARAMETER_INTEGER_ARRAY, ParameterType.PARAMETER_DOUBLE_ARRAY):
            integer = kind == ParameterType.PARAMETER_INTEGER_ARRAY
            numbers = [_number(v, integer, f'item {i}') for i, v in enumerate(value)]
            return Parameter(name, types.INTEGER_ARRAY if integer else types.DOUBLE_ARRAY, numbers)
        if kind == ParameterType.PARAMETER_STRING_ARRAY and all(isinstance(v, str) for v in value):
            return Parameter(name, types.STRING_ARRAY, value)
    wanted = TYPE_WORDS.get(kind, ('', f'type {kind}'))[1]
    raise BridgeError(f'the node declares a {wanted}, got {value!r}')


def split_parameter_name(full: str) -> tuple[str, str]:
    """'/learner.k' -> ('/learner', 'k'); node names hold no '.', parameter names may."""
    node, dot, name = full.partition('.')
    if not dot or not node.startswith('/') or not name:
        raise BridgeError(f'{full!r}: parameters are named /node.parameter')
    return node, name


class GraphBridge:
    """What the SDK server's listener forwards: parameters, services, client publishing."""

    def __init__(
        self,
        node: Node,
        rejections: RejectionCounter,
        timeout: float,
        service_patterns: Iterable[str],
        publish_topics: Iterable[str] | None,
    ) -> None:
        self.node = node
        self.rejections = rejections
        self.timeout = timeout
        self.service_patterns = [p for p in service_patterns if p]
        # resolved names clients may publish on; None: client publishing off
        self.publish_topics = (
            None
            if publish_topics is None
            else {node.resolve_topic_name(t) for t in publish_topics}
        )
        self.server: WebSocketServer | None = None
        self.counts = {
            'parameter_gets': 0,
            'parameter_sets': 0,
            'parameter_sets_refused': 0,
            'service_calls': 0,
            'service_failures': 0,
            'client_messages': 0,
        }
        self._lock = threading.Lock()
        self._param_clients: dict[str, AsyncParameterClient] = {}
        self._service_types: dict[str, type] = {}
        self._service_clients: dict[str, Any] = {}
        self._watched: set[str] = set()  # parameter names clients subscribed to
        self._events_sub: Any = None
        # (client id, client channel id) -> (topic, message class, encoding)
        self._client_channels: dict[tuple[int, int], tuple[str, type, str]] = {}
        self._publishers: dict[str, tuple[Any, int]] = {}

    # -- running rclpy work on the executor ------------------------------------------------------

    def _on_executor(self, work: Callable[..., Any], *args: Any) -> Any:
        """Run `work(*args)` (a function or a coroutine function) as an executor task and wait
        for its result here, on an SDK thread; BridgeError after `timeout` s."""
        executor = self.node.executor
        if executor is None:
            raise BridgeError('the view is not running (no executor)')
        finished = threading.Event()
        task = executor.create_task(work, *args)
        task.add_done_callback(lambda _: finished.set())
        if not finished.wait(self.timeout):
            task.cancel()
            raise BridgeError(f'no answer within {self.timeout:g} s')
        if task.exception() is not None:
            error = task.exception()
            if isinstance(error, BridgeError):
                raise error
            raise BridgeError(f'{type(error).__name__}: {error}') from error
        return task.result()

    def _ready(self, is_ready: Callable[[], bool], what: str) -> None:
        """Wait (on the SDK thread) until a client's services are matched."""
        deadline = time.monotonic() + self.timeout
        while not is_ready():
            if time.monotonic() > deadline:
                raise BridgeError(f'{what} does not answer (within {self.timeout:g} s)')
            time.sleep(READY_POLL_S)

    def _graph_nodes(self) -> list[str]:
        """Full names of the nodes below the view's namespace, the view and hidden ones left
        out."""
        own = self.node.get_fully_qualified_name()
        prefix = self.node.get_namespace().rstrip('/') + '/'
        names = []
        for name, namespace in self.node.get_node_names_and_namespaces():
            full = f'{namespace.rstrip("/")}/{name}'
            if full == own or name.startswith('_') or not full.startswith(prefix):
                continue
            names.append(full)
        return sorted(set(names))

    def _param_client(self, node_name: str) -> AsyncParameterClient:
        """The parameter client of a node (made once, on the executor)."""
        with self._lock:
            client = self._param_clients.get(node_name)
        if client is None:
            client = self._on_executor(AsyncParameterClient, self.node, node_name)
            with self._lock:
                client = self._param_clients.setdefault(node_name, client)
        self._ready(client.services_are_ready, f'node {node_name}')
        return client

    # -- parameters (SDK threads) ----------------------------------------------------------------

    def get_parameters(self, names: list[str]) -> list[foxglove.Parameter]:
        """Values of `names` (empty: every parameter of every node of the graph)."""
        self.counts['parameter_gets'] += 1
        wanted: dict[str, list[str] | None] = {}
        if not names:
            wanted = dict.fromkeys(self._graph_nodes())
        for full in names:
            node_name, name = split_parameter_name(full)
            listed = wanted.setdefault(node_name, [])
            if listed is not None:
                listed.append(name)
        found: list[foxglove.Parameter] = []
        for node_name, node_params in wanted.items():
            try:
                client = self._param_client(node_name)
                found += self._on_executor(self._get_async, client, node_name, node_params)
            except BridgeError as exc:
                if names:  # asked by name: say why; listing all: skip a silent node
                    raise BridgeError(f'{node_name}: {exc}') from exc
        return found

    async def _get_async(
        self, client: AsyncParameterClient, node_name: str, names: list[str] | None
    ) -> list[foxglove.Parameter]:
        if names is None:
            listed = await client.list_parameters()
            names = sorted(listed.result.names)
        if not names:
            return []
        reply = await client.get_parameters(names)
        out = []
        for name, value in zip(names, reply.values, strict=False):
            parameter = foxglove_parameter(f'{node_name}.{name}', value)
            if parameter is not None:
                out.append(parameter)
        return out

    def set_parameters(self, parameters: list[foxglove.Parameter]) -> list[foxglove.Parameter]:
        """Set through each node's set_parameters service (its own validation decides); the
        values the nodes hold afterwards. A refusal is told to the clients as a status."""
        by_node: dict[str, list[tuple[str, Any]]] = {}
        for parameter in parameters:
            node_name, name = split_parameter_name(parameter.name)
            by_node.setdefault(node_name, []).append((name, parameter.get_value()))
        result: list[foxglove.Parameter] = []
        for node_name, items in by_node.items():
            client = self._param_client(node_name)
            refusals = self._on_executor(self._set_async, client, items)
            self.counts['parameter_sets'] += len(items)
            for name, reason in refusals:
                self.counts['parameter_sets_refused'] += 1
                text = f'{node_name}.{name}: {reason}'
                self.node.get_logger().warning(f'parameter set through the view {text}')
                if self.server is not None:
                    self.server.publish_status(text, StatusLevel.Warning)
            result += self._on_executor(
                self._get_async, client, node_name, [name for name, _ in items]
            )
        return result

    async def _set_async(
        self, client: AsyncParameterClient, items: list[tuple[str, Any]]
    ) -> list[tuple[str, str]]:
        """Set each parameter with the node's declared type; (name, reason) of refusals."""
        types = await client.get_parameter_types([name for name, _ in items])
        refusals: list[tuple[str, str]] = []
        chosen: list[Parameter] = []
        for (name, value), kind in zip(items, types.types, strict=False):
            if kind == ParameterType.PARAMETER_NOT_SET:
                refusals.append((name, 'the node has no such parameter'))
                continue
            try:
                chosen.append(ros_parameter(name, value, kind))
            except BridgeError as exc:
                refusals.append((name, str(exc)))
        if chosen:
            reply = await client.set_parameters(chosen)
            for parameter, outcome in zip(chosen, reply.results, strict=False):
                if not outcome.successful:
                    reason = outcome.reason or 'no reason given'
                    refusals.append((parameter.name, f'refused by the node: {reason}'))
        return refusals

    def watch_parameters(self, names: list[str], watched: bool) -> None:
        """Clients (un)subscribed to these parameters: follow /parameter_events while any is."""
        with self._lock:
            if watched:
                self._watched.update(names)
            else:
                self._watched.difference_update(names)
            wanted = bool(self._watched)
        if wanted != (self._events_sub is not None):
            executor = self.node.executor
            if executor is not None:
                executor.create_task(self._follow_events, wanted)

    def _follow_events(self, wanted: bool) -> None:
        if wanted and self._events_sub is None:
            self._events_sub = self.node.create_subscription(
                ParameterEvent, '/parameter_events', self._on_event, qos_profile_parameter_events
            )
        elif not wanted and self._events_sub is not None:
            self.node.destroy_subscription(self._events_sub)
            self._events_sub = None

    def _on_event(self, event: ParameterEvent) -> None:
        with self._lock:
            watched = set(self._watched)
        changed = []
        for item in (*event.new_parameters, *event.changed_parameters):
            full = f'{event.node}.{item.name}'
            if full in watched:
                parameter = foxglove_parameter(full, item.value)
                if parameter is not None:
                    changed.append(parameter)
        if changed and self.server is not None:
            self.server.publish_parameter_values(changed)

    # -- services --------------------------------------------------------------------------------

    def refresh_services(self) -> None:
        """Advertise the graph's services that appeared, withdraw those that went (timer)."""
        if self.server is None or not self.service_patterns:
            return
        prefix = self.node.get_namespace().rstrip('/') + '/'
        own = self.node.get_fully_qualified_name() + '/'
        present: dict[str, str] = {}
        for name, types in self.node.get_service_names_and_types():
            if len(types) != 1 or types[0].startswith(HIDDEN_SERVICE_PACKAGES):
                continue
            if not name.startswith(prefix) or name.startswith(own) or '/_' in name:
                continue
            if any(fnmatch.fnmatchcase(name, p) for p in self.service_patterns):
                present[name] = types[0]
        gone = [name for name in self._service_types if name not in present]
        if gone:
            self.server.remove_services(gone)
            for name in gone:
                self._service_types.pop(name)
                client = self._service_clients.pop(name, None)
                if client is not None:
                    self.node.destroy_client(client)
        added = []
        for name, type_name in sorted(present.items()):
            if name in self._service_types:
                continue
            try:
                service_class = interface_class(type_name, 'srv')
                request, response = ros2srv_schemas(type_name)
            except (RosToolError, SchemaError) as exc:
                self.rejections.reject('service_type', f'{name} [{type_name}]: {exc}')
                continue
            self._service_types[name] = service_class
            added.append(
                Service(
                    name,
                    schema=ServiceSchema(
                        type_name,
                        request=_message_schema(f'{type_name}_Request', request),
                        response=_message_schema(f'{type_name}_Response', response),
                    ),
                    handler=self.call_service,
                )
            )
        if added:
            self.server.add_services(added)

    def call_service(self, request: ServiceRequest) -> bytes:
        """A client's call (SDK thread): the CDR request to the ROS service, its response
        back; any failure becomes the client's serviceCallFailure with the reason."""
        self.counts['service_calls'] += 1
        try:
            return self._call(request)
        except BridgeError as exc:
            self.counts['service_failures'] += 1
            self.rejections.reject('service_call', f'{request.service_name}: {exc}')
            raise

    def _call(self, request: ServiceRequest) -> bytes:
        name = request.service_name
        service_class = self._service_types.get(name)
        if service_class is None:
            raise BridgeError(f'{name}: no such service (any more)')
        if request.encoding != 'cdr':
            raise BridgeError(f'{name}: requests are CDR, got {request.encoding!r}')
        try:
            message = deserialize_message(request.payload, service_class.Request)  # type: ignore[attr-defined]
        except RuntimeError as exc:  # rclpy's RMWError: the bytes are no such request
            raise BridgeError(f'{name}: the request does not decode ({exc})') from exc
        with self._lock:
            client = self._service_clients.get(name)
        if client is None:
            client = self._on_executor(self.node.create_client, service_class, name)
            with self._lock:
                client = self._service_clients.setdefault(name, client)
        self._ready(client.service_is_ready, f'service {name}')

        async def call() -> Any:
            return await client.call_async(message)

        response = self._on_executor(call)
        if response is None:
            raise BridgeError(f'{name}: no response')
        data: bytes = serialize_message(response)
        return data

    # -- client publishing -----------------------------------------------------------------------

    def client_advertise(self, client_id: int, channel: Any) -> None:
        """A client wants to publish on `channel.topic`: allowed topics only, with the type the
        graph uses there, in CDR or JSON."""
        topic = channel.topic
        try:
            if self.publish_topics is None:
                raise BridgeError('client publishing is off (client_publish)')
            if topic not in self.publish_topics:
                allowed = ', '.join(sorted(self.publish_topics)) or 'none'
                raise BridgeError(f'{topic} is not one of client_topics ({allowed})')
            if channel.encoding not in ('cdr', 'json'):
                raise BridgeError(f'{topic}: encoding {channel.encoding!r} (cdr or json only)')
            message_class = interface_class(channel.schema_name.replace('/msg/', '/'), 'msg')
            self._on_executor(self._add_publisher, topic, message_class)
        except (BridgeError, RosToolError) as exc:
            self.rejections.reject('client_publish', f'client {client_id}: {exc}')
            if self.server is not None:
                self.server.publish_status(f'cannot publish: {exc}', StatusLevel.Warning)
            return
        self._client_channels[(client_id, channel.id)] = (topic, message_class, channel.encoding)

    def _add_publisher(self, topic: str, message_class: type) -> None:
        publisher, users = self._publishers.get(topic, (None, 0))
        if publisher is not None and publisher.msg_type is not message_class:
            raise BridgeError(f'{topic}: another client publishes {publisher.msg_type.__name__}')
        graph_types = dict(self.node.get_topic_names_and_types()).get(topic, [])
        own = typename(message_class)
        if graph_types and own not in graph_types:
            raise BridgeError(f'{topic} carries {", ".join(graph_types)} here, not {own}')
        if publisher is None:
            publisher = self.node.create_publisher(message_class, topic, RELIABLE)
        self._publishers[topic] = (publisher, users + 1)

    def client_unadvertise(self, client_id: int, channel_id: int) -> None:
        entry = self._client_channels.pop((client_id, channel_id), None)
        executor = self.node.executor
        if entry is not None and executor is not None:
            executor.create_task(self._drop_publisher, entry[0])

    def _drop_publisher(self, topic: str) -> None:
        publisher, users = self._publishers.get(topic, (None, 0))
        if publisher is None:
            return
        if users <= 1:
            self.node.destroy_publisher(publisher)
            del self._publishers[topic]
        else:
            self._publishers[topic] = (publisher, users - 1)

    def client_message(self, client_id: int, channel_id: int, data: bytes) -> None:
        """One message from a client (SDK thread): decoded with the topic's type, published;
        what does not decode is counted, never published."""
        entry = self._client_channels.get((client_id, channel_id))
        if entry is None:
            self.rejections.reject('client_message', f'client {client_id}: channel not allowed')
            return
        topic, message_class, encoding = entry
        try:
            if encoding == 'cdr':
                message = deserialize_message(data, message_class)
            else:
                values = json.loads(data)
                if not isinstance(values, dict):
                    raise BridgeError('a JSON message is an object')
                message = set_message_fields(message_class(), values)
        except (RuntimeError, ValueError, BridgeError, MessageFieldError) as exc:
            self.rejections.reject('client_message', f'{topic}: {exc}')
            return
        publisher = self._publishers.get(topic, (None, 0))[0]
        if publisher is not None:
            publisher.publish(message)
            self.counts['client_messages'] += 1


def _message_schema(name: str, text: str) -> foxglove.websocket.MessageSchema:
    return foxglove.websocket.MessageSchema(
        encoding='cdr', schema=foxglove.Schema(name=name, encoding='ros2msg', data=text.encode())
    )
