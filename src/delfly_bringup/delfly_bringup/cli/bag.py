"""`delfly bag info|play|record`: rosbag2 bags (MCAP or sqlite3 storage, file- or message-
compressed) over the project's reader, replay node and recorder (delfly_sim_bridge), with
ros2 bag's flags where they mean the same thing.

`play` and `record` replace this process by the replay / record node (os.execv), so Ctrl-C
reaches the node directly and the recorder closes its bag (summary, metadata) as it does
under a launcher. The nodes are named rosbag2_player / rosbag2_recorder, as ros2 bag's are.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

from delfly_bringup import BringupError, executable_path

EXIT_FAILED = 1


def _size(num_bytes: float) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if num_bytes < 1024 or unit == 'GiB':
            return f'{num_bytes:.1f} {unit}' if unit != 'B' else f'{int(num_bytes)} B'
        num_bytes /= 1024
    return f'{num_bytes:.1f} GiB'  # not reached


def _stamp(nanoseconds: int) -> str:
    seconds, rest = divmod(nanoseconds, 10**9)
    moment = datetime.fromtimestamp(seconds)  # local time, as ros2 bag info prints it
    return f'{moment.strftime("%b %d %Y %H:%M:%S")}.{rest:09d} ({seconds}.{rest:09d})'


SERVICE_EVENT_SUFFIX = '/_service_event'


def is_service_event(topic: str, typename: str) -> bool:
    """rosbag2's rule (service_utils): a `/_service_event` topic of a `*/srv/*_Event` type."""
    return (
        len(topic) > len(SERVICE_EVENT_SUFFIX)
        and topic.endswith(SERVICE_EVENT_SUFFIX)
        and '/srv/' in typename
        and len(typename) > len('_Event')
        and typename.endswith('_Event')
    )


def _listed(label: str, rows: list[str]) -> list[str]:
    """ros2 bag info's lists: the first row after the label, the others under it."""
    if not rows:
        return [label]
    return [(label if index == 0 else ' ' * len(label)) + row for index, row in enumerate(rows)]


def bag_info_text(path: str) -> str:
    """What `ros2 bag info` prints, from a scan of the files (truncated bags included)."""
    from delfly_sim_bridge.bag import BagReader  # reads MCAP and sqlite3, no rclpy

    with BagReader(path) as reader:
        start = reader.start_ns or 0
        end = reader.end_ns or 0
        duration = end - start
        topics = sorted(reader.topics.items())
        services = [(t, kind) for t, kind in topics if is_service_event(t, kind)]
        plain = [(t, kind) for t, kind in topics if not is_service_event(t, kind)]
        service_messages = sum(reader.counts.get(t, 0) for t, _ in services)
        lines = ['', *_listed('Files:             ', [f.name for f in reader.files])]
        lines += [
            f'Bag size:          {_size(sum(f.stat().st_size for f in reader.files))}',
            f'Storage id:        {reader.storage}',
            f'ROS Distro:        {reader.ros_distro}',
            f'Duration:          {duration // 10**9}.{duration % 10**9:09d}s',
            f'Start:             {_stamp(start)}',
            f'End:               {_stamp(end)}',
            f'Messages:          {sum(reader.counts.values()) - service_messages}',
        ]
        lines += _listed(
            'Topic information: ',
            [
                f'Topic: {topic} | Type: {typename} | Count: {reader.counts.get(topic, 0)} | '
                f'Serialization Format: {reader.formats.get(topic, "")}'
                for topic, typename in plain
            ],
        )
        lines.append(f'Service:           {len(services)}')
        lines += _listed(
            'Service information: ',
            [
                f'Service: {topic[: -len(SERVICE_EVENT_SUFFIX)]} | '
                f'Type: {typename[: -len("_Event")]} | '
                f'Event Count: {reader.counts.get(topic, 0)} | '
                f'Serialization Format: {reader.formats.get(topic, "")}'
                for topic, typename in services
            ],
        )
        for damage in reader.damage:
            stop = damage.size if damage.end is None else damage.end
            lines.append(
                f'Damaged:           {damage.file.name}: bytes {damage.offset}..{stop} of '
                f'{damage.size} not read ({damage.lost_bytes} bytes lost: {damage.error})'
            )
    return '\n'.join(lines)


def _ros_value(value: object) -> str:
    """A -p value rcl reads back unchanged (JSON strings and lists are YAML)."""
    return json.dumps(value)


def _exec_node(package: str, executable: str, node_name: str, params: dict[str, Any]) -> int:
    try:
        path = executable_path(package, executable)
    except BringupError as exc:
        print(f'delfly bag: {exc}', file=sys.stderr)
        return EXIT_FAILED
    argv = [str(path), '--ros-args', '-r', f'__node:={node_name}']
    for name, value in params.items():
        argv += ['-p', f'{name}:={_ros_value(value)}']
    sys.stdout.flush()
    try:
        os.execv(path, argv)
    except OSError as exc:
        print(f'delfly bag: cannot execute {path}: {exc}', file=sys.stderr)
        return EXIT_FAILED
    return 0  # not reached


