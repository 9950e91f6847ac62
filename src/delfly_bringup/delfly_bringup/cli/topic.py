"""`delfly topic list|info|type|find` from the graph (the daemon, or --no-daemon a node of
its own: cli/graph_source.py), and the dispatch of the verbs that subscribe or publish
(echo, hz, bw, pub: cli/topic_stream.py, rclpy). Output as ros2 topic prints it; `info -v`
gives each endpoint's node, type, type hash, GID and full QoS profile (reliability,
history and depth, durability, lifespan, deadline, liveliness and its lease duration), as
rclpy renders it for ros2.
"""

from __future__ import annotations

import argparse
from typing import Any

from delfly_bringup.cli.graph_source import GraphSource, RosToolError, absolute, run_verb


class TopicToolError(RosToolError):
    """A topic command cannot do its job (unknown topic or type, timeout)."""


def _hidden(name: str) -> bool:
    return any(part.startswith('_') for part in name.split('/'))


def _topics(source: GraphSource, include_hidden: bool) -> list[tuple[str, list[str]]]:
    topics = sorted(source.view().topics.items())
    return [(n, t) for n, t in topics if include_hidden or not _hidden(n)]


def cmd_list(source: GraphSource, args: argparse.Namespace) -> int:
    """Print every topic (with its types on -t, only their number on -c)."""
    topics = _topics(source, args.include_hidden_topics)
    if args.count_topics:
        print(len(topics))
        return 0
    for name, types in topics:
        print(f'{name} [{", ".join(types)}]' if args.show_types else name)
    return 0


def format_topic_info(
    types: list[str],
    publishers: list[dict[str, Any]],
    subscriptions: list[dict[str, Any]],
    verbose: bool,
) -> str:
    """ros2 topic info's text; -v: every endpoint as rclpy renders it, blank lines between."""
    end = '\n\n' if verbose else '\n'
    shown = types[0] if len(types) == 1 else str(types)
    text = f'Type: {shown}{end}Publisher count: {len(publishers)}{end}'
    if verbose:
        text += ''.join(f'{info["text"]}{end}' for info in publishers)
    text += f'Subscription count: {len(subscriptions)}{end}'
    if verbose:
        text += ''.join(f'{info["text"]}{end}' for info in subscriptions)
    return text


def cmd_info(source: GraphSource, args: argparse.Namespace) -> int:
    """Type and endpoint counts of one topic (-v: each endpoint with its QoS and GID).

    Waits for a settled graph: the topic must show up and the graph (endpoint counts
    included) stop changing, so a just-started graph is not reported half discovered."""
    topic = absolute(args.topic)
    view = source.view(topic=topic, done=lambda v: bool(v.topics.get(topic)))
    types = view.topics.get(topic)
    if not types or view.topic_info is None:
        raise TopicToolError(f"Unknown topic '{topic}' (after {source.waited(view)})")
    info = view.topic_info
    print(
        format_topic_info(types, info['publishers'], info['subscriptions'], args.verbose),
        end='',
    )
    return 0


def cmd_type(source: GraphSource, args: argparse.Namespace) -> int:
    """The type(s) of one topic, one a line; status 1 for an unknown topic (as ros2)."""
    topic = absolute(args.topic)
    view = source.view(done=lambda v: bool(v.topics.get(topic)))
    types = view.topics.get(topic)
    if not types:
        raise TopicToolError(f"Unknown topic '{topic}' (after {source.waited(view)})")
    print('\n'.join(types))
    return 0


def normal_type(name: str) -> str:
    """'pkg/Type' -> 'pkg/msg/Type' (ros2 topic find takes the full name only; both here)."""
    parts = name.split('/')
    return f'{parts[0]}/msg/{parts[1]}' if len(parts) == 2 else name


def cmd_find(source: GraphSource, args: argparse.Namespace) -> int:
    """The topics of one type (-c: only their number)."""
    wanted = normal_type(args.topic_type)
    found = [
        name for name, types in _topics(source, args.include_hidden_topics) if wanted in types
    ]
    if args.count_topics:
        print(len(found))
    else:
        for name in found:
            print(name)
    return 0


COMMANDS = {'list': cmd_list, 'info': cmd_info, 'type': cmd_type, 'find': cmd_find}


def run_topic_command(args: argparse.Namespace) -> int:
    """Run one `delfly topic` verb; errors are one line on stderr and status 1."""
    if args.verb in COMMANDS:
        action = COMMANDS[args.verb]
        return run_verb(f'topic {args.verb}', args, lambda source: action(source, args))
    from delfly_bringup.cli.topic_stream import run_stream_command  # rclpy only here

    return run_stream_command(args)
