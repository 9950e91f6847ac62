"""`delfly node|param|service ...`: the ros2 node, param and service verbs (ros2cli is not
installable), answered by the discovery daemon or, with --no-daemon, by a node of their own
(cli/graph_source.py); `service call` is always made from a node of its own.

Output follows ros2cli (Jazzy) line for line where it can: `node info` lists endpoints in
the same sections, `param get` says "Double value is: 0.5", `param describe` prints the
descriptor as ros2 does, `param dump` prints the YAML a params file takes, `param load`
one line per parameter, `service call` the request and the response reprs. Where ros2 is
unhelpful it says more: `param set` of a parameter the node does not have names it (rclpy's
own reason is `undeclared parameter(s): []`), with the closest names the node has.

No rclpy import at module level: the daemon answers without it.
"""

from __future__ import annotations

import argparse
import difflib
import re
import sys
import time
from pathlib import Path
from typing import Any

from delfly_bringup.cli.graph_source import (
    GraphSource,
    GraphView,
    RosToolError,
    absolute,
    run_verb,
)

# -- node -----------------------------------------------------------------------------------------

NODE_SECTIONS = (
    'Subscribers',
    'Publishers',
    'Service Servers',
    'Service Clients',
    'Action Servers',
    'Action Clients',
)


def node_list(source: GraphSource, args: argparse.Namespace) -> int:
    """Every node of the graph, one per line (hidden ones with -a)."""
    nodes = source.view().node_names(args.all)
    if args.count_nodes:
        print(len(nodes))
    else:
        for name in nodes:
            print(name)
    return 0


def format_node_info(fqn: str, sections: dict[str, list[list[Any]]]) -> str:
    """ros2 node info's text: the node, then each section with `name: types`."""
    lines = [fqn]
    for title in NODE_SECTIONS:
        lines.append(f'  {title}:')
        for name, types in sorted(sections.get(title, [])):
            lines.append(f'    {name}: {", ".join(types)}')
    return '\n'.join(lines) + '\n'


def node_info(source: GraphSource, args: argparse.Namespace) -> int:
    """The endpoints of one node, in ros2 node info's sections."""
    wanted = absolute(args.node_name)
    view = source.view(node=wanted, done=lambda v: v.has_node(wanted))
    if not view.has_node(wanted) or view.node_info is None:
        raise RosToolError(
            f'node {wanted} not found (after {source.waited(view)}; see delfly node list)'
        )
    print(format_node_info(wanted, view.node_info), end='')
    return 0


# -- param ----------------------------------------------------------------------------------------

# rcl_interfaces/msg/ParameterType, fixed by the interface (no import: the daemon path)
NOT_SET, BOOL, INTEGER, DOUBLE, STRING = 0, 1, 2, 3, 4
BYTE_ARRAY, BOOL_ARRAY, INTEGER_ARRAY, DOUBLE_ARRAY, STRING_ARRAY = 5, 6, 7, 8, 9
TYPE_WORDS = {
    BOOL: ('Boolean', 'boolean'),
    INTEGER: ('Integer', 'integer'),
    DOUBLE: ('Double', 'double'),
    STRING: ('String', 'string'),
    BYTE_ARRAY: ('Byte', 'byte array'),
    BOOL_ARRAY: ('Boolean', 'boolean array'),
    INTEGER_ARRAY: ('Integer', 'integer array'),
    DOUBLE_ARRAY: ('Double', 'double array'),
    STRING_ARRAY: ('String', 'string array'),
}
ARRAY_TYPES = {BYTE_ARRAY, BOOL_ARRAY, INTEGER_ARRAY, DOUBLE_ARRAY, STRING_ARRAY}


def _call(
    source: GraphSource, node: str, call: str, request: dict[str, Any], timeout: float
) -> dict[str, Any]:
    answer = source.param(node, call, request, timeout)
    if 'error' in answer:
        raise RosToolError(str(answer['error']))
    return answer


def _names(source: GraphSource, node: str, timeout: float) -> list[str]:
    return list(_call(source, node, 'list', {}, timeout)['names'])


def param_list(source: GraphSource, args: argparse.Namespace) -> int:
    """Parameter names of one node, or of every node under its name."""
    if args.node_name:
        targets = [source.find_node(args.node_name)]
    else:
        targets = source.view().node_names()
    pattern = re.compile(args.filter) if args.filter else None
    for target in targets:
        try:
            names = _names(source, target, args.timeout)
        except RosToolError as exc:
            if args.node_name:
                raise
            print(f'  {exc}', file=sys.stderr)  # a node without parameter services
            continue
        if pattern is not None:
            names = [n for n in names if pattern.search(n)]
        if not args.node_name:
            print(f'{target}:')
        types = {}
        if args.param_type and names:
            described = _call(source, target, 'describe', {'names': names}, args.timeout)
            types = {
                d['name']: TYPE_WORDS.get(d['type'], ('', 'not set'))[1]
                for d in described['descriptors']
            }
        for name in names:
            suffix = f' (type: {types.get(name, "?")})' if args.param_type else ''
            print(f'  {name}{suffix}')
    return 0


