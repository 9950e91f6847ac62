"""rosbag2 MCAP reading, writing and replay planning (no rclpy)."""

from delfly_sim_bridge.bag.reader import BagDamage, BagMessage, BagReader, BagReadError
from delfly_sim_bridge.bag.replay import (
    PlaybackEvent,
    ReplayConfigError,
    parse_remaps,
    playback_events,
)
from delfly_sim_bridge.bag.typestore import make_typestore
from delfly_sim_bridge.bag.writer import BagWriteError, BagWriter

__all__ = [
    'BagDamage',
    'BagMessage',
    'BagReadError',
    'BagReader',
    'BagWriteError',
    'BagWriter',
    'PlaybackEvent',
    'ReplayConfigError',
    'parse_remaps',
    'playback_events',
    'make_typestore',
]