def bag_play(args: argparse.Namespace) -> int:
    """Replay a bag (delfly_sim_bridge replay_node) with ros2 bag play's options."""
    params: dict[str, Any] = {
        'bag': str(Path(args.bag_path).resolve()),
        'rate': float(args.rate),
        'loop': bool(args.loop),
        'start_offset': float(args.start_offset),
        'delay': float(args.delay),
        'publish_clock': args.clock is not None,
    }
    if args.topics:
        params['topics'] = list(args.topics)
    if args.remap:
        params['remap'] = list(args.remap)
    return _exec_node('delfly_sim_bridge', 'replay_node', 'rosbag2_player', params)


def default_bag_name() -> str:
    """rosbag2_YYYY_MM_DD-HH_MM_SS, ros2 bag record's default output."""
    return datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


def bag_record(args: argparse.Namespace) -> int:
    """Record with the project's recorder (delfly_sim_bridge record_node)."""
    if not (args.all or args.topics or args.regex):
        print(
            'delfly bag record: name topics, or use -a/--all or -e/--regex REGEX',
            file=sys.stderr,
        )
        return 2
    compression = 'zstd' if args.compression_mode is None else 'none'
    if args.compression_mode in ('file', 'message'):
        # The recorder compresses MCAP chunks (every MCAP reader reads them), which is what
        # rosbag2's mcap storage does too; rosbag2's file/message modes wrap files or
        # messages instead, which no MCAP reader can read without rosbag2.
        compression = args.compression_format
        print(
            f'delfly bag record: --compression-mode {args.compression_mode}: '
            f'compressing MCAP chunks with {compression}',
            file=sys.stderr,
        )
    params: dict[str, Any] = {
        'output': str(Path(args.output or default_bag_name()).resolve()),
        'compression': compression,
        'all_topics': bool(args.all),
        'max_bag_size': int(args.max_bag_size),
        'max_bag_duration': float(args.max_bag_duration),
    }
    if args.topics:
        params['topics'] = list(args.topics)
    if args.regex:
        params['regex'] = args.regex
    if args.exclude:
        params['exclude_regex'] = args.exclude
    return _exec_node('delfly_sim_bridge', 'record_node', 'rosbag2_recorder', params)


def run_bag_command(args: argparse.Namespace) -> int:
    """Run one `delfly bag` verb (an unreadable bag: one line, status 1)."""
    if args.verb == 'info':
        from delfly_sim_bridge.bag import BagReadError

        try:
            print(bag_info_text(args.bag_path))
        except BagReadError as exc:
            print(f'delfly bag info: {exc}', file=sys.stderr)
            return EXIT_FAILED
        return 0
    if args.verb == 'play':
        return bag_play(args)
    return bag_record(args)


def add_bag_parsers(bag: argparse.ArgumentParser) -> None:
    """The options of `delfly bag`, named as in ros2 bag."""
    verbs = bag.add_subparsers(dest='verb', metavar='VERB', required=True)
    info = verbs.add_parser('info', help='files, duration, topics and counts of a bag')
    info.add_argument('bag_path', help='bag directory, .mcap or .db3 file')
    play = verbs.add_parser('play', help='replay a bag (delfly_sim_bridge replay_node)')
    play.add_argument('bag_path', help='bag directory, .mcap or .db3 file')
    play.add_argument('-r', '--rate', type=float, default=1.0, help='speed factor (default 1)')
    play.add_argument('-l', '--loop', action='store_true', help='start over at the end')
    play.add_argument('--topics', nargs='+', metavar='TOPIC', help='play only these topics')
    play.add_argument('--remap', '-m', nargs='+', metavar='FROM:=TO', help='rename topics')
    play.add_argument('--start-offset', type=float, default=0.0, help='seconds of the bag to skip')
    play.add_argument(
        '-d', '--delay', type=float, default=0.0, help='wall seconds to wait before playing'
    )
    play.add_argument(
        '--clock',
        nargs='?',
        const=0.0,
        type=float,
        metavar='HZ',
        help='publish /clock from bag time (with every message; a rate is not supported)',
    )
    record = verbs.add_parser('record', help='record topics (delfly_sim_bridge record_node)')
    record.add_argument('topics', nargs='*', help='topics to record')
    record.add_argument('-a', '--all', action='store_true', help='every topic (not hidden ones)')
    record.add_argument('-e', '--regex', help='record topics matching this regex')
    record.add_argument('-x', '--exclude', help='leave out topics matching this regex')
    record.add_argument('-o', '--output', help='bag directory (default rosbag2_<time>)')
    record.add_argument('-s', '--storage', choices=('mcap',), default='mcap')
    record.add_argument(
        '--compression-mode',
        choices=('none', 'file', 'message'),
        help='none: no compression; default, file, message: compressed MCAP chunks',
    )
    record.add_argument('--compression-format', choices=('zstd', 'lz4'), default='zstd')
    record.add_argument(
        '-b', '--max-bag-size', type=int, default=0, help='split at this many bytes (0: never)'
    )
    record.add_argument(
        '-d',
        '--max-bag-duration',
        type=float,
        default=0.0,
        help='split after this many seconds (0: never)',
    )