def format_value(kind: int, value: Any, hide_type: bool = False) -> str:
    """A parameter value as ros2 param get prints it."""
    if kind == NOT_SET or kind not in TYPE_WORDS:
        return 'Parameter not set.'
    if hide_type:
        return str(value)
    word = TYPE_WORDS[kind][0]
    if kind in ARRAY_TYPES:
        return f'{word} values are: {value}'
    if kind == BOOL:
        value = bool(value)
    return f'{word} value is: {value}'


def param_get(source: GraphSource, args: argparse.Namespace) -> int:
    """One parameter's value, as 'Double value is: 0.5' (just the value with --hide-type)."""
    target = source.find_node(args.node_name)
    answer = _call(source, target, 'get', {'names': [args.parameter_name]}, args.timeout)
    values = answer['values']
    if not values or values[0]['type'] == NOT_SET:
        print('Parameter not set.')
        return 1
    print(format_value(values[0]['type'], values[0]['value'], args.hide_type))
    return 0


def value_from_text(text: str) -> Any:
    """The value as ros2 param set reads it: YAML (2.5 a double, [1, 2] an integer array,
    anything that does not parse or is a mapping: the string itself)."""
    import yaml

    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        value = text
    if value is None or isinstance(value, dict):
        value = text
    if isinstance(value, list) and not value:
        raise RosToolError('an empty list has no parameter type')
    if isinstance(value, list) and len({type(v) for v in value}) > 1:
        raise RosToolError(f'{text!r}: the items of a list parameter must have one type')
    return value


def _closest(name: str, names: list[str]) -> str:
    close = difflib.get_close_matches(name, names, n=3, cutoff=0.6)
    return f'; did you mean {", ".join(repr(c) for c in close)}?' if close else ''


def missing_text(target: str, name: str, names: list[str]) -> str:
    """What to say of a parameter `name` that the node `target` (with `names`) lacks."""
    return (
        f"parameter '{name}' does not exist on {target} (it was never declared; "
        f'delfly param list {target}{_closest(name, names)})'
    )


def _not_declared(source: GraphSource, target: str, name: str, timeout: float) -> str:
    """The reason to print for a parameter the node does not have, or '' when it has it."""
    names = _names(source, target, timeout)
    return '' if name in names else missing_text(target, name, names)


def param_set(source: GraphSource, args: argparse.Namespace) -> int:
    """Set one parameter; the node's validation decides (its reason is printed)."""
    value = value_from_text(args.value)
    target = source.find_node(args.node_name)
    request = {'params': [{'name': args.parameter_name, 'value': value}]}
    answer = _call(source, target, 'set', request, args.timeout)
    result = answer['results'][0]
    if result['successful']:
        print('Set parameter successful')
        return 0
    reason = result['reason']
    if 'undeclared' in reason or not reason:
        reason = _not_declared(source, target, args.parameter_name, args.timeout) or reason
    print(f'Set parameter failed{": " + reason if reason else ""}', file=sys.stderr)
    return 1


def format_descriptor(descriptor: dict[str, Any]) -> str:
    """One parameter as ros2 param describe prints it."""
    lines = [
        f'Parameter name: {descriptor["name"]}',
        f'  Type: {TYPE_WORDS.get(descriptor["type"], ("", "not set"))[1]}',
    ]
    if descriptor.get('description'):
        lines.append(f'  Description: {descriptor["description"]}')
    lines.append('  Constraints:')
    if descriptor.get('read_only'):
        lines.append('    Read only: true')
    if descriptor.get('ranges'):
        low, high, step = descriptor['ranges'][0]
        lines += [f'    Min value: {low}', f'    Max value: {high}']
        if step:
            lines.append(f'    Step: {step}')
    if descriptor.get('additional_constraints'):
        lines.append(f'    Additional constraints: {descriptor["additional_constraints"]}')
    return '\n'.join(lines) + '\n'


def param_describe(source: GraphSource, args: argparse.Namespace) -> int:
    """Type, description, read-only and constraints of parameters, as ros2 describes them."""
    target = source.find_node(args.node_name)
    names = list(args.parameter_names)
    known = _names(source, target, args.timeout)
    missing = [missing_text(target, name, known) for name in names if name not in known]
    if missing:
        raise RosToolError('; '.join(missing))
    described = _call(source, target, 'describe', {'names': names}, args.timeout)
    for descriptor in described['descriptors']:
        print(format_descriptor(descriptor), end='')
    return 0


