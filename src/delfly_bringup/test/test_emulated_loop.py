"""The whole emulated loop over UDP: simulator → emulator → MAVLink → bridge node → topics,
and a proximity-reflex controller → cmd_vel → bridge → MAVLink → emulator → simulator.

Here, not in delfly_hw_bridge's tests: the emulator's simulator vehicle is bringup's (the hw
bridge depends on no simulator)."""

import time

import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('delfly_sim_bridge.sim')

from delfly_bringup.emulator import SimulatorVehicle  # noqa: E402
from delfly_hw_bridge.bridge_node import MavlinkBridgeNode  # noqa: E402
from delfly_hw_bridge.emulator import DelflyEmulator, EmulatorConfig  # noqa: E402
from delfly_runtime.qos import RELIABLE, SENSOR_DATA  # noqa: E402
from geometry_msgs.msg import Twist  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Image, Range  # noqa: E402

pytestmark = pytest.mark.node


def test_full_emulated_loop_flies(context):
    emulator = DelflyEmulator(
        EmulatorConfig(link='udpin:127.0.0.1:0', rate_hz=10.0), SimulatorVehicle(seed=3)
    )
    emulator.start()
    port = emulator.link.transport.local_port
    bridge = MavlinkBridgeNode(
        context=context,
        parameter_overrides=[Parameter('link', value=f'udpout:127.0.0.1:{port}')],
    )
    probe = rclpy.create_node('loop_probe', context=context)
    seen = {'image': [], 'range': [], 'odom': []}
    probe.create_subscription(Image, 'camera/image_raw', seen['image'].append, SENSOR_DATA)
    probe.create_subscription(Range, 'proximity', seen['range'].append, SENSOR_DATA)
    probe.create_subscription(Odometry, 'odom', seen['odom'].append, SENSOR_DATA)
    cmd = probe.create_publisher(Twist, 'cmd_vel', RELIABLE)

    def control():
        # Proximity reflex: fly at 0.55 m/s, turn left while the IR sensor sees a wall.
        twist = Twist()
        near = seen['range'] and seen['range'][-1].range <= 0.5
        twist.linear.x = 0.1 if near else 0.55
        twist.angular.z = 1.5 if near else 0.0
        cmd.publish(twist)

    probe.create_timer(0.1, control)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(bridge)
    executor.add_node(probe)
    try:
        # The measured window starts once commands flow (link set-up time varies with load).
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and emulator.stats.commands_received < 3:
            executor.spin_once(timeout_sec=0.05)
        start = emulator.stats
        start_steps, start_autopilot = start.steps, start.autopilot_steps
        deadline = time.monotonic() + 4.0
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        stats = emulator.stats
        values = bridge.diagnostic_values()
    finally:
        executor.shutdown()
        bridge.destroy_node()
        probe.destroy_node()
        emulator.stop()
    assert values['link_state'] == 'connected'
    assert len(seen['image']) >= 10 and len(seen['odom']) >= 10 and len(seen['range']) >= 10
    image = seen['image'][-1]
    assert (image.width, image.height, image.encoding, image.step) == (128, 96, 'rgb8', 384)
    assert stats.commands_received >= 10
    # Flown by our commands, not by the on-board autopilot, for most of the run.
    steps = stats.steps - start_steps
    assert steps >= 20
    assert stats.autopilot_steps - start_autopilot < steps / 2
    # odom (ENU) agrees with the simulator's pose.
    last = stats.last_frame
    position = seen['odom'][-1].pose.pose.position
    assert abs(position.x - last.x) < 0.2 and abs(position.y - last.y) < 0.2
    print(
        f'\nloop: {stats.steps} steps, {stats.commands_received} commands, '
        f'{values["images_completed"]} images, collisions {last.collisions}'
    )
