"""The Foxglove layout in docs/ is current, and read panel by panel as Foxglove reads it
(foxglove_reading.py) every topic it opens is one the live view serves, of a schema that panel
draws, every message path fits that topic's message definition (a number where a plot wants
one), and what the layout expects from a recorded MCAP is what the main job's recorder records.
test_live_view.py evaluates the same reads on live messages and on a bag recorded from the
running graph."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path
from typing import Any

import pytest
import yaml
from delfly_bringup.view.schemas import typename
from delfly_bringup.view.view_node import FORWARDED, IMAGE_TOPIC
from foxglove_reading import Read, panel_reads, path_steps, split_path
from sensor_msgs.msg import Image

pytestmark = pytest.mark.node

REPO = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location(
    'make_layout', REPO / 'tools/make_foxglove_layout.py'
)
make_layout = importlib.util.module_from_spec(spec)
spec.loader.exec_module(make_layout)

# The view's own channels (Foxglove schemas), beside the graph's forwarded ROS topics.
VIEW_OWN = {
    '/camera/annotations': 'foxglove.ImageAnnotations',
    '/view/scene': 'foxglove.SceneUpdate',
    '/view/events': 'foxglove.Log',
}
SERVED: dict[str, Any] = {f'/{name}': cls for name, cls, _ in FORWARDED} | {
    f'/{IMAGE_TOPIC}': Image
}
NUMBERS = re.compile(r'^(u?int(8|16|32|64)|float|double|octet|byte|char)$')


def layout_reads() -> list[Read]:
    return panel_reads(json.loads(make_layout.OUTPUT.read_text()))


def _element(field_type: str) -> tuple[str, bool]:
    """('delfly_ssl_msgs/DistanceEstimate', True) of 'sequence<delfly_ssl_msgs/...>'."""
    match = re.match(r'^sequence<([^,>]+)(?:, ?\d+)?>$|^([^\[]+)\[\d*\]$', field_type)
    if match:
        return match.group(1) or match.group(2), True
    return field_type, False


def _message_class(type_name: str) -> type:
    package, _, name = type_name.rpartition('/')
    module = importlib.import_module(f'{package.split("/")[0]}.msg')
    return getattr(module, name)


def leaf_type(message_class: type, path: str) -> str:
    """The type a message path ends on, walked through the message definitions as Foxglove
    walks the schema: a field that does not exist, a slice of no array or a filter on no
    field is an error."""
    current, is_array = typename(message_class), False
    for kind, argument in path_steps(path):
        if kind in ('slice', 'index'):
            assert is_array, f'{path}: [{argument}] on {current}, no array'
            is_array = False
            continue
        assert not is_array, f'{path}: {kind} {argument} on an array of {current}'
        fields = _message_class(current)().get_fields_and_field_types()
        name = argument if kind == 'field' else argument[0]
        assert name in fields, f'{path}: {current} has no field {name!r} ({", ".join(fields)})'
        if kind == 'field':
            current, is_array = _element(fields[name])
    assert not is_array, f'{path}: ends on an array'
    return current


def test_the_committed_layout_is_the_generated_one() -> None:
    assert make_layout.main(['--check']) == 0
    assert json.loads(make_layout.OUTPUT.read_text())['content']['type'] == 'split'


def test_every_panel_opens_a_served_topic_of_a_schema_it_draws() -> None:
    reads = layout_reads()
    assert {read.topic for read in reads} == set(make_layout.TOPICS)
    for read in reads:
        assert read.topic in SERVED or read.topic in VIEW_OWN, read
        schema = VIEW_OWN.get(read.topic) or typename(SERVED[read.topic])
        assert not read.schemas or schema in read.schemas, (read, schema)


@pytest.mark.parametrize('read', [r for r in layout_reads() if r.path], ids=lambda r: r.path)
def test_every_message_path_fits_its_topics_definition(read: Read) -> None:
    leaf = leaf_type(SERVED[read.topic], read.path)
    if read.gives == 'number':
        assert NUMBERS.match(leaf), (
            f'{read.topic}{read.path} ends on {leaf}, a plot wants a number'
        )
    else:
        assert '/' not in leaf, f'{read.topic}{read.path} ends on a message ({leaf})'


def test_a_path_that_does_not_fit_is_caught() -> None:
    """The check itself can fail: a misspelt field, a filter on no field, a string to plot."""
    estimates = SERVED['/distance/estimates']
    for path in ('.estimates[:].distance_filtred', '.estimates[:]{zone=="front"}.distance'):
        with pytest.raises(AssertionError, match='has no field'):
            leaf_type(estimates, path)
    assert leaf_type(estimates, '.estimates[:]{region=="front"}.region') == 'string'
    assert split_path('/learner/status.correlation') == ('/learner/status', '.correlation')


def test_what_the_layout_expects_in_a_bag_is_recorded_by_the_main_jobs_recorder() -> None:
    graph = yaml.safe_load(
        (REPO / 'src/delfly_bringup/graphs/closed_loop_flight.yaml').read_text()
    )
    record = next(p for p in graph['processes'] if p['name'] == 'record')
    recorded = {f'/{topic}' for topic in record['parameters']['topics']}
    in_bag = {topic for topic, also_recorded in make_layout.TOPICS.items() if also_recorded}
    assert in_bag <= recorded
    assert set(make_layout.TOPICS) - in_bag == set(VIEW_OWN)  # only the view's own are live
