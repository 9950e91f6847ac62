"""The closed-loop suite: the main job flown in every room, over seeds, clean and troubled.

`delfly rooms --closed-loop` flies each room x seed x condition (clean, and with the
troubles of `--trouble`) as the in-process closed loop (`inprocess_flight`: the nodes' core
objects stepped together, so a seed gives the same flight on any machine, however loaded),
learning throughout and steering by vision from half the flight on. Per flight it measures
what issue 24 asks of the main job:

- near collisions per minute before and after the vision switch;
- contacts (walls and obstacles) after the switch;
- r of the front estimates against the true distance in the 60 s before the switch and in
  the 60 s after it;
- coverage: the share of the room's 0.5 m cells the vehicle visited before and after the
  switch (a vehicle that avoids walls by circling one loop covers little).

`--protocols` chooses how the flights steer (PROTOCOLS): `switch` (the main job: vision from
half the flight), `from-start` (the paper's Fig. 6 left: vision from the first frame,
learning throughout) and `second-flight` (the paper's real-flight protocol: a training flight
as `switch`, then a second flight in the same room, another seed, that starts from the
retained model and dictionary and steers by vision from its first frame; the second is
measured). With vision from the start, everything counts as after the switch.

It prints a table per flight and writes `closed_loop.json` and `closed_loop.md` to
`--output`, and `contacts.md`: every contact after the switch with what it touched, how the
controller was steering and by which estimates, and their count per cause. The live graph
over DDS (tools/fly) differs from these flights only in message latency and scheduling
(docs/results.md measures both).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from delfly_ssl_learner.core.evaluation import pearson

from delfly_bringup.errors import BringupError
from delfly_bringup.experiments.closed_loop import SECOND_FLIGHT_SEED_OFFSET
from delfly_bringup.experiments.fleet import FleetError, ProgressBar, run_tasks, where
from delfly_bringup.experiments.flight_log import FlightLog, truth_at
from delfly_bringup.experiments.inprocess_flight import LoopSettings, fly_in_process, fly_keeping
from delfly_bringup.experiments.report import count_at, near_collision_rates

CELL_M = 0.5  # the coverage grid's cell, m
WINDOW_S = 60.0  # r is measured over this long before and after the switch
CLEAN = 'clean'
SWITCH, FROM_START, SECOND_FLIGHT = 'switch', 'from-start', 'second-flight'
PROTOCOLS = (SWITCH, FROM_START, SECOND_FLIGHT)


@dataclass(frozen=True)
class ClosedLoopRun:
    """One flight of the suite."""

    room: str
    seed: int
    troubles: tuple[str, ...] = ()
    duration: float = 600.0
    paper_defaults: bool = False
    sets: dict[str, dict[str, Any]] = field(default_factory=dict)  # inprocess_flight groups
    protocol: str = SWITCH  # PROTOCOLS

    @property
    def condition(self) -> str:
        """'clean' or the troubles' names."""
        return ','.join(self.troubles) if self.troubles else CLEAN

    @property
    def label(self) -> str:
        """How the progress line names it."""
        shown = '' if self.protocol == SWITCH else f' {self.protocol}'
        return f'{self.room} seed {self.seed} {self.condition}{shown}'


class ClosedLoopError(BringupError, RuntimeError):
    """A closed-loop run could not be flown as its protocol asks."""


def coverage(log: FlightLog, start: float, end: float, cell: float = CELL_M) -> float:
    """The share of the room's `cell` x `cell` cells the trajectory visited in [start, end)
    (NaN without a room or a trajectory)."""
    if log.room is None or not len(log.trajectory):
        return math.nan
    width, depth = log.room
    columns, rows = max(1, math.ceil(width / cell)), max(1, math.ceil(depth / cell))
    span = log.trajectory[(log.trajectory[:, 0] >= start) & (log.trajectory[:, 0] < end)]
    if not len(span):
        return 0.0
    column = np.clip((span[:, 1] / cell).astype(int), 0, columns - 1)
    row = np.clip((span[:, 2] / cell).astype(int), 0, rows - 1)
    return len(set(zip(column.tolist(), row.tolist(), strict=True))) / (columns * rows)


