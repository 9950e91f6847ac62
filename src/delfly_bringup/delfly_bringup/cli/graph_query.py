"""What the graph verbs ask a ROS node, as plain data (JSON-able): the graph snapshot and the
parameter calls. One copy for both ways a verb is answered: the discovery daemon
(cli/daemon.py) runs these on its warm node, `--no-daemon` on the verb's own node
(cli/ros_tool.py), so both print the same.

A snapshot holds the nodes (hidden ones too), topics and services with their types, and on
request one node's endpoints (node info's sections) and one topic's endpoints with their
QoS, GID and type hash (`text`: rclpy's own rendering, which ros2 topic info -v prints).

A parameter call is a small state machine (`ParameterCall.step()`), so the daemon can run
many on its one executor thread without blocking: it waits for the node's parameter
services, sends the request and hands back the answer.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import yaml
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.action.graph import (
    get_action_client_names_and_types_by_node,
    get_action_server_names_and_types_by_node,
)
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.topic_endpoint_info import TopicEndpointInfo

from delfly_bringup.errors import BringupError

Json = dict[str, Any]


def node_fqn(namespace: str, name: str) -> str:
    """'/ns' + 'learner' -> '/ns/learner' (no double slash in the root namespace)."""
    return f'{namespace.rstrip("/")}/{name}'


def _split(fqn: str) -> tuple[str, str]:
    namespace, _, name = fqn.rpartition('/')
    return namespace or '/', name


def endpoint(info: TopicEndpointInfo) -> Json:
    """One publisher or subscription: who, its QoS policies, and rclpy's text of it."""
    qos = info.qos_profile
    return {
        'node_name': info.node_name,
        'node_namespace': info.node_namespace,
        'topic_type': info.topic_type,
        'endpoint_type': info.endpoint_type.name,
        'gid': '.'.join(format(x, '02x') for x in info.endpoint_gid),
        'reliability': qos.reliability.name,
        'durability': qos.durability.name,
        'history': qos.history.name,
        'depth': qos.depth,
        'text': str(info),
    }


def fingerprint(node: Node) -> tuple[object, ...]:
    """What discovery still changes while a graph comes up (visible nodes, topics, services,
    each topic's endpoint counts); the daemon's `stable_for` counts from its last change.
    Hidden nodes (the CLI's own, `_...`) are left out, so verbs do not unsettle each other."""
    nodes = sorted(
        (ns, name) for name, ns in node.get_node_names_and_namespaces() if not name.startswith('_')
    )
    topics = tuple(
        (name, tuple(types), node.count_publishers(name), node.count_subscribers(name))
        for name, types in sorted(node.get_topic_names_and_types())
    )
    services = tuple(sorted((n, tuple(t)) for n, t in node.get_service_names_and_types()))
    return tuple(nodes), topics, services


def snapshot(node: Node, node_name: str | None = None, topic: str | None = None) -> Json:
    """The graph as `node` sees it now; `node_name` (a full name) adds its endpoints,
    `topic` (an absolute name) the endpoints of that topic."""
    found = sorted({(ns, name) for name, ns in node.get_node_names_and_namespaces()})
    result: Json = {
        'nodes': [list(item) for item in found],
        'topics': {name: list(types) for name, types in node.get_topic_names_and_types()},
        'services': {name: list(types) for name, types in node.get_service_names_and_types()},
    }
    if node_name is not None and any(node_fqn(*item) == node_name for item in found):
        namespace, name = _split(node_name)

        def pairs(items: list[tuple[str, list[str]]]) -> list[list[Any]]:
            return [[n, list(t)] for n, t in sorted(items)]

        result['node_info'] = {
            'Subscribers': pairs(node.get_subscriber_names_and_types_by_node(name, namespace)),
            'Publishers': pairs(node.get_publisher_names_and_types_by_node(name, namespace)),
            'Service Servers': pairs(node.get_service_names_and_types_by_node(name, namespace)),
            'Service Clients': pairs(node.get_client_names_and_types_by_node(name, namespace)),
            'Action Servers': pairs(
                get_action_server_names_and_types_by_node(node, name, namespace)
            ),
            'Action Clients': pairs(
                get_action_client_names_and_types_by_node(node, name, namespace)
            ),
        }
    if topic is not None:
        result['topic_info'] = {
            'publishers': [endpoint(i) for i in node.get_publishers_info_by_topic(topic)],
            'subscriptions': [endpoint(i) for i in node.get_subscriptions_info_by_topic(topic)],
        }
    return result


# -- parameters -----------------------------------------------------------------------------------


def _plain(value: Any) -> Any:
    """array('d', [...]) and bytes as plain lists (JSON, YAML, printing like ros2)."""
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        return [_plain(v) for v in value]
    if isinstance(value, bytes):
        return list(value)
    return value


