"""Two graphs on two ROS domains never share or overwrite a model (issue 23).

As a user starts them: `delfly launch` of the installed graphs with their default folders
(HOME is the test's folder, so `~/.local/share/delfly_ssl/models` is the test's too). A live
`sim_learning` on one domain and a `replay_learning` on another learn into folders of their
own, each model saying who saved it; the same `sim_learning` started a second time on a third
domain while the first runs is refused the folder, naming the first, and changes nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from delfly_ssl_learner.core.model_file import load_model

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]
BAG = REPO / 'bags' / 'sim_flight_40s'
MODELS = Path('.local/share/delfly_ssl/models')


def launch(home: Path, domain: int, *words: str) -> subprocess.Popen[str]:
    env = {
        **os.environ,
        'HOME': str(home),
        'ROS_DOMAIN_ID': str(domain),
        'ROS_LOG_DIR': str(home / 'ros_logs'),
    }
    return subprocess.Popen(
        [sys.executable, '-m', 'delfly_bringup.cli', 'launch', *words, '--colour', 'never'],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )


def wait_for(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.2)
    return bool(condition())


def model_files(folder: Path) -> list[Path]:
    return sorted(folder.glob('knn_clustered-*.json'))


def test_two_graphs_on_two_domains_never_share_or_overwrite_a_model(tmp_path):
    home = tmp_path / 'home'
    home.mkdir()
    base = int(os.environ.get('ROS_DOMAIN_ID', '1'))
    live_domain, replay_domain, second_domain = (1 + (base + k * 61) % 200 for k in (3, 5, 7))
    fast = ['--set', 'histogram.in_flight_seconds=4.0']
    live = launch(home, live_domain, 'sim_learning', 'rate:=4.0', *fast, '--duration', '40')
    replay = launch(
        home, replay_domain, 'replay_learning', f'bag:={BAG}', 'rate:=4.0', *fast, '--fresh'
    )
    sim_folder = home / MODELS / 'sim_learning' / 'default'
    replay_folder = home / MODELS / 'replay_learning' / 'default'
    try:
        assert wait_for((sim_folder / '.learner.lock').exists, 30)
        # The same graph again, on a third domain: refused the live graph's folder at start.
        second = launch(home, second_domain, 'sim_learning', 'rate:=4.0', '--duration', '30')
        out, _ = second.communicate(timeout=60)
        assert second.returncode != 0, out
        assert f'model folder {sim_folder} is in use by another learner' in out, out
        assert f'of graph sim_learning, ROS domain {live_domain}' in out, out
        replay_out, _ = replay.communicate(timeout=120)
        assert replay.returncode == 0, replay_out
        live_out, _ = live.communicate(timeout=120)
        assert live.returncode == 0, live_out
    finally:
        for process in (live, replay):
            if process.poll() is None:
                process.kill()
    (sim_model,) = model_files(sim_folder)
    (replay_model,) = model_files(replay_folder)
    saved = {path: load_model(path).metadata['saved_by'] for path in (sim_model, replay_model)}
    assert saved[sim_model]['graph'] == 'sim_learning'
    assert saved[sim_model]['ros_domain'] == str(live_domain)
    assert saved[replay_model]['graph'] == 'replay_learning'
    assert saved[replay_model]['ros_domain'] == str(replay_domain)
    # Each graph's in-flight dictionary beside its own models, none in another's folder.
    assert (sim_folder / 'textons_in_flight.json').is_file()
    assert (replay_folder / 'textons_in_flight.json').is_file()
    assert sorted(p.name for p in (home / MODELS).iterdir()) == ['replay_learning', 'sim_learning']
    assert 'REUSED' not in live_out and 'REUSED' not in replay_out
    # A second replay reuses the replay's own model and says where it came from.
    before = json.loads(replay_model.read_text())['metadata']['labelled_total']
    again = launch(home, replay_domain, 'replay_learning', f'bag:={BAG}', 'rate:=4.0', *fast)
    again_out, _ = again.communicate(timeout=120)
    assert again.returncode == 0, again_out
    reused = [line for line in again_out.splitlines() if 'REUSED the model' in line]
    assert len(reused) == 1 and str(replay_model) in reused[0], again_out
    assert f'graph replay_learning on ROS domain {replay_domain}' in reused[0]
    assert json.loads(replay_model.read_text())['metadata']['labelled_total'] >= before
    assert model_files(sim_folder) == [sim_model]
    assert load_model(sim_model).metadata['saved_by'] == saved[sim_model]  # untouched
