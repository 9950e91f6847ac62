"""Argument parsing of `delfly`; launch, run, interface and bag never import rclpy, so they
start fast.

    delfly launch GRAPH.yaml [NAME:=VALUE ...] [--set proc.param=value ...] [--duration S]
                  [--show-args] [--ros-args -r __ns:=/NS] [--log-dir DIR] [--view]
    delfly view [--port 8765] [--http-port 8080] [--host H] [--markers] [--sim-time] [--ns NS]
    delfly run PACKAGE EXECUTABLE [args...]
    delfly topic list [-t] | echo TOPIC [TYPE] [--once --field F --csv] | hz TOPIC [-w N]
    delfly topic bw TOPIC | info TOPIC [-v] | type TOPIC | find TYPE
    delfly topic pub TOPIC TYPE 'YAML' [--once | -r HZ | -t N]
    delfly node list | info NODE
    delfly param list [NODE] | get NODE NAME | set NODE NAME VALUE | describe NODE NAME...
    delfly param delete NODE NAME | load NODE FILE | dump NODE
    delfly service list [-t] | type NAME | call NAME TYPE 'YAML'
    delfly daemon start | stop | status
    delfly interface show TYPE | list | package PKG
    delfly bag info BAG | play BAG | record -a | TOPICS | -e REGEX
    delfly fly [--duration S] [--vision-from S] [--output DIR] ...   (the main job; --help)
    delfly evaluate BAG [--held-out BAG2] [--model FILE] [--output DIR] ...   (--help)
    delfly fly-in-process --output DIR [--autopilot] [--set group.name=value] ...
    delfly rooms [--role reporting|choosing|all] [--rooms NAME ...] [--cache DIR] ...

The verbs that read the graph ask the discovery daemon of the ROS domain (started on first
use, cli/daemon.py), so they answer at once on a warm graph; --no-daemon discovers afresh.

Exit status: 0 fine, 1 the run failed, 2 bad usage or an invalid graph.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from delfly_bringup.cli.bag import add_bag_parsers, run_bag_command
from delfly_bringup.errors import BringupError, GraphError
from delfly_bringup.packages import executable_path, package_executables

if TYPE_CHECKING:
    from delfly_bringup.graph import Graph

EXIT_USAGE = 2


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f'{text}: must be > 0')
    return value


def _count(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f'{text}: must be >= 1')
    return value


def _discovery_options() -> argparse.ArgumentParser:
    """The discovery wait every rclpy verb shares (cli/ros_tool.py)."""
    discovery = argparse.ArgumentParser(add_help=False)
    discovery.add_argument(
        '--spin-time',
        type=_positive,
        default=3.5,
        help='seconds of discovery a new daemon (or --no-daemon) waits, longer while the '
        'graph still changes (default 3.5, more than one DDS announcement period)',
    )
    discovery.add_argument(
        '--no-daemon',
        action='store_true',
        help='do not ask the discovery daemon: discover the graph in this process',
    )
    return discovery


def _add_topic_parsers(topic: argparse.ArgumentParser) -> None:
    verbs = topic.add_subparsers(dest='verb', metavar='VERB', required=True)
    discovery = _discovery_options()
    listing = verbs.add_parser('list', parents=[discovery], help='topics of the graph')
    listing.add_argument('-t', '--show-types', action='store_true', help='print types too')
    listing.add_argument('-c', '--count-topics', action='store_true', help='only their number')
    listing.add_argument('--include-hidden-topics', action='store_true')

    subscribe = argparse.ArgumentParser(add_help=False, parents=[discovery])
    subscribe.add_argument('topic', help='topic name (relative names resolve to /name)')
    subscribe.add_argument('--type', help='pkg/msg/Type; default: from the graph')
    subscribe.add_argument(
        '--qos-reliability',
        choices=('auto', 'best_effort', 'reliable'),
        default='auto',
        help='auto: reliable if every publisher is reliable, else best effort',
    )
    subscribe.add_argument(
        '--qos-durability',
        choices=('auto', 'volatile', 'transient_local'),
        default='auto',
        help='auto: transient_local if every publisher offers it (latched learner/status)',
    )
    subscribe.add_argument(
        '--timeout', type=_positive, help='give up after S seconds without a message'
    )
    echo = verbs.add_parser('echo', parents=[subscribe], help='print messages')
    echo.add_argument(
        'message_type', nargs='?', metavar='TYPE', help='pkg/msg/Type; default: from the graph'
    )
    echo.add_argument('--once', action='store_true', help='print one message and exit')
    echo.add_argument('--count', type=int, help='exit after N messages')
    echo.add_argument('--no-arr', action='store_true', help='print array lengths, not values')
    echo.add_argument(
        '-l',
        '--truncate-length',
        '--max-items',
        dest='max_items',
        metavar='N',
        type=_count,
        default=16,
        help='array items (and string characters in --csv) shown before ... (default 16)',
    )
    echo.add_argument(
        '-f', '--full-length', action='store_true', help='every array item, no truncation'
    )
    echo.add_argument(
        '--field',
        help="one field of each message, '.' between sub-fields (e.g. pose.pose.position)",
    )
    echo.add_argument(
        '--csv', action='store_true', help='each message as one line of comma-separated values'
    )
    hz = verbs.add_parser('hz', parents=[subscribe], help='message rate (wall clock)')
    hz.add_argument('-w', '--window', type=_count, default=10000, help='periods in the statistics')
    hz.add_argument('--count', type=int, help='exit after N reports (one a second)')
    bw = verbs.add_parser('bw', parents=[subscribe], help='bandwidth used by a topic')
    bw.add_argument(
        '-w', '--window', type=_count, default=100, help='messages in the statistics (100)'
    )
    bw.add_argument('--count', type=int, help='exit after N reports (one a second)')
    info = verbs.add_parser('info', parents=[discovery], help='type and endpoint counts')
    info.add_argument('topic')
    info.add_argument(
        '-v',
        '--verbose',
        action='store_true',
        help='every endpoint: node, type, type hash, GID and QoS profile',
    )
    kind = verbs.add_parser('type', parents=[discovery], help="a topic's type")
    kind.add_argument('topic')
    find = verbs.add_parser('find', parents=[discovery], help='the topics of a type')
    find.add_argument('topic_type', metavar='TYPE', help='pkg/msg/Type')
    find.add_argument('-c', '--count-topics', action='store_true', help='only their number')
    find.add_argument('--include-hidden-topics', action='store_true')
    pub = verbs.add_parser('pub', parents=[discovery], help='publish a message given as YAML')
    pub.add_argument('topic')
    pub.add_argument('message_type', metavar='TYPE', help='pkg/msg/Type')
    pub.add_argument('values', nargs='?', default='', help="YAML, e.g. '{data: hello}'")
    pub.add_argument('-r', '--rate', type=_positive, default=1.0, help='Hz (default 1)')
    pub.add_argument('-1', '--once', action='store_true', help='publish one message, exit')
    pub.add_argument('-t', '--times', type=int, help='publish this many messages, exit')
    pub.add_argument(
        '-w',
        '--wait-matching-subscriptions',
        type=int,
        help='wait for N subscriptions first (default 1 with --once/--times, else 0)',
    )
    pub.add_argument('--max-wait-time-secs', type=_positive, help='give up waiting after S s')
    pub.add_argument(
        '--keep-alive', type=float, default=0.1, help='s to stay after the last message'
    )
    pub.add_argument(
        '-p', '--print', dest='print_nth', type=int, default=1, help='print every Nth (0: none)'
    )
    pub.add_argument('--qos-depth', type=int, default=10)
    pub.add_argument('--qos-reliability', choices=('reliable', 'best_effort'), default='reliable')
    pub.add_argument(
        '--qos-durability', choices=('volatile', 'transient_local'), default='volatile'
    )


def _add_graph_parsers(
    commands: argparse._SubParsersAction[argparse.ArgumentParser], wanted: set[str]
) -> None:
    """node, param and service (those in `wanted`): the ros2 verbs of the same names
    (cli/graph_verbs.py)."""
    discovery = _discovery_options()
    timeout = argparse.ArgumentParser(add_help=False)
    timeout.add_argument(
        '--timeout', type=_positive, default=10.0, help='s to wait for an answer (default 10)'
    )
    if 'node' in wanted:
        node = commands.add_parser('node', help='nodes of the graph (list/info)')
        verbs = node.add_subparsers(dest='verb', metavar='VERB', required=True)
        listing = verbs.add_parser('list', parents=[discovery], help='every node')
        listing.add_argument('-a', '--all', action='store_true', help='hidden nodes too')
        listing.add_argument('-c', '--count-nodes', action='store_true', help='only their number')
        info = verbs.add_parser('info', parents=[discovery], help="a node's endpoints")
        info.add_argument('node_name', metavar='NODE')

    if 'param' in wanted:
        param = commands.add_parser(
            'param', help='node parameters (list/get/set/describe/delete/load/dump)'
        )
        verbs = param.add_subparsers(dest='verb', metavar='VERB', required=True)
        listing = verbs.add_parser('list', parents=[discovery, timeout], help='parameter names')
        listing.add_argument('node_name', metavar='NODE', nargs='?', help='omit: every node')
        listing.add_argument('--param-type', action='store_true', help='print the types too')
        listing.add_argument('--filter', metavar='REGEX', help='only names matching')
        get = verbs.add_parser('get', parents=[discovery, timeout], help='one value')
        get.add_argument('node_name', metavar='NODE')
        get.add_argument('parameter_name', metavar='NAME')
        get.add_argument('--hide-type', action='store_true', help='print only the value')
        set_ = verbs.add_parser('set', parents=[discovery, timeout], help='set one value (YAML)')
        set_.add_argument('node_name', metavar='NODE')
        set_.add_argument('parameter_name', metavar='NAME')
        set_.add_argument('value', metavar='VALUE', help='YAML: 0.5, 3, true, knn, [1, 2]')
        describe = verbs.add_parser(
            'describe', parents=[discovery, timeout], help='type, description, read-only, limits'
        )
        describe.add_argument('node_name', metavar='NODE')
        describe.add_argument('parameter_names', metavar='NAME', nargs='+')
        delete = verbs.add_parser('delete', parents=[discovery, timeout], help='undeclare one')
        delete.add_argument('node_name', metavar='NODE')
        delete.add_argument('parameter_name', metavar='NAME')
        load = verbs.add_parser(
            'load', parents=[discovery, timeout], help='set from a params file'
        )
        load.add_argument('node_name', metavar='NODE')
        load.add_argument('parameter_file', metavar='FILE')
        load.add_argument(
            '--no-use-wildcard',
            action='store_true',
            help="do not load the file's '/**' parameters into the node",
        )
        dump = verbs.add_parser('dump', parents=[discovery, timeout], help='all values as YAML')
        dump.add_argument('node_name', metavar='NODE')

    if 'service' in wanted:
        service = commands.add_parser('service', help='services (list/type/call)')
        verbs = service.add_subparsers(dest='verb', metavar='VERB', required=True)
        listing = verbs.add_parser('list', parents=[discovery], help='every service')
        listing.add_argument('-t', '--show-types', action='store_true', help='print types too')
        listing.add_argument('-c', '--count-services', action='store_true')
        listing.add_argument('--include-hidden-services', action='store_true')
        kind = verbs.add_parser('type', parents=[discovery], help="a service's type")
        kind.add_argument('service_name', metavar='SERVICE')
        call = verbs.add_parser(
            'call', parents=[discovery, timeout], help='call with a YAML request'
        )
        call.add_argument('service_name', metavar='SERVICE')
        call.add_argument('service_type', metavar='TYPE', help='pkg/srv/Type')
        call.add_argument(
            'values', nargs='?', default='', help="YAML request, e.g. '{data: true}'"
        )
        call.add_argument('-r', '--rate', type=_positive, help='repeat at this rate (Hz)')


def _add_interface_parsers(interface: argparse.ArgumentParser) -> None:
    verbs = interface.add_subparsers(dest='verb', metavar='VERB', required=True)
    show = verbs.add_parser('show', help='the definition of a message or service type')
    show.add_argument('type', metavar='TYPE', help='pkg/msg/Type or pkg/srv/Type')
    show.add_argument('--all-comments', action='store_true', help='comments of nested types')
    show.add_argument('--no-comments', action='store_true', help='no comments at all')
    verbs.add_parser('list', help='every installed interface')
    package = verbs.add_parser('package', help='the interfaces of one package')
    package.add_argument('package')


COMMANDS = (
    'launch', 'view', 'run', 'topic', 'node', 'param', 'service', 'daemon', 'interface', 'bag',
)  # fmt: skip


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of the whole command (also used by the tests), or of one of its COMMANDS
    only: argparse takes ~2 ms a subparser, and a verb answered by the daemon in a few ms
    should not spend 0.1 s building the parsers of the other 40."""
    wanted = set(COMMANDS) | set(EXPERIMENTS) if command is None else {command}
    parser = argparse.ArgumentParser(
        prog='delfly', description='delfly-ssl tools: launch graphs, run nodes, inspect topics'
    )
    commands = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    if 'launch' in wanted:
        launch = commands.add_parser('launch', help='start a graph of processes from a YAML file')
        launch.add_argument(
            'graph',
            nargs='?',
            help='graph file, or a name in share/delfly_bringup/graphs (omit: list those)',
        )
        launch.add_argument(
            'launch_arguments',
            nargs='*',
            metavar='NAME:=VALUE',
            help='launch arguments the graph declares (see --show-args)',
        )
        launch.add_argument(
            '-s',
            '--show-args',
            '--show-arguments',
            action='store_true',
            help="the graph's arguments",
        )
        launch.add_argument(
            '--progress',
            type=_positive,
            default=10.0,
            metavar='S',
            help='with --duration: print elapsed/total every S seconds (default 10)',
        )
        launch.add_argument(
            '--set',
            dest='assignments',
            action='append',
            default=[],
            metavar='PROC.PARAM=VALUE',
            help='override a parameter of one process (value parsed as YAML); repeatable',
        )
        launch.add_argument(
            '--fresh',
            action='store_true',
            help='start from nothing: no saved model loaded, a new in-flight dictionary',
        )
        launch.add_argument('--duration', type=_positive, help='stop after S seconds (wall clock)')
        launch.add_argument(
            '--compose',
            action='store_true',
            help="each vehicle's simulator, histogram, proximity, learner and avoidance nodes "
            'in one process, on one executor, still separate nodes (README)',
        )
        launch.add_argument('--log-dir', type=Path, help='folder for the per-process logs')
        launch.add_argument('--grace', type=_positive, help='seconds from SIGINT to SIGTERM')
        launch.add_argument(
            '--colour', '--color', choices=('auto', 'always', 'never'), default='auto'
        )
        launch.add_argument(
            '--print',
            dest='dry_run',
            action='store_true',
            help='print the commands, start nothing',
        )
        launch.add_argument(
            '--view',
            action='store_true',
            help='add the live view (process "view": Foxglove on ws port 8765, page on 8080)',
        )
    if 'view' in wanted:
        view = commands.add_parser(
            'view', help='live view of a running graph: Foxglove WebSocket + ground-station page'
        )
        view.add_argument('--host', default='127.0.0.1', help='bind address (0.0.0.0: all)')
        view.add_argument('--port', type=int, default=8765, help='Foxglove WebSocket port')
        view.add_argument('--http-port', type=int, default=8080, help='page port (-1: no page)')
        view.add_argument('--markers', action='store_true', help='also publish view/markers')
        view.add_argument(
            '--sim-time', action='store_true', help='use_sim_time (a simulated graph)'
        )
        view.add_argument('--ns', default='/', help="the graph's namespace (default /)")
    if 'run' in wanted:
        run = commands.add_parser('run', help='run one executable of a package (like ros2 run)')
        run.add_argument('package')
        run.add_argument('executable', nargs='?', help='omit to list the executables')
        run.add_argument('arguments', nargs=argparse.REMAINDER)
    if 'topic' in wanted:
        _add_topic_parsers(
            commands.add_parser('topic', help='topics (list/echo/hz/bw/info/type/find/pub)')
        )
    _add_graph_parsers(commands, wanted)
    if 'daemon' in wanted:
        daemon = commands.add_parser(
            'daemon', help="the discovery daemon of this ROS domain (as ros2's daemon)"
        )
        daemon_verbs = daemon.add_subparsers(dest='verb', metavar='VERB', required=True)
        daemon_verbs.add_parser('start', help='start it (the verbs also start it on first use)')
        daemon_verbs.add_parser('stop', help='stop it')
        daemon_verbs.add_parser('status', help='whether it runs (status 0) or not (1)')
    if 'interface' in wanted:
        _add_interface_parsers(commands.add_parser('interface', help='message and service types'))
    if 'bag' in wanted:
        add_bag_parsers(commands.add_parser('bag', help='MCAP bags (info/play/record)'))
    # The experiments keep their own argument parsers: everything after the verb goes there.
    for verb, text in EXPERIMENTS.items():
        if verb not in wanted:
            continue
        experiment = commands.add_parser(verb, help=text[1], add_help=False)
        experiment.add_argument('arguments', nargs=argparse.REMAINDER)
    return parser