def _descriptor(descriptor: ParameterDescriptor) -> Json:
    return {
        'name': descriptor.name,
        'type': descriptor.type,
        'description': descriptor.description,
        'additional_constraints': descriptor.additional_constraints,
        'read_only': descriptor.read_only,
        'dynamic_typing': descriptor.dynamic_typing,
        'ranges': [
            [r.from_value, r.to_value, r.step]
            for r in (*descriptor.floating_point_range, *descriptor.integer_range)
        ],
    }


class ParameterCallError(BringupError):
    """A parameter request cannot be made (bad value, unreadable file): its reason."""


def _flatten(values: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f'{prefix}{key}.'))
        else:
            flat[f'{prefix}{key}'] = value
    return flat


def file_parameters(path: Path, target: str, use_wildcard: bool) -> list[Parameter]:
    """The parameters a params file gives the node `target`: every node key that matches it
    as rcl matches keys (`/**/learner`, `/delfly1/learner`, `learner`; the `/**` key only
    with `use_wildcard`), later keys winning, as rcl reads the file at start. (rclpy's own
    reader takes exact names and `/**` only, which misses the project's config files.)"""
    from delfly_bringup.graph import node_key_matches  # no rclpy, but only needed here

    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as exc:
        raise ParameterCallError(f'{path}: cannot be read ({exc})') from exc
    if not isinstance(data, dict):
        raise ParameterCallError(f'{path}: not a params file (a mapping of node names)')
    values: dict[str, Any] = {}
    for key, body in data.items():
        if not isinstance(key, str) or not node_key_matches(key, target):
            continue
        if key.strip() == '/**' and not use_wildcard:
            continue
        parameters = body.get('ros__parameters') if isinstance(body, dict) else None
        if isinstance(parameters, dict):
            values.update(_flatten(parameters))
    try:
        return [Parameter(name, value=value) for name, value in values.items()]
    except (TypeError, ValueError) as exc:
        raise ParameterCallError(f'{path}: not a parameter value: {exc}') from exc


class ParameterCall:
    """One parameter request to one node (op: list, get, describe, set, delete, load), run
    by `step()` until it returns the answer (a dict; `error` when it failed)."""

    def __init__(
        self,
        client: AsyncParameterClient,
        target: str,
        op: str,
        request: Json,
        timeout: float,
    ) -> None:
        self.client = client
        self.target = target
        self.op = op
        self.request = request
        self.deadline = time.monotonic() + timeout
        self.timeout = timeout
        self.future: Any = None
        self.sent: list[str] = []  # names of set/load, in the order of the results

    def _send(self) -> Any:
        request, client = self.request, self.client
        if self.op == 'list':
            return client.list_parameters(request.get('prefixes') or None)
        if self.op == 'get':
            return client.get_parameters(list(request['names']))
        if self.op == 'describe':
            return client.describe_parameters(list(request['names']))
        if self.op == 'delete':
            return client.delete_parameters(list(request['names']))
        if self.op == 'set':
            try:
                parameters = [Parameter(p['name'], value=p['value']) for p in request['params']]
            except (TypeError, ValueError) as exc:
                raise ParameterCallError(f'not a parameter value: {exc}') from exc
            self.sent = [p.name for p in parameters]
            return client.set_parameters(parameters)
        if self.op == 'load':
            parameters = file_parameters(
                Path(request['path']), self.target, bool(request.get('use_wildcard', True))
            )
            self.sent = [p.name for p in parameters]
            return client.set_parameters(parameters)
        raise ParameterCallError(f'unknown parameter request {self.op!r}')

    def _answer(self, response: Any) -> Json:
        if self.op == 'list':
            return {'names': sorted(response.result.names)}
        if self.op == 'get':
            return {
                'values': [
                    {
                        'type': value.type,
                        'value': None
                        if value.type == ParameterType.PARAMETER_NOT_SET
                        else _plain(parameter_value_to_python(value)),
                    }
                    for value in response.values
                ]
            }
        if self.op == 'describe':
            return {'descriptors': [_descriptor(d) for d in response.descriptors]}
        results = [{'successful': r.successful, 'reason': r.reason} for r in response.results]
        return {'results': results, 'names': self.sent}

    def step(self) -> Json | None:
        """Advance the call; the answer once there is one (or an error), else None."""
        try:
            if self.future is None:
                if not self.client.services_are_ready():
                    if time.monotonic() >= self.deadline:
                        return {
                            'error': f'{self.target} offers no parameter services '
                            f'(within {self.timeout:g} s)'
                        }
                    return None
                self.future = self._send()
            if not self.future.done():
                if time.monotonic() >= self.deadline:
                    return {
                        'error': f'{self.target} {self.op}: no answer within {self.timeout:g} s'
                    }
                return None
            if self.future.exception() is not None:
                return {'error': f'{self.target} {self.op}: {self.future.exception()}'}
            return self._answer(self.future.result())
        except ParameterCallError as exc:
            return {'error': str(exc)}
