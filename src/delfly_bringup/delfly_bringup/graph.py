"""Graph files: a YAML description of the processes of one run, checked before anything starts.

Layout (every key except `processes` is optional)::

    namespace: delfly1          # applied to every ROS node (node namespaces are relative to it)
    use_sim_time: true          # parameter use_sim_time for every ROS node (a node may override)
    grace_period: 5.0           # seconds between SIGINT and SIGTERM at shutdown
    env: {KEY: value}           # extra environment of every process
    processes:
      - name: sim               # unique; also the ROS node name (-r __node:=sim)
        node_name: sim          # the ROS node name when it differs from `name` (several
                                # vehicles: delfly1_sim and delfly2_sim are both `sim`)
        package: delfly_sim_bridge
        executable: sim_node    # <prefix>/lib/<package>/<executable>
        namespace: sub          # relative: below the graph namespace; absolute: as is
        parameters:             # a dict, a params file path, or a list of both
          real_time_factor: 1.0
        remappings: {cmd_vel: cmd_vel_safe}   # or a list of 'from:=to'
        arguments: []           # extra arguments before --ros-args
        ros_arguments: []       # extra arguments after --ros-args (e.g. --log-level debug)
        required: true          # its exit stops the graph with a non-zero status
        respawn: false          # restart it after respawn_delay s, at most respawn_max times
        respawn_delay: 1.0
        respawn_max: 3
        shutdown_on_exit: false # its exit ends the graph normally (status = its exit code)
        env: {KEY: value}
        cwd: some/folder
      - name: emulator          # a plain command instead of package/executable
        command: ['$(exec delfly_bringup delfly_emulator)', '--rate', '10']

Substitutions, in any string: `$(find-pkg-share PKG)`, `$(find-pkg-prefix PKG)`,
`$(exec PKG EXECUTABLE)`, `$(env NAME)`, `$(env NAME DEFAULT)`, `$(graph-dir)`,
`$(var NAME)`. Relative params file paths and `cwd` are resolved against the graph file's
folder. Nothing else is substituted: no expressions, no conditions (keep graphs readable).

Launch arguments, as ros2 launch files declare them (set as `name:=value` on the command
line, listed by `delfly launch GRAPH --show-args`, used as `$(var name)`)::

    arguments:
      namespace: {default: '', description: namespace of every node}
      rate: {default: '1.0', description: simulator real-time factor}
    namespace: $(var namespace)

A parameter value that uses `$(var ...)` is read as YAML after substitution, as launch_ros
does, so `real_time_factor: $(var rate)` is the double 1.0, not the string '1.0'. A parameter
the node declares as a string takes the text as written, though, whether a literal or a
`$(var ...)`: `dictionary_id: 1234567890123456` is that string, not an integer the node
would refuse (assignments.Written).
"""

from __future__ import annotations

import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from delfly_bringup.assignments import (
    AssignmentError,
    Table,
    check_assignments,
    check_value,
    parse_all,
    plain,
    typed_value,
    written,
)
from delfly_bringup.errors import (
    BringupError,
    GraphError,
    SubstitutionError,
)
from delfly_bringup.node_tables import node_table
from delfly_bringup.packages import executable_path, package_prefix, package_share

GRAPH_KEYS = {
    'namespace',
    'use_sim_time',
    'grace_period',
    'env',
    'processes',
    'description',
    'arguments',
}
COMMON_KEYS = {
    'name',
    'required',
    'respawn',
    'respawn_delay',
    'respawn_max',
    'shutdown_on_exit',
    'env',
    'cwd',
}
NODE_KEYS = COMMON_KEYS | {
    'node_name',
    'package',
    'executable',
    'namespace',
    'parameters',
    'remappings',
    'arguments',
    'ros_arguments',
}
COMMAND_KEYS = COMMON_KEYS | {'command'}
_NAME = re.compile(r'^[A-Za-z_][A-Za-z0-9_]*$')
_NAMESPACE_PART = re.compile(r'^[A-Za-z_][A-Za-z0-9_]*$')
_SUBSTITUTION = re.compile(r'\$\(([^()]*)\)')
_VARIABLE = re.compile(r'\$\(\s*var\s')