def param_delete(source: GraphSource, args: argparse.Namespace) -> int:
    """Delete (undeclare) a parameter, as ros2 param delete; the node decides."""
    target = source.find_node(args.node_name)
    answer = _call(source, target, 'delete', {'names': [args.parameter_name]}, args.timeout)
    result = answer['results'][0]
    reason = result['reason']
    if result['successful']:
        print('Deleted parameter successfully' + (f': {reason}' if reason else ''))
        return 0
    if 'undeclared' in reason or not reason:
        reason = _not_declared(source, target, args.parameter_name, args.timeout) or reason
    print('Deleting parameter failed' + (f': {reason}' if reason else ''), file=sys.stderr)
    return 1


def param_load(source: GraphSource, args: argparse.Namespace) -> int:
    """Set the parameters of a params file on a running node, one line per parameter."""
    path = Path(args.parameter_file).expanduser().resolve()
    if not path.is_file():
        raise RosToolError(f'params file {path} does not exist')
    target = source.find_node(args.node_name)
    request = {'path': str(path), 'use_wildcard': not args.no_use_wildcard}
    answer = _call(source, target, 'load', request, args.timeout)
    if not answer['names']:
        raise RosToolError(f'{path} has no parameters for {target}')
    failed = 0
    for name, result in zip(answer['names'], answer['results'], strict=True):
        reason = result['reason']
        if result['successful']:
            print(f'Set parameter {name} successful' + (f': {reason}' if reason else ''))
            continue
        failed += 1
        if 'undeclared' in reason or not reason:
            reason = _not_declared(source, target, name, args.timeout) or reason
        print(f'Set parameter {name} failed' + (f': {reason}' if reason else ''), file=sys.stderr)
    return 1 if failed else 0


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


def param_dump(source: GraphSource, args: argparse.Namespace) -> int:
    """Every parameter of one node as a params file (`/node: ros__parameters: ...`)."""
    import yaml

    target = source.find_node(args.node_name)
    names = _names(source, target, args.timeout)
    answer = _call(source, target, 'get', {'names': names}, args.timeout)
    values = {
        name: value['value']
        for name, value in zip(names, answer['values'], strict=True)
        if value['type'] != NOT_SET
    }
    text = yaml.dump({target: {'ros__parameters': _nest(values)}}, default_flow_style=False)
    print(text, end='')
    return 0


# -- service --------------------------------------------------------------------------------------


def _hidden(name: str) -> bool:
    return any(part.startswith('_') for part in name.split('/'))


def service_list(source: GraphSource, args: argparse.Namespace) -> int:
    """Every service of the graph (with -t its type), sorted."""
    services = sorted(source.view().services.items())
    if not args.include_hidden_services:
        services = [(n, t) for n, t in services if not _hidden(n)]
    if args.count_services:
        print(len(services))
        return 0
    for name, types in services:
        print(f'{name} [{", ".join(types)}]' if args.show_types else name)
    return 0


def service_type(source: GraphSource, args: argparse.Namespace) -> int:
    """The type of one service."""
    name = absolute(args.service_name)
    view: GraphView = source.view(done=lambda v: name in v.services)
    types = view.services.get(name)
    if not types:
        raise RosToolError(f'unknown service {name} (after {source.waited(view)})')
    print('\n'.join(types))
    return 0


def service_call(args: argparse.Namespace) -> int:
    """Call a service with a request made from YAML and print the response (ros2's layout);
    -r RATE repeats the call until Ctrl-C. Made from a node of its own (rclpy)."""
    from delfly_bringup.cli.message_fields import (
        MessageFieldError,
        parse_values,
        set_message_fields,
    )
    from delfly_bringup.cli.ros_tool import RosTool, interface_class, run_tool

    def call(tool: RosTool) -> int:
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
            if not tool.spin_until(future.done, args.timeout):
                raise RosToolError(f'{name}: no answer within {args.timeout:g} s')
            if future.exception() is not None:
                raise RosToolError(f'{name}: {future.exception()}')
            print(f'response:\n{future.result()!r}\n', flush=True)
            if period is None:
                return 0
            tool.spin_for(max(0.0, period - (time.monotonic() - started)))

    return run_tool('service call', args.spin_time, call, RosTool)


COMMANDS = {
    ('node', 'list'): node_list,
    ('node', 'info'): node_info,
    ('param', 'list'): param_list,
    ('param', 'get'): param_get,
    ('param', 'set'): param_set,
    ('param', 'describe'): param_describe,
    ('param', 'delete'): param_delete,
    ('param', 'load'): param_load,
    ('param', 'dump'): param_dump,
    ('service', 'list'): service_list,
    ('service', 'type'): service_type,
}


def run_graph_command(args: argparse.Namespace) -> int:
    """Run one node/param/service verb (errors: one line on stderr, status 1)."""
    if (args.command, args.verb) == ('service', 'call'):
        return service_call(args)
    action = COMMANDS[(args.command, args.verb)]
    return run_verb(f'{args.command} {args.verb}', args, lambda source: action(source, args))