# verb: (module, help) of the experiment commands
EXPERIMENTS = {
    'fly': ('closed_loop', 'closed-loop simulated flight over DDS with a report (the main job)'),
    'evaluate': ('offline_eval', 'all four learners over a recorded flight, without DDS'),
    'fly-in-process': ('inprocess_flight', 'the closed loop in one process, for fast tuning'),
    'rooms': ('room_suite', 'the Fig. 4 protocol in every simulated room, all learners'),
}


def _launch(args: argparse.Namespace) -> int:
    from delfly_bringup.compose import compose_graph
    from delfly_bringup.graph import (
        apply_overrides,
        find_graph,
        graph_arguments,
        installed_graphs,
        load_graph,
        parse_launch_arguments,
        show_arguments,
        start_fresh,
    )
    from delfly_bringup.launcher import Launcher, build_command

    if not args.graph:
        names = installed_graphs()
        print('\n'.join(names) if names else 'no installed graphs (is the workspace sourced?)')
        return 0 if names else EXIT_USAGE
    try:
        path = find_graph(args.graph)
        given = parse_launch_arguments(args.launch_arguments)
        if args.show_args:
            print(show_arguments(graph_arguments(path)), end='')
            return 0
        if args.ros_args is not None:
            given = _ros_args_namespace(path, given, args.ros_args)
        graph = load_graph(path, given)
        if args.view:  # before the overrides: --set view.port=... is for it
            add_view_process(graph)
        fresh = start_fresh(graph) if args.fresh else []
        apply_overrides(graph, args.assignments)
        if args.compose:
            graph = compose_graph(graph)
    except GraphError as exc:
        print(f'delfly launch: {exc}', file=sys.stderr)
        return EXIT_USAGE
    if args.grace:
        graph.grace_period = args.grace
    if args.fresh:
        what = ', '.join(fresh) or 'no node of this graph loads a model or a dictionary'
        print(f'delfly launch: --fresh: {what}', file=sys.stderr)
    colour = {'auto': None, 'always': True, 'never': False}[args.colour]
    launcher = Launcher(
        graph, log_dir=args.log_dir, colour=colour, duration=args.duration, progress=args.progress
    )
    if args.dry_run:  # nothing is written: the generated params files are shown instead
        for spec in graph.processes:
            files: dict[Path, str] = {}
            argv = build_command(spec, graph, launcher.log_dir / 'params', files)
            print(f'{spec.name}: {" ".join(argv)}')
            for path, text in files.items():
                print(f'  # {path} (written at launch):')
                print(''.join(f'  {line}\n' for line in text.splitlines()), end='')
        return 0
    return launcher.run()