@dataclass(frozen=True)
class LaunchArgument:
    """A declared launch argument: its default (None: it must be given) and what it is for."""

    name: str
    default: str | None
    description: str


@dataclass
class ProcessSpec:
    """One process of a graph, with everything resolved (paths, namespace, parameters)."""

    name: str
    command: list[str]  # the executable and its own arguments (before --ros-args)
    is_ros_node: bool
    namespace: str = '/'
    parameters: dict[str, Any] = field(default_factory=dict)
    overrides: dict[str, Any] = field(default_factory=dict)  # from --set, win over parameters
    params_files: list[Path] = field(default_factory=list)
    remappings: list[tuple[str, str]] = field(default_factory=list)
    ros_arguments: list[str] = field(default_factory=list)
    required: bool = True
    respawn: bool = False
    respawn_delay: float = 1.0
    respawn_max: int = 3
    shutdown_on_exit: bool = False
    env: dict[str, str] = field(default_factory=dict)
    cwd: Path | None = None
    node_name: str = ''  # the ROS node name; empty: `name`
    package: str = ''  # package and executable of a ROS node (its parameter table's key)
    executable: str = ''
    members: list[ProcessSpec] = field(default_factory=list)  # nodes composed in it (compose.py)

    @property
    def ros_name(self) -> str:
        """The ROS node name (-r __node:=...): node_name, or the process name."""
        return self.node_name or self.name


@dataclass
class Graph:
    """A validated graph: its processes in start order and the shutdown timing."""

    source: Path
    processes: list[ProcessSpec]
    namespace: str = '/'
    use_sim_time: bool | None = None
    grace_period: float = 5.0
    env: dict[str, str] = field(default_factory=dict)
    arguments: list[LaunchArgument] = field(default_factory=list)
    argument_values: dict[str, str] = field(default_factory=dict)

    def process(self, name: str) -> ProcessSpec:
        """The process called `name` (KeyError if there is none)."""
        for spec in self.processes:
            if spec.name == name:
                return spec
        raise KeyError(name)


def substitute(text: str, graph_dir: Path, variables: dict[str, str] | None = None) -> str:
    """Replace every `$(...)` of `text`; unknown or unresolvable ones raise SubstitutionError.
    `variables` are the launch arguments' values, for `$(var NAME)`."""

    def replace(match: re.Match[str]) -> str:
        words = match.group(1).split()
        if not words:
            raise SubstitutionError('empty substitution $()')
        kind, args = words[0], words[1:]
        try:
            if kind == 'find-pkg-share' and len(args) == 1:
                return str(package_share(args[0]))
            if kind == 'find-pkg-prefix' and len(args) == 1:
                return str(package_prefix(args[0]))
            if kind == 'exec' and len(args) == 2:
                return str(executable_path(args[0], args[1]))
            if kind == 'graph-dir' and not args:
                return str(graph_dir)
        except BringupError as exc:
            raise SubstitutionError(f'$({match.group(1)}): {exc}') from exc
        if kind == 'var' and len(args) == 1:
            if variables is None or args[0] not in variables:
                known = ', '.join(sorted(variables or {})) or 'none declared'
                raise SubstitutionError(f'$(var {args[0]}): no such argument (arguments: {known})')
            return variables[args[0]]
        if kind == 'env' and len(args) in (1, 2):
            value = os.environ.get(args[0], args[1] if len(args) == 2 else None)
            if value is None:
                raise SubstitutionError(f'$({match.group(1)}): {args[0]} is not set')
            return value
        raise SubstitutionError(
            f'unknown substitution $({match.group(1)}) (known: find-pkg-share PKG, '
            'find-pkg-prefix PKG, exec PKG EXE, env NAME [DEFAULT], graph-dir, var NAME)'
        )

    return _SUBSTITUTION.sub(replace, text)


