"""The main job: a closed-loop simulated flight with learning throughout, then a report.

The graph `closed_loop_flight.yaml` runs as separate processes over DDS: the textured-room
simulator (it drives /clock), histogram, proximity, learner and avoidance nodes, and a
recorder. Vision-based avoidance switches on at `--vision-from` seconds of sim time; before
that the controller only turns away at near collisions, as the paper's Fig. 6 flight.
In lockstep (the default, docs/lockstep.md) the simulator steps a frame only once the graph
has answered the last one, so a seed flies the same on any load, and the same as the
in-process loop. Progress is printed every `--progress-every` sim seconds from
`learner/status`. When the simulator ends the flight, the graph stops and the recorded MCAP
becomes the report:

    tools/fly                         # 600 s, vision from 300 s, reports/flight-<time>/
    tools/fly --duration 120 --vision-from 60 --disturbances --output /tmp/f1
    tools/fly --trouble real          # a real camera's and range sensor's troubles
    tools/fly --room my_lab.yaml      # a room file: its size, textures and furniture
    tools/fly --free-running          # not in lockstep: the graph's lag as a vehicle meets it
    tools/fly --second-flight         # a training flight, then one from its model (Fig. 6)
    tools/fly --vision-from 0         # vision from the first frame, learning throughout
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import shutil
import sys
import threading
import time
from pathlib import Path
from typing import Any

from delfly_ssl_learner.core.learners import LEARNER_KINDS

from delfly_bringup.errors import BringupError, GraphError
from delfly_bringup.experiments.flight_log import FlightLogError, FlightLogReader
from delfly_bringup.experiments.operating_point import paper_parameters
from delfly_bringup.experiments.report import write_report
from delfly_bringup.graph import apply_overrides, find_graph, load_graph
from delfly_bringup.launcher import Launcher

# The real flights' disturbances (paper §VI): altitude variation, heading disturbances,
# platform vibration; plus sensor noise on the images.
DISTURBANCES = {
    'altitude_std': 0.15,
    'heading_noise_std': 0.05,
    'vibration_std_deg': 2.0,
    'image_noise_std': 6.0,
}


# The lockstep graph (docs/lockstep.md): the simulator waits for the controller's answer to
# each frame, which waits for the range chain's and the vision chain's answers to it.
LOCKSTEP_PROCESSES = ('sim', 'histogram', 'proximity', 'learner', 'avoidance')
LOCKSTEP_ASSIGNMENTS = [f'{process}.lockstep=true' for process in LOCKSTEP_PROCESSES]


class FlightError(BringupError, RuntimeError):
    """The flight could not be flown or reported."""


def parse_arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog='tools/fly', description=__doc__.split('\n\n')[0].replace('\n', ' ')
    )
    parser.add_argument('--duration', type=float, default=600.0, help='sim seconds (600)')
    parser.add_argument(
        '--vision-from',
        type=float,
        default=None,
        help='sim s; -1: proximity only (default: half the duration, 300 of 600)',
    )
    parser.add_argument('--learner', default='knn_clustered', choices=LEARNER_KINDS)
    parser.add_argument('--seed', type=int, default=1, help='simulator seed (1)')
    add_room_argument(parser)
    parser.add_argument('--disturbances', action='store_true', help='real-flight disturbances')
    add_trouble_argument(parser)
    parser.add_argument(
        '--real-time-factor',
        type=float,
        default=4.0,
        help='sim speed vs wall clock (4); 0 (lockstep only): as fast as the graph answers',
    )
    pacing = parser.add_mutually_exclusive_group()
    pacing.add_argument(
        '--lockstep',
        dest='lockstep',
        action='store_true',
        default=True,
        help='(the default) the simulator steps a frame only once the graph has answered the '
        'last one (docs/lockstep.md): a seed flies the same on a quiet or a loaded machine, '
        'and the same as `delfly fly-in-process`',
    )
    pacing.add_argument(
        '--free-running',
        dest='lockstep',
        action='store_false',
        help="the simulator runs at the real-time factor whatever the graph's lag, as a real "
        'vehicle meets it (frames dropped under load, commands a frame late)',
    )
    parser.add_argument('--output', type=Path, default=None, help='report folder (new)')
    parser.add_argument(
        '--model-directory',
        type=Path,
        help='go on from the models and dictionary in this folder, and save there (default: '
        "the flight's own model/ folder, so every flight starts from nothing)",
    )
    parser.add_argument(
        '--fresh',
        action='store_true',
        help='with --model-directory: start from nothing there (no model loaded, a new '
        'dictionary); without it every flight is fresh anyway',
    )
    parser.add_argument(
        '--second-flight',
        action='store_true',
        help="the paper's real-flight protocol: this flight as training (in training/), then a "
        'second one in the same room (another seed) from its model and dictionary, steering '
        'by vision from the first frame (in second_flight/, the report that counts)',
    )
    parser.add_argument('--graph', default='closed_loop_flight.yaml', help='graph file')
    parser.add_argument('--progress-every', type=float, default=30.0, help='sim s (30)')
    parser.add_argument('--set', action='append', default=[], help='extra process.param=value')
    parser.add_argument(
        '--paper-defaults',
        action='store_true',
        help="the paper's settings (R = 24 raw textons, 10 x 7 patches, 1.2 m, every trigger "
        'learned from) instead of the defaults (docs/defaults.md)',
    )
    args = parser.parse_args(argv)
    if not (args.duration > 0 and math.isfinite(args.duration)):
        parser.error('--duration must be > 0')
    if args.vision_from is None:
        args.vision_from = args.duration / 2
    if args.vision_from >= args.duration:
        parser.error('--vision-from must be below --duration (or -1 for never)')
    if not math.isfinite(args.real_time_factor) or (
        args.real_time_factor <= 0 and not args.lockstep
    ):
        parser.error('--real-time-factor must be > 0 (or 0 in lockstep, without --free-running)')
    args.real_time_factor = max(args.real_time_factor, 0.0)
    if args.second_flight and (args.model_directory is not None or args.fresh):
        parser.error('--second-flight makes its own model folder: no --model-directory/--fresh')
    args.trouble = parse_trouble(parser, args.trouble)
    args.room = parse_room(parser, args.room)
    return args


def add_room_argument(parser: argparse.ArgumentParser) -> None:
    """`--room FILE|NAME`: a room file (sim/room_file.py) or a named room (sim/rooms.py)."""
    from delfly_sim_bridge.sim.rooms import ROOMS

    parser.add_argument(
        '--room',
        default='',
        metavar='FILE|NAME',
        help='fly in a room file (YAML: size, textures, boxes and pillars; the example: '
        'share/delfly_sim_bridge/config/rooms/furnished_lab.yaml) or a named room '
        f"({', '.join(ROOMS)}); default: the graph's room (paper)",
    )


def parse_room(parser: argparse.ArgumentParser, spec: str) -> str:
    """A --room checked before anything starts: a room file as an absolute path (the nodes
    run elsewhere), a name as it is; a parser error naming what is wrong."""
    from delfly_sim_bridge.sim.config import SimConfigError
    from delfly_sim_bridge.sim.room_file import is_room_file, resolve_room

    if not spec:
        return ''
    try:
        resolve_room(spec)
    except SimConfigError as exc:
        parser.error(f'--room: {exc}')
    return str(Path(spec).expanduser().resolve()) if is_room_file(spec) else spec


def room_assignments(spec: str, process: str = 'sim') -> list[str]:
    """--set assignments of a checked --room for the simulator process."""
    from delfly_sim_bridge.sim.room_file import is_room_file

    if not spec:
        return []
    return [f'{process}.room_file={spec}' if is_room_file(spec) else f'{process}.room={spec}']


def add_trouble_argument(parser: argparse.ArgumentParser, default: str = '') -> None:
    """`--trouble NAME[,NAME...]`: the simulator's troubles (delfly_sim_bridge.sim.troubles),
    the same option for every tool that flies."""
    from delfly_sim_bridge.sim.troubles import MIXES, TROUBLES

    parser.add_argument(
        '--trouble',
        default=default,
        metavar='NAME[,NAME...]',
        help='troubles of a real camera and range sensor: '
        f'{", ".join([*MIXES, *TROUBLES])}, none (real: the realistic mix of all but tof; '
        f'default: {default or "none"})',
    )


def parse_trouble(parser: argparse.ArgumentParser, spec: str) -> tuple[str, ...]:
    """The single troubles a --trouble spec names; a parser error for an unknown one."""
    from delfly_sim_bridge.sim.config import SimConfigError
    from delfly_sim_bridge.sim.troubles import trouble_names

    try:
        return trouble_names(spec)
    except SimConfigError as exc:
        parser.error(f'--trouble: {exc}')


def default_output() -> Path:
    stamp = dt.datetime.now(dt.UTC).strftime('%Y%m%d-%H%M%S')
    return Path('reports') / f'flight-{stamp}'


def overrides_for(args: argparse.Namespace, output: Path) -> list[str]:
    """--set assignments that turn the graph into this flight."""
    assignments = [
        f'sim.max_sim_time={float(args.duration)}',
        f'sim.real_time_factor={float(args.real_time_factor)}',
        f'sim.seed={int(args.seed)}',
        # The evasive turns' random side from the flight's seed too, as in the in-process loop.
        f'avoidance.seed={int(args.seed)}',
        f'avoidance.vision_start_time={float(args.vision_from)}',
        'avoidance.vision_start_reference=clock',
        f'learner.learner={args.learner}',
        f'record.output={output / "flight"}',
    ]
    assignments += room_assignments(getattr(args, 'room', ''))
    if getattr(args, 'lockstep', False):
        assignments += LOCKSTEP_ASSIGNMENTS
    models = getattr(args, 'model_directory', None)
    # The dictionary is learned in flight (the histogram node's default) and saved beside
    # the model: in this flight's own folder (a new room, a new dictionary, a new model), or
    # in --model-directory, to go on from the flights before.
    folder = models.expanduser().resolve() if models is not None else output / 'model'
    assignments += [
        f'learner.model_directory={folder}',
        f'histogram.dictionary_directory={folder}',
    ]
    if models is None or getattr(args, 'fresh', False):
        assignments += ['learner.autoload=false', 'histogram.relearn_dictionary=true']
    if args.paper_defaults:
        for process, values in paper_parameters().items():
            assignments += [f'{process}.{name}={value}' for name, value in values.items()]
    if args.disturbances:
        assignments += [f'sim.{name}={value}' for name, value in DISTURBANCES.items()]
    if args.trouble:
        from delfly_sim_bridge.sim.troubles import trouble_values

        assignments += [f'sim.{k}={v}' for k, v in trouble_values(args.trouble).items()]
    return assignments + list(args.set)


class ProgressMonitor:
    """Watches /clock and learner/status in this process and prints a line now and then."""

    def __init__(self, namespace: str, every: float, duration: float) -> None:
        import rclpy
        from delfly_runtime.qos import RELIABLE, STATUS
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock

        from delfly_ssl_msgs.msg import LearnerStatus, NearCollision

        self.context = Context()
        # Ctrl-C belongs to the flight (stop the graph, then report), not to rclpy.
        rclpy.init(context=self.context, args=[], signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(
            'fly_progress',
            namespace=namespace,
            context=self.context,
            start_parameter_services=False,
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.sim_time = 0.0
        self.status: Any = None
        self.every = every
        self.duration = duration
        self._next = every
        self._started = time.monotonic()

        self.node.create_subscription(
            Clock,
            '/clock',
            self._on_clock,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT),
        )
        self.node.create_subscription(LearnerStatus, 'learner/status', self._on_status, STATUS)
        # Every near collision of the flight; learner/status counts those of its model, which
        # begin once the in-flight dictionary is frozen (the first 30 s have none).
        self.near_collisions = 0
        self.node.create_subscription(
            NearCollision, 'near_collision', self._on_near_collision, RELIABLE
        )

    def _on_clock(self, msg: Any) -> None:
        self.sim_time = msg.clock.sec + msg.clock.nanosec * 1e-9
        if self.sim_time >= self._next:
            self._next += self.every
            self.report()

    def _on_status(self, msg: Any) -> None:
        self.status = msg

    def _on_near_collision(self, _msg: Any) -> None:
        self.near_collisions += 1

    def report(self) -> None:
        wall = time.monotonic() - self._started
        line = f'[fly] t = {self.sim_time:6.1f} / {self.duration:g} s sim ({wall:5.1f} s wall)'
        if self.status is not None:
            r = self.status.correlation
            line += (
                f'  samples {self.status.training_samples:4d}/{self.status.capacity}'
                f'  near collisions {self.status.near_collisions:3d} learned of '
                f'{self.near_collisions:3d}'
            )
            line += f'  r = {r:.2f}' if math.isfinite(r) else '  r = n/a'
        print(line, flush=True)

    def spin_once(self) -> None:
        self.executor.spin_once(timeout_sec=0.1)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        from rclpy.utilities import try_shutdown

        try_shutdown(context=self.context)


# The second flight's seed: another flight in the same room than the training flight's.
SECOND_FLIGHT_SEED_OFFSET = 1000
TRAINING, SECOND = 'training', 'second_flight'


def fly_second_flight(args: argparse.Namespace) -> dict[str, Any]:
    """The paper's real-flight protocol: a training flight, then a second flight that starts
    from its model and dictionary (a copy of its model folder) and steers by vision from the
    first frame. Returns the second flight's summary, which names the training flight's."""
    output = (args.output or default_output()).resolve()
    if output.exists() and any(output.iterdir()):
        raise FlightError(f'{output} exists and is not empty: choose another --output')
    training = argparse.Namespace(**{**vars(args), 'output': output / TRAINING})
    first = fly(training)
    models = output / SECOND / 'model'
    shutil.copytree(output / TRAINING / 'model', models)
    second = argparse.Namespace(
        **{
            **vars(args),
            'output': output / SECOND,
            'vision_from': 0.0,
            'seed': args.seed + SECOND_FLIGHT_SEED_OFFSET,
            'model_directory': models,
            'fresh': False,
        }
    )
    args.output = second.output  # main() marks it if the second flight cannot be reported
    print("[fly] second flight: from the training flight's model, vision from the start")
    keys = ('final_correlation', 'training_samples', 'wall_contacts', 'near_collisions_total')
    return fly(
        second,
        protocol={
            'protocol': 'second flight (a training flight, then this one from its model)',
            'training_flight': {
                'report_folder': str(output / TRAINING),
                **{key: first.get(key) for key in keys},
                'wall_contacts_after_switch': (first.get('wall_contacts') or 0)
                - (first.get('wall_contacts_before_switch') or 0),
            },
        },
    )


def fly(args: argparse.Namespace, protocol: dict[str, Any] | None = None) -> dict[str, Any]:
    """Fly, record and report (`protocol`: what the report says about the flights before
    this one); returns the summary."""
    output = (args.output or default_output()).resolve()
    models = getattr(args, 'model_directory', None)
    # Empty, or holding only the model folder this flight goes on from (a second flight's).
    if output.exists() and any(entry != models for entry in output.iterdir()):
        raise FlightError(f'{output} exists and is not empty: choose another --output')
    try:
        graph = load_graph(find_graph(args.graph))
    except BringupError as exc:
        raise FlightError(str(exc)) from exc
    try:  # every --set checked against the node tables before anything is made or started
        apply_overrides(graph, overrides_for(args, output))
    except GraphError as exc:
        raise FlightError('\n'.join(exc.problems)) from exc
    output.mkdir(parents=True, exist_ok=True)
    args.output = output  # main() marks it if the flight cannot be reported
    vision = args.vision_from if args.vision_from >= 0 else None
    switch = f'from {vision:g} s' if vision is not None else 'off'
    # The wall time a flight takes: at the real-time factor, or (lockstep, as fast as the
    # graph answers) guessed as at least real time.
    pace = args.real_time_factor if args.real_time_factor > 0 else 1.0
    print(
        f'[fly] {args.duration:g} s simulated flight, {args.learner}, vision avoidance {switch}'
        f'{", room " + args.room if args.room else ""}'
        f'{", real-flight disturbances" if args.disturbances else ""}'
        f'{", troubles: " + ", ".join(args.trouble) if args.trouble else ""}'
        f'{", lockstep" if args.lockstep else ", free-running"}; '
        f'{"at most" if args.real_time_factor <= 0 else "about"} '
        f'{args.duration / pace:.0f} s of wall time',
        flush=True,
    )
    print(f'[fly] node logs: {output / "logs"}', flush=True)
    (output / 'logs').mkdir(exist_ok=True)
    with open(output / 'logs' / 'graph.log', 'w', encoding='utf-8') as graph_log:
        # Generous: the flight ends itself; this only guards against a stalled clock.
        launcher = Launcher(
            graph,
            log_dir=output / 'logs',
            output=graph_log,
            colour=False,
            duration=args.duration / pace * 3 + 120,
        )
        result: dict[str, int] = {}
        thread = threading.Thread(
            target=lambda: result.setdefault('status', launcher.run(False)), daemon=True
        )
        monitor = ProgressMonitor(graph.namespace, args.progress_every, args.duration)
        thread.start()
        try:
            while thread.is_alive():
                monitor.spin_once()
        except KeyboardInterrupt:
            print('[fly] interrupted: stopping the graph (the report covers what was flown)')
            launcher.request_stop('interrupted')
            thread.join()
        finally:
            monitor.close()
    status = result.get('status', 1)
    if status != 0:
        tail = (output / 'logs' / 'graph.log').read_text(errors='replace').splitlines()[-15:]
        print('\n'.join(tail), file=sys.stderr)
        raise FlightError(f'the graph ended with status {status}; logs in {output / "logs"}')
    print('[fly] flight over; writing the report', flush=True)
    try:
        log = FlightLogReader(output / 'flight').read()
    except FlightLogError as exc:
        raise FlightError(f'the recorded flight cannot be read: {exc}') from exc
    if not len(log.ground_truth):
        raise FlightError(f'{output / "flight"} holds no ground truth: nothing to report')
    if not log.estimates:
        raise FlightError(
            f'the learner published no estimates: see {output / "logs" / "learner.log"}'
        )
    return write_report(
        log,
        output,
        switch_time=vision,
        troubles=args.trouble,
        extra={
            'seed': args.seed,
            'room': getattr(args, 'room', '') or 'paper',
            'settings': paper_parameters() if args.paper_defaults else 'the defaults',
            'dictionary': log.dictionary,
            'disturbances': DISTURBANCES if args.disturbances else None,
            'real_time_factor': args.real_time_factor,
            'lockstep': bool(getattr(args, 'lockstep', False)),
            'report_folder': str(output),
            **(protocol or {}),
        },
    )


INCOMPLETE = 'INCOMPLETE.txt'


def mark_incomplete(output: Path | None, reason: str) -> Path | None:
    """A report folder the flight could not finish says so in INCOMPLETE.txt (its logs and
    recording stay for a look); one it left empty is removed. Returns the file written."""
    if output is None or not output.is_dir() or (output / 'summary.json').exists():
        return None
    if not any(output.iterdir()):
        output.rmdir()
        return None
    marker = output / INCOMPLETE
    marker.write_text(
        'This flight has no report: it could not be finished.\n\n'
        f'{reason}\n\nThe node logs are in logs/ (graph.log: the launcher).\n',
        encoding='utf-8',
    )
    return marker


def main(argv: list[str] | None = None) -> int:
    """Command line of the main job."""
    args = parse_arguments(argv)
    try:
        summary = fly_second_flight(args) if args.second_flight else fly(args)
    except FlightError as exc:
        print(f'[fly] error: {exc}', file=sys.stderr)
        marked = mark_incomplete(args.output, str(exc))
        if marked is not None:
            print(f'[fly] no report: {marked} says why', file=sys.stderr)
        return 1
    keys = (
        'final_correlation',
        'final_correlation_filtered',
        'training_samples',
        'near_collisions_per_minute_before',
        'near_collisions_per_minute_after',
        'near_collision_reduction',
        'near_collisions_per_minute',
        'wall_contacts',
        'wall_contacts_before_switch',
        'estimate_age_ms_mean',
        'estimate_age_ms_max',
        'lockstep_timeouts',
        'lockstep_wait_ms_mean',
    )
    print(json.dumps({k: summary[k] for k in keys if k in summary}, indent=2))
    if summary.get('near_collisions_after_switch') == 0:
        print('[fly] no near collisions at all after the vision switch')
    print(f'[fly] report: {summary["report_folder"]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
