"""`delfly node|param|service ...`: the ros2 node, param and service verbs over rclpy's own
graph queries, AsyncParameterClient and service clients (ros2cli is not installable).

Output follows ros2cli (Jazzy) line for line where it can: `node info` lists endpoints in
the same sections, `param get` says "Double value is: 0.5", `param dump` prints the YAML a
params file takes, `service call` prints the request and the response reprs.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from typing import Any

import yaml
from rcl_interfaces.msg import ParameterType
from rclpy.action.graph import (
    get_action_client_names_and_types_by_node,
    get_action_server_names_and_types_by_node,
)
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from delfly_bringup.cli.message_fields import (
    MessageFieldError,
    parse_values,
    set_message_fields,
)
from delfly_bringup.cli.ros_tool import (
    RosTool,
    RosToolError,
    interface_class,
    node_display_name,
    run_tool,
)

# -- node -----------------------------------------------------------------------------------------


def node_list(tool: RosTool, args: argparse.Namespace) -> int:
    """Every node of the graph, one per line (hidden ones with -a)."""
    tool.settle()
    nodes = [node_display_name(ns, name) for ns, name in tool.nodes(args.all)]
    if args.count_nodes:
        print(len(nodes))
    else:
        for name in nodes:
            print(name)
    return 0


def _section(title: str, items: list[tuple[str, list[str]]]) -> None:
    print(f'  {title}:')
    for name, types in sorted(items):
        print(f'    {name}: {", ".join(types)}')


def node_info(tool: RosTool, args: argparse.Namespace) -> int:
    """The endpoints of one node, in ros2 node info's sections."""
    namespace, name = tool.find_node(args.node_name)
    tool.settle()  # the endpoints of a just-found node
    node = tool.node
    print(node_display_name(namespace, name))
    _section('Subscribers', node.get_subscriber_names_and_types_by_node(name, namespace))
    _section('Publishers', node.get_publisher_names_and_types_by_node(name, namespace))
    _section('Service Servers', node.get_service_names_and_types_by_node(name, namespace))
    _section('Service Clients', node.get_client_names_and_types_by_node(name, namespace))
    _section('Action Servers', get_action_server_names_and_types_by_node(node, name, namespace))
    _section('Action Clients', get_action_client_names_and_types_by_node(node, name, namespace))
    return 0


# -- param ----------------------------------------------------------------------------------------

TYPE_WORDS = {
    ParameterType.PARAMETER_BOOL: ('Boolean', 'bool'),
    ParameterType.PARAMETER_INTEGER: ('Integer', 'integer'),
    ParameterType.PARAMETER_DOUBLE: ('Double', 'double'),
    ParameterType.PARAMETER_STRING: ('String', 'string'),
    ParameterType.PARAMETER_BYTE_ARRAY: ('Byte', 'byte array'),
    ParameterType.PARAMETER_BOOL_ARRAY: ('Boolean', 'boolean array'),
    ParameterType.PARAMETER_INTEGER_ARRAY: ('Integer', 'integer array'),
    ParameterType.PARAMETER_DOUBLE_ARRAY: ('Double', 'double array'),
    ParameterType.PARAMETER_STRING_ARRAY: ('String', 'string array'),
}
ARRAY_TYPES = {
    ParameterType.PARAMETER_BYTE_ARRAY,
    ParameterType.PARAMETER_BOOL_ARRAY,
    ParameterType.PARAMETER_INTEGER_ARRAY,
    ParameterType.PARAMETER_DOUBLE_ARRAY,
    ParameterType.PARAMETER_STRING_ARRAY,
}


def _client(tool: RosTool, node_name: str, timeout: float) -> tuple[str, AsyncParameterClient]:
    namespace, name = tool.find_node(node_name)
    full = node_display_name(namespace, name)
    client = AsyncParameterClient(tool.node, full)
    if not tool.spin_until(lambda: client.services_are_ready(), timeout):
        raise RosToolError(f'{full} offers no parameter services (within {timeout:g} s)')
    return full, client