def join_namespace(outer: str, inner: str | None) -> str:
    """Namespace of a node: absolute `inner` as is, relative below `outer`, '/' for none."""
    if not inner:
        result = outer
    elif inner.startswith('/'):
        result = inner
    else:
        result = outer.rstrip('/') + '/' + inner
    result = '/' + result.strip('/')
    return result


def _check_namespace(value: str, where: str, problems: list[str]) -> None:
    parts = [p for p in value.strip('/').split('/') if p]
    if any(not _NAMESPACE_PART.match(p) for p in parts) or '//' in value:
        problems.append(f'{where}: invalid namespace {value!r}')


class _Checker:
    """Collects every problem of one graph file instead of stopping at the first."""

    def __init__(self, graph_dir: Path) -> None:
        self.graph_dir = graph_dir
        self.variables: dict[str, str] = {}
        self.problems: list[str] = []

    def sub(self, value: str, where: str) -> str:
        try:
            return substitute(value, self.graph_dir, self.variables)
        except SubstitutionError as exc:
            self.problems.append(f'{where}: {exc}')
            return value

    def sub_tree(self, value: Any, where: str) -> Any:
        if isinstance(value, str):
            return self.sub(value, where)
        if isinstance(value, list):
            return [self.sub_tree(v, where) for v in value]
        if isinstance(value, dict):
            return {k: self.sub_tree(v, f'{where}.{k}') for k, v in value.items()}
        return value

    def typed(
        self,
        entry: dict[str, Any],
        key: str,
        types: type | tuple[type, ...],
        default: Any,
        where: str,
    ) -> Any:
        if key not in entry:
            return default
        value = entry[key]
        if isinstance(value, bool) and bool not in (
            types if isinstance(types, tuple) else (types,)
        ):
            self.problems.append(f'{where}.{key}: expected {_type_names(types)}, got a bool')
            return default
        if not isinstance(value, types):
            self.problems.append(
                f'{where}.{key}: expected {_type_names(types)}, got {type(value).__name__}'
            )
            return default
        return value

    def string_map(self, value: Any, where: str) -> dict[str, str]:
        if value is None:
            return {}
        if not isinstance(value, dict):
            self.problems.append(f'{where}: expected a mapping of strings')
            return {}
        result = {}
        for key, item in value.items():
            if not isinstance(key, str) or isinstance(item, (dict, list)) or item is None:
                self.problems.append(f'{where}.{key}: expected a string value')
                continue
            text = str(item).lower() if isinstance(item, bool) else str(item)
            result[key] = self.sub(text, f'{where}.{key}')
        return result

    def string_list(self, value: Any, where: str) -> list[str]:
        if value is None:
            return []
        if not isinstance(value, list) or any(
            isinstance(v, (dict, list, bool)) or v is None for v in value
        ):
            self.problems.append(f'{where}: expected a list of strings or numbers')
            return []
        return [self.sub(str(v), where) for v in value]

    def path(self, value: str, where: str) -> Path:
        path = Path(self.sub(value, where)).expanduser()
        return path if path.is_absolute() else self.graph_dir / path


def _type_names(types: type | tuple[type, ...]) -> str:
    names = {bool: 'a boolean', int: 'an integer', float: 'a number', str: 'a string'}
    items = types if isinstance(types, tuple) else (types,)
    return ' or '.join(names.get(t, t.__name__) for t in items)


def _parse_parameters(check: _Checker, value: Any, where: str, spec: ProcessSpec) -> None:
    items = value if isinstance(value, list) else [value]
    for index, item in enumerate(items):
        at = f'{where}[{index}]' if isinstance(value, list) else where
        if isinstance(item, str):
            path = check.path(item, at)
            if not path.is_file():
                check.problems.append(f'{at}: params file {str(path)!r} does not exist')
            spec.params_files.append(path)
        elif isinstance(item, dict):
            for key, param in item.items():
                if not isinstance(key, str) or not key:
                    check.problems.append(f'{at}: parameter names must be strings')
                elif param is None:
                    check.problems.append(f'{at}.{key}: a parameter needs a value')
                else:
                    spec.parameters[key] = _typed_parameter(
                        check, param, check.sub_tree(param, f'{at}.{key}'), f'{at}.{key}'
                    )
        elif item is not None:
            check.problems.append(f'{at}: expected a mapping of parameters or a params file path')