def add_view_process(graph: Graph, parameters: dict[str, Any] | None = None) -> None:
    """Append the live view to a graph (`delfly launch --view`), in the graph's namespace."""
    from delfly_bringup.graph import parse_graph

    if any(spec.name == 'view' for spec in graph.processes):
        raise GraphError(str(graph.source), ["--view: the graph has a process named 'view'"])
    entry = {
        'name': 'view',
        'package': 'delfly_bringup',
        'executable': 'view_node',
        'required': False,  # a view that cannot serve (port in use) does not stop the flight
        'parameters': dict(parameters or {}),
    }
    data = {'namespace': graph.namespace, 'processes': [entry]}
    graph.processes.append(parse_graph(data, graph.source).processes[0])


def _view(args: argparse.Namespace) -> int:
    try:
        path = executable_path('delfly_bringup', 'view_node')
    except BringupError as exc:
        print(f'delfly view: {exc}', file=sys.stderr)
        return EXIT_USAGE
    parameters = {
        'host': args.host,
        'port': args.port,
        'http_port': args.http_port,
        'markers': 'true' if args.markers else 'false',
        'use_sim_time': 'true' if args.sim_time else 'false',
    }
    argv = [str(path), '--ros-args', '-r', f'__ns:={args.ns}']
    for name, value in parameters.items():
        argv += ['-p', f'{name}:={value}']
    try:
        os.execv(path, argv)
    except OSError as exc:
        print(f'delfly view: cannot execute {path}: {exc}', file=sys.stderr)
        return 1
    return 0  # not reached: execv replaced this process


