"""QoS profiles of the DESIGN section 4 contract, shared by this package's nodes."""

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.BEST_EFFORT
)
RELIABLE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE
)
STATUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE
)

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
        return STATUS_QOS
    if relative.endswith(SENSOR_TOPICS):
        return SENSOR_QOS
    return RELIABLE_QOS