def _typed_parameter(check: _Checker, raw: Any, value: Any, where: str) -> Any:
    """A string that used $(var ...) read as YAML (launch_ros does the same)."""
    if not (isinstance(raw, str) and _VARIABLE.search(raw) and isinstance(value, str)):
        return value
    try:
        parsed = yaml.safe_load(value) if value else ''
    except yaml.YAMLError as exc:
        check.problems.append(f'{where}: {value!r} is not a valid value ({exc})')
        return value
    if isinstance(parsed, dict) or parsed is None:
        return value
    return written(value, parsed)


def _parse_arguments(check: _Checker, value: Any) -> list[LaunchArgument]:
    if value is None:
        return []
    if not isinstance(value, dict):
        check.problems.append('arguments: expected a mapping of name: {default, description}')
        return []
    declared = []
    for name, entry in value.items():
        where = f'arguments.{name}'
        if not isinstance(name, str) or not _NAME.match(name):
            check.problems.append(f'{where}: names are letters, digits and _')
            continue
        if not isinstance(entry, dict):
            entry = {'default': entry}
        unknown = set(entry) - {'default', 'description'}
        if unknown:
            check.problems.append(f'{where}: unknown key(s) {", ".join(sorted(unknown))}')
        default = entry.get('default')
        if isinstance(default, (dict, list)):
            check.problems.append(f'{where}.default: expected a string or number')
            default = None
        elif isinstance(default, bool):
            default = str(default).lower()
        elif default is not None:
            default = str(default)
        description = entry.get('description') or 'no description given'
        declared.append(LaunchArgument(name, default, str(description)))
    return declared


def parse_launch_arguments(words: list[str]) -> dict[str, str]:
    """`name:=value` words of the command line to a mapping (GraphError on other words)."""
    values: dict[str, str] = {}
    problems = []
    for word in words:
        name, sep, value = word.partition(':=')
        if not sep or not _NAME.match(name):
            problems.append(f'{word!r}: launch arguments are name:=value')
            continue
        values[name] = value
    if problems:
        raise GraphError('command line', problems)
    return values


def _parse_remappings(check: _Checker, value: Any, where: str) -> list[tuple[str, str]]:
    pairs: list[tuple[str, str]] = []
    if isinstance(value, dict):
        raw = [(str(k), str(v)) for k, v in value.items()]
    elif isinstance(value, list):
        raw = []
        for item in value:
            if not isinstance(item, str) or ':=' not in item:
                check.problems.append(f"{where}: {item!r} is not 'from:=to'")
                continue
            source, target = item.split(':=', 1)
            raw.append((source, target))
    else:
        check.problems.append(f"{where}: expected a mapping or a list of 'from:=to'")
        return pairs
    for source, target in raw:
        if not source or not target:
            check.problems.append(f'{where}: empty name in remapping {source!r} -> {target!r}')
        else:
            pairs.append((check.sub(source, where), check.sub(target, where)))
    return pairs