def window_r(log: FlightLog, start: float, end: float, region: str = 'front') -> float | None:
    """r of the region's raw estimates against the true distance in [start, end) (None when
    it cannot be measured: too few finite pairs, or no spread)."""
    series = log.estimates.get(region)
    if series is None or not len(series):
        return None
    inside = series[(series[:, 0] >= start) & (series[:, 0] < end)]
    if len(inside) < 3:
        return None
    truth = truth_at(log, inside[:, 0])
    value = pearson(inside[:, 1], truth)
    return float(value) if math.isfinite(value) else None


def measure(log: FlightLog, switch: float, end: float) -> dict[str, Any]:
    """The suite's figures of one flight (switch: the vision switch's time, s)."""
    rates = near_collision_rates(log, switch, 0.0, end)
    total, at_switch = count_at(log.wall_contacts, math.inf), count_at(log.wall_contacts, switch)
    covered_before, covered_after = coverage(log, 0.0, switch), coverage(log, switch, end)
    after = rates.get('near_collisions_per_minute_after')
    if switch <= 0.0:  # vision from the start: the whole flight is after the switch
        covered_before, after = math.nan, rates.get('near_collisions_per_minute')
    return {
        'near_collisions_per_minute_before': rates.get('near_collisions_per_minute_before'),
        'near_collisions_per_minute_after': after,
        'contacts_before_switch': at_switch,
        'contacts_after_switch': total - at_switch,
        'r_before_switch': window_r(log, switch - WINDOW_S, switch),
        'r_after_switch': window_r(log, switch, switch + WINDOW_S),
        'coverage_before_switch': covered_before,
        'coverage_after_switch': covered_after,
        'contacts': [event.as_dict() for event in log.contact_events if event.stamp > switch],
    }


def fly_run(run: ClosedLoopRun) -> dict[str, Any]:
    """Fly one run in-process and measure it (a Dask task: plain data in and out)."""
    from delfly_sim_bridge.sim.room_file import resolve_room

    room = resolve_room(run.room)
    groups = {name: dict(values) for name, values in run.sets.items()}
    sim = {**room.values(), **groups.pop('sim', {})}
    switch = run.duration / 2.0 if run.protocol == SWITCH else 0.0
    settings = LoopSettings(
        duration=run.duration,
        vision_from=switch,
        seed=run.seed,
        troubles=run.troubles,
        paper_defaults=run.paper_defaults,
        sim=sim,
        histogram=groups.get('histogram', {}),
        avoidance=groups.get('avoidance', {}),
        online=groups.get('online', {}),
        proximity=groups.get('proximity', {}),
    )
    if run.protocol == SECOND_FLIGHT:
        training, retained = fly_keeping(replace(settings, vision_from=run.duration / 2.0))
        if retained is None:
            raise ClosedLoopError(f'{run.label}: the training flight froze no dictionary')
        second = replace(settings, seed=run.seed + SECOND_FLIGHT_SEED_OFFSET)
        log = fly_in_process(second, retained=retained)
    else:
        log = fly_in_process(settings)
    return {
        'room': room.name,
        'seed': run.seed,
        'condition': run.condition,
        'protocol': run.protocol,
        **measure(log, switch, run.duration),
    }


