"""The closed loop in one process: simulator, histograms, learner, proximity trigger and
avoidance controller stepped together, with no DDS in between.

The same core objects the nodes wrap, wired the way the graph wires them, one frame at a
time: it flies a 600 s experiment in well under a minute, deterministically, so learners and
controller parameters can be compared and tuned quickly. The live graph (tools/fly) differs
only in message latency and scheduling. Results are written like the main job's report.

    python -m delfly_bringup.experiments.inprocess_flight --output /tmp/f --vision-from 300
    python -m delfly_bringup.experiments.inprocess_flight --vision-from -1 \
        --set avoidance.evasive_turn_rate=3.0 --output /tmp/g
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from delfly_ssl_learner.core.avoidance import AvoidanceConfig, AvoidanceController
from delfly_ssl_learner.core.estimates import RegionEstimate
from delfly_ssl_learner.core.histogram import DEFAULT_GRID
from delfly_ssl_learner.core.in_flight import InFlightDictionary
from delfly_ssl_learner.core.online import OnlineConfig, OnlineSelfSupervisedLearner
from delfly_ssl_learner.core.pipeline import (
    Describer,
    GroundTruth,
    ImageFrame,
    Odometry,
    Pipeline,
    RangeReading,
)
from delfly_ssl_learner.core.proximity import NearCollisionDetector
from delfly_ssl_learner.core.textons import InFlightSettings, TextonDictionary, load_dictionary

from delfly_bringup.assignments import AssignmentError, Table, dataclass_table, parse_and_check
from delfly_bringup.experiments.closed_loop import (
    DISTURBANCES,
    add_trouble_argument,
    parse_trouble,
)
from delfly_bringup.experiments.flight_log import ContactEvent, FlightLog
from delfly_bringup.experiments.operating_point import paper_online, paper_parameters
from delfly_bringup.experiments.report import write_report


@dataclass
class LoopSettings:
    """Everything one in-process flight needs."""

    duration: float = 600.0
    vision_from: float | None = 300.0
    seed: int = 1
    disturbances: bool = False
    troubles: tuple[str, ...] = ()  # the simulator's troubles (sim/troubles.py names)
    autopilot: bool = False  # True: the simulator's data-collection autopilot flies, no controller
    paper_defaults: bool = False  # True: the paper's settings (operating_point.py)
    dictionary: Path | None = None  # None: learned in flight, as the histogram node's default
    sim: dict[str, Any] = field(default_factory=dict)
    histogram: dict[str, Any] = field(default_factory=dict)  # histogram node parameter names
    avoidance: dict[str, Any] = field(default_factory=dict)
    online: dict[str, Any] = field(default_factory=dict)
    proximity: dict[str, Any] = field(default_factory=dict)


def as_sent(describe: Describer) -> Describer:
    """A describer whose histograms are rounded to float32, as textons/histograms carries
    them to the learner node."""

    def described(stamp: float, image: np.ndarray, encoding: str = 'rgb8') -> Any:
        frame = describe(stamp, image, encoding)
        if frame is None:
            return None
        rounded = {
            region: np.asarray(bins, dtype=np.float32).astype(np.float64)
            for region, bins in frame.histograms.items()
        }
        return replace(frame, histograms=rounded)

    return described


def float32_estimate(estimate: RegionEstimate) -> RegionEstimate:
    """An estimate as the avoidance node reads it from a DistanceEstimate (float32)."""
    return replace(
        estimate,
        distance=float(np.float32(estimate.distance)),
        distance_filtered=float(np.float32(estimate.distance_filtered)),
        spread=float(np.float32(estimate.spread)),
    )


@dataclass
class Retained:
    """What a flight leaves the next one, as the nodes keep it in the model folder: the
    trained learner and the frozen dictionary (the paper's second flight starts from them)."""

    online: OnlineSelfSupervisedLearner
    dictionary: TextonDictionary


def fly_in_process(
    settings: LoopSettings, progress: Any = None, retained: Retained | None = None
) -> FlightLog:
    """Fly the closed loop; returns the flight as a FlightLog (as if read from a bag)."""
    return fly_keeping(settings, progress, retained)[0]


def fly_keeping(
    settings: LoopSettings, progress: Any = None, retained: Retained | None = None
) -> tuple[FlightLog, Retained | None]:
    """Fly the closed loop, from what an earlier flight `retained` (its learner goes on
    learning; its stamps start again, which clears the learner's buffers, not its model);
    returns the flight and what it retains (None: no dictionary was frozen)."""
    from delfly_sim_bridge.sim.config import SimConfig
    from delfly_sim_bridge.sim.simulator import Simulator
    from delfly_sim_bridge.sim.troubles import trouble_values

    sim_values = dict(DISTURBANCES if settings.disturbances else {})
    sim_values.update(trouble_values(settings.troubles))
    sim_values.update(settings.sim)
    sim = Simulator(SimConfig.from_dict(sim_values) if sim_values else None, settings.seed)
    point = paper_parameters() if settings.paper_defaults else {}
    histogram = {**point.get('histogram', {}), **settings.histogram}
    grid = None
    if 'grid_columns' in histogram or 'grid_rows' in histogram:
        grid = (
            histogram.get('grid_columns', DEFAULT_GRID[0]),
            histogram.get('grid_rows', DEFAULT_GRID[1]),
        )
    # The histogram node's path: the first seconds of images make the dictionary (or a file's
    # dictionary from the start); frames before it is frozen get no histograms.
    extractor_options: dict[str, Any] = {'grid': grid} if grid else {}
    given = load_dictionary(settings.dictionary) if settings.dictionary else None
    stream = InFlightDictionary(
        InFlightSettings.from_parameters(histogram),
        dictionary=retained.dictionary if retained is not None else given,
        **extractor_options,
    )
    paper = paper_online() if settings.paper_defaults else {}
    online = (
        retained.online
        if retained is not None
        else OnlineSelfSupervisedLearner(OnlineConfig(**{**paper, **settings.online}))
    )
    pipeline = Pipeline(
        online, NearCollisionDetector(**settings.proximity), describer=as_sent(stream.frame)
    )
    vision = -1.0 if settings.vision_from is None else float(settings.vision_from)
    controller = AvoidanceController(
        replace(
            AvoidanceConfig(),
            vision_start_time=vision,
            vision_start_reference='clock',
            **{'seed': settings.seed, **point.get('avoidance', {}), **settings.avoidance},
        ).validate()
    )
    config = sim.config
    rows: dict[str, list[Any]] = {  # tuples of floats (the turns: floats)
        k: [] for k in ('truth', 'trajectory', 'near', 'proximity', 'odometry', 'turns', 'status')
    }
    rows['contacts'] = []
    contacts: list[ContactEvent] = []
    estimates: dict[str, list[tuple[float, ...]]] = {}
    command = (config.speed, 0.0)
    steps = round(settings.duration * config.frame_rate)
    for step in range(steps):
        frame = sim.step(command=None if settings.autopilot else command)
        # Times as the graph's nodes have them: the stamps as messages carry them (whole
        # nanoseconds, read as seconds + nanoseconds), the controller's as its clock's.
        ns = round(frame.stamp * 1e9)
        now = ns // 10**9 + (ns % 10**9) * 1e-9
        clock = ns * 1e-9
        # Ranges as sensor_msgs/Range carries them (float32), as the nodes read them.
        truth = float(np.float32(frame.ground_truth_range))
        rows['truth'].append((now, truth))
        rows['trajectory'].append((now, frame.x, frame.y, frame.yaw))
        rows['contacts'].append((now, frame.collisions))  # as the sim node's diagnostics
        # What the vehicle measures (the odometry's noise), as the sim node's odom.
        rows['odometry'].append((now, frame.odometry_speed, frame.yaw, frame.yaw_rate))
        rows['proximity'].append(
            (
                now,
                *(
                    float(np.float32(value))
                    for value in (
                        frame.proximity_range,
                        config.proximity_min_range,
                        config.proximity_max_range,
                    )
                ),
            )
        )
        if pipeline.feed(Odometry(*rows['odometry'][-1])).heading_changed:
            rows['turns'].append(now)
        assert frame.image is not None, 'the loop steps the simulator with rendering on'
        result = pipeline.feed(ImageFrame(now, frame.image, 'rgb8')).estimates
        pipeline.feed(GroundTruth(now, truth))
        trigger = pipeline.feed(RangeReading(*rows['proximity'][-1])).near_collision
        if trigger is not None:
            rows['near'].append((trigger.stamp, trigger.distance))
            controller.observe_near_collision(clock)
        if result is not None:
            regions = {}
            for estimate in result.estimates:
                estimate = float32_estimate(estimate)  # as distance/estimates carries it
                estimates.setdefault(estimate.region, []).append(
                    (now, estimate.distance, estimate.distance_filtered)
                )
                regions[estimate.region] = estimate
            controller.observe_estimates(clock, regions, now)
        decided = controller.update(clock)
        command = (decided.linear_x, decided.angular_z)
        if frame.collisions > len(contacts):
            contacts.append(contact_event(now, frame, sim, controller, rows['near']))
        if step % round(config.frame_rate) == 0:
            status = online.status()
            rows['status'].append(
                (now, status.training_samples, status.near_collisions, status.correlation)
            )
            if progress is not None and step % round(30 * config.frame_rate) == 0 and step:
                progress(now, status)
    log = FlightLog(Path('in-process'), learner=online.config.learner, image_count=steps)
    log.dictionary = dictionary_summary(stream, settings.dictionary)
    log.ground_truth = np.array(rows['truth'])
    log.trajectory = np.array(rows['trajectory'])
    log.odometry = np.array(rows['odometry']).reshape(-1, 4)
    log.speeds = log.odometry[:, :2]
    log.heading_changes = np.array(rows['turns'], dtype=np.float64)
    log.proximity = np.array(rows['proximity'])
    log.near_collisions = np.array(rows['near']).reshape(-1, 2)
    log.status = np.array(rows['status']).reshape(-1, 4)
    log.wall_contacts = np.array(rows['contacts'], dtype=np.float64).reshape(-1, 2)
    log.contact_events = contacts
    log.room = (config.room_width, config.room_depth)
    log.obstacles = tuple(config.obstacles)
    log.estimates = {region: np.array(v) for region, v in estimates.items()}
    frozen = stream.dictionary
    return log, (Retained(online, frozen) if frozen is not None else None)


def contact_event(
    now: float, frame: Any, sim: Any, controller: AvoidanceController, near: list[Any]
) -> ContactEvent:
    """The contact of this frame (the simulator's newest) and how the loop was steering."""
    status = controller.status()
    return ContactEvent(
        stamp=now,
        touched=sim.last_contact,
        x=round(frame.x, 3),
        y=round(frame.y, 3),
        heading_deg=round(math.degrees(frame.yaw), 1),
        behaviour=status.behaviour,
        front=status.front,
        left=status.left,
        range_ahead=round(float(frame.ground_truth_range), 3),
        since_near_collision=round(now - near[-1][0], 3) if near else None,
    )


def dictionary_summary(stream: InFlightDictionary, file: Path | None) -> dict[str, Any]:
    """Which dictionary the loop's histograms were made with, and how."""
    dictionary = stream.dictionary
    if dictionary is None:
        return {'made': 'in flight', 'id': None, 'frozen': False}
    summary: dict[str, Any] = {
        'id': dictionary.dictionary_id,
        'num_textons': dictionary.num_textons,
        'method': dictionary.method,
    }
    if file is not None:
        return {**summary, 'made': 'file', 'file': str(file)}
    return {
        **summary,
        'made': 'in flight',
        'seconds': stream.settings.seconds,
        'frames_before_frozen': stream.frames_before_frozen,
        'frozen_at_stamp': stream.frozen_stamp,
        'learning_seconds': stream.learning_seconds,
    }


def set_tables() -> dict[str, Table | None]:
    """The names each `--set` group takes, with their typed defaults: the core configs the
    loop builds, and the histogram node's names the loop reads (operating_point, grid)."""
    from delfly_sim_bridge.sim.config import SimConfig

    settings = InFlightSettings()
    histogram = {
        'grid_columns': DEFAULT_GRID[0],
        'grid_rows': DEFAULT_GRID[1],
        'in_flight_textons': settings.num_textons,
        'in_flight_seconds': float(settings.seconds),
        'in_flight_patches_per_frame': settings.patches_per_frame,
        'in_flight_method': settings.method,
        'seed': settings.seed,
        'dictionary_mode': 'in_flight',  # the operating point names it; the loop learns in flight
    }
    return {
        'sim': dataclass_table(SimConfig),
        'histogram': histogram,
        'avoidance': dataclass_table(AvoidanceConfig),
        'online': dataclass_table(OnlineConfig),
        'proximity': dataclass_table(NearCollisionDetector),
    }


def parse_sets(assignments: list[str]) -> dict[str, dict[str, Any]]:
    """`--set group.name=value` (groups: sim, histogram, avoidance, online, proximity),
    through the one parser (assignments.py): a name the group does not take is refused."""
    return parse_and_check(assignments, set_tables(), 'group')


def main(argv: list[str] | None = None) -> int:
    """Command line: fly once in-process and write a report."""
    parser = argparse.ArgumentParser(
        prog='delfly fly-in-process', description=__doc__.split('\n\n')[0].replace('\n', ' ')
    )
    parser.add_argument('--duration', type=float, default=600.0)
    parser.add_argument('--vision-from', type=float, default=300.0, help='-1: never')
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--disturbances', action='store_true')
    add_trouble_argument(parser)
    parser.add_argument(
        '--paper-defaults',
        action='store_true',
        help="the paper's settings (R = 24 raw textons, 10 x 7 patches, 1.2 m, every trigger "
        'learned from) instead of the defaults',
    )
    parser.add_argument(
        '--autopilot',
        action='store_true',
        help="the simulator's data-collection pattern flies (paper Fig. 4); no controller",
    )
    parser.add_argument('--learner', default='knn_clustered')
    parser.add_argument(
        '--dictionary',
        type=Path,
        help='texton dictionary file (default: learned in flight from the first seconds)',
    )
    parser.add_argument('--output', type=Path, required=True)
    parser.add_argument('--set', action='append', default=[], help='group.name=value')
    args = parser.parse_args(argv)
    troubles = parse_trouble(parser, args.trouble)
    try:
        groups = parse_sets(args.set)
    except AssignmentError as exc:
        parser.error(str(exc))
    groups['online'].setdefault('learner', args.learner)
    settings = LoopSettings(
        duration=args.duration,
        vision_from=args.vision_from if args.vision_from >= 0 else None,
        seed=args.seed,
        disturbances=args.disturbances,
        troubles=troubles,
        autopilot=args.autopilot,
        paper_defaults=args.paper_defaults,
        dictionary=args.dictionary,
        **groups,
    )

    def progress(now: float, status: Any) -> None:
        r = status.correlation
        print(
            f'[in-process] t = {now:5.0f} s  samples {status.training_samples}  near '
            f'collisions {status.near_collisions}  r = {r:.2f}'
            if math.isfinite(r)
            else f'[in-process] t = {now:5.0f} s',
            flush=True,
        )

    started = time.monotonic()
    log = fly_in_process(settings, progress)
    summary = write_report(
        log,
        args.output,
        switch_time=settings.vision_from,
        troubles=settings.troubles,
        extra={
            'in_process': True,
            'wall_seconds': time.monotonic() - started,
            'set': args.set,
            'dictionary': log.dictionary,
        },
    )
    keys = (
        'final_correlation',
        'correlation_whole_flight',
        'near_collisions_per_minute_before',
        'near_collisions_per_minute_after',
        'near_collision_reduction',
        'near_collisions_per_minute',
        'wall_seconds',
    )
    print(json.dumps({k: summary[k] for k in keys if k in summary}, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
