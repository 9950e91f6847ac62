"""rosbag2 reading (MCAP, sqlite3), MCAP writing and replay planning (no rclpy)."""

from delfly_sim_bridge.bag.reader import BagDamage, BagMessage, BagReader, BagReadError
from delfly_sim_bridge.bag.replay import (
    PlaybackEvent,
    ReplayConfigError,
    TopicSelection,
    parse_remaps,
    playback_events,
    select_topics,
    unplayable,
)
from delfly_sim_bridge.bag.typestore import make_typestore
from delfly_sim_bridge.bag.writer import BagDiskError, BagWriteError, BagWriter

__all__ = [
    'BagDamage',
    'BagDiskError',
    'BagMessage',
    'BagReadError',
    'BagReader',
    'BagWriteError',
    'BagWriter',
    'PlaybackEvent',
    'ReplayConfigError',
    'TopicSelection',
    'parse_remaps',
    'playback_events',
    'select_topics',
    'unplayable',
    'make_typestore',
]