def _result(tool: RosTool, future: Any, what: str, timeout: float) -> Any:
    if not tool.spin_until(future.done, timeout):
        raise RosToolError(f'{what}: no answer within {timeout:g} s')
    if future.exception() is not None:
        raise RosToolError(f'{what}: {future.exception()}')
    return future.result()


def _names(tool: RosTool, client: AsyncParameterClient, full: str, timeout: float) -> list[str]:
    listed = _result(tool, client.list_parameters(), f'{full} list_parameters', timeout)
    return sorted(listed.result.names)


def _plain(value: Any) -> Any:
    """array('d', [...]) and bytes as plain lists, for YAML and printing like ros2 dump."""
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        return [_plain(v) for v in value]
    if isinstance(value, bytes):
        return list(value)
    return value


def param_list(tool: RosTool, args: argparse.Namespace) -> int:
    """Parameter names of one node, or of every node under its name."""
    if args.node_name:
        targets = [args.node_name]
    else:
        tool.settle()
        targets = [node_display_name(ns, name) for ns, name in tool.nodes()]
    pattern = re.compile(args.filter) if args.filter else None
    for target in targets:
        try:
            full, client = _client(tool, target, args.timeout)
            names = _names(tool, client, full, args.timeout)
        except RosToolError as exc:
            if args.node_name:
                raise
            print(f'  {exc}', file=sys.stderr)  # a node without parameter services
            continue
        if pattern is not None:
            names = [n for n in names if pattern.search(n)]
        if not args.node_name:
            print(f'{full}:')
        types = {}
        if args.param_type and names:
            described = _result(
                tool, client.describe_parameters(names), f'{full} describe', args.timeout
            )
            types = {
                d.name: TYPE_WORDS.get(d.type, ('', 'not set'))[1] for d in described.descriptors
            }
        for name in names:
            suffix = f' (type: {types.get(name, "?")})' if args.param_type else ''
            print(f'  {name}{suffix}')
    return 0


def param_get(tool: RosTool, args: argparse.Namespace) -> int:
    """One parameter's value, as 'Double value is: 0.5' (just the value with --hide-type)."""
    full, client = _client(tool, args.node_name, args.timeout)
    answer = _result(tool, client.get_parameters([args.parameter_name]), full, args.timeout)
    if not answer.values or answer.values[0].type == ParameterType.PARAMETER_NOT_SET:
        print('Parameter not set.')
        return 1
    value = answer.values[0]
    python = parameter_value_to_python(value)
    if args.hide_type:
        print(_plain(python) if value.type in ARRAY_TYPES else python)
        return 0
    word = TYPE_WORDS[value.type][0]
    if value.type in ARRAY_TYPES:
        print(f'{word} values are: {_plain(python)}')
    else:
        print(f'{word} value is: {python}')
    return 0


def parameter_from_text(name: str, text: str) -> Parameter:
    """The value as ros2 param set reads it: YAML (2.5 a double, [1, 2] an integer array,
    anything that does not parse or is a mapping: the string itself)."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        value = text
    if value is None or isinstance(value, dict):
        value = text
    if isinstance(value, list) and not value:
        raise RosToolError('an empty list has no parameter type')
    try:
        return Parameter(name, value=value)
    except TypeError as exc:
        raise RosToolError(f'{text!r} is not a parameter value: {exc}') from exc


def param_set(tool: RosTool, args: argparse.Namespace) -> int:
    """Set one parameter; the node's validation decides (its reason is printed)."""
    parameter = parameter_from_text(args.parameter_name, args.value)
    full, client = _client(tool, args.node_name, args.timeout)
    answer = _result(tool, client.set_parameters([parameter]), full, args.timeout)
    result = answer.results[0]
    if result.successful:
        print('Set parameter successful')
        return 0
    reason = f': {result.reason}' if result.reason else ''
    print(f'Set parameter failed{reason}', file=sys.stderr)
    return 1


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    """'qos_overrides./x.publisher.depth' -> nested mappings, as ros2 param dump writes."""
    nested: dict[str, Any] = {}
    for name, value in flat.items():
        parts = name.split('.')
        level = nested
        for part in parts[:-1]:
            level = level.setdefault(part, {})
        level[parts[-1]] = value
    return nested


