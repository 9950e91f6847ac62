"""Flight logs, reports and the offline evaluation on real MCAP files (no rclpy)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from delfly_bringup.experiments.flight_log import FlightLogReader, truth_at
from delfly_bringup.experiments.offline_eval import main as evaluate_main
from delfly_bringup.experiments.report import near_collision_rates, write_report
from delfly_sim_bridge.bag.sample import write_flight
from delfly_ssl_learner.core.textons import load_dictionary

REPO = Path(__file__).resolve().parents[3]
SAMPLE = REPO / 'bags' / 'sim_flight_40s'


@pytest.mark.node
def test_flight_log_reads_every_series_of_the_sample_bag() -> None:
    log = FlightLogReader(SAMPLE).read()
    assert log.image_count == 400
    assert log.ground_truth.shape == (400, 2) and log.trajectory.shape == (400, 4)
    assert log.proximity.shape == (400, 4) and log.speeds.shape == (400, 2)
    assert np.all(np.diff(log.ground_truth[:, 0]) > 0)
    # The autopilot turns instantly at each near collision: those steps are heading changes.
    assert 3 <= log.heading_changes.size <= 12
    assert math.isclose(log.duration, 39.9, abs_tol=1e-6)
    assert not log.truncated


@pytest.mark.node
def test_truth_at_pairs_stamps_within_tolerance_only() -> None:
    log = FlightLogReader(SAMPLE).read()
    stamps = np.array([log.ground_truth[5, 0] + 0.01, log.ground_truth[-1, 0] + 5.0])
    truth = truth_at(log, stamps)
    assert truth[0] == log.ground_truth[5, 1]
    assert math.isnan(truth[1])


@pytest.mark.node
def test_near_collision_rates_before_and_after_the_switch() -> None:
    log = FlightLogReader(SAMPLE).read()
    log.near_collisions = np.array([[10.0, 0.5], [20.0, 0.5], [50.0, 0.5], [70.0, 0.5]])
    rates = near_collision_rates(log, switch_time=60.0, start=0.0, end=120.0)
    assert rates['near_collisions_before_switch'] == 3
    assert rates['near_collisions_per_minute_before'] == pytest.approx(3.0)
    assert rates['near_collisions_per_minute_after'] == pytest.approx(1.0)
    assert rates['near_collision_reduction'] == pytest.approx(3.0)


@pytest.mark.node
def test_report_of_a_flight_without_estimates_still_has_figures(tmp_path) -> None:
    log = FlightLogReader(SAMPLE).read()
    summary = write_report(log, tmp_path, switch_time=20.0)
    for name in ('correlation_over_time.png', 'estimates_vs_truth.png', 'trajectory.png'):
        assert (tmp_path / name).stat().st_size > 10_000
    stored = json.loads((tmp_path / 'summary.json').read_text())
    assert stored == json.loads(json.dumps(summary))
    assert stored['estimates'] == 0 and 'final_correlation' not in stored


# The sample flight is 40 s: the in-flight dictionary is learned from its first 5 s (the
# default 30 s would leave 10 s to learn from).
SHORT_IN_FLIGHT = ['--in-flight-seconds', '5']


@pytest.mark.integration
def test_offline_evaluation_runs_all_learners_and_scores_a_held_out_flight(tmp_path) -> None:
    held_out = tmp_path / 'held_out'
    write_flight(str(held_out), duration=20.0, seed=5)
    out = tmp_path / 'eval'
    status = evaluate_main(
        [str(SAMPLE), '--held-out', str(held_out), '--output', str(out), *SHORT_IN_FLIGHT]
    )
    assert status == 0
    document = json.loads((out / 'evaluation.json').read_text())
    # The dictionary was learned in flight; the held-out flight is described with it.
    record = document['dictionary']
    assert record['made'] == 'in flight' and record['seconds'] == 5.0
    assert record['id'] == document['dictionary_id'] == document['held_out']['dictionary_id']
    assert record['num_textons'] == 48 and record['method'] == 'kmeans'  # the defaults'
    assert record['frames_before_frozen'] == 51  # stamps 0.0 .. 5.0 s at 10 Hz
    assert set(document['learners']) == {'knn_clustered', 'knn', 'knn_fifo', 'widrow_hoff'}
    for figures in document['learners'].values():
        assert figures['near_collisions'] >= 3
        assert figures['labelled_total'] > 100
    clustered = document['held_out']['learners']['knn_clustered']
    assert clustered['frames'] == 200 and clustered['correlation'] > 0.3
    assert (out / 'correlation_per_learner.png').stat().st_size > 10_000


@pytest.mark.integration
def test_offline_evaluation_gives_the_same_figures_with_one_job_or_two(tmp_path, capsys) -> None:
    held_out = tmp_path / 'held_out'
    write_flight(str(held_out), duration=20.0, seed=5)
    documents = []
    for jobs in ('1', '2'):
        out = tmp_path / f'eval_{jobs}'
        args = [str(SAMPLE), '--held-out', str(held_out), '--output', str(out), '--jobs', jobs]
        assert evaluate_main([*args, '--learners', 'knn_clustered', 'knn', *SHORT_IN_FLIGHT]) == 0
        document = json.loads((out / 'evaluation.json').read_text())
        del document['seconds_for_all_learners'], document['dictionary']['learning_seconds']
        documents.append(document)
    assert documents[0] == documents[1]
    assert documents[0]['held_out']['learners']['knn_clustered']['frames'] == 200
    for bad in ('0', 'two'):
        with pytest.raises(SystemExit):
            evaluate_main([str(SAMPLE), '--jobs', bad])
    assert '--jobs' in capsys.readouterr().err


@pytest.mark.node
def test_offline_evaluation_refuses_a_bag_that_is_not_a_flight(tmp_path, capsys) -> None:
    (tmp_path / 'junk.mcap').write_bytes(b'not an mcap file at all')
    assert evaluate_main([str(tmp_path / 'junk.mcap'), '--output', str(tmp_path / 'o')]) == 1
    assert 'error' in capsys.readouterr().err


@pytest.mark.node
def test_offline_evaluation_with_the_papers_settings(tmp_path) -> None:
    out = tmp_path / 'eval'
    assert (
        evaluate_main(
            [str(SAMPLE), '--paper-defaults', '--learners', 'knn', '--output', str(out)]
            + SHORT_IN_FLIGHT
        )
        == 0
    )
    document = json.loads((out / 'evaluation.json').read_text())
    assert document['grid'] == [10, 7]
    assert document['dictionary']['made'] == 'in flight'
    assert document['dictionary']['num_textons'] == 24
    assert document['learners']['knn']['labelled_total'] > 100


@pytest.mark.node
def test_offline_evaluation_with_a_dictionary_file_uses_it_for_every_frame(tmp_path) -> None:
    shipped = REPO / 'src/delfly_ssl_learner/config/textons_default.json'
    out = tmp_path / 'eval'
    args = [str(SAMPLE), '--dictionary', str(shipped), '--learners', 'knn', '--output', str(out)]
    assert evaluate_main(args) == 0
    document = json.loads((out / 'evaluation.json').read_text())
    record = document['dictionary']
    assert record == {
        'id': load_dictionary(shipped).dictionary_id,
        'num_textons': 48,
        'method': 'competitive',
        'made': 'file',
        'file': str(shipped),
    }
    # From the first frame: more labels than with any in-flight dictionary of this flight.
    assert document['learners']['knn']['labelled_total'] > 300


@pytest.mark.node
def test_offline_evaluation_of_a_flight_too_short_for_the_in_flight_dictionary(
    tmp_path, capsys
) -> None:
    short = tmp_path / 'short'
    write_flight(str(short), duration=20.0, seed=5)
    assert evaluate_main([str(short), '--output', str(tmp_path / 'o')]) == 1
    error = capsys.readouterr().err
    assert 'before the 30 s the in-flight dictionary is learned from' in error
    assert 'use a dictionary file' in error


@pytest.mark.node
def test_the_in_process_loop_learns_its_dictionary_in_flight_first() -> None:
    from delfly_bringup.experiments.inprocess_flight import LoopSettings, fly_in_process

    settings = LoopSettings(
        duration=12.0, vision_from=None, autopilot=True, histogram={'in_flight_seconds': 3.0}
    )
    log = fly_in_process(settings)
    record = log.dictionary
    assert record['made'] == 'in flight' and record['num_textons'] == 48  # the defaults
    assert record['seconds'] == 3.0 and record['frames_before_frozen'] == 31
    first = log.ground_truth[0, 0]
    assert record['frozen_at_stamp'] == pytest.approx(first + 3.0)
    # No estimates before the freeze; every frame after it has one.
    stamps = log.estimates['front'][:, 0]
    assert stamps[0] > record['frozen_at_stamp']
    assert stamps.size == log.ground_truth.shape[0] - 31
    # With a dictionary file, estimates from the first frame.
    shipped = REPO / 'src/delfly_ssl_learner/config/textons_default.json'
    log = fly_in_process(LoopSettings(duration=3.0, vision_from=None, dictionary=shipped))
    assert log.dictionary['made'] == 'file' and log.dictionary['num_textons'] == 48
    assert log.estimates['front'].shape[0] == log.ground_truth.shape[0]


@pytest.mark.node
def test_the_main_job_flies_in_lockstep_unless_told_to_run_free(tmp_path, capsys) -> None:
    from delfly_bringup.experiments.closed_loop import (
        LOCKSTEP_PROCESSES,
        overrides_for,
        parse_arguments,
    )
    from delfly_bringup.graph import apply_overrides, find_graph, load_graph

    def flown(argv: list[str]) -> dict[str, dict]:
        graph = load_graph(find_graph('closed_loop_flight.yaml'))
        apply_overrides(graph, overrides_for(parse_arguments(argv), tmp_path))
        return {name: graph.process(name).overrides for name in LOCKSTEP_PROCESSES}

    locked = flown(['--seed', '3'])
    assert all(overrides['lockstep'] is True for overrides in locked.values())
    assert locked['avoidance']['seed'] == 3 == locked['sim']['seed']  # as in process
    free = flown(['--free-running'])
    assert not any('lockstep' in overrides for overrides in free.values())
    assert parse_arguments(['--real-time-factor', '0']).real_time_factor == 0.0
    with pytest.raises(SystemExit):  # free-running needs a paced clock
        parse_arguments(['--free-running', '--real-time-factor', '0'])
    assert 'real-time-factor' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse_arguments(['--lockstep', '--free-running'])
    assert parse_arguments(['--second-flight']).second_flight
    for clash in (['--model-directory', str(tmp_path)], ['--fresh']):
        with pytest.raises(SystemExit):  # the protocol makes its own model folder
            parse_arguments(['--second-flight', *clash])
    assert 'makes its own model folder' in capsys.readouterr().err


@pytest.mark.node
def test_the_main_job_flies_the_troubles_it_is_given(tmp_path, capsys) -> None:
    from delfly_bringup.experiments.closed_loop import overrides_for, parse_arguments
    from delfly_bringup.graph import apply_overrides, find_graph, load_graph
    from delfly_sim_bridge.sim.troubles import MIXES, trouble_values

    args = parse_arguments(['--trouble', 'real', '--output', str(tmp_path)])
    assert args.trouble == MIXES['real']
    graph = load_graph(find_graph('closed_loop_flight.yaml'))
    apply_overrides(graph, overrides_for(args, tmp_path))
    sim = graph.process('sim').overrides
    for name, value in trouble_values('real').items():
        assert sim[name] == value, name
    assert parse_arguments(['--trouble', 'light,jpeg']).trouble == ('light', 'jpeg')
    plain = load_graph(find_graph('closed_loop_flight.yaml'))
    apply_overrides(plain, overrides_for(parse_arguments([]), tmp_path))
    assert not set(trouble_values('real')) & set(plain.process('sim').overrides)
    with pytest.raises(SystemExit):
        parse_arguments(['--trouble', 'fog'])
    assert 'unknown trouble' in capsys.readouterr().err


@pytest.mark.node
def test_fly_takes_a_room_file_or_a_named_room(tmp_path, capsys) -> None:
    from delfly_bringup.experiments.closed_loop import overrides_for, parse_arguments
    from delfly_bringup.graph import apply_overrides, find_graph, load_graph

    example = REPO / 'src/delfly_sim_bridge/config/rooms/furnished_lab.yaml'
    args = parse_arguments(['--room', str(example)])
    assert args.room == str(example.resolve())
    graph = load_graph(find_graph('closed_loop_flight.yaml'))
    apply_overrides(graph, overrides_for(args, tmp_path))  # checked against the node table
    assert graph.process('sim').overrides['room_file'] == str(example.resolve())
    named = load_graph(find_graph('closed_loop_flight.yaml'))
    apply_overrides(named, overrides_for(parse_arguments(['--room', 'gallery']), tmp_path))
    assert named.process('sim').overrides['room'] == 'gallery'
    assert 'room_file' not in named.process('sim').overrides
    # A bad room file stops the command before any graph starts, saying why.
    bad = tmp_path / 'bad.yaml'
    bad.write_text('size: {width: 4.0, depth: 4.0, height: 2.5}\nobstacles: [{type: sofa}]\n')
    for spec, message in ((str(bad), 'type must be one of'), ('cellar', 'unknown room')):
        with pytest.raises(SystemExit):
            parse_arguments(['--room', spec])
        assert message in capsys.readouterr().err


@pytest.mark.node
def test_the_in_process_loop_and_its_report_say_which_troubles_were_on(tmp_path) -> None:
    from delfly_bringup.experiments.inprocess_flight import LoopSettings, fly_in_process
    from delfly_sim_bridge.sim.troubles import trouble_values

    settings = LoopSettings(
        duration=8.0,
        vision_from=None,
        autopilot=True,
        troubles=('speed', 'jpeg'),
        histogram={'in_flight_seconds': 2.0},
    )
    log = fly_in_process(settings)
    clean = fly_in_process(LoopSettings(**{**settings.__dict__, 'troubles': ()}))
    # The odometry the learner saw is noisy (8 %), the clean flight's is exact.
    assert np.std(log.odometry[:, 1] / np.median(log.odometry[:, 1])) > 0.03
    assert np.ptp(clean.odometry[5:, 1]) < 1e-9
    summary = write_report(log, tmp_path, troubles=settings.troubles)
    assert summary['troubles'] == {
        'names': ['speed', 'jpeg'],
        'values': trouble_values(('speed', 'jpeg')),
    }
    assert json.loads((tmp_path / 'summary.json').read_text())['troubles']['names'] == [
        'speed',
        'jpeg',
    ]
    assert write_report(clean, tmp_path / 'clean')['troubles'] == {'names': [], 'values': {}}
