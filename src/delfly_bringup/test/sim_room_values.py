"""The simulator's diagnostics values that give its room, as sim_node writes them (room_width,
room_depth, room_height and, in a furnished room, obstacles): what the live view's tests feed
it. No rclpy: unit tests use it too."""

from __future__ import annotations

from delfly_sim_bridge.sim.obstacles import describe
from delfly_sim_bridge.sim.rooms import Room


def sim_room_values(room: Room, **changes: str) -> dict[str, str]:
    """The values in `room`, with `changes` over them (a bad value, a missing key)."""
    values = {
        'sim_time': '1.00',
        'room_width': f'{room.width:g}',
        'room_depth': f'{room.depth:g}',
        'room_height': f'{room.height:g}',
    }
    if room.obstacles:
        values['obstacles'] = describe(room.obstacles)
    return {**values, **changes}
