"""The sim node's trouble parameters (sim/troubles.py): each is a parameter of the node with
SimConfig's description, a value reaches the simulator and its published frames (node level,
private rclpy context); bad values: test_sim_parameters.py."""

import math
import time

import numpy as np
import pytest

pytestmark = pytest.mark.node

rclpy = pytest.importorskip('rclpy')
from delfly_runtime.qos import SENSOR_DATA  # noqa: E402
from delfly_sim_bridge.sim import SimConfig, Simulator  # noqa: E402
from delfly_sim_bridge.sim.troubles import TROUBLE_FIELDS, trouble_values  # noqa: E402
from delfly_sim_bridge.sim_node import SIM_FIELDS, SimNode  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Image, Range  # noqa: E402


def seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def test_every_trouble_is_a_described_parameter(ros_context):
    assert set(TROUBLE_FIELDS) <= set(SIM_FIELDS)
    node = SimNode(context=ros_context)
    try:
        for name in TROUBLE_FIELDS:
            field = SimConfig.__dataclass_fields__[name]
            assert node.describe_parameter(name).description == field.metadata['description']
            assert node.get_parameter(name).value == getattr(SimConfig(), name)
    finally:
        node.destroy_node()


def test_the_realistic_mix_reaches_the_simulator_and_its_frames(ros_context):
    mix = trouble_values('real') | trouble_values('tof') | {'proximity_kind': 'ultrasonic'}
    overrides = [Parameter(name, value=value) for name, value in mix.items()]
    sim = SimNode(
        context=ros_context,
        parameter_overrides=[
            *overrides,
            Parameter('seed', value=6),
            Parameter('real_time_factor', value=0.0),
        ],
    )
    for name, value in mix.items():
        assert getattr(sim.config, name) == value, name
    probe = rclpy.create_node('trouble_probe', context=ros_context)
    images: list[Image] = []
    ranges: list[Range] = []
    odoms: list[Odometry] = []
    truths: list[Odometry] = []
    probe.create_subscription(Image, 'camera/image_raw', images.append, SENSOR_DATA)
    probe.create_subscription(Range, 'proximity', ranges.append, SENSOR_DATA)
    probe.create_subscription(Odometry, 'odom', odoms.append, SENSOR_DATA)
    probe.create_subscription(Odometry, 'ground_truth/odom', truths.append, SENSOR_DATA)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (sim, probe):
        executor.add_node(node)
    try:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and min(len(images), len(odoms), len(truths)) < 30:
            executor.spin_once(timeout_sec=0.01)
        assert min(len(images), len(odoms), len(truths)) >= 30
    finally:
        executor.shutdown()
        sim.destroy_node()
        probe.destroy_node()
    assert ranges and all(msg.radiation_type == Range.ULTRASOUND for msg in ranges)
    assert ranges[0].max_range == pytest.approx(2.0)
    assert ranges[0].field_of_view == pytest.approx(math.radians(25.0))
    # A received image is the core's frame with these troubles and this seed (JPEG and all).
    first = images[0]
    local = Simulator(SimConfig.from_dict(mix), 6)
    frame = local.step()
    while frame.stamp < seconds(first.header.stamp) - 1e-6:
        frame = local.step()
    data = np.frombuffer(bytes(first.data), np.uint8).reshape(frame.image.shape)
    assert np.array_equal(data, frame.image)
    # odom carries the noisy speed, ground truth the one flown.
    by_stamp = {seconds(msg.header.stamp): msg.twist.twist.linear.x for msg in truths}
    ratios = [
        msg.twist.twist.linear.x / by_stamp[seconds(msg.header.stamp)]
        for msg in odoms
        if by_stamp.get(seconds(msg.header.stamp), 0.0) > 0
    ]
    assert len(ratios) > 20 and 0.02 < np.std(ratios) < 0.2