def _parse_process(check: _Checker, entry: Any, index: int, namespace: str) -> ProcessSpec | None:
    where = f'processes[{index}]'
    if not isinstance(entry, dict):
        check.problems.append(f'{where}: expected a mapping, got {type(entry).__name__}')
        return None
    name = entry.get('name')
    if not isinstance(name, str) or not _NAME.match(name):
        check.problems.append(
            f'{where}.name: required, letters, digits and _ (not starting with a digit)'
        )
        name = f'process{index}'
    where = f'processes[{index}] ({name})'
    is_ros = 'command' not in entry
    allowed = NODE_KEYS if is_ros else COMMAND_KEYS
    for key in entry:
        if key not in allowed:
            kind = 'a ROS node' if is_ros else "a plain 'command' process"
            check.problems.append(
                f'{where}: unknown key {key!r} for {kind} (allowed: {", ".join(sorted(allowed))})'
            )
    if is_ros:
        package = check.typed(entry, 'package', str, None, where)
        executable = check.typed(entry, 'executable', str, None, where)
        command: list[str] = []
        if not package or not executable:
            check.problems.append(f"{where}: needs 'package' and 'executable' (or 'command')")
        else:
            try:
                command = [str(executable_path(package, executable))]
            except BringupError as exc:
                check.problems.append(f'{where}: {exc}')
        command += check.string_list(entry.get('arguments'), f'{where}.arguments')
    else:
        command = check.string_list(entry.get('command'), f'{where}.command')
        if not command:
            check.problems.append(f'{where}.command: a non-empty list')
        else:
            found = shutil.which(command[0])
            if found is None:
                check.problems.append(f'{where}.command: {command[0]!r} is not an executable')
            else:
                command[0] = found
    spec = ProcessSpec(name=name, command=command, is_ros_node=is_ros)
    if is_ros:
        spec.package, spec.executable = package or '', executable or ''
    spec.required = check.typed(entry, 'required', bool, True, where)
    spec.respawn = check.typed(entry, 'respawn', bool, False, where)
    spec.respawn_delay = float(check.typed(entry, 'respawn_delay', (int, float), 1.0, where))
    spec.respawn_max = check.typed(entry, 'respawn_max', int, 3, where)
    spec.shutdown_on_exit = check.typed(entry, 'shutdown_on_exit', bool, False, where)
    if spec.respawn_delay < 0 or spec.respawn_max < 0:
        check.problems.append(f'{where}: respawn_delay and respawn_max must be >= 0')
    if spec.shutdown_on_exit and spec.respawn:
        check.problems.append(f'{where}: shutdown_on_exit and respawn exclude each other')
    spec.env = check.string_map(entry.get('env'), f'{where}.env')
    cwd = check.typed(entry, 'cwd', str, None, where)
    if cwd is not None:
        spec.cwd = check.path(cwd, f'{where}.cwd')
        if not spec.cwd.is_dir():
            check.problems.append(f'{where}.cwd: {str(spec.cwd)!r} is not a folder')
    if is_ros:
        node_ns = check.typed(entry, 'namespace', str, None, where)
        if node_ns is not None:
            node_ns = check.sub(node_ns, f'{where}.namespace')
            _check_namespace(node_ns, f'{where}.namespace', check.problems)
        spec.namespace = join_namespace(namespace, node_ns)
        node_name = check.typed(entry, 'node_name', str, None, where)
        if node_name is not None:
            if not _NAME.match(node_name):
                check.problems.append(
                    f'{where}.node_name: letters, digits and _ (not starting with a digit)'
                )
            spec.node_name = node_name
        if 'parameters' in entry:
            _parse_parameters(check, entry['parameters'], f'{where}.parameters', spec)
        if 'remappings' in entry:
            spec.remappings = _parse_remappings(check, entry['remappings'], f'{where}.remappings')
        spec.ros_arguments = check.string_list(
            entry.get('ros_arguments'), f'{where}.ros_arguments'
        )
    return spec


