"""`delfly evaluate` and the flight report on what issue 13 found wrong with them.

Truncated bags, a model of another dictionary, the held-out result in the figure, the
per-learner figure's styles, range and legend, the printed window, the progress line and
the report's trajectory (walls, start/end, direction, wall contacts). Figures are checked
by their content (axes, lines, limits, legend placement), not by pixels.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from delfly_bringup.experiments.offline_eval import Flight, learner_figure
from delfly_bringup.experiments.offline_eval import main as evaluate_main
from delfly_sim_bridge.bag.damage import damaged_copy, truncate
from delfly_ssl_learner.core.in_flight import InFlightDictionary
from delfly_ssl_learner.core.learners import LEARNER_KINDS
from delfly_ssl_learner.core.model_file import save_model
from delfly_ssl_learner.core.online import OnlineConfig
from delfly_ssl_learner.core.textons import IN_FLIGHT_FILE, InFlightSettings, save_dictionary

pytestmark = pytest.mark.node

matplotlib.use('Agg')

BAG = Path(__file__).resolve().parents[3] / 'bags' / 'sim_flight_40s'
SHORT = ['--in-flight-seconds', '2']  # the default 30 s would leave 10 s of a 40 s flight


def _evaluate(tmp_path: Path, *extra: str, bag: Path = BAG, name: str = 'out') -> Path:
    output = tmp_path / name
    assert evaluate_main([str(bag), '--output', str(output), *SHORT, *extra]) == 0
    return output


def _flight_runs(seconds: float = 2.0) -> tuple[Flight, dict]:
    stream = InFlightDictionary(InFlightSettings.from_parameters({'in_flight_seconds': seconds}))
    flight = Flight(BAG, stream)
    return flight, flight.run(tuple(LEARNER_KINDS), OnlineConfig())


def test_a_truncated_bag_says_how_much_of_the_flight_was_evaluated(tmp_path, capsys) -> None:
    bag, _, _, _ = damaged_copy(BAG, truncate, tmp_path / 'damaged')
    output = _evaluate(tmp_path, bag=bag)
    err = capsys.readouterr().err
    document = json.loads((output / 'evaluation.json').read_text())
    covered = document['coverage']
    assert covered['truncated'] is True and covered['complete'] is False
    assert covered['recorded_duration_s'] == pytest.approx(39.9)
    assert covered['evaluated_duration_s'] < 0.8 * covered['recorded_duration_s']
    assert covered['evaluated_fraction'] == pytest.approx(
        covered['evaluated_duration_s'] / covered['recorded_duration_s']
    )
    assert covered['recorded_messages'] == 2000
    assert 0 < covered['read_messages'] < 2000
    line = next(x for x in err.splitlines() if 'the bag is truncated' in x)
    assert f'{covered["read_messages"]} of 2000 messages read' in line
    assert f'{covered["evaluated_duration_s"]:.0f} s evaluated of the 40 s recorded' in line


def test_an_intact_bag_is_evaluated_whole(tmp_path, capsys) -> None:
    output = _evaluate(tmp_path)
    covered = json.loads((output / 'evaluation.json').read_text())['coverage']
    assert covered['complete'] is True and covered['truncated'] is False
    assert covered['evaluated_fraction'] == pytest.approx(1.0)
    assert 'the bag is' not in capsys.readouterr().err


@pytest.fixture(scope='module')
def model_of_another_flight(tmp_path_factory) -> tuple[Path, str]:
    """A k-NN model learned on the sample flight with a 2 s in-flight dictionary, saved
    with that dictionary beside it as the vehicle does (textons_in_flight.json)."""
    folder = tmp_path_factory.mktemp('vehicle')
    flight, runs = _flight_runs(2.0)
    dictionary = flight.stream.dictionary
    save_model(folder / 'knn.json', runs['knn'].online.learners, dictionary.dictionary_id)
    save_dictionary(dictionary, folder / IN_FLIGHT_FILE)
    return folder / 'knn.json', dictionary.dictionary_id


def test_a_model_of_another_dictionary_names_both_and_the_option_that_fits(
    tmp_path, capsys, model_of_another_flight
) -> None:
    model, model_id = model_of_another_flight
    output = tmp_path / 'out'
    argv = [str(BAG), '--output', str(output), '--in-flight-seconds', '3', '--model', str(model)]
    assert evaluate_main(argv) == 1
    error = capsys.readouterr().err
    flight_id = re.search(r'use dictionary (\w+), learned in flight', error).group(1)
    assert flight_id != model_id
    assert f'texton dictionary {model_id}' in error
    assert f'--dictionary {model.parent / IN_FLIGHT_FILE}' in error
    # Nothing half-written: no figure without its evaluation.json.
    assert not output.exists() or not any(output.iterdir())
    # The option the error names works.
    fixed = _evaluate(
        tmp_path,
        '--model',
        str(model),
        '--dictionary',
        str(model.parent / IN_FLIGHT_FILE),
        name='fixed',
    )
    document = json.loads((fixed / 'evaluation.json').read_text())
    assert document['model']['dictionary_id'] == model_id
    assert document['model']['correlation'] is not None


def test_a_model_without_its_dictionary_beside_it_says_what_file_is_needed(
    tmp_path, capsys, model_of_another_flight
) -> None:
    source, model_id = model_of_another_flight
    model = tmp_path / 'alone' / 'knn.json'
    model.parent.mkdir()
    model.write_bytes(source.read_bytes())
    assert (
        evaluate_main(
            [
                str(BAG),
                '--output',
                str(tmp_path / 'o'),
                '--in-flight-seconds',
                '3',
                '--model',
                str(model),
            ]
        )
        == 1
    )
    error = capsys.readouterr().err
    assert f'--dictionary FILE, FILE being dictionary {model_id}' in error
    assert IN_FLIGHT_FILE in error and str(model.parent) in error
    assert not (tmp_path / 'o').exists() or not any((tmp_path / 'o').iterdir())


def test_the_per_learner_figure_keeps_every_curve_visible_and_shows_held_out() -> None:
    _, runs = _flight_runs()
    held_out = {kind: {'correlation': 0.1 * n - 0.05} for n, kind in enumerate(runs)}
    figure = learner_figure(runs, 60.0, 'test', held_out=held_out)
    curves_axes, bars_axes = figure.axes
    lines = [
        line
        for line in curves_axes.get_lines()
        if line.get_label()
        in {
            'k-NN, 500 clustered points',
            'k-NN, all points',
            'k-NN, 500 most recent points',
            'Widrow-Hoff (α = 0.05)',
        }
    ]
    assert len(lines) == 4
    styles = {(x.get_linestyle(), x.get_marker(), x.get_linewidth()) for x in lines}
    assert len(styles) == 4  # no two learners drawn alike
    assert len({str(x.get_markevery()) for x in lines}) == 4  # markers not on one another
    low, high = curves_axes.get_ylim()
    data = np.concatenate([run.correlation[np.isfinite(run.correlation)] for run in runs.values()])
    assert low <= data.min() and high >= data.max()
    assert data.min() < -0.2  # the sample flight's Widrow-Hoff dips: the range follows it
    # The legend is outside the axes: it covers no curve.
    figure.canvas.draw()
    legend = curves_axes.get_legend().get_window_extent()
    assert not legend.overlaps(curves_axes.get_window_extent())
    # One bar per learner with its held-out r.
    widths = [patch.get_width() for patch in bars_axes.patches]
    assert widths == pytest.approx([v['correlation'] for v in held_out.values()])
    assert bars_axes.get_xlim()[0] < -0.05


def test_the_printed_window_is_the_one_used(tmp_path, capsys) -> None:
    output = _evaluate(tmp_path, '--window', '60')
    out = capsys.readouterr().out
    figures = json.loads((output / 'evaluation.json').read_text())['learners']
    assert 'r(final 60 s)' not in out
    window = figures['knn']['final_window_s']
    assert 30 < window < 40
    assert f'knn            r(final {window:.0f} s)' in out
    output = _evaluate(tmp_path, '--window', '10', name='w10')
    assert 'r(final 10 s)' in capsys.readouterr().out


def test_a_long_evaluation_prints_progress_lines(tmp_path, capsys) -> None:
    _evaluate(tmp_path, '--progress-seconds', '1e-9')
    lines = [x for x in capsys.readouterr().out.splitlines() if re.search(r'frame \d+/400', x)]
    done = [int(re.search(r'frame (\d+)/', x).group(1)) for x in lines]
    assert len(lines) >= 100 and done == sorted(done) and done[-1] <= 400
    assert 'learners knn_clustered, knn, knn_fifo, widrow_hoff' in lines[0]
    _evaluate(tmp_path, '--progress-seconds', '0', name='quiet')
    assert 'frame ' not in capsys.readouterr().out


def _flight_with_diagnostics(
    folder: Path, contacts: dict[int, int], room=(3.0, 2.5), obstacles=(), ages=None
) -> Path:
    """A simulated flight bag with the sim node's diagnostics every 10 frames: sim time,
    the cumulative wall contacts (`contacts`: frame -> count from then on), the room and its
    furniture (when there is some); and the avoidance node's values at the frames of `ages`
    (frame -> its diagnostics values)."""
    ages = ages or {}
    from delfly_sim_bridge.bag.sample import TOPICS, frame_messages
    from delfly_sim_bridge.bag.typestore import make_typestore
    from delfly_sim_bridge.bag.writer import BagWriter
    from delfly_sim_bridge.sim import SimConfig, Simulator
    from delfly_sim_bridge.sim.obstacles import describe

    config = SimConfig(room_width=room[0], room_depth=room[1], obstacles=tuple(obstacles))
    sim = Simulator(config, 3)
    store = make_typestore()
    t = store.types
    path = folder / 'flight'
    count = 0
    with BagWriter(str(path), store) as writer:
        for topic, typename in TOPICS.items():
            writer.add_topic(topic, typename)
        writer.add_topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray')
        for number in range(200):
            frame = sim.step()
            stamp_ns = round(frame.stamp * 1e9)
            for topic, message in frame_messages(frame, config, store):
                writer.write_message(topic, stamp_ns, message)
            count = contacts.get(number, count)
            if number % 10 == 9:
                values = {
                    'sim_time': f'{frame.stamp:.2f}',
                    'collisions': str(count),
                    'room_width': f'{room[0]:g}',
                    'room_depth': f'{room[1]:g}',
                }
                if obstacles:
                    values['obstacles'] = describe(obstacles)
                    values['obstacle_contacts'] = str(max(count - 1, 0))
                statuses = [
                    t['diagnostic_msgs/msg/DiagnosticStatus'](
                        level=0,
                        name=name,
                        message='',
                        hardware_id='',
                        values=[
                            t['diagnostic_msgs/msg/KeyValue'](key=k, value=v)
                            for k, v in status_values.items()
                        ],
                    )
                    for name, status_values in (
                        ('sim: simulator', values),
                        *((('avoidance: controller', ages[number]),) if number in ages else ()),
                    )
                ]
                stamp = t['builtin_interfaces/msg/Time'](
                    sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9
                )
                header = t['std_msgs/msg/Header'](stamp=stamp, frame_id='')
                writer.write_message(
                    '/diagnostics',
                    stamp_ns,
                    t['diagnostic_msgs/msg/DiagnosticArray'](header=header, status=statuses),
                )
    return path


def test_the_trajectory_has_walls_start_end_direction_and_wall_contacts(tmp_path) -> None:
    from delfly_bringup.experiments.flight_log import FlightLogReader
    from delfly_bringup.experiments.report import trajectory_figure, write_report
    from matplotlib.patches import Rectangle
    from matplotlib.quiver import Quiver

    bag = _flight_with_diagnostics(tmp_path, {45: 1, 120: 3})  # 1, then 2 more contacts
    log = FlightLogReader(bag).read()
    assert log.room == (3.0, 2.5)
    figure = trajectory_figure(log, switch_time=10.0)
    before, after = figure.axes
    walls = [p for p in before.patches if isinstance(p, Rectangle)]
    assert len(walls) == 1 and (walls[0].get_width(), walls[0].get_height()) == (3.0, 2.5)
    assert before.get_xlim() == pytest.approx((-0.2, 3.2))
    assert after.get_ylim() == pytest.approx((-0.2, 2.7))
    for axes, part in (
        (before, log.trajectory[log.trajectory[:, 0] < 10.0]),
        (after, log.trajectory[log.trajectory[:, 0] >= 10.0]),
    ):
        lines = {line.get_label(): line for line in axes.get_lines()}
        assert lines['start'].get_xydata()[0] == pytest.approx(part[0, 1:3])
        assert lines['end'].get_xydata()[0] == pytest.approx(part[-1, 1:3])
        arrows = [c for c in axes.collections if isinstance(c, Quiver)]
        assert len(arrows) == 1 and arrows[0].N >= 5
        # Each arrow points where the path went next.
        index = [int(np.argmin(np.hypot(*(part[:, 1:3] - xy).T))) for xy in arrows[0].XY]
        steps = part[np.array(index) + 1, 1:3] - part[index, 1:3]
        assert np.all(np.sum(steps * np.column_stack([arrows[0].U, arrows[0].V]), axis=1) > 0)
        figure.canvas.draw()
        assert not axes.get_legend().get_window_extent().overlaps(axes.get_window_extent())
    first = {line.get_label(): line for line in before.get_lines()}
    second = {line.get_label(): line for line in after.get_lines()}
    assert len(first['1 wall contact'].get_xydata()) == 1  # the rise in frames 40..49
    assert len(second['2 wall contacts'].get_xydata()) == 1  # one marker for the two
    x, y = second['2 wall contacts'].get_xydata()[0]
    interval = log.trajectory[(log.trajectory[:, 0] > 12.0) & (log.trajectory[:, 0] <= 13.0)]
    gaps = np.minimum.reduce(
        [interval[:, 1], 3.0 - interval[:, 1], interval[:, 2], 2.5 - interval[:, 2]]
    )
    assert min(x, 3.0 - x, y, 2.5 - y) == pytest.approx(gaps.min())  # nearest the wall
    summary = write_report(log, tmp_path / 'report', switch_time=10.0)
    assert summary['room_m'] == [3.0, 2.5] and summary['wall_contacts'] == 3
    assert (tmp_path / 'report' / 'trajectory.png').stat().st_size > 10_000


def test_the_trajectory_draws_the_furniture_and_places_contacts_at_it(tmp_path) -> None:
    from delfly_bringup.experiments.flight_log import FlightLogReader
    from delfly_bringup.experiments.report import trajectory_figure, write_report
    from delfly_sim_bridge.sim.obstacles import Box, Pillar
    from matplotlib.patches import Circle, Rectangle

    furniture = (Box(0.8, 0.5, 0.6, 0.4, 0.75, name='table'), Pillar(2.5, 2.0, 0.2))
    bag = _flight_with_diagnostics(tmp_path, {45: 1, 150: 3}, obstacles=furniture)
    log = FlightLogReader(bag).read()
    assert [(o.kind, o.x, o.y, o.name) for o in log.obstacles] == [
        ('box', 0.8, 0.5, 'table'),
        ('pillar', 2.5, 2.0, ''),
    ]
    figure = trajectory_figure(log, switch_time=10.0)
    for axes in figure.axes:
        boxes = [p for p in axes.patches if isinstance(p, Rectangle)]
        assert len(boxes) == 2  # the walls and the table, at its footprint
        assert boxes[1].get_xy() == pytest.approx((0.5, 0.3))
        assert (boxes[1].get_width(), boxes[1].get_height()) == pytest.approx((0.6, 0.4))
        assert boxes[1].get_hatch() == '//'  # lower than the camera: flown over
        (pillar,) = [p for p in axes.patches if isinstance(p, Circle)]
        assert pillar.center == pytest.approx((2.5, 2.0)) and pillar.radius == 0.2
        assert 'table' in [text.get_text() for text in axes.texts]
    (contact,) = [line for line in figure.axes[0].get_lines() if 'contact' in line.get_label()]
    assert contact.get_label() == '1 wall or obstacle contact'
    summary = write_report(log, tmp_path / 'report', switch_time=10.0)
    assert [row['type'] for row in summary['obstacles']] == ['box', 'pillar']
    assert summary['wall_contacts'] == 3 and summary['wall_contacts_before_switch'] == 1
    assert summary['obstacle_contacts'] == 2 and summary['obstacle_contacts_before_switch'] == 0


def test_the_report_gives_the_estimates_age_the_controller_saw(tmp_path) -> None:
    """The avoidance node's last estimate_age_ms_mean/max (the graph's lag from camera to
    controller) go into the summary; an unreadable or NaN one (no estimate yet) does not
    replace an earlier one."""
    from delfly_bringup.experiments.flight_log import FlightLogReader
    from delfly_bringup.experiments.report import write_report

    ages = {
        49: {'estimate_age_ms_mean': 'nan', 'estimate_age_ms_max': '0.0'},
        99: {'estimate_age_ms_mean': '2.5', 'estimate_age_ms_max': '100.0'},
        149: {'estimate_age_ms_mean': '3.1', 'estimate_age_ms_max': '200.0'},
        199: {'estimate_age_ms_mean': 'x', 'estimate_age_ms_max': '300.0'},
    }
    log = FlightLogReader(_flight_with_diagnostics(tmp_path, {}, ages=ages)).read()
    assert log.estimate_age_ms == (3.1, 200.0)
    summary = write_report(log, tmp_path / 'report', switch_time=10.0)
    assert (summary['estimate_age_ms_mean'], summary['estimate_age_ms_max']) == (3.1, 200.0)
    bare = FlightLogReader(_flight_with_diagnostics(tmp_path / 'bare', {})).read()
    assert bare.estimate_age_ms is None
    assert 'estimate_age_ms_mean' not in write_report(bare, tmp_path / 'bare_report', None)


def test_a_trajectory_without_a_known_room_has_no_walls(tmp_path) -> None:
    from delfly_bringup.experiments.flight_log import FlightLogReader
    from delfly_bringup.experiments.report import trajectory_figure
    from matplotlib.patches import Rectangle

    log = FlightLogReader(BAG).read()
    assert log.room is None
    (axes,) = trajectory_figure(log, switch_time=None).axes
    assert not [p for p in axes.patches if isinstance(p, Rectangle)]
    labels = {line.get_label() for line in axes.get_lines()}
    assert {'start', 'end', 'path'} <= labels
    (walls,) = trajectory_figure(log, None, room=(4.0, 4.0)).axes[0:1]
    assert [p for p in walls.patches if isinstance(p, Rectangle)]


def _rover_bag(folder: Path) -> Path:
    """The sample flight as a rover would record it: its own topic names, an ultrasonic
    range sensor (the true distance ahead up to 4 m, +inf beyond) and no ground truth."""
    from delfly_sim_bridge.bag import BagReader, BagWriter, make_typestore

    store = make_typestore()
    names = {'/camera/image_raw': '/front_cam/image', '/odom': '/wheel_odom'}
    path = folder / 'rover'
    with BagWriter(path, store) as writer:
        for message in BagReader(BAG).messages():
            if message.topic == '/ground_truth/range':
                reading = store.deserialize_cdr(message.data, message.typename)
                reading.radiation_type, reading.max_range = 0, 4.0  # ULTRASOUND
                if reading.range > 4.0:
                    reading.range = float('inf')
                writer.add_topic('/sonar', message.typename)
                writer.write_message('/sonar', message.log_time_ns, reading)
            elif message.topic in names:
                writer.add_topic(names[message.topic], message.typename)
                writer.write(names[message.topic], message.log_time_ns, message.data)
    return path


def test_evaluate_takes_the_robots_topics_and_scores_against_its_range_sensor(tmp_path, capsys):
    bag = _rover_bag(tmp_path)
    # Without the topic options: one line naming what the bag has.
    assert evaluate_main([str(bag), '--output', str(tmp_path / 'no'), *SHORT]) == 1
    err = capsys.readouterr().err
    expected = 'no image topic camera/image_raw (its image topics: /front_cam/image); --image'
    assert expected in err
    assert not (tmp_path / 'no').exists()
    output = _evaluate(
        tmp_path,
        '--image-topic',
        'front_cam/image',
        '--range-topic',
        'sonar',
        '--odom-topic',
        'wheel_odom',
        bag=bag,
    )
    out = capsys.readouterr().out
    document = json.loads((output / 'evaluation.json').read_text())
    (said,) = [line for line in out.splitlines() if 'scored against' in line]
    assert (
        'the range sensor (sonar):' in said and 'since the bag has no ground_truth/range' in said
    )
    assert document['truth'].startswith('the range sensor (sonar)')
    assert document['topics'] == {
        'image': 'front_cam/image',
        'range': 'sonar',
        'odom': 'wheel_odom',
        'truth': 'ground_truth/range',
    }
    knn = document['learners']['knn']
    assert knn['near_collisions'] >= 3 and knn['labelled_total'] > 0
    assert knn['correlation_whole_flight'] > 0.3  # the sonar reads what the camera sees
    assert 0 < knn['mean_absolute_error_m'] < 1.5
    assert re.search(r'knn +r\(final \d+ s\) = [0-9.-]+ +mean abs error [0-9.]+ m', out)


def test_the_report_gives_the_error_in_metres_and_explains_a_fall_after_the_switch(tmp_path):
    """Before the switch the vehicle flies into walls (distances 0.5..4 m); after it, it
    turns away early (1.5..2.5 m): the same estimate error gives a lower r. The summary
    says so in one line, with the spreads and the mean errors."""
    from delfly_bringup.experiments.flight_log import FlightLog
    from delfly_bringup.experiments.report import plot_correlation, summarise

    rng = np.random.default_rng(3)
    stamps = np.arange(0.0, 600.0, 0.1)
    before = stamps < 300.0
    truth = np.where(before, 2.25 + 1.75 * np.sin(stamps / 7.0), 2.0 + 0.5 * np.sin(stamps / 7.0))
    raw = truth + rng.normal(0.0, 0.4, stamps.size)
    log = FlightLog(Path('synthetic'))
    log.ground_truth = np.column_stack([stamps, truth])
    log.estimates = {'front': np.column_stack([stamps, raw, raw])}
    summary = summarise(log, 'front', 60.0, 300.0)
    assert summary['mean_absolute_error_m'] == pytest.approx(0.4 * np.sqrt(2 / np.pi), abs=0.02)
    assert summary['mean_absolute_error_before_switch_m'] == pytest.approx(
        summary['mean_absolute_error_after_switch_m'], abs=0.03
    )
    assert summary['truth_spread_before_switch_m'] > 3 * summary['truth_spread_after_switch_m']
    assert summary['correlation_after_switch'] < summary['correlation_before_switch'] - 0.2
    note = summary['correlation_after_switch_note']
    assert note.startswith(f'r fell from {summary["correlation_before_switch"]:.2f} to ')
    assert 'narrower range of distances' in note and 'mean error went from' in note
    # The plot: from -0.2 to 1 (the curves stay above 0), and the line under it.
    import matplotlib.pyplot as plt

    figures = []
    original = plt.subplots

    def keep(*args, **kwargs):
        made = original(*args, **kwargs)
        figures.append(made[0])
        return made

    plt.subplots = keep
    try:
        plot_correlation(log, tmp_path / 'r.png', 'front', 60.0, 300.0)
    finally:
        plt.subplots = original
    (figure,) = figures
    low, high = figure.axes[0].get_ylim()
    assert low == pytest.approx(-0.2) and high == pytest.approx(1.025)
    assert [t.get_text() for t in figure.texts] == [note]
    # No switch, or no fall: no line.
    assert 'correlation_after_switch_note' not in summarise(log, 'front', 60.0, None)


def test_the_report_gives_a_lockstep_flights_answers_timeouts_and_waits(tmp_path) -> None:
    """The simulator's last lockstep figures go into the summary; an unreadable set is said
    in the log's warnings and does not replace the earlier one."""
    from delfly_bringup.experiments.flight_log import FlightLogReader
    from delfly_bringup.experiments.report import write_report

    figures = {
        99: {
            'lockstep_answers': '99',
            'lockstep_timeouts': '1',
            'lockstep_late_answers': '0',
            'lockstep_wait_ms_mean': '8.50',
            'lockstep_wait_ms_max': '10012.00',
        },
        199: {'lockstep_answers': 'many', 'lockstep_timeouts': '1'},
    }
    log = FlightLogReader(_flight_with_diagnostics(tmp_path, {}, ages=figures)).read()
    assert log.lockstep is not None and log.lockstep['lockstep_answers'] == 99.0
    assert any('lockstep' in warning for warning in log.warnings)
    summary = write_report(log, tmp_path / 'report', switch_time=10.0)
    assert summary['lockstep_timeouts'] == 1.0 and summary['lockstep_wait_ms_max'] == 10012.0
    bare = FlightLogReader(_flight_with_diagnostics(tmp_path / 'bare', {})).read()
    assert bare.lockstep is None
    assert 'lockstep_timeouts' not in write_report(bare, tmp_path / 'bare_report', None)