ROS_ARG_FLAGS = (
    '-r',
    '--remap',
    '-p',
    '--param',
    '--params-file',
    '--log-level',
    '-e',
    '--enclave',
)


def _split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """The words of a `--ros-args` section (flag-value pairs, up to `--` or the first other
    word) apart from the rest of the command line."""
    cut = argv.index('--ros-args')
    rest, section = argv[:cut], []
    words = argv[cut + 1 :]
    while words and words[0] in ROS_ARG_FLAGS:
        section += words[:2]
        words = words[2:]
    if words[:1] == ['--']:
        words = words[1:]
    return rest + words, section


def _ros_args_namespace(path: Path, given: dict[str, str], ros_args: list[str]) -> dict[str, str]:
    """`--ros-args -r __ns:=/delfly1` (what ros2 users type) as the graph's namespace: the
    `namespace` launch argument when the graph declares one. Anything else is refused with
    a pointer to what does the job here."""
    from delfly_bringup.graph import load_graph

    words = list(ros_args)
    namespace = None
    problems = []
    while words:
        word = words.pop(0)
        if word in ('-r', '--remap') and words and words[0].startswith('__ns:='):
            namespace = words.pop(0).partition(':=')[2]
        else:
            value = words.pop(0) if words else ''
            problems.append(
                f'--ros-args {word} {value}: only -r __ns:=/NAMESPACE is taken here; use launch '
                'arguments (NAME:=VALUE, see --show-args) or --set PROCESS.PARAM=VALUE'
            )
    graph = load_graph(path, given)
    if namespace is not None and not any(a.name == 'namespace' for a in graph.arguments):
        problems.append(
            f"--ros-args -r __ns:={namespace}: {path.name} declares no 'namespace' argument "
            "(add one: arguments: {namespace: {default: ''}}, namespace: $(var namespace))"
        )
    if problems:
        raise GraphError('command line', problems)
    if namespace is not None:
        given = {**given, 'namespace': namespace}
    return given


