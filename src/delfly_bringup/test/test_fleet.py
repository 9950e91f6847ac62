"""The fleet runner without a cluster: task order, errors named, the progress bar."""

import io

import pytest
from delfly_bringup.experiments import fleet
from delfly_bringup.experiments.fleet import FleetError, ProgressBar, run_tasks

pytestmark = pytest.mark.unit


def power(base: int, exponent: int) -> int:
    if base < 0:
        raise ValueError('no negative bases here')
    return base**exponent


def test_tasks_in_this_process_come_back_in_order_and_each_is_seen():
    seen = []
    stream = io.StringIO()
    bar = ProgressBar(3, 'test', stream)
    results = run_tasks(
        power,
        [(2, 3), (3, 2), (5, 0)],
        ['two', 'three', 'five'],
        progress=bar,
        on_result=lambda index, result: seen.append((index, result)),
    )
    assert results == [8, 9, 1]
    assert seen == [(0, 8), (1, 9), (2, 1)]
    lines = stream.getvalue().splitlines()  # not a terminal: one line per task
    assert len(lines) == 3 and lines[-1].startswith('[test] [' + '#' * ProgressBar.WIDTH + ']')
    assert '3/3 100%' in lines[-1] and lines[-1].endswith('five')
    assert '1/3 33%' in lines[0] and 'left' in lines[0]


def test_a_failing_task_is_named_with_its_cause():
    with pytest.raises(FleetError, match=r'minus two: ValueError: no negative') as caught:
        run_tasks(power, [(2, 1), (-2, 1)], ['two', 'minus two'])
    assert isinstance(caught.value.__cause__, ValueError)
    with pytest.raises(ValueError, match='one label per task'):
        run_tasks(power, [(2, 1)], [])


def test_with_a_failure_list_the_other_tasks_run_on_and_the_failure_is_named():
    failures: list[FleetError] = []
    stream = io.StringIO()
    results = run_tasks(
        power,
        [(2, 1), (-2, 1), (3, 2)],
        ['two', 'minus two', 'three'],
        progress=ProgressBar(3, 'test', stream),
        failures=failures,
    )
    assert results == [2, None, 9]
    assert [str(f) for f in failures] == ['minus two: ValueError: no negative bases here']
    assert isinstance(failures[0].__cause__, ValueError)
    lines = stream.getvalue().splitlines()
    assert lines[1].endswith('minus two: FAILED') and '3/3' in lines[2]


def test_the_bar_counts_time_and_says_where_tasks_run():
    now = [100.0]
    bar = ProgressBar(4, 'rooms', io.StringIO(), monotonic=lambda: now[0])
    now[0] += 30.0
    bar.advance('a')
    assert '1/4 25% 0:30 elapsed ~1:30 left  a' in bar.stream.getvalue()
    assert fleet.where(1, None) == 'in this process'
    assert fleet.where(3, None) == 'on a local Dask cluster of 3 worker processes'
    assert fleet.where(1, 'tcp://h:8786') == 'on the Dask cluster at tcp://h:8786'


def test_an_unreachable_scheduler_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(fleet, 'CONNECT_TIMEOUT_S', 1.0)
    with pytest.raises(FleetError, match='cannot reach the Dask scheduler at tcp://127.0.0.1:9'):
        run_tasks(power, [(1, 1)], ['one'], scheduler='tcp://127.0.0.1:9')


def test_wall_times_are_left_out_at_every_depth_and_nothing_else():
    document = {
        'seconds': 3.2,
        'rooms': [{'room': 'hall', 'seconds': 1.0, 'r': 0.51}, {'learning_seconds': 2, 'r': 0.4}],
        'seconds_for_all_learners': 9.0,
        'bag': '/x',
    }
    kept = {'rooms': [{'room': 'hall', 'r': 0.51}, {'r': 0.4}], 'bag': '/x'}
    assert fleet.without_wall_times(document) == kept
    assert fleet.without_wall_times(document, ('bag', 'r')) == {
        'seconds': 3.2,
        'rooms': [{'room': 'hall', 'seconds': 1.0}, {'learning_seconds': 2}],
        'seconds_for_all_learners': 9.0,
    }
    assert document['seconds'] == 3.2  # the document itself is left as it was