def parse_graph(data: Any, source: Path, arguments: dict[str, str] | None = None) -> Graph:
    """Validate already-loaded YAML data; every problem is reported in one GraphError.
    `arguments` are the launch arguments given (`name:=value` on the command line)."""
    source = Path(source).resolve()
    check = _Checker(source.parent)
    if not isinstance(data, dict):
        raise GraphError(str(source), ['the file must be a mapping with a processes list'])
    for key in data:
        if key not in GRAPH_KEYS:
            check.problems.append(
                f'unknown top-level key {key!r} (allowed: {", ".join(sorted(GRAPH_KEYS))})'
            )
    declared = _parse_arguments(check, data.get('arguments'))
    given = dict(arguments or {})
    names = {a.name for a in declared}
    for name in sorted(set(given) - names):
        check.problems.append(
            f'launch argument {name!r} is not declared '
            f'(the graph has: {", ".join(sorted(names)) or "none"}; see --show-args)'
        )
    for argument in declared:
        if argument.name in given:
            check.variables[argument.name] = given[argument.name]
        elif argument.default is not None:  # a default may use $(env ...) and the like
            check.variables[argument.name] = check.sub(
                argument.default, f'arguments.{argument.name}.default'
            )
        else:
            check.problems.append(
                f'launch argument {argument.name!r} has no default: give {argument.name}:=VALUE'
            )
    namespace = check.typed(data, 'namespace', str, '', 'graph') or ''
    namespace = check.sub(namespace, 'graph.namespace')
    _check_namespace(namespace, 'graph.namespace', check.problems)
    namespace = join_namespace('/', namespace)
    graph = Graph(source=source, processes=[], namespace=namespace, arguments=declared)
    graph.argument_values = dict(check.variables)
    graph.use_sim_time = check.typed(data, 'use_sim_time', bool, None, 'graph')
    graph.grace_period = float(check.typed(data, 'grace_period', (int, float), 5.0, 'graph'))
    if graph.grace_period <= 0:
        check.problems.append('graph.grace_period: must be > 0')
    graph.env = check.string_map(data.get('env'), 'graph.env')
    processes = data.get('processes')
    if not isinstance(processes, list) or not processes:
        check.problems.append('processes: a non-empty list is required')
        processes = []
    seen: set[str] = set()
    nodes: set[str] = set()
    for index, entry in enumerate(processes):
        spec = _parse_process(check, entry, index, namespace)
        if spec is None:
            continue
        if spec.name in seen:
            check.problems.append(f'processes[{index}]: duplicate name {spec.name!r}')
        seen.add(spec.name)
        if spec.is_ros_node:
            fqn = f'{spec.namespace.rstrip("/")}/{spec.ros_name}'
            if fqn in nodes:
                check.problems.append(f'processes[{index}]: a second ROS node {fqn}')
            nodes.add(fqn)
        graph.processes.append(spec)
    if not check.problems:  # names and types against the node tables, once the rest is sound
        for spec in graph.processes:
            check.problems += check_parameters(spec)
    if check.problems:
        raise GraphError(str(source), check.problems)
    return graph


def load_graph(path: str | Path, arguments: dict[str, str] | None = None) -> Graph:
    """Read and validate a graph file (see the module docstring for the layout), with the
    launch arguments given on the command line."""
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except OSError as exc:
        raise GraphError(str(path), [f'cannot read: {exc.strerror or exc}']) from exc
    try:
        data = yaml.safe_load(text)
        _keep_parameter_text(data, yaml.compose(text))
    except yaml.YAMLError as exc:
        raise GraphError(str(path), [f'not valid YAML: {exc}']) from exc
    return parse_graph(data, path, arguments)


_TEXT_TAGS = {f'tag:yaml.org,2002:{kind}' for kind in ('int', 'float', 'bool')}


def _keep_parameter_text(data: Any, root: yaml.Node | None) -> None:
    """Keep the text of the numbers and booleans in processes' inline parameters (the node
    composed from the same text is walked beside the data), so a string-typed parameter
    gets what was written, e.g. `0123` and not the octal 83."""
    if not isinstance(data, dict) or not isinstance(root, yaml.MappingNode):
        return
    processes = _mapping_value(root, 'processes')
    if not isinstance(processes, yaml.SequenceNode) or not isinstance(data.get('processes'), list):
        return
    for entry, node in zip(data['processes'], processes.value, strict=False):
        if not isinstance(entry, dict) or not isinstance(node, yaml.MappingNode):
            continue
        parameters = _mapping_value(node, 'parameters')
        value = entry.get('parameters')
        pairs = (
            zip(value, parameters.value, strict=False)
            if isinstance(value, list) and isinstance(parameters, yaml.SequenceNode)
            else [(value, parameters)]
        )
        for mapping, mapping_node in pairs:
            if not isinstance(mapping, dict) or not isinstance(mapping_node, yaml.MappingNode):
                continue
            for key_node, value_node in mapping_node.value:
                key = key_node.value
                if (
                    isinstance(value_node, yaml.ScalarNode)
                    and value_node.tag in _TEXT_TAGS
                    and key in mapping
                ):
                    mapping[key] = written(value_node.value, mapping[key])


