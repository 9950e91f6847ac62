"""ROS 2 node: `proximity` (sensor_msgs/Range) → `near_collision` (delfly_ssl_msgs/NearCollision).

The debounced, re-arming trigger is core.proximity.NearCollisionDetector; this node checks
each Range against REP-117 and its own min/max, feeds the detector, and publishes one
NearCollision per confirmed event, stamped with the reading that started it. The message's
`trigger_distance` is the distance measured at that reading (for a fixed-distance sensor,
min_range == max_range, that is the sensor's range), the best d_trigger for labelling.
`speed` is the `speed` parameter, or the latest `odom` twist speed with `speed_source: odom`
(falling back to the parameter, counted, when odom is older than `odom_timeout`).
"""

from __future__ import annotations

import math
import sys
from typing import Any

from delfly_runtime.diagnostics import OK, WARN, DiagnosticsReporter
from delfly_runtime.entry import NodeEntry
from delfly_runtime.params import (
    ParameterTable,
    ParamSpec,
    config_specs,
    non_negative,
    one_of,
    positive,
)
from delfly_runtime.qos import RELIABLE, SENSOR_DATA
from delfly_runtime.rejections import RejectionCounter, checked_stamp
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import Range
from std_msgs.msg import Header

from delfly_ssl_msgs.msg import NearCollision

from .core.errors import ConfigurationError
from .core.proximity import NearCollisionDetector, range_reading_problem

DETECTOR_PARAMS = (
    'trigger_distance',
    'debounce',
    'hysteresis',
    'rearm_samples',
    'repeat_interval',
)

# The trigger's parameters are the detector's own fields (defaults, types, descriptions): the
# node and the core cannot drift apart. The detector validates them (the table's `check`).
PARAMS = (
    *config_specs(NearCollisionDetector, DETECTOR_PARAMS),
    ParamSpec('speed', 0.55, 'forward speed put in NearCollision.speed, m/s', non_negative),
    ParamSpec(
        'speed_source',
        'parameter',
        'parameter: the speed parameter; odom: latest odom twist speed',
        one_of('parameter', 'odom'),
    ),
    ParamSpec('odom_timeout', 1.0, 'odom older than this (s) falls back to speed', positive),
    ParamSpec(
        'lockstep',
        False,
        'lockstep: after each reading (and the near collision it may start), publish its '
        'stamp on proximity/checked (std_msgs/Header), which the avoidance node waits for '
        '(docs/lockstep.md)',
        None,
        True,  # read at start
    ),
    ParamSpec('diagnostics_period', 1.0, 'diagnostics publish period, s', positive, True),
)


# No range sensor a MAV carries measures this far: a larger max_range (1e38) is garbage.
MAX_PLAUSIBLE_RANGE = 1000.0  # m
# Nor does the vehicle fly this fast: a larger odom speed is garbage, not a label speed.
MAX_PLAUSIBLE_SPEED = 100.0  # m/s
RADIATION_TYPES = (Range.ULTRASOUND, Range.INFRARED)  # REP-117 / sensor_msgs/Range


def range_rejection(msg: Range) -> str | None:
    """Why a Range reading cannot be used (REP-117 plus the message's own limits), or None."""
    value, low, high = msg.range, msg.min_range, msg.max_range
    problem = range_reading_problem(value)
    if problem:
        return problem
    if not (math.isfinite(low) and math.isfinite(high)) or low < 0 or low > high:
        return 'bad_limits'
    if math.isfinite(value) and (value < low or value > high):
        return 'out_of_limits'
    if high > MAX_PLAUSIBLE_RANGE:
        return 'implausible_limits'
    if msg.radiation_type not in RADIATION_TYPES:
        return 'radiation_type'
    fov = msg.field_of_view
    if not (math.isfinite(fov) and 0.0 <= fov <= 2.0 * math.pi):
        return 'field_of_view'
    return None