def param_dump(tool: RosTool, args: argparse.Namespace) -> int:
    """Every parameter of one node as a params file (`/node: ros__parameters: ...`)."""
    full, client = _client(tool, args.node_name, args.timeout)
    names = _names(tool, client, full, args.timeout)
    answer = _result(tool, client.get_parameters(names), full, args.timeout)
    values = {
        name: _plain(parameter_value_to_python(value))
        for name, value in zip(names, answer.values, strict=True)
        if value.type != ParameterType.PARAMETER_NOT_SET
    }
    text = yaml.dump({full: {'ros__parameters': _nest(values)}}, default_flow_style=False)
    print(text, end='')
    return 0


# -- service --------------------------------------------------------------------------------------


def _hidden(name: str) -> bool:
    return any(part.startswith('_') for part in name.split('/'))


def service_list(tool: RosTool, args: argparse.Namespace) -> int:
    """Every service of the graph (with -t its type), sorted."""
    tool.settle()
    services = sorted(tool.services().items())
    if not args.include_hidden_services:
        services = [(n, t) for n, t in services if not _hidden(n)]
    if args.count_services:
        print(len(services))
        return 0
    for name, types in services:
        print(f'{name} [{", ".join(types)}]' if args.show_types else name)
    return 0


def service_type(tool: RosTool, args: argparse.Namespace) -> int:
    """The type of one service."""
    name = tool.node.resolve_service_name(args.service_name)
    tool.settle(lambda: name in tool.services())
    types = tool.services().get(name)
    if not types:
        raise RosToolError(f'unknown service {name} (after {tool.spin_time:g} s of discovery)')
    print('\n'.join(types))
    return 0


def service_call(tool: RosTool, args: argparse.Namespace) -> int:
    """Call a service with a request made from YAML and print the response (ros2's layout);
    -r RATE repeats the call until Ctrl-C."""
    cls = interface_class(args.service_type, 'srv')
    if not hasattr(cls, 'Request'):
        raise RosToolError(f'{args.service_type} is not a service type')
    try:
        request = set_message_fields(cls.Request(), parse_values(args.values))
    except MessageFieldError as exc:
        raise RosToolError(f'{args.service_type}: {exc}') from exc
    name = tool.node.resolve_service_name(args.service_name)
    client = tool.node.create_client(cls, name)
    if not tool.spin_until(client.service_is_ready, min(tool.spin_time, 1.0)):
        print('waiting for service to become available...', flush=True)
        if not tool.spin_until(client.service_is_ready, args.timeout):
            raise RosToolError(f'service {name} not available within {args.timeout:g} s')
    period = None if args.rate is None else 1.0 / args.rate
    while True:
        started = time.monotonic()
        print(f'requester: making request: {request!r}\n', flush=True)
        future = client.call_async(request)
        response = _result(tool, future, f'{name}', args.timeout)
        print(f'response:\n{response!r}\n', flush=True)
        if period is None:
            return 0
        tool.spin_for(max(0.0, period - (time.monotonic() - started)))


COMMANDS = {
    ('node', 'list'): node_list,
    ('node', 'info'): node_info,
    ('param', 'list'): param_list,
    ('param', 'get'): param_get,
    ('param', 'set'): param_set,
    ('param', 'dump'): param_dump,
    ('service', 'list'): service_list,
    ('service', 'type'): service_type,
    ('service', 'call'): service_call,
}


def run_graph_command(args: argparse.Namespace) -> int:
    """Run one node/param/service verb (errors: one line on stderr, status 1)."""
    action = COMMANDS[(args.command, args.verb)]
    return run_tool(
        f'{args.command} {args.verb}', args.spin_time, lambda t: action(t, args), RosTool
    )