def _mapping_value(node: yaml.MappingNode, key: str) -> yaml.Node | None:
    for key_node, value_node in node.value:
        if isinstance(key_node, yaml.ScalarNode) and key_node.value == key:
            found: yaml.Node = value_node
            return found
    return None


def graph_arguments(path: str | Path) -> list[LaunchArgument]:
    """The launch arguments a graph file declares (read even when some lack a value)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as exc:
        raise GraphError(str(path), [f'cannot read: {exc}']) from exc
    check = _Checker(path.resolve().parent)
    declared = _parse_arguments(check, data.get('arguments') if isinstance(data, dict) else None)
    if check.problems:
        raise GraphError(str(path), check.problems)
    return declared


def show_arguments(arguments: list[LaunchArgument]) -> str:
    """The text of `--show-args`, in ros2 launch's layout."""
    lines = ["Arguments (pass arguments as '<name>:=<value>'):", '']
    if not arguments:
        lines.append('  No arguments.')
    for argument in arguments:
        default = (
            '(required: no default)'
            if argument.default is None
            else f"(default: '{argument.default}')"
        )
        lines += [
            f"    '{argument.name}':",
            f'        {argument.description}',
            f'        {default}',
            '',
        ]
    return '\n'.join(lines).rstrip('\n') + '\n'


def find_graph(name: str) -> Path:
    """A graph path as given, or a graph installed in share/delfly_bringup/graphs/."""
    path = Path(name).expanduser()
    if path.is_file():
        return path
    if '/' not in name:
        try:
            share = package_share('delfly_bringup') / 'graphs'
        except BringupError:
            share = None
        if share is not None:
            for candidate in (share / name, share / f'{name}.yaml'):
                if candidate.is_file():
                    return candidate
    raise GraphError(name, ['no such graph file (nor in share/delfly_bringup/graphs/)'])


def installed_graphs() -> list[str]:
    """Names of the graphs in share/delfly_bringup/graphs/ (what `delfly launch` finds)."""
    try:
        folder = package_share('delfly_bringup') / 'graphs'
    except BringupError:
        return []
    return sorted(p.stem for p in folder.glob('*.yaml')) if folder.is_dir() else []


def process_table(spec: ProcessSpec) -> Table | None:
    """The parameter table of a ROS process's executable (node_tables), or None."""
    if not spec.is_ros_node or not spec.command:
        return None
    return node_table(Path(spec.command[0]))


def _label(spec: ProcessSpec) -> str:
    return f'{spec.name} ({spec.package} {spec.executable})'


def _flatten(values: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    """Nested ros__parameters mappings as the dotted names rcl gives them."""
    flat: dict[str, Any] = {}
    for key, value in values.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flatten(value, f'{name}.'))
        else:
            flat[name] = value
    return flat


def _tokens_match(pattern: list[str], name: list[str]) -> bool:
    if not pattern:
        return not name
    if pattern[0] == '**':
        return any(_tokens_match(pattern[1:], name[i:]) for i in range(len(name) + 1))
    if not name:
        return False
    return (pattern[0] in ('*', name[0])) and _tokens_match(pattern[1:], name[1:])


def node_key_matches(key: str, fqn: str) -> bool:
    """Whether a params file's node key (`/**`, `/**/learner`, `/delfly1/learner`,
    `learner`) applies to the node `fqn`, as rcl matches them (`*` one token, `**` any)."""
    pattern = [t for t in key.strip('/').split('/') if t]
    return _tokens_match(pattern, [t for t in fqn.strip('/').split('/') if t])


