"""The sim node's `room` parameter: a named room of sim/rooms.py flown over DDS, bad names and
a size set beside a room refused (node level, private rclpy context,
the root conftest's `ros_context`)."""

import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from delfly_runtime.qos import SENSOR_DATA  # noqa: E402
from delfly_sim_bridge.sim import SimConfigError, Simulator  # noqa: E402
from delfly_sim_bridge.sim.rooms import room  # noqa: E402
from delfly_sim_bridge.sim_node import SimNode  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

pytestmark = pytest.mark.node


def seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def test_a_named_room_is_flown_with_its_size_and_textures(ros_context):
    sim = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter('room', value='workshop'),
            Parameter('seed', value=4),
            Parameter('real_time_factor', value=0.0),
        ],
    )
    probe = rclpy.create_node('room_probe', context=ros_context)
    images: list[Image] = []
    odoms: list[Odometry] = []
    probe.create_subscription(Image, 'camera/image_raw', images.append, SENSOR_DATA)
    probe.create_subscription(Odometry, 'ground_truth/odom', odoms.append, SENSOR_DATA)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (sim, probe):
        executor.add_node(node)
    try:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and len(images) < 30:
            executor.spin_once(timeout_sec=0.01)
        assert len(images) >= 30
    finally:
        executor.shutdown()
        sim.destroy_node()
        probe.destroy_node()
    workshop = room('workshop')
    assert (sim.config.room_width, sim.config.room_depth) == (workshop.width, workshop.depth)
    assert sim.config.textures == workshop.config().textures
    # The image of a received frame is the one the core renders in that room with that seed.
    first = images[0]
    local = Simulator(workshop.config(), 4)
    frame = local.step()
    while frame.stamp < seconds(first.header.stamp) - 1e-6:
        frame = local.step()
    assert frame.stamp == pytest.approx(seconds(first.header.stamp))
    received = np.frombuffer(bytes(first.data), np.uint8).reshape(frame.image.shape)
    np.testing.assert_array_equal(received, frame.image)
    # The default room (4 x 4, other photographs) would not give that image.
    assert not np.array_equal(Simulator(room('paper').config(), 4).step().image, frame.image)
    for odom in odoms:  # and the vehicle stays inside the 3 x 3.5 m room
        assert 0.0 < odom.pose.pose.position.x < workshop.width
        assert 0.0 < odom.pose.pose.position.y < workshop.depth


def test_a_texture_parameter_still_wins_for_its_surface(ros_context):
    sim = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter('room', value='studio'),
            Parameter('texture_north', value='procedural:dots:5'),
        ],
    )
    try:
        expected = {**room('studio').config().textures, 'north': 'procedural:dots:5'}
        assert sim.config.textures == expected
        assert sim.config.room_width == room('studio').width
        result = sim.set_parameters([Parameter('room', value='hall')])[0]
        assert not result.successful and 'start only' in result.reason
    finally:
        sim.destroy_node()


@pytest.mark.parametrize(
    ('overrides', 'message'),
    [
        ([Parameter('room', value='cellar')], r"unknown room 'cellar' \(one of \[.*'workshop'"),
        (
            [Parameter('room', value='studio'), Parameter('room_width', value=5.0)],
            "room 'studio' sets the size: leave room_width unset",
        ),
    ],
)
def test_an_unknown_room_or_a_size_beside_a_room_is_refused(ros_context, overrides, message):
    with pytest.raises(SimConfigError, match=message):
        SimNode(context=ros_context, parameter_overrides=overrides)
