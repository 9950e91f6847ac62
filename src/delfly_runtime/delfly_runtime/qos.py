"""QoS profiles of the design's topics, defined once for every node of delfly-ssl.

The topics and their QoS are those of the design document, DESIGN.md section 4, which is
kept beside the repository, not in it (the README's "The ROS interface" lists them).

Publishers and subscribers of one topic must agree (a best-effort publisher never reaches a
reliable subscriber), so the profiles live here and every node (the learner package's, the
simulator's, the bridges') imports them by name.
"""

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

# camera/image_raw, proximity, odom, ground_truth/*: a late sample is worth nothing.
SENSOR_DATA = QoSProfile(
    reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=5
)
# textons/histograms, near_collision, distance/estimates, cmd_vel: every message counts.
RELIABLE = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10
)
# textons/histograms as the learner subscribes to it: RELIABLE's policy (so it matches every
# publisher) with a deeper queue, so a burst, or a flood of refused frames from another
# publisher, does not push valid frames out before the learner takes them (bench/
# bench_learner_node.py measures it).
FRAMES_IN = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100
)
# learner/status: a late joiner gets the latest status at once.
STATUS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
)
# textons/dictionary: latched, a learner or recorder that starts later still gets it.
DICTIONARY = STATUS
# diagnostics: the ROS default (reliable, volatile, depth 10), as diagnostic aggregators expect.
DIAGNOSTICS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10
)
# /clock: as rclpy's own time source subscribes to it (reliable, depth 10).
CLOCK = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10
)

# Which profile a topic of the contract has, for nodes that publish or record topics by name
# (the replay and record nodes).
SENSOR_TOPICS = (
    'camera/image_raw',
    'proximity',
    'odom',
    'ground_truth/range',
    'ground_truth/odom',
)
LATCHED_TOPICS = ('learner/status', 'textons/dictionary')


def qos_for_topic(name: str) -> QoSProfile:
    """Contract QoS for a (relative or absolute) topic name: sensor data, latched or reliable."""
    relative = name.lstrip('/')
    if relative.endswith(LATCHED_TOPICS):
        return STATUS
    if relative.endswith(SENSOR_TOPICS):
        return SENSOR_DATA
    return RELIABLE


__all__ = [
    'CLOCK',
    'DIAGNOSTICS',
    'DICTIONARY',
    'FRAMES_IN',
    'LATCHED_TOPICS',
    'RELIABLE',
    'SENSOR_DATA',
    'SENSOR_TOPICS',
    'STATUS',
    'qos_for_topic',
]
