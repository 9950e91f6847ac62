"""The sim node's `room_file` parameter: a furnished room the user describes, flown over DDS,
and a bad file, or a room file beside a named room, refused at start (node level, private
rclpy context, the root conftest's `ros_context`)."""

import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from delfly_runtime.qos import SENSOR_DATA  # noqa: E402
from delfly_sim_bridge.sim import SimConfigError, Simulator  # noqa: E402
from delfly_sim_bridge.sim.obstacles import parse_described  # noqa: E402
from delfly_sim_bridge.sim.room_file import load_room_file  # noqa: E402
from delfly_sim_bridge.sim_node import SimNode  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Image, Range  # noqa: E402

pytestmark = pytest.mark.node

ROOM = """
size: {width: 3.0, depth: 2.0, height: 2.5}
textures: {east: procedural:bricks:2}
start: {x: 0.5, y: 1.0, yaw: 0.0}
obstacles:
  - {type: box, name: crate, x: 1.6, y: 1.0, size: [0.4, 0.8], height: 1.5, texture: '#ff0000'}
  - {type: pillar, x: 2.6, y: 0.4, radius: 0.15, texture: procedural:dots:3}
"""


def seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def test_a_room_file_is_flown_with_its_furniture(ros_context, tmp_path):
    path = tmp_path / 'crate_room.yaml'
    path.write_text(ROOM, encoding='utf-8')
    sim = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter('room_file', value=str(path)),
            Parameter('seed', value=2),
            Parameter('real_time_factor', value=0.0),
        ],
    )
    probe = rclpy.create_node('room_file_probe', context=ros_context)
    images: list[Image] = []
    truth: list[Range] = []
    probe.create_subscription(Image, 'camera/image_raw', images.append, SENSOR_DATA)
    probe.create_subscription(Range, 'ground_truth/range', truth.append, SENSOR_DATA)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (sim, probe):
        executor.add_node(node)
    try:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and (len(images) < 5 or not truth):
            executor.spin_once(timeout_sec=0.01)
        assert len(images) >= 5 and truth
        _, _, values = sim._diagnostics()
    finally:
        executor.shutdown()
        sim.destroy_node()
        probe.destroy_node()
    described = load_room_file(path)
    assert sim.config.obstacles == described.obstacles
    assert (sim.config.room_width, sim.config.room_depth) == (3.0, 2.0)
    assert sim.config.textures == described.config().textures
    # The crate's west face is 0.9 m ahead of the start: the first ranges see it, not the wall.
    assert truth[0].range < 0.9 + 1e-9
    # The diagnostics carry the furniture, for the report of a recorded flight.
    assert [(o.kind, o.x, o.y) for o in parse_described(values['obstacles'])] == [
        ('box', 1.6, 1.0),
        ('pillar', 2.6, 0.4),
    ]
    # A received frame is the one the core renders in that room with that seed.
    first = images[0]
    local = Simulator(described.config(), 2)
    frame = local.step()
    while frame.stamp < seconds(first.header.stamp) - 1e-6:
        frame = local.step()
    received = np.frombuffer(bytes(first.data), np.uint8).reshape(frame.image.shape)
    np.testing.assert_array_equal(received, frame.image)
    assert (received.reshape(-1, 3) == (255, 0, 0)).all(axis=1).mean() > 0.05  # the crate


@pytest.mark.parametrize(
    ('contents', 'extra', 'message'),
    [
        (None, [], r'bad simulator parameters: room file .*absent\.yaml.* cannot be read'),
        (
            ROOM.replace('x: 2.6, y: 0.4', 'x: 1.7, y: 0.5'),
            [],
            r'obstacles\[1\] \(pillar\) overlaps obstacles\[0\]',
        ),
        (
            ROOM.replace("'#ff0000'", 'crate.png'),
            [],
            r"obstacles\[0\] \('crate'\)\.texture: no image",
        ),
        (ROOM, [Parameter('room', value='paper')], "room 'paper' and room_file .* are both set"),
        (ROOM, [Parameter('room_width', value=5.0)], 'sets the size: leave room_width unset'),
    ],
)
def test_a_bad_room_file_is_a_clear_error_at_start(
    ros_context, tmp_path: Path, contents, extra, message
):
    path = tmp_path / ('absent.yaml' if contents is None else 'room.yaml')
    if contents is not None:
        path.write_text(contents, encoding='utf-8')
    overrides = [Parameter('room_file', value=str(path)), *extra]
    with pytest.raises(SimConfigError, match=message) as caught:
        SimNode(context=ros_context, parameter_overrides=overrides)
    assert caught.value.__cause__ is not None
