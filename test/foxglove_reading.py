"""The shipped Foxglove layout read the way Foxglove reads it: which topic each panel opens,
with which message path, and which schemas that panel can draw; and the message paths
(`/distance/estimates.estimates[:]{region=="front"}.distance_filtered`) evaluated on real
messages, decoded ones (dicts, from Foxglove's own client) or deserialized ones (objects,
from a recorded bag)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

# What each panel field can draw (Foxglove's panels take these schemas for them).
IMAGES = frozenset({'sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage'})
ANNOTATIONS = frozenset({'foxglove.ImageAnnotations', 'visualization_msgs/msg/ImageMarker'})
SCENE = frozenset(
    {
        'foxglove.SceneUpdate',
        'nav_msgs/msg/Odometry',
        'geometry_msgs/msg/PoseStamped',
        'visualization_msgs/msg/MarkerArray',
    }
)
LOGS = frozenset({'foxglove.Log', 'rcl_interfaces/msg/Log'})


@dataclass(frozen=True)
class Read:
    """One thing a panel reads: its topic, the message path after it ('' for the whole
    message), what the path must give ('number', 'value', or '' for none), and the schemas
    the panel can draw from that topic (empty: any, the path decides)."""

    panel: str
    topic: str
    path: str
    gives: str
    schemas: frozenset[str]


_TOPIC = re.compile(r'^(/[A-Za-z0-9_/]*[A-Za-z0-9_])(.*)$')


def split_path(value: str) -> tuple[str, str]:
    """'/a/b.c[:]{x=="y"}.d' -> ('/a/b', '.c[:]{x=="y"}.d')."""
    match = _TOPIC.match(value)
    if match is None:
        raise ValueError(f'{value!r} is no message path')
    return match.group(1), match.group(2)


def panel_reads(layout: dict[str, Any]) -> list[Read]:
    """Every read of every panel of the layout; a panel type this does not know is an error
    (teach it here before shipping the panel)."""
    reads: list[Read] = []

    def walk(node: dict[str, Any]) -> None:
        if node.get('type') == 'split':
            for item in node['items']:
                walk(item['content'])
            return
        kind, title, config = node['panelType'], node.get('title', ''), node['config']
        if kind == 'Image':
            mode = config['imageMode']
            reads.append(Read(title, mode['imageTopic'], '', '', IMAGES))
            for topic, settings in mode.get('annotations', {}).items():
                if settings.get('visible', True):
                    reads.append(Read(title, topic, '', '', ANNOTATIONS))
        elif kind in ('Plot', 'StateTransitions'):
            for series in config['paths']:
                topic, path = split_path(series['value'])
                gives = 'number' if kind == 'Plot' else 'value'
                reads.append(Read(title, topic, path, gives, frozenset()))
        elif kind == 'ThreeDee':
            for topic, settings in config.get('topics', {}).items():
                if settings.get('visible', False):
                    reads.append(Read(title, topic, '', '', SCENE))
        elif kind == 'Log':
            reads.append(Read(title, config['topicToRender'], '', '', LOGS))
        else:
            raise ValueError(f'panel {title!r}: type {kind} is not read here')

    walk(layout['content'])
    return reads


_STEP = re.compile(
    r'\.(?P<field>[A-Za-z_][A-Za-z0-9_]*)'
    r'|\[(?P<slice>:)\]|\[(?P<index>-?\d+)\]'
    r'|\{(?P<key>[A-Za-z_][A-Za-z0-9_]*)==(?P<value>"[^"]*"|-?[0-9.]+|true|false)\}'
)


def path_steps(path: str) -> list[tuple[str, Any]]:
    """The steps of a message path: ('field', name), ('slice', None), ('index', i),
    ('filter', (name, value))."""
    steps: list[tuple[str, Any]] = []
    at = 0
    while at < len(path):
        match = _STEP.match(path, at)
        if match is None:
            raise ValueError(f'cannot read {path[at:]!r} of the message path {path!r}')
        if match.group('field'):
            steps.append(('field', match.group('field')))
        elif match.group('slice'):
            steps.append(('slice', None))
        elif match.group('index') is not None:
            steps.append(('index', int(match.group('index'))))
        else:
            text = match.group('value')
            value: Any = (
                text[1:-1]
                if text.startswith('"')
                else {'true': True, 'false': False}.get(text, None)
            )
            if value is None:
                value = float(text)
            steps.append(('filter', (match.group('key'), value)))
        at = match.end()
    return steps


def _field(item: Any, name: str) -> Any:
    if isinstance(item, dict):
        return item[name]
    return getattr(item, name)


def path_values(message: Any, path: str) -> list[Any]:
    """What the message path gives on one message (a dict or an object): every value a
    slice and filters leave ([] when a filter matches nothing). A field the message does not
    have is a KeyError or AttributeError: the path does not fit the schema."""
    items = [message]
    for kind, argument in path_steps(path):
        if kind == 'field':
            items = [_field(item, argument) for item in items]
        elif kind == 'slice':
            items = [element for item in items for element in item]
        elif kind == 'index':
            items = [item[argument] for item in items if len(item) > abs(argument)]
        else:
            key, wanted = argument
            items = [item for item in items if _field(item, key) == wanted]
    return items


def fits(read: Read, values: list[Any]) -> bool:
    """Whether a panel gets something it can show from these values."""
    if not values:
        return False
    if read.gives == 'number':
        return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    return all(v is not None and not isinstance(v, (dict, list)) for v in values)