def _params_file_problems(spec: ProcessSpec, path: Path, table: Table) -> list[str]:
    """Names and types of a params file's entries for this node (rcl refuses 2 for a double
    at start, so that is said here, before anything starts). A key that names the node
    (`/**/learner`) must hold only its parameters; a wildcard key (`/**`) may be meant for
    other nodes too, so only the types of the names this node has are checked."""
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as exc:
        return [f'{_label(spec)}: params file {str(path)!r} cannot be read ({exc})']
    if not isinstance(data, dict):
        return []
    fqn = f'{spec.namespace.rstrip("/")}/{spec.ros_name}'
    problems = []
    for key, body in data.items():
        if (
            not isinstance(key, str)
            or not node_key_matches(key, fqn)
            or not isinstance(body, dict)
        ):
            continue
        parameters = body.get('ros__parameters')
        if not isinstance(parameters, dict):
            continue
        names_node = key.rstrip('/').rsplit('/', 1)[-1] not in ('*', '**')
        for name, value in _flatten(parameters).items():
            if name not in table and not names_node:
                continue
            _, problem = check_value(name, value, table, _label(spec))
            if problem is None and name in table:
                try:
                    typed_value(value, table[name], ints_for_doubles=False)
                except ValueError as exc:
                    problem = f'{_label(spec)}: {name}: {exc}'
            if problem is not None:
                problems.append(f'{path.name} [{key}]: {problem}')
    return problems


def check_parameters(spec: ProcessSpec) -> list[str]:
    """The problems of a process's params files and inline parameters against its node's
    table; inline integers for doubles become doubles (they go into the launcher's own
    params file). Nothing to check without a table."""
    table = process_table(spec)
    if table is None:
        for name, value in spec.parameters.items():
            spec.parameters[name] = plain(value)
        return []
    problems = []
    for path in spec.params_files:
        if path.is_file():
            problems += _params_file_problems(spec, path, table)
    for name, value in list(spec.parameters.items()):
        typed, problem = check_value(name, value, table, _label(spec))
        if problem is not None:
            problems.append(f'parameters of {problem}')
        else:
            spec.parameters[name] = typed
    return problems


def apply_overrides(graph: Graph, assignments: list[str]) -> None:
    """Apply `--set process.param=value` (value parsed as YAML; the one parser, assignments.py),
    checked against each node's parameter table (a name it does not have is refused with a
    did-you-mean, an integer for a double becomes a double); all or none of them."""
    parsed, problems = parse_all(assignments, 'process.param=value')
    tables: dict[str, Table | None] = {}
    for item in parsed:
        try:
            spec = graph.process(item.target)
        except KeyError:
            continue  # check_assignments says so, with the names it has
        if not spec.is_ros_node:
            problems.append(
                f'--set {item.text!r}: {spec.name!r} is a plain command, not a ROS node'
            )
    for spec in graph.processes:
        if spec.is_ros_node:
            tables[spec.name] = process_table(spec)
    commands = {s.name for s in graph.processes if not s.is_ros_node}
    try:
        values = check_assignments(
            [item for item in parsed if item.target not in commands], tables, 'process'
        )
    except AssignmentError as exc:
        problems += exc.problems
        values = {}
    if problems:
        raise GraphError(str(graph.source), problems)
    for name, overrides in values.items():
        graph.process(name).overrides.update(overrides)


# What `--fresh` sets on every node whose table has the parameter: no model is loaded, no
# saved in-flight dictionary reused.
FRESH_OVERRIDES = {'autoload': False, 'relearn_dictionary': True}


def start_fresh(graph: Graph) -> list[str]:
    """`--fresh`: every learner starts without its saved model and every histogram node
    learns a new dictionary (FRESH_OVERRIDES, where a node's table has them); returns the
    `process.param=value` texts it set. The saved dictionary is kept under its id; the
    old model file is replaced at the first save of the new one."""
    applied = []
    for spec in graph.processes:
        table = process_table(spec)
        if table is None:
            continue
        for name, value in FRESH_OVERRIDES.items():
            if name in table:
                spec.overrides[name] = value
                applied.append(f'{spec.name}.{name}={str(value).lower()}')
    return applied
