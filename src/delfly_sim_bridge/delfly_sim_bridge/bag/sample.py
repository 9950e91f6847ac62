"""Generate a simulated flight log (rosbag2) without rclpy, deterministic for a seed.

    python -m delfly_sim_bridge.bag.sample --output bags/sim_flight_60s --duration 60 --seed 1

writes camera/image_raw (rgb8), proximity, odom, ground_truth/range and ground_truth/odom
at the simulator's frame rate, stamped in sim time starting at --start-time. By default an
MCAP bag by the project's writer (the recorder's); `--storage sqlite3` and/or
`--compression-mode file|message` write the other forms rosbag2 writes, with rosbags'
writer (an independent implementation: the tests read its bags).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError
from rosbags.typesys.store import Typestore

from delfly_sim_bridge.bag.typestore import make_typestore
from delfly_sim_bridge.bag.writer import BagWriter
from delfly_sim_bridge.errors import SimBridgeError
from delfly_sim_bridge.sim import SimConfig, SimFrame, Simulator

if TYPE_CHECKING:  # rosbags defines its message protocol for type checkers only
    from rosbags.typesys.store import MsgType

TOPICS = {
    '/camera/image_raw': 'sensor_msgs/msg/Image',
    '/proximity': 'sensor_msgs/msg/Range',
    '/odom': 'nav_msgs/msg/Odometry',
    '/ground_truth/range': 'sensor_msgs/msg/Range',
    '/ground_truth/odom': 'nav_msgs/msg/Odometry',
}
INFRARED = 1


def frame_messages(
    frame: SimFrame, config: SimConfig, store: Typestore, stamp_offset_ns: int = 0
) -> list[tuple[str, object]]:
    """rosbags messages for one simulator frame, keyed by (absolute) topic name."""
    t = store.types
    stamp_ns = stamp_offset_ns + round(frame.stamp * 1e9)
    stamp = t['builtin_interfaces/msg/Time'](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)

    def header(frame_id: str) -> MsgType:
        return t['std_msgs/msg/Header'](stamp=stamp, frame_id=frame_id)

    def range_msg(frame_id: str, value: float, min_r: float, max_r: float) -> object:
        return t['sensor_msgs/msg/Range'](
            header=header(frame_id),
            radiation_type=INFRARED,
            field_of_view=math.radians(config.proximity_fov_deg),
            min_range=min_r,
            max_range=max_r,
            range=value,
            variance=config.proximity_noise_std**2,
        )

    def odom_msg(parent: str) -> object:
        half = 0.5 * frame.yaw
        pose = t['geometry_msgs/msg/Pose'](
            position=t['geometry_msgs/msg/Point'](x=frame.x, y=frame.y, z=frame.z),
            orientation=t['geometry_msgs/msg/Quaternion'](
                x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)
            ),
        )
        vec = t['geometry_msgs/msg/Vector3']
        twist = t['geometry_msgs/msg/Twist'](
            linear=vec(x=frame.forward_speed, y=0.0, z=0.0),
            angular=vec(x=0.0, y=0.0, z=frame.yaw_rate),
        )
        zeros = np.zeros(36, dtype=np.float64)
        return t['nav_msgs/msg/Odometry'](
            header=header(parent),
            child_frame_id='base_link',
            pose=t['geometry_msgs/msg/PoseWithCovariance'](pose=pose, covariance=zeros),
            twist=t['geometry_msgs/msg/TwistWithCovariance'](twist=twist, covariance=zeros),
        )

    image = frame.image
    messages: list[tuple[str, object]] = []
    if image is not None:
        h, w = image.shape[:2]
        messages.append(
            (
                '/camera/image_raw',
                t['sensor_msgs/msg/Image'](
                    header=header('camera'),
                    height=h,
                    width=w,
                    encoding='rgb8',
                    is_bigendian=0,
                    step=w * 3,
                    data=np.ascontiguousarray(image).reshape(-1),
                ),
            )
        )
    messages.append(
        (
            '/proximity',
            range_msg(
                'proximity',
                frame.proximity_range,
                config.proximity_min_range,
                config.proximity_max_range,
            ),
        )
    )
    messages.append(('/odom', odom_msg('odom')))
    messages.append(
        ('/ground_truth/range', range_msg('base_link', frame.ground_truth_range, 0.0, 100.0))
    )
    messages.append(('/ground_truth/odom', odom_msg('map')))
    return messages


STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
COMPRESSION_MODES = {'file': CompressionMode.FILE, 'message': CompressionMode.MESSAGE}


def flight_messages(
    duration: float, seed: int, config: SimConfig, store: Typestore, start_time_ns: int = 0
) -> Iterator[tuple[str, int, object]]:
    """(topic, log time, rosbags message) of every frame the autopilot flies."""
    sim = Simulator(config, seed)
    for _ in range(round(duration * config.frame_rate)):
        frame = sim.step()
        stamp_ns = start_time_ns + round(frame.stamp * 1e9)
        for topic, message in frame_messages(frame, config, store, start_time_ns):
            yield topic, stamp_ns, message


def write_flight(
    output: str,
    duration: float,
    seed: int,
    config: SimConfig | None = None,
    start_time_ns: int = 0,
    compression: str = 'zstd',
    storage: str = 'mcap',
    compression_mode: str = 'none',
    writer: str = 'project',
) -> int:
    """Fly the autopilot for `duration` sim seconds into a new bag; returns frame count.

    MCAP without file/message compression: the project's writer (`compression`: chunks),
    unless `writer` is 'rosbags'. Any other form: rosbags' writer (sqlite3, or zstd file or
    message compression).
    """
    config = config or SimConfig()
    store = make_typestore()
    frames = round(duration * config.frame_rate)
    if (
        storage not in STORAGES
        or compression_mode not in ('none', *COMPRESSION_MODES)
        or writer not in ('project', 'rosbags')
    ):
        raise SimBridgeError(
            f'storage {storage!r} / compression mode {compression_mode!r} / writer {writer!r}: '
            f'storage is one of {sorted(STORAGES)}, the mode none, file or message, the writer '
            'project or rosbags'
        )
    messages = flight_messages(duration, seed, config, store, start_time_ns)
    if storage == 'mcap' and compression_mode == 'none' and writer == 'project':
        with BagWriter(output, store, compression=compression) as ours:
            for topic, typename in TOPICS.items():
                ours.add_topic(topic, typename)
            for topic, stamp_ns, message in messages:
                ours.write_message(topic, stamp_ns, message)
        return frames
    try:
        bag = Writer(output, version=9, storage_plugin=STORAGES[storage])
        if compression_mode != 'none':  # before open(), as rosbags requires
            bag.set_compression(COMPRESSION_MODES[compression_mode], CompressionFormat.ZSTD)
        with bag:
            connections = {
                topic: bag.add_connection(topic, typename, typestore=store)
                for topic, typename in TOPICS.items()
            }
            for topic, stamp_ns, message in messages:
                data = store.serialize_cdr(message, TOPICS[topic])
                bag.write(connections[topic], stamp_ns, data)
    except WriterError as exc:
        raise SimBridgeError(f'cannot write {output}: {exc}') from exc
    return frames


def main(argv: list[str] | None = None) -> int:
    """Command line: regenerate the sample bag or longer flights, deterministically."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--output', required=True, help='new bag directory')
    parser.add_argument('--duration', type=float, default=60.0, help='sim seconds')
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--room-width', type=float, default=4.0)
    parser.add_argument('--room-depth', type=float, default=4.0)
    parser.add_argument('--altitude-std', type=float, default=0.0)
    parser.add_argument('--heading-noise-std', type=float, default=0.0)
    parser.add_argument('--vibration-std-deg', type=float, default=0.0)
    parser.add_argument('--image-noise-std', type=float, default=0.0)
    parser.add_argument('--start-time', type=float, default=0.0, help='stamp of t=0, s')
    parser.add_argument(
        '--compression', default='zstd', choices=['zstd', 'lz4', 'none'], help='MCAP chunks'
    )
    parser.add_argument('--storage', default='mcap', choices=sorted(STORAGES))
    parser.add_argument(
        '--compression-mode',
        default='none',
        choices=['none', *COMPRESSION_MODES],
        help="rosbag2's zstd compression of whole files or of each message",
    )
    parser.add_argument(
        '--writer',
        default='project',
        choices=['project', 'rosbags'],
        help="who writes an uncompressed MCAP bag (other forms: rosbags')",
    )
    args = parser.parse_args(argv)
    try:
        config = SimConfig(
            room_width=args.room_width,
            room_depth=args.room_depth,
            altitude_std=args.altitude_std,
            heading_noise_std=args.heading_noise_std,
            vibration_std_deg=args.vibration_std_deg,
            image_noise_std=args.image_noise_std,
        )
        frames = write_flight(
            args.output,
            args.duration,
            args.seed,
            config,
            round(args.start_time * 1e9),
            args.compression,
            args.storage,
            args.compression_mode,
            args.writer,
        )
    except SimBridgeError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    print(f'wrote {frames} frames to {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
