"""The closed-loop suite (`delfly rooms --closed-loop`): its figures from a flight, and a
short run end to end in this process (the in-process closed loop). Node tier as the room
suite's tests: the command line's modules import the main job's (experiments/closed_loop.py),
which imports rclpy, although no test here starts it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from delfly_bringup.experiments.closed_loop_suite import (
    coverage,
    measure,
    table,
    totals,
    window_r,
)
from delfly_bringup.experiments.flight_log import ContactEvent, FlightLog
from delfly_bringup.experiments.room_suite import main as rooms_main

pytestmark = pytest.mark.node


def flight() -> FlightLog:
    """A 4 x 2 m room; 0-100 s along the bottom row of cells, 100-200 s in one cell; front
    estimates that follow the truth before 100 s and oppose it after."""
    log = FlightLog(path=None, room=(4.0, 2.0))  # type: ignore[arg-type]
    t = np.arange(0.0, 200.0, 0.1)
    x = np.where(t < 100.0, t / 100.0 * 3.99, 1.2)
    y = np.full_like(t, 0.2)
    log.trajectory = np.column_stack([t, x, y, np.zeros_like(t)])
    truth = 1.0 + np.sin(t / 5.0)
    log.ground_truth = np.column_stack([t, truth])
    estimate = np.where(t < 100.0, truth, 3.0 - truth)
    log.estimates = {'front': np.column_stack([t, estimate, estimate])}
    log.near_collisions = np.array([[10.0, 0.5], [20.0, 0.5], [150.0, 0.5]])
    log.wall_contacts = np.array([[50.0, 1.0], [100.0, 2.0], [150.0, 2.0], [190.0, 5.0]])
    return log


def test_coverage_is_the_share_of_half_metre_cells_visited():
    log = flight()
    assert coverage(log, 0.0, 100.0) == pytest.approx(8 / 32)  # the bottom row of 8 x 4
    assert coverage(log, 100.0, 200.0) == pytest.approx(1 / 32)
    assert coverage(log, 300.0, 400.0) == 0.0
    log.room = None
    assert math.isnan(coverage(log, 0.0, 100.0))


def test_the_figures_of_a_flight_split_at_the_switch():
    log = flight()
    figures = measure(log, switch=100.0, end=200.0)
    assert figures['r_before_switch'] == pytest.approx(1.0)
    assert figures['r_after_switch'] == pytest.approx(-1.0)
    assert figures['contacts_before_switch'] == 2 and figures['contacts_after_switch'] == 3
    assert figures['near_collisions_per_minute_before'] == pytest.approx(2 / (100 / 60))
    assert figures['near_collisions_per_minute_after'] == pytest.approx(1 / (100 / 60))
    assert window_r(log, 500.0, 560.0) is None  # no estimates there
    results = [{'room': 'r', 'seed': 1, 'condition': 'clean', **figures}]
    assert '| r | 1 | clean | switch | 1.2 → 0.6 | 3 | 1.00 / -1.00 | 0.25 / 0.03 |' in table(
        results
    )
    assert totals(results)['flights_with_contacts_after_switch'] == 1


def test_with_vision_from_the_start_the_whole_flight_is_after_the_switch():
    figures = measure(flight(), switch=0.0, end=200.0)
    assert figures['near_collisions_per_minute_before'] is None
    assert figures['near_collisions_per_minute_after'] == pytest.approx(3 / (200 / 60))
    assert figures['contacts_before_switch'] == 0 and figures['contacts_after_switch'] == 5
    assert math.isnan(figures['coverage_before_switch'])
    assert figures['coverage_after_switch'] == pytest.approx(8 / 32)


def test_a_short_suite_flies_each_room_seed_and_condition_and_writes_its_results(tmp_path, capsys):
    code = rooms_main(
        [
            '--closed-loop',
            '--rooms', 'paper',
            '--seeds', '1', '2',
            '--trouble', 'light',
            '--duration', '30',
            '--set', 'histogram.in_flight_seconds=3',
            '--jobs', '1',
            '--output', str(tmp_path),
        ]
    )  # fmt: skip
    assert code == 0
    report = json.loads((tmp_path / 'closed_loop.json').read_text())
    rows = [(f['room'], f['seed'], f['condition']) for f in report['flights']]
    assert rows == [('paper', 1, 'clean'), ('paper', 1, 'light'), ('paper', 2, 'clean'),
                    ('paper', 2, 'light')]  # fmt: skip
    assert report['totals']['flights'] == 4
    assert all(0.0 < f['coverage_before_switch'] <= 1.0 for f in report['flights'])
    assert (tmp_path / 'closed_loop.md').read_text().startswith('| room | seed | condition')
    assert (tmp_path / 'contacts.md').read_text().startswith('| cause (behaviour at the')
    assert 'x 1 protocols (switch) = 4 flights of 30 s' in capsys.readouterr().out


def test_the_second_flight_starts_from_the_training_flights_model_and_dictionary():
    from delfly_bringup.experiments.inprocess_flight import (
        LoopSettings,
        fly_in_process,
        fly_keeping,
    )

    settings = LoopSettings(duration=40.0, vision_from=20.0, histogram={'in_flight_seconds': 3})
    training, retained = fly_keeping(settings)
    assert retained is not None and retained.online.status().training_samples > 0
    samples = retained.online.status().training_samples
    second = fly_in_process(LoopSettings(duration=5.0, vision_from=0.0, seed=2), retained=retained)
    # The dictionary from the start: an estimate for every frame, from a trained learner.
    front = second.estimates['front']
    assert len(front) == 50 and front[0, 0] == pytest.approx(0.1)
    assert np.isfinite(front[:, 1]).all()
    assert retained.online.status().training_samples >= samples  # it went on learning
    assert training.estimates['front'][0, 0] >= 3.0  # the first flight learned its own


def test_each_contact_is_recorded_with_what_it_touched_and_how_the_loop_steered():
    from delfly_bringup.experiments.closed_loop_suite import contact_cause, contact_table
    from delfly_bringup.experiments.inprocess_flight import LoopSettings, fly_in_process
    from delfly_sim_bridge.sim.obstacles import Pillar

    # A range sensor that misses every approach: the vehicle flies straight from the centre
    # of the default room (east) into a pillar, then into walls; nothing turns it but contact.
    pillar = Pillar(x=3.0, y=2.0, radius=0.2, name='post')
    log = fly_in_process(
        LoopSettings(
            duration=20.0,
            vision_from=None,
            sim={'range_miss_prob': 1.0, 'start_yaw': 0.0, 'obstacles': (pillar,)},
            histogram={'in_flight_seconds': 3},
        )
    )
    events = log.contact_events
    assert len(events) == int(log.wall_contacts[-1, 1]) >= 1
    first = events[0]
    assert first.touched == "obstacles[0] (pillar 'post')"
    assert first.behaviour == 'straight' and first.since_near_collision is None
    assert first.range_ahead <= ContactEvent.BESIDE_PATH_M and not first.beside_path
    assert first.x < pillar.x - pillar.radius  # stopped before it
    assert all(a.stamp < b.stamp for a, b in zip(events, events[1:], strict=False))
    # The suite's figures keep those after the switch; the table counts them by cause.
    figures = measure(log, switch=0.0, end=20.0)
    assert len(figures['contacts']) == len(events)
    assert contact_cause(figures['contacts'][0]) == 'straight, an obstacle ahead'
    text = contact_table([{'room': 'paper', 'seed': 1, 'condition': 'clean', **figures}])
    assert '| straight, an obstacle ahead | 1 |' in text
    assert '| paper | 1 | clean | ' in text and "pillar 'post'" in text


def test_a_short_suite_flies_the_fig_6_protocols(tmp_path):
    code = rooms_main(
        [
            '--closed-loop',
            '--rooms', 'paper',
            '--protocols', 'from-start', 'second-flight',
            '--trouble', 'none',
            '--duration', '30',
            '--set', 'histogram.in_flight_seconds=3',
            '--jobs', '1',
            '--output', str(tmp_path),
        ]
    )  # fmt: skip
    assert code == 0
    flights = json.loads((tmp_path / 'closed_loop.json').read_text())['flights']
    assert [f['protocol'] for f in flights] == ['from-start', 'second-flight']
    assert all(f['near_collisions_per_minute_before'] is None for f in flights)
    assert all(0.0 < f['coverage_after_switch'] <= 1.0 for f in flights)
    with pytest.raises(SystemExit):  # a protocol without --closed-loop
        rooms_main(['--rooms', 'paper', '--protocols', 'from-start'])
    with pytest.raises(SystemExit):
        rooms_main(['--closed-loop', '--rooms', 'paper', '--protocols', 'backwards'])


def test_closed_loop_refuses_what_only_the_learning_suite_takes(tmp_path):
    for extra in (['--vary', 'online.k=3,5'], ['--per-trouble'], ['--cache', str(tmp_path)]):
        with pytest.raises(SystemExit):
            rooms_main(['--closed-loop', '--rooms', 'paper', *extra])
    with pytest.raises(SystemExit):  # a group fly-in-process does not have
        rooms_main(['--closed-loop', '--rooms', 'paper', '--set', 'in_flight.seconds=3'])


def test_a_flight_that_fails_is_named_after_the_others_are_reported(tmp_path, monkeypatch):
    from delfly_bringup.experiments import closed_loop_suite

    fly = closed_loop_suite.fly_run

    def fly_or_fail(run: closed_loop_suite.ClosedLoopRun) -> dict:
        if run.seed == 2:
            raise RuntimeError('the simulator lost its room')
        return fly(run)

    monkeypatch.setattr(closed_loop_suite, 'fly_run', fly_or_fail)
    with pytest.raises(closed_loop_suite.ClosedLoopError, match='1 of 2 flights failed'):
        closed_loop_suite.run_closed_loop_suite(
            ['paper'],
            [1, 2],
            (),
            duration=20.0,
            sets={'histogram': {'in_flight_seconds': 3.0}},
            output=tmp_path,
        )
    report = json.loads((tmp_path / 'closed_loop.json').read_text())
    assert [flight['seed'] for flight in report['flights']] == [1]
    assert report['failed'] == ['paper seed 2 clean: RuntimeError: the simulator lost its room']
    assert report['totals']['flights'] == 1
