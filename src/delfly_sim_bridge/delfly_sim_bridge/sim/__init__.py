"""Textured-room simulator core (no rclpy): camera rendering, kinematics, sensors."""

from delfly_sim_bridge.sim.config import SimConfig, SimConfigError
from delfly_sim_bridge.sim.render import RenderError, RoomRenderer
from delfly_sim_bridge.sim.simulator import SimError, SimFrame, Simulator

__all__ = [
    'RenderError',
    'RoomRenderer',
    'SimConfig',
    'SimConfigError',
    'SimError',
    'SimFrame',
    'Simulator',
]
