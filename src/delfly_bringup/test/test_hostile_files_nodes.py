"""Hostile dictionary and model files at the node and command level: the histogram node's
`dictionary_file` and `delfly evaluate --model` refuse a 100k-deep JSON file and a FIFO with
a one-line reason instead of crashing (RecursionError) or hanging (FIFO); a running node
keeps its dictionary and goes on."""

from __future__ import annotations

import json
import os
import subprocess
import time

import pytest
import rclpy
from delfly_bringup.experiments.offline_eval import main as evaluate_main
from delfly_bringup.packages import executable_path
from delfly_runtime.exit_status import EXIT_CONFIG
from delfly_runtime.params import ParameterValidationError
from delfly_sim_bridge.bag.damage import KINDS, damaged_copy
from delfly_sim_bridge.bag.sample import write_flight
from delfly_ssl_learner.histogram_node import HistogramNode
from rclpy.parameter import Parameter


@pytest.fixture
def context(context):
    return context


def deep(tmp_path):
    path = tmp_path / 'deep.json'
    path.write_text('[' * 100_000 + ']' * 100_000)
    return path


def fifo(tmp_path):
    path = tmp_path / 'textons.fifo'
    os.mkfifo(path)
    return path


HOSTILE = {'deep JSON': (deep, 'nested'), 'FIFO': (fifo, 'FIFO')}


@pytest.mark.node
@pytest.mark.parametrize('hostile', sorted(HOSTILE))
def test_histogram_node_refuses_a_hostile_dictionary_at_start(
    context, tmp_path, hostile, within_seconds
):
    make, reason = HOSTILE[hostile]
    path = make(tmp_path)

    def construct():
        try:
            HistogramNode(
                context=context,
                parameter_overrides=[
                    Parameter('dictionary_mode', value='file'),
                    Parameter('dictionary_file', value=str(path)),
                ],
            )
        except ParameterValidationError as exc:
            return exc
        return None

    error = within_seconds(construct)
    assert isinstance(error, ParameterValidationError), 'the node started with a hostile file'
    assert reason in str(error)


@pytest.mark.node
@pytest.mark.parametrize('hostile', sorted(HOSTILE))
def test_histogram_node_refuses_a_hostile_dictionary_at_run_time(
    context, tmp_path, hostile, within_seconds
):
    make, reason = HOSTILE[hostile]
    path = make(tmp_path)
    node = HistogramNode(
        context=context, parameter_overrides=[Parameter('dictionary_mode', value='file')]
    )
    try:
        before = node.in_flight.extractor
        results = within_seconds(
            lambda: node.set_parameters([Parameter('dictionary_file', value=str(path))])
        )
        assert not results[0].successful and reason in results[0].reason
        assert node.in_flight.extractor is before
        assert node.get_parameter('dictionary_file').value == ''
    finally:
        node.destroy_node()