def _run(args: argparse.Namespace) -> int:
    try:
        if not args.executable:
            for name in package_executables(args.package):
                print(name)
            return 0
        path = executable_path(args.package, args.executable)
    except BringupError as exc:
        print(f'delfly run: {exc}', file=sys.stderr)
        return EXIT_USAGE
    arguments = args.arguments[1:] if args.arguments[:1] == ['--'] else args.arguments
    try:
        os.execv(path, [str(path), *arguments])
    except OSError as exc:
        print(f'delfly run: cannot execute {path}: {exc}', file=sys.stderr)
        return 1
    return 0  # not reached: execv replaced this process


def main(argv: list[str] | None = None) -> int:
    """Entry point of `delfly`; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in EXPERIMENTS:
        # Their own parsers take every argument after the verb (--help included).
        from importlib import import_module

        from delfly_ssl_learner.core.errors import ConfigurationError

        module = import_module(f'delfly_bringup.experiments.{EXPERIMENTS[argv[0]][0]}')
        try:
            status: int = module.main(argv[1:])
            return status
        except ConfigurationError as exc:  # e.g. --learner bogus: a reason, no traceback
            print(f'delfly {argv[0]}: {exc}', file=sys.stderr)
            return EXIT_USAGE
    ros_args = None
    if argv[:1] == ['launch'] and '--ros-args' in argv:  # ros2 launch users' habit
        argv, ros_args = _split_ros_args(argv)
    partial = (
        argv[:1] if argv[:1] and argv[0] in COMMANDS and '_ARGCOMPLETE' not in os.environ else []
    )
    parser = build_parser(partial[0] if partial else None)
    _autocomplete(parser)
    args, extra = parser.parse_known_args(argv)
    if extra and args.command == 'launch' and all(':=' in word for word in extra):
        # launch arguments after an option (`--view rate:=2.0`): argparse takes positionals
        # only in one run, before the first option
        args.launch_arguments += extra
    elif extra:  # what argparse would report with the top-level usage: the verb's own instead
        verb_parser(parser, args).error(f'unrecognized arguments: {" ".join(extra)}')
    args.ros_args = ros_args
    if args.command == 'launch':
        return _launch(args)
    if args.command == 'run':
        return _run(args)
    if args.command == 'view':
        return _view(args)
    if args.command == 'interface':
        from delfly_bringup.cli.interface import run_interface_command

        return run_interface_command(args)
    if args.command == 'bag':
        return run_bag_command(args)
    if args.command == 'daemon':
        return _daemon(args)
    if args.command == 'topic':
        from delfly_bringup.cli.topic import run_topic_command  # rclpy only here

        return run_topic_command(args)
    from delfly_bringup.cli.graph_verbs import run_graph_command  # rclpy only here

    return run_graph_command(args)


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:  # noqa: SLF001 - argparse keeps its subparsers only there
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            return dict(action.choices)
    return {}


def verb_parser(
    parser: argparse.ArgumentParser, args: argparse.Namespace
) -> argparse.ArgumentParser:
    """The parser of the verb the command line chose (`delfly topic echo`), for its usage."""
    found = parser
    for key in ('command', 'verb'):
        chosen = _subparsers(found).get(getattr(args, key, None) or '')
        if chosen is None:
            break
        found = chosen
    return found


def _daemon(args: argparse.Namespace) -> int:
    """`delfly daemon start|stop|status`, in ros2 daemon's words."""
    from delfly_bringup.cli import daemon_client

    try:
        if args.verb == 'start':
            _, started = daemon_client.start()
            print('The daemon has been started' if started else 'The daemon is already running')
            return 0
        if args.verb == 'stop':
            stopped = daemon_client.stop()
            print('The daemon has been stopped' if stopped else 'The daemon is not running')
            return 0
        found = daemon_client.status()
    except daemon_client.DaemonError as exc:
        print(f'delfly daemon {args.verb}: {exc}', file=sys.stderr)
        return 1
    if found is None:
        print('The daemon is not running')
        return 1
    print(
        f'The daemon is running (pid {found["pid"]}, ROS_DOMAIN_ID {found["domain"]}, '
        f'up {found["age"]:.0f} s, {daemon_client.socket_path()})'
    )
    return 0


def _autocomplete(parser: argparse.ArgumentParser) -> None:
    """Shell completion through argcomplete (only active when the shell asks for it:
    `eval "$(register-python-argcomplete delfly)"` in bash or zsh, see the README)."""
    if '_ARGCOMPLETE' not in os.environ:
        return
    try:
        import argcomplete
    except ImportError:
        return
    argcomplete.autocomplete(parser)