def _figure(value: Any, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return 'n/a'
    if isinstance(value, float):
        return f'{value:.{digits}f}'
    return str(value)


def table(results: Sequence[dict[str, Any]]) -> str:
    """The per-flight table (Markdown)."""
    lines = [
        '| room | seed | condition | protocol | near collisions / min before → after | '
        'contacts after the switch | r 60 s before / after | coverage before / after |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for result in results:
        lines.append(
            f'| {result["room"]} | {result["seed"]} | {result["condition"]} | '
            f'{result.get("protocol", SWITCH)} | '
            f'{_figure(result["near_collisions_per_minute_before"], 1)} → '
            f'{_figure(result["near_collisions_per_minute_after"], 1)} | '
            f'{result["contacts_after_switch"]} | '
            f'{_figure(result["r_before_switch"])} / {_figure(result["r_after_switch"])} | '
            f'{_figure(result["coverage_before_switch"])} / '
            f'{_figure(result["coverage_after_switch"])} |'
        )
    return '\n'.join(lines)


def contact_cause(contact: dict[str, Any]) -> str:
    """A contact's cause in words: what the controller was doing, and whether the vehicle
    flew into what it touched or brushed it beside its path."""
    where_ = 'beside the path' if contact['beside_path'] else 'ahead'
    touched = 'a wall' if contact['touched'] == 'wall' else 'an obstacle'
    return f'{contact["behaviour"]}, {touched} {where_}'


def contact_table(results: Sequence[dict[str, Any]]) -> str:
    """Every contact after the switch (Markdown) and, first, their count per cause: what the
    controller has to change (docs/results.md reads it)."""
    contacts = [(result, contact) for result in results for contact in result.get('contacts', ())]
    causes = Counter(contact_cause(contact) for _, contact in contacts)
    lines = ['| cause (behaviour at the contact, what, where) | contacts |', '|---|---|']
    lines += [f'| {cause} | {count} |' for cause, count in sorted(causes.items())]
    lines += [
        '',
        '| room | seed | condition | t s | touched | behaviour | front / left estimate m | '
        'range ahead m | s since near collision |',
        '|---|---|---|---|---|---|---|---|---|',
    ]
    for result, contact in contacts:
        since = contact['since_near_collision']
        lines.append(
            f'| {result["room"]} | {result["seed"]} | {result["condition"]} | '
            f'{contact["stamp"]:.1f} | {contact["touched"]} | {contact["behaviour"]} | '
            f'{_figure(contact["front"])} / {_figure(contact["left"])} | '
            f'{contact["range_ahead"]:.2f} | {_figure(since, 1)} |'
        )
    return '\n'.join(lines)


def totals(results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """What the whole run says against issue 24's targets."""
    after = [r['near_collisions_per_minute_after'] or 0.0 for r in results]
    return {
        'flights': len(results),
        'flights_with_contacts_after_switch': sum(
            1 for r in results if r['contacts_after_switch']
        ),
        'contacts_after_switch': sum(r['contacts_after_switch'] for r in results),
        'near_collisions_per_minute_after_max': max(after, default=None),
    }


def run_closed_loop_suite(
    rooms: Sequence[str],
    seeds: Sequence[int],
    troubles: tuple[str, ...],
    *,
    duration: float = 600.0,
    paper_defaults: bool = False,
    sets: dict[str, dict[str, Any]] | None = None,
    protocols: Sequence[str] = (SWITCH,),
    jobs: int = 1,
    scheduler: str | None = None,
    output: Path | None = None,
) -> dict[str, Any]:
    """Fly every room x seed x condition (clean; and `troubles` when any) and report. A
    flight that fails is named in the report's `failed` (and raised as ClosedLoopError once
    the others are reported): hours of flights are not lost to one."""
    conditions: list[tuple[str, ...]] = [()] + ([troubles] if troubles else [])
    unknown = [name for name in protocols if name not in PROTOCOLS]
    if unknown:
        raise ClosedLoopError(f'unknown protocol {unknown[0]!r}: one of {", ".join(PROTOCOLS)}')
    runs = [
        ClosedLoopRun(room, seed, condition, duration, paper_defaults, dict(sets or {}), protocol)
        for room in rooms
        for seed in seeds
        for condition in conditions
        for protocol in protocols
    ]
    print(
        f'[closed-loop] {len(rooms)} rooms x {len(seeds)} seeds x {len(conditions)} conditions '
        f'x {len(protocols)} protocols ({", ".join(protocols)}) = {len(runs)} flights of '
        f'{duration:g} s, in-process; {where(jobs, scheduler)}',
        flush=True,
    )
    progress = ProgressBar(len(runs), '[closed-loop]')
    failures: list[FleetError] = []
    results = run_tasks(
        fly_run,
        [(run,) for run in runs],
        [run.label for run in runs],
        workers=jobs,
        scheduler=scheduler,
        progress=progress,
        failures=failures,
    )
    results = [result for result in results if result is not None]
    report = {
        'flights': results,
        'totals': totals(results),
        'failed': [str(failure) for failure in failures],
    }
    text = table(results)
    print(text)
    print(json.dumps(report['totals'], indent=1))
    if output is not None:
        output.mkdir(parents=True, exist_ok=True)
        (output / 'closed_loop.json').write_text(json.dumps(report, indent=1) + '\n')
        (output / 'closed_loop.md').write_text(text + '\n')
        (output / 'contacts.md').write_text(contact_table(results) + '\n')
        print(f'[closed-loop] results in {output}')
    if failures:
        raise ClosedLoopError(
            f'{len(failures)} of {len(runs)} flights failed, the first: {failures[0]}'
        ) from failures[0]
    return report