@pytest.mark.integration
@pytest.mark.parametrize('hostile', sorted(HOSTILE))
def test_histogram_process_ends_with_one_line_for_a_hostile_dictionary(tmp_path, hostile):
    make, reason = HOSTILE[hostile]
    path = make(tmp_path)
    proc = subprocess.Popen(
        [
            str(executable_path('delfly_ssl_learner', 'histogram_node')),
            '--ros-args',
            '-p',
            'dictionary_mode:=file',
            '-p',
            f'dictionary_file:={path}',
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        out, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == EXIT_CONFIG, out  # a configuration error, not respawned
    assert 'Traceback' not in out and 'RecursionError' not in out
    lines = [line for line in out.splitlines() if 'cannot start' in line]
    assert len(lines) == 1 and reason in lines[0], out


@pytest.fixture(scope='module')
def short_flight(tmp_path_factory):
    bag = tmp_path_factory.mktemp('flight') / 'short'
    write_flight(str(bag), duration=8.0, seed=3)
    return bag


@pytest.mark.node
@pytest.mark.parametrize('hostile', sorted(HOSTILE))
def test_evaluate_refuses_a_hostile_model_file(
    tmp_path, short_flight, capsys, hostile, within_seconds
):
    make, reason = HOSTILE[hostile]
    model = make(tmp_path)
    started = time.monotonic()
    status = within_seconds(
        lambda: evaluate_main(
            [
                str(short_flight),
                '--learners',
                'knn',
                '--in-flight-seconds',
                '2',
                '--model',
                str(model),
                '--output',
                str(tmp_path / 'eval'),
            ]
        ),
        seconds=120.0,
    )
    assert status == 1, f'{time.monotonic() - started:.1f} s'
    err = capsys.readouterr().err
    assert 'Traceback' not in err
    assert [line for line in err.splitlines() if 'error' in line and reason in line], err


@pytest.mark.node
def test_evaluate_reads_a_damaged_bag_and_says_what_it_skipped(tmp_path, short_flight, capsys):
    bag, _, _, _ = damaged_copy(short_flight, KINDS['bad byte in a chunk'], tmp_path)
    out = tmp_path / 'eval'
    status = evaluate_main(
        [str(bag), '--learners', 'knn', '--in-flight-seconds', '2', '--output', str(out)]
    )
    assert status == 0  # was: zstandard.backend_c.ZstdError, 0 messages
    err = capsys.readouterr().err
    assert [line for line in err.splitlines() if 'warning' in line and 'skipped' in line], err
    damage = json.loads((out / 'evaluation.json').read_text())['bag_damage']
    assert damage['skipped_chunks'] == 1 and damage['lost_messages'] > 0


def spin_call(node, context, service_type, name, request, timeout=20.0):
    """Call a service of `node` from a probe node in the same private context."""
    from rclpy.executors import SingleThreadedExecutor

    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe)
    try:
        client = probe.create_client(service_type, name)
        deadline = time.monotonic() + timeout
        while not client.service_is_ready() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        future = client.call_async(request)
        while not future.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        assert future.done(), f'{name}: no answer within {timeout} s (hangs)'
        return future.result()
    finally:
        executor.remove_node(node)
        executor.shutdown()
        probe.destroy_node()


def learner(context, model_dir):
    """A learner told its dictionary (it autoloads once that is known) with one model file."""
    from delfly_ssl_learner.learner_node import LearnerNode

    return LearnerNode(
        context=context,
        parameter_overrides=[
            Parameter('model_directory', value=str(model_dir)),
            Parameter('model_file', value='model.json'),
            Parameter('dictionary_id', value='0123456789abcdef'),
            Parameter('autosave', value=False),
        ],
    )


def spin_until(node, context, condition, timeout=10.0):
    """Spin the node (its autoload runs on its I/O callback group) until condition()."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + timeout
    try:
        while not condition() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.remove_node(node)
        executor.shutdown()
    return condition()


@pytest.mark.node
@pytest.mark.parametrize('hostile', sorted(HOSTILE))
def test_learner_autoload_refuses_a_hostile_model_file_and_starts(
    context, tmp_path, hostile, within_seconds
):
    make, _ = HOSTILE[hostile]
    make(tmp_path).rename(tmp_path / 'model.json')
    node = within_seconds(lambda: learner(context, tmp_path))  # a FIFO hung it before
    try:
        assert spin_until(node, context, lambda: not (tmp_path / 'model.json').exists())
        assert len(list(tmp_path.glob('model.json.refused-*'))) == 1
    finally:
        node.destroy_node()


@pytest.mark.node
@pytest.mark.parametrize('hostile', sorted(HOSTILE))
def test_learner_load_service_refuses_a_hostile_file_then_saves(context, tmp_path, hostile):
    from delfly_ssl_msgs.srv import LoadModel, SaveModel

    make, reason = HOSTILE[hostile]
    path = tmp_path / 'default' / 'hostile.json'  # service paths are in the vehicle's folder
    path.parent.mkdir()
    make(tmp_path).rename(path)
    node = learner(context, tmp_path)
    try:
        answer = spin_call(
            node, context, LoadModel, 'learner/load', LoadModel.Request(path=path.name)
        )
        assert not answer.success and reason in answer.message, answer.message
        saved = spin_call(
            node, context, SaveModel, 'learner/save', SaveModel.Request(path='ok.json')
        )
        # answered (it hung behind the FIFO before); an empty learner has nothing to save
        assert not saved.success and 'nothing to save' in saved.message, saved.message
    finally:
        node.destroy_node()
