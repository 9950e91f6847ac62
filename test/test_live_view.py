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
import signal
import socket
import time
from pathlib import Path

import pytest
import yaml
from foxglove_reading import fits, panel_reads, path_values
from graph_helpers import RunningGraph, learning_processes
from web_clients import node_client_missing, probe, skip_for

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]
SCREENSHOT = REPO / 'docs' / 'ground_station.png'


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


MAIN_GRAPH = REPO / 'src/delfly_bringup/graphs/closed_loop_flight.yaml'


@pytest.fixture(scope='module')
def live_graph(tmp_path_factory):
    """The learning graph in the simulator plus the view, on a domain of its own, recorded
    by the main job's recorder (its topics) into `ports['bag']`."""
    tmp = tmp_path_factory.mktemp('live_view')
    domain = 1 + (int(os.environ.get('ROS_DOMAIN_ID', '1')) + 101) % 200
    ports = {'port': free_port(), 'http_port': free_port()}
    processes = learning_processes(
        tmp / 'models',
        sim={'real_time_factor': 2.0, 'seed': 3},
        view={**ports, 'scene_period': 0.25},
        # Proximity-only: near collisions keep coming every few seconds for the layout's
        # near-collision panel; once vision steers, they can stop for minutes.
        avoidance={'vision_start_time': -1.0},
    )
    main_graph = yaml.safe_load(MAIN_GRAPH.read_text())
    record = next(p for p in main_graph['processes'] if p['name'] == 'record')
    bag = tmp / 'bag'
    parameters = {**record['parameters'], 'output': str(bag)}
    processes.insert(-1, {**record, 'parameters': parameters, 'required': False})
    graph = RunningGraph(
        processes,
        tmp / 'logs',
        use_sim_time=True,
        env={'ROS_DOMAIN_ID': str(domain), 'TMPDIR': str(tmp)},
    )
    with graph:
        yield graph, {**ports, 'bag': bag}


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


LAYOUT = REPO / 'docs' / 'foxglove_layout.json'


def bag_messages(bag: Path) -> tuple[dict[str, str], dict[str, list]]:
    """Schema name and deserialized messages per topic of a recorded bag (mcap's reader)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    schemas: dict[str, str] = {}
    messages: dict[str, list] = {}
    for path in sorted(bag.glob('*.mcap')):
        with path.open('rb') as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for schema, channel, _, decoded in reader.iter_decoded_messages():
                schemas[channel.topic] = schema.name
                messages.setdefault(channel.topic, []).append(decoded)
    return schemas, messages


def test_the_shipped_layout_reads_the_live_view_and_a_recorded_bag(live_graph) -> None:
    """docs/foxglove_layout.json as Foxglove reads it: every panel's topic is advertised by
    the running view with a schema that panel draws, and every message path gives what its
    panel shows on real messages; the same for the bag the main job's recorder wrote."""
    skip_for(node_client_missing())
    graph, ports = live_graph
    reads = panel_reads(json.loads(LAYOUT.read_text()))
    url = f'ws://127.0.0.1:{ports["port"]}'
    # every node publishes diagnostics: a dozen messages hold the avoidance node's; a near
    # collision comes every few seconds
    counts = {'/diagnostics': 12, '/near_collision': 1}
    messages: dict[str, list] = {}
    live: dict[str, str] = {}
    for topic in sorted({read.topic for read in reads if read.path}):
        deadline = time.monotonic() + 90
        while True:  # until the graph is up and the topic flows (when run alone: slowly)
            result = probe(url, [topic], count=counts.get(topic, 3), timeout=60.0, keep=True)
            if result['status'] == 0 or time.monotonic() > deadline:
                break
        assert result['status'] == 0 and result['errors'] == [], json.dumps(result)[:3000]
        messages[topic] = result['topics'][topic]['messages']
        live = {c['topic']: c['schemaName'] for c in result['channels']}
    for read in reads:
        assert read.topic in live, (read, sorted(live))
        assert not read.schemas or live[read.topic] in read.schemas, (read, live[read.topic])
        if read.path:
            got = [path_values(m, read.path) for m in messages[read.topic]]
            assert any(fits(read, values) for values in got), (read, got[:3])
    # The bag: the recorder ends on SIGINT with a readable bag (its summary written).
    os.kill(graph.pid('record'), signal.SIGINT)
    deadline = time.monotonic() + 20
    while graph.alive('record') and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not graph.alive('record'), graph.log()[-2000:]
    schemas, recorded = bag_messages(ports['bag'])
    for read in reads:
        if not make_layout_topics()[read.topic]:
            assert read.topic not in schemas  # the view's own: live only
            continue
        assert schemas.get(read.topic) == live[read.topic], (read, schemas.get(read.topic))
        if read.path:
            got = [path_values(m, read.path) for m in recorded[read.topic]]
            assert any(fits(read, values) for values in got), (read, got[:3])


def make_layout_topics() -> dict[str, bool]:
    """tools/make_foxglove_layout.py's TOPICS: topic -> also in the recorded MCAP."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        'make_layout', REPO / 'tools/make_foxglove_layout.py'
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.TOPICS
