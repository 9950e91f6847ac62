"""Argument parsing of `delfly`; launch and run never import rclpy, so they start fast.

    delfly launch GRAPH.yaml [--set proc.param=value ...] [--duration S] [--log-dir DIR] [--view]
    delfly view [--port 8765] [--http-port 8080] [--host H] [--markers] [--sim-time] [--ns NS]
    delfly run PACKAGE EXECUTABLE [args...]
    delfly topic list [-t]
    delfly topic echo TOPIC [--type pkg/msg/Type] [--once] [--count N] [--no-arr]
    delfly topic hz TOPIC [--window N]
    delfly topic info TOPIC [-v]
    delfly fly [--duration S] [--vision-from S] [--output DIR] ...   (the main job; --help)
    delfly evaluate BAG [--held-out BAG2] [--model FILE] [--output DIR] ...   (--help)
    delfly fly-in-process --output DIR [--autopilot] [--set group.name=value] ...
    delfly rooms [--role reporting|choosing|all] [--rooms NAME ...] [--cache DIR] ...

Exit status: 0 fine, 1 the run failed, 2 bad usage or an invalid graph.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from delfly_ssl_learner.bringup import (
    BringupError,
    GraphError,
    Launcher,
    apply_overrides,
    build_command,
    executable_path,
    find_graph,
    installed_graphs,
    load_graph,
    package_executables,
)
from delfly_ssl_learner.bringup.graph import Graph, parse_graph

EXIT_USAGE = 2


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f'{text}: must be > 0')
    return value


def _add_topic_parsers(topic: argparse.ArgumentParser) -> None:
    verbs = topic.add_subparsers(dest='verb', metavar='VERB', required=True)
    discovery = argparse.ArgumentParser(add_help=False)
    discovery.add_argument(
        '--spin-time',
        type=_positive,
        default=2.0,
        help='seconds to wait for discovery (default 2; there is no daemon to ask)',
    )
    listing = verbs.add_parser('list', parents=[discovery], help='topics of the graph')
    listing.add_argument('-t', '--show-types', action='store_true', help='print types too')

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
    echo.add_argument('--once', action='store_true', help='print one message and exit')
    echo.add_argument('--count', type=int, help='exit after N messages')
    echo.add_argument('--no-arr', action='store_true', help='print array lengths, not values')
    echo.add_argument(
        '--max-items', type=int, default=16, help='array items shown before ... (default 16)'
    )
    hz = verbs.add_parser('hz', parents=[subscribe], help='message rate (wall clock)')
    hz.add_argument('--window', type=int, default=10000, help='periods in the statistics')
    hz.add_argument('--count', type=int, help='exit after N reports (one a second)')
    info = verbs.add_parser('info', parents=[discovery], help='type and endpoint counts')
    info.add_argument('topic')
    info.add_argument('-v', '--verbose', action='store_true', help='list endpoints and QoS')


def build_parser() -> argparse.ArgumentParser:
    """The parser of the whole command (also used by the tests)."""
    parser = argparse.ArgumentParser(
        prog='delfly', description='delfly-ssl tools: launch graphs, run nodes, inspect topics'
    )
    commands = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    launch = commands.add_parser('launch', help='start a graph of processes from a YAML file')
    launch.add_argument(
        'graph',
        nargs='?',
        help='graph file, or a name in share/delfly_ssl_learner/graphs (omit: list those)',
    )
    launch.add_argument(
        '--set',
        dest='assignments',
        action='append',
        default=[],
        metavar='PROC.PARAM=VALUE',
        help='override a parameter of one process (value parsed as YAML); repeatable',
    )
    launch.add_argument('--duration', type=_positive, help='stop after S seconds (wall clock)')
    launch.add_argument('--log-dir', type=Path, help='folder for the per-process logs')
    launch.add_argument('--grace', type=_positive, help='seconds from SIGINT to SIGTERM')
    launch.add_argument('--colour', '--color', choices=('auto', 'always', 'never'), default='auto')
    launch.add_argument(
        '--print', dest='dry_run', action='store_true', help='print the commands, start nothing'
    )
    launch.add_argument(
        '--view',
        action='store_true',
        help='add the live view (process "view": Foxglove on ws port 8765, page on 8080)',
    )
    view = commands.add_parser(
        'view', help='live view of a running graph: Foxglove WebSocket + ground-station page'
    )
    view.add_argument('--host', default='127.0.0.1', help='bind address (0.0.0.0: all)')
    view.add_argument('--port', type=int, default=8765, help='Foxglove WebSocket port')
    view.add_argument('--http-port', type=int, default=8080, help='page port (-1: no page)')
    view.add_argument('--markers', action='store_true', help='also publish view/markers')
    view.add_argument('--sim-time', action='store_true', help='use_sim_time (a simulated graph)')
    view.add_argument('--ns', default='/', help="the graph's namespace (default /)")
    run = commands.add_parser('run', help='run one executable of a package (like ros2 run)')
    run.add_argument('package')
    run.add_argument('executable', nargs='?', help='omit to list the executables')
    run.add_argument('arguments', nargs=argparse.REMAINDER)
    _add_topic_parsers(commands.add_parser('topic', help='inspect topics (list/echo/hz/info)'))
    # The experiments keep their own argument parsers: everything after the verb goes there.
    for verb, text in EXPERIMENTS.items():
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
    if not args.graph:
        names = installed_graphs()
        print('\n'.join(names) if names else 'no installed graphs (is the workspace sourced?)')
        return 0 if names else EXIT_USAGE
    try:
        graph = load_graph(find_graph(args.graph))
        apply_overrides(graph, args.assignments)
    except GraphError as exc:
        print(f'delfly launch: {exc}', file=sys.stderr)
        return EXIT_USAGE
    if args.grace:
        graph.grace_period = args.grace
    if args.view:
        try:
            add_view_process(graph)
        except GraphError as exc:
            print(f'delfly launch: {exc}', file=sys.stderr)
            return EXIT_USAGE
    colour = {'auto': None, 'always': True, 'never': False}[args.colour]
    launcher = Launcher(graph, log_dir=args.log_dir, colour=colour, duration=args.duration)
    if args.dry_run:
        for spec in graph.processes:
            argv = build_command(spec, graph, launcher.log_dir / 'params')
            print(f'{spec.name}: {" ".join(argv)}')
        return 0
    return launcher.run()


def add_view_process(graph: Graph, parameters: dict | None = None) -> None:
    """Append the live view to a graph (`delfly launch --view`), in the graph's namespace."""
    if any(spec.name == 'view' for spec in graph.processes):
        raise GraphError(str(graph.source), ["--view: the graph has a process named 'view'"])
    entry = {
        'name': 'view',
        'package': 'delfly_ssl_learner',
        'executable': 'view_node',
        'required': False,  # a view that cannot serve (port in use) does not stop the flight
        'parameters': dict(parameters or {}),
    }
    data = {'namespace': graph.namespace, 'processes': [entry]}
    graph.processes.append(parse_graph(data, graph.source).processes[0])


def _view(args: argparse.Namespace) -> int:
    try:
        path = executable_path('delfly_ssl_learner', 'view_node')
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

        module = import_module(f'delfly_ssl_learner.experiments.{EXPERIMENTS[argv[0]][0]}')
        return module.main(argv[1:])
    args = build_parser().parse_args(argv)
    if args.command == 'launch':
        return _launch(args)
    if args.command == 'run':
        return _run(args)
    if args.command == 'view':
        return _view(args)
    from delfly_ssl_learner.cli.topic import run_topic_command  # rclpy only here

    return run_topic_command(args)
