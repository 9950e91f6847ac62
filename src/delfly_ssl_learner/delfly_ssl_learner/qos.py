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

__all__ = ['DIAGNOSTICS', 'DICTIONARY', 'RELIABLE', 'SENSOR_DATA', 'STATUS']
