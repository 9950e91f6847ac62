"""QoS profiles of DESIGN section 4, defined once for every node of delfly_ssl_learner.

Publishers and subscribers of one topic must agree (a best-effort publisher never reaches a
reliable subscriber), so the profiles live here and nodes import them by name.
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

__all__ = ['DIAGNOSTICS', 'DICTIONARY', 'FRAMES_IN', 'RELIABLE', 'SENSOR_DATA', 'STATUS']
