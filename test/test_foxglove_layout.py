"""The Foxglove layout in docs/ is current, and reads only topics the live view serves or the
recorded MCAP holds (the recorder's topic list of the main job's graph)."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import yaml
from delfly_bringup.view.view_node import FORWARDED, IMAGE_TOPIC

REPO = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location(
    'make_layout', REPO / 'tools/make_foxglove_layout.py'
)
make_layout = importlib.util.module_from_spec(spec)
spec.loader.exec_module(make_layout)

VIEW_OWN = {'/camera/annotations', '/view/scene', '/view/events'}


def _topics_in(value: object) -> set[str]:
    """Topic names in a layout: every string or key that starts with '/' up to a path part."""
    found: set[str] = set()
    if isinstance(value, dict):
        for key, item in value.items():
            found |= _topics_in(key) | _topics_in(item)
    elif isinstance(value, list):
        for item in value:
            found |= _topics_in(item)
    elif isinstance(value, str) and value.startswith('/'):
        found.add(re.split(r'[.{\[]', value, maxsplit=1)[0])
    return found


def test_the_committed_layout_is_the_generated_one() -> None:
    assert make_layout.main(['--check']) == 0
    assert json.loads(make_layout.OUTPUT.read_text())['content']['type'] == 'split'


def test_the_layout_reads_served_and_recorded_topics_only() -> None:
    used = _topics_in(json.loads(make_layout.OUTPUT.read_text()))
    assert used == set(make_layout.TOPICS)
    served = {f'/{name}' for name, _, _ in FORWARDED} | {f'/{IMAGE_TOPIC}'} | VIEW_OWN
    assert used <= served
    graph = yaml.safe_load(
        (REPO / 'src/delfly_bringup/graphs/closed_loop_flight.yaml').read_text()
    )
    record = next(p for p in graph['processes'] if p['name'] == 'record')
    recorded = {f'/{topic}' for topic in record['parameters']['topics']}
    in_bag = {topic for topic, also_recorded in make_layout.TOPICS.items() if also_recorded}
    assert in_bag <= recorded
    assert used - in_bag == VIEW_OWN  # only the view's own topics are live-only
