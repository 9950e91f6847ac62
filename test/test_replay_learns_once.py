"""Replays that learn once (issue 23): `replay_learning` of a recorded flight plays only its
inputs, so each near collision is labelled once; played whole, the recorded near collisions
come on top of the ones the graph's proximity node finds again (twice each, with a WARN);
a bag without the camera and the range sensor is one clear error.

The recorded flight is the sample bag plus what a live graph records beside it: the
near_collision messages its proximity node published (computed here with the same core
detector and settings, so they are those the replay's proximity node finds again)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from delfly_sim_bridge.bag import BagReader, BagWriter, make_typestore
from delfly_ssl_learner.core.proximity import NearCollisionDetector

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / 'bags' / 'sim_flight_40s'
PROXIMITY = REPO / 'src' / 'delfly_ssl_learner' / 'config' / 'proximity.yaml'


def recorded_flight(path: Path, only: tuple[str, ...] = ()) -> int:
    """The sample flight with its derived near_collision topic (or only the `only` topics);
    returns how many near collisions it holds."""
    store = make_typestore()
    settings = yaml.safe_load(PROXIMITY.read_text())['/**/proximity']['ros__parameters']
    detector = NearCollisionDetector(
        **{k: settings[k] for k in ('trigger_distance', 'debounce', 'hysteresis')},
        rearm_samples=settings['rearm_samples'],
        repeat_interval=settings['repeat_interval'],
    )
    reader = BagReader(SAMPLE)
    events = 0
    with BagWriter(path, store) as writer:
        if not only:
            writer.add_topic('/near_collision', 'delfly_ssl_msgs/msg/NearCollision')
        for message in reader.messages():
            if only and message.topic not in only:
                continue
            writer.add_topic(message.topic, message.typename)
            writer.write(message.topic, message.log_time_ns, message.data)
            if only or message.topic != '/proximity':
                continue
            reading = store.deserialize_cdr(message.data, message.typename)
            stamp = reading.header.stamp.sec + reading.header.stamp.nanosec * 1e-9
            event = detector.feed(stamp, reading.range, reading.min_range, reading.max_range)
            if event is None:
                continue
            nanoseconds = round(event.stamp * 1e9)
            t = store.types
            near = t['delfly_ssl_msgs/msg/NearCollision'](
                header=t['std_msgs/msg/Header'](
                    stamp=t['builtin_interfaces/msg/Time'](
                        sec=nanoseconds // 10**9, nanosec=nanoseconds % 10**9
                    ),
                    frame_id='proximity',
                ),
                trigger_distance=event.distance,
                speed=settings['speed'],
            )
            writer.write_message('/near_collision', message.log_time_ns, near)
            events += 1
    return events


def replay(tmp_path: Path, bag: Path, *words: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, 'ROS_LOG_DIR': str(tmp_path / 'ros_logs')}
    return subprocess.run(
        [
            sys.executable,
            '-m',
            'delfly_bringup.cli',
            'launch',
            'replay_learning',
            f'bag:={bag}',
            'rate:=4.0',
            f'model_directory:={tmp_path / "models"}',
            *words,  # launch arguments go before the options
            '--fresh',
            # The shipped dictionary: the learner expects it from the start, so every near
            # collision of the flight is learned (none falls before an in-flight dictionary).
            '--set',
            'histogram.dictionary_mode=file',
            '--colour',
            'never',
        ],
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
    )


def labelled(output: str) -> list[str]:
    """The learner's line for each near collision it learned from."""
    return [
        line
        for line in output.splitlines()
        if line.startswith('[learner]') and 'near collision at' in line
    ]


def test_a_replay_of_a_recorded_flight_labels_each_near_collision_once(tmp_path):
    bag = tmp_path / 'flight'
    recorded = recorded_flight(bag)
    assert recorded >= 3
    done = replay(tmp_path, bag)
    assert done.returncode == 0, done.stdout + done.stderr
    out = done.stdout
    assert len(labelled(out)) == recorded, out
    (said,) = [line for line in out.splitlines() if 'left out:' in line]
    assert f'left out: near_collision ({recorded})' in said and 'topics:=[all]' in said
    assert 'are played too' not in out
    # Played whole (what replay_learning did before): every one twice, and a WARN says why.
    whole = replay(tmp_path, bag, 'topics:=[all]')
    assert whole.returncode == 0, whole.stdout + whole.stderr
    assert len(labelled(whole.stdout)) == 2 * recorded, whole.stdout
    (warning,) = [line for line in whole.stdout.splitlines() if 'are played too' in line]
    assert "the bag's near_collision are played too" in warning and 'WARN' in warning


def test_a_bag_without_camera_and_range_is_one_clear_error(tmp_path):
    bag = tmp_path / 'odom_only'
    recorded_flight(bag, only=('/odom',))
    done = replay(tmp_path, bag)
    assert done.returncode != 0
    out = done.stdout + done.stderr
    errors = [line for line in out.splitlines() if 'has no camera/image_raw, proximity' in line]
    assert len(errors) == 1, out
    assert 'its topics: /odom' in errors[0]
    assert 'Traceback' not in out, out
