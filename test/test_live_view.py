"""The live view next to a running graph (simulator, histogram, proximity, learner, avoidance
and view, each its own process over real DDS), seen from outside as a user sees it:

- the protocol's own JavaScript client (@foxglove/ws-protocol, tools/web/probe.mjs) connects
  over a real WebSocket, subscribes to the camera, its annotations, the estimates and the
  scene, and decodes them with the schemas the server advertises;
- headless Chromium opens the view's ground-station page and watches it update.

One graph serves both tests (a module fixture): starting it is most of their time.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest
from graph_helpers import RunningGraph, learning_processes

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]
WEB = REPO / 'tools' / 'web'
SCREENSHOT = REPO / 'docs' / 'ground_station.png'


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def skip_for(missing: str | None) -> None:
    """Skip with the reason, visibly; CI (.ci/run sets DELFLY_REQUIRE_BROWSER) fails instead."""
    if missing is None:
        return
    if os.environ.get('DELFLY_REQUIRE_BROWSER'):
        pytest.fail(f'this test must run here (DELFLY_REQUIRE_BROWSER is set): {missing}')
    pytest.skip(missing)


def node_client_missing() -> str | None:
    if shutil.which('node') is None:
        return 'node is not installed (apt-get install nodejs npm)'
    if not (WEB / 'node_modules' / '@foxglove' / 'ws-protocol').is_dir():
        return 'tools/web/node_modules is missing (tools/setup runs npm ci when npm exists)'
    return None


@pytest.fixture(scope='module')
def live_graph(tmp_path_factory):
    """The learning graph in the simulator plus the view, on a domain of its own."""
    tmp = tmp_path_factory.mktemp('live_view')
    domain = 1 + (int(os.environ.get('ROS_DOMAIN_ID', '1')) + 101) % 200
    ports = {'port': free_port(), 'http_port': free_port()}
    processes = learning_processes(
        tmp / 'models',
        sim={'real_time_factor': 2.0, 'seed': 3},
        view={**ports, 'scene_period': 0.25},
        avoidance={'vision_start_time': 15.0, 'vision_start_reference': 'clock'},
    )
    graph = RunningGraph(
        processes,
        tmp / 'logs',
        use_sim_time=True,
        env={'ROS_DOMAIN_ID': str(domain), 'TMPDIR': str(tmp)},
    )
    with graph:
        yield graph, ports


def probe(url: str, topics: list[str], count: int, timeout: float = 40.0) -> dict:
    """Run the Node.js protocol client; its JSON result (it exits 1 on a timeout)."""
    result = subprocess.run(
        ['node', str(WEB / 'probe.mjs'), url, *topics, '--count', str(count)]
        + ['--timeout', str(timeout)],
        capture_output=True,
        text=True,
        timeout=timeout + 20,
        check=False,
        cwd=WEB,
    )
    assert result.stdout, result.stderr[-2000:]
    return {'status': result.returncode, **json.loads(result.stdout)}


def test_a_protocol_client_decodes_image_estimates_annotations_and_scene(live_graph) -> None:
    skip_for(node_client_missing())
    graph, ports = live_graph
    url = f'ws://127.0.0.1:{ports["port"]}'
    topics = ['/camera/image_raw', '/camera/annotations', '/distance/estimates', '/view/scene']
    deadline = time.monotonic() + 60
    while True:  # until the simulator flies and the learner answers (processes start slowly)
        result = probe(url, topics, count=3)
        if result['status'] == 0 or time.monotonic() > deadline:
            break
    assert result['status'] == 0, (json.dumps(result)[:3000], graph.log()[-3000:])
    assert result['errors'] == []
    channels = result['topics']

    image = channels['/camera/image_raw']
    assert (image['schemaName'], image['encoding']) == ('sensor_msgs/msg/Image', 'cdr')
    frame = image['last']
    assert (frame['width'], frame['height'], frame['encoding']) == (128, 96, 'rgb8')
    assert frame['data'] == {'bytes': 128 * 96 * 3} and frame['step'] == 384

    estimates = channels['/distance/estimates']
    assert estimates['schemaName'] == 'delfly_ssl_msgs/msg/DistanceEstimateArray'
    message = estimates['last']
    assert message['learner'] == 'knn_clustered'
    assert {e['region'] for e in message['estimates']} == {'full', 'front', 'left'}
    for estimate in message['estimates']:
        assert set(estimate) == {'region', 'distance', 'distance_filtered', 'spread'}

    annotations = channels['/camera/annotations']
    assert (annotations['schemaName'], annotations['encoding']) == (
        'foxglove.ImageAnnotations',
        'protobuf',
    )
    drawn = annotations['last']
    assert len(drawn['points']) == 5  # the split line, per region an outline and a bar
    split = drawn['points'][0]
    assert split['type'] == 'LINE_LIST'
    assert [p['x'] for p in split['points']] == [64, 64]  # front_split 0.5 of 128 px
    assert [p['y'] for p in split['points']] == [0, 96]
    texts = [t['text'] for t in drawn['texts']]
    assert len(texts) == 2 and texts[0].startswith('front') and texts[1].startswith('left')
    stamp = drawn['points'][1]['timestamp']
    frame_time = stamp['seconds'] + stamp['nanos'] * 1e-9
    # the image's own stamp (sim time, a frame every 0.1 s), not the time it was drawn
    assert frame_time > 0 and abs(frame_time * 10 - round(frame_time * 10)) < 1e-6

    scene = channels['/view/scene']
    assert (scene['schemaName'], scene['encoding']) == ('foxglove.SceneUpdate', 'protobuf')
    entities = {e['id']: e for e in scene['last']['entities']}
    assert {'room', 'trajectory', 'rays'} <= set(entities)
    room = entities['room']['lines'][0]['points']
    assert len(room) == 24  # 12 edges of the simulator's 4 × 4 × 2.5 m room
    assert {p['x'] for p in room} == {0, 4} and {p['z'] for p in room} == {0, 2.5}
    assert len(entities['trajectory']['lines'][0]['points']) >= 2
    assert entities['trajectory']['frameId'] == 'odom'

    # Events (near collisions, controller mode changes) and the latched learner status.
    result = probe(url, ['/view/events', '/learner/status'], count=1, timeout=60.0)
    assert result['status'] == 0 and result['errors'] == [], json.dumps(result)[:3000]
    events = result['topics']['/view/events']
    assert (events['schemaName'], events['encoding']) == ('foxglove.Log', 'protobuf')
    event = events['first']
    assert event['name'] in ('near_collision', 'avoidance')
    assert event['message'].startswith(('near collision at t = ', 'controller mode: '))
    assert event['level'] == ('WARNING' if event['name'] == 'near_collision' else 'INFO')
    status = result['topics']['/learner/status']
    assert status['schemaName'] == 'delfly_ssl_msgs/msg/LearnerStatus'
    assert status['first']['learner'] == 'knn_clustered' and status['first']['capacity'] == 500


def chromium_missing() -> str | None:
    executable = os.environ.get('DELFLY_CHROMIUM') or shutil.which('chromium')
    if executable is None:
        return 'no Chromium (apt-get install chromium; or set DELFLY_CHROMIUM)'
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return 'playwright is not installed (tools/setup installs it)'
    page = REPO / 'install' / 'delfly_bringup' / 'share' / 'delfly_bringup' / 'web'
    if not (page / 'index.html').is_file():
        return 'the ground-station page is not built (tools/setup builds it with npm)'
    return None


def test_the_ground_station_page_shows_the_live_flight_in_chromium(live_graph, tmp_path) -> None:
    skip_for(chromium_missing())
    from playwright.sync_api import sync_playwright

    _, ports = live_graph
    executable = os.environ.get('DELFLY_CHROMIUM') or shutil.which('chromium')
    state = 'window.delflyView'
    counters = (
        f'({{frames: {state}.frames, annotations: {state}.annotations, '
        f'estimates: {state}.estimates.length, truth: {state}.truth.length, '
        f'correlation: {state}.correlation.length, mode: {state}.mode, '
        f'connected: {state}.connected, rejected: {state}.rejected ?? 0}})'
    )
    pixels = """() => {
        const c = document.getElementById('camera');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let sum = 0;
        for (let i = 0; i < d.length; i += 97) sum += d[i];
        return sum;
    }"""
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=executable, args=['--no-sandbox', '--disable-gpu']
        )
        try:
            page = browser.new_page(viewport={'width': 1320, 'height': 760})
            page.goto(f'http://127.0.0.1:{ports["http_port"]}/', timeout=30_000)
            page.wait_for_function(
                f'{state}.connected && {state}.frames >= 3 && {state}.estimates.length >= 3 '
                f'&& {state}.annotations >= 1 && {state}.mode !== null',
                timeout=90_000,
            )
            before, image_before = page.evaluate(counters), page.evaluate(pixels)
            page.wait_for_timeout(4000)  # 8 s of flight at twice real time
            after, image_after = page.evaluate(counters), page.evaluate(pixels)
            page.wait_for_function(f'{state}.correlation.length >= 2', timeout=30_000)
            shot = tmp_path / 'ground_station.png'
            page.screenshot(path=str(shot))
            # what the page shows and what it counted, read in one go (the flight goes on)
            shown = page.evaluate(
                "() => ({frames: Number(document.getElementById('frames').textContent), "
                "front: document.getElementById('front').textContent, "
                "mode: document.getElementById('mode').textContent, "
                f'counted_frames: {state}.frames, counted_mode: {state}.mode}})'
            )
        finally:
            browser.close()
    assert after['frames'] > before['frames'] + 10, (before, after)  # the image keeps updating
    assert image_after != image_before and image_after > 0  # and it is drawn, not blank
    assert after['estimates'] > before['estimates'] and after['truth'] > before['truth']
    assert after['annotations'] > before['annotations']
    assert after['rejected'] == 0  # every message decoded with its advertised schema
    assert shown['frames'] == shown['counted_frames'] >= after['frames']
    assert shown['front'] != '–' and shown['mode'] == shown['counted_mode']
    assert shot.stat().st_size > 20_000
    if os.environ.get('DELFLY_UPDATE_SCREENSHOT'):
        SCREENSHOT.parent.mkdir(exist_ok=True)
        shutil.copyfile(shot, SCREENSHOT)