class ProximityNode(Node):
    """Turns range readings into debounced near-collision events."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('proximity', **kwargs)
        self.rejections = RejectionCounter(self.get_logger())
        self.params = ParameterTable(self, PARAMS, check=self._check, apply=self._apply)
        self.detector = self._make_detector(self.params.values())
        self.published = 0
        self.odom_fallbacks = 0
        self._odom_speed: float | None = None
        self._odom_time: Time | None = None
        self._pub = self.create_publisher(NearCollision, 'near_collision', RELIABLE)
        # Read at start: the lockstep graph sets it (tools/fly --lockstep).
        self._checked_pub = (
            self.create_publisher(Header, 'proximity/checked', RELIABLE)
            if self.params['lockstep']
            else None
        )
        # odom first: when a frame's odom and reading wait together, its odom is taken first.
        self.create_subscription(Odometry, 'odom', self._on_odom, SENSOR_DATA)
        self.create_subscription(Range, 'proximity', self._on_range, SENSOR_DATA)
        self.diagnostics = DiagnosticsReporter(
            self, self._diagnostics, self.params['diagnostics_period']
        )

    # -- parameters ------------------------------------------------------------------------------

    @staticmethod
    def _make_detector(values: dict[str, Any]) -> NearCollisionDetector:
        return NearCollisionDetector(**{name: values[name] for name in DETECTOR_PARAMS})

    def _check(self, values: dict[str, Any]) -> str | None:
        try:
            self._make_detector(values)
        except ConfigurationError as error:
            return str(error)
        return None

    def _apply(self, values: dict[str, Any]) -> None:
        new = self._make_detector(values)
        old = self.detector
        if any(getattr(old, name) != getattr(new, name) for name in DETECTOR_PARAMS):
            new.counters = old.counters  # keep the counts, restart the trigger armed
            self.detector = new

    # -- inputs ----------------------------------------------------------------------------------

    def _on_odom(self, msg: Odometry) -> None:
        linear = msg.twist.twist.linear
        speed = math.hypot(linear.x, linear.y)
        if not math.isfinite(speed):
            self.rejections.reject('odom_nonfinite', 'odom twist is not finite')
            return
        if speed > MAX_PLAUSIBLE_SPEED:
            self.rejections.reject('odom_implausible', f'odom speed {speed:.3g} m/s')
            return
        self._odom_speed = speed
        self._odom_time = self.get_clock().now()

    def _speed(self) -> float:
        if self.params['speed_source'] == 'odom':
            now = self.get_clock().now()
            if (
                self._odom_time is not None
                and self._odom_speed is not None
                and (now - self._odom_time).nanoseconds * 1e-9 <= self.params['odom_timeout']
            ):
                return self._odom_speed
            self.odom_fallbacks += 1
            self.rejections.reject('odom_stale', 'no recent odom: using the speed parameter')
        return float(self.params['speed'])

    def _on_range(self, msg: Range) -> None:
        self._take_range(msg)
        if self._checked_pub is not None:  # after the near collision, whatever the reading was
            self._checked_pub.publish(msg.header)

    def _take_range(self, msg: Range) -> None:
        reason = range_rejection(msg)
        if reason is not None:
            self.rejections.reject(
                reason,
                f'range {msg.range} with limits [{msg.min_range}, {msg.max_range}]',
            )
            return
        stamp = checked_stamp(msg.header.stamp, self.rejections)
        if stamp is None:
            return
        if stamp == 0:  # drivers that do not stamp: use our clock
            stamp = self.get_clock().now().nanoseconds * 1e-9
        event = self.detector.feed(stamp, msg.range, msg.min_range, msg.max_range)
        if event is None:
            return
        out = NearCollision()
        out.header.frame_id = msg.header.frame_id
        seconds = math.floor(event.stamp)
        out.header.stamp.sec = int(seconds)
        out.header.stamp.nanosec = min(int(round((event.stamp - seconds) * 1e9)), 999_999_999)
        out.trigger_distance = float(event.distance)
        out.speed = self._speed()
        self._pub.publish(out)
        self.published += 1
        self.get_logger().info(
            f'near collision at {event.distance:.2f} m (speed {out.speed:.2f} m/s)'
        )

    # -- diagnostics -----------------------------------------------------------------------------

    def _diagnostics(self) -> tuple[int, str, dict[str, Any]]:
        values: dict[str, Any] = {
            f'readings_{k}': v for k, v in self.detector.counters.as_dict().items()
        }
        values.update({f'rejected_{k}': v for k, v in self.rejections.counts.items()})
        values['rejected_total'] = self.rejections.total
        values['near_collisions_published'] = self.published
        values['armed'] = self.detector.armed
        values['speed_source'] = self.params['speed_source']
        values['odom_fallbacks'] = self.odom_fallbacks
        if self.rejections.total:
            return WARN, f'{self.rejections.total} readings rejected', values
        return OK, 'ok', values


ENTRY = NodeEntry(ProximityNode)


def main(args: list[str] | None = None) -> None:
    """Run the proximity node until Ctrl-C or shutdown."""
    sys.exit(ENTRY.run(args))


if __name__ == '__main__':
    main()
