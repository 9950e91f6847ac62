"""ROS 2 node: the avoidance controller of core.avoidance between the learner and the vehicle.

Subscribes `distance/estimates` (delfly_ssl_msgs/DistanceEstimateArray) and `near_collision`
(delfly_ssl_msgs/NearCollision); publishes `cmd_vel` (geometry_msgs/Twist, linear.x m/s,
angular.z rad/s left positive) every 1/`rate` s of the node clock, so with use_sim_time the
commands follow /clock; and `diagnostics`. All rules live in the core; this node converts
messages and times (node clock, seconds) and owns parameters. Inputs act when they arrive
(in lockstep: when their frame is answered, at its stamp, core.lockstep);
an estimate's header stamp (its image's) gives its age on the node clock, which the
controller uses against lag (`lag_compensation`) and staleness, and diagnostics report
(`estimate_age_ms_*`: the graph's lag from camera to controller). A zero stamp means none.
NaN distances mean an untrained learner (training_samples 0): proximity-only at full speed;
only NaN for the steering regions from a learner with samples is counted (`no_distance`) and
is not fresh, so the stale fallback (reduced speed) fires.
"""

from __future__ import annotations

import math
import sys
from dataclasses import fields
from typing import Any

from delfly_runtime.diagnostics import OK, WARN, DiagnosticsReporter
from delfly_runtime.entry import NodeEntry
from delfly_runtime.local import hand_off_subscription
from delfly_runtime.params import ParameterTable, ParamSpec, config_specs, positive
from delfly_runtime.qos import RELIABLE
from delfly_runtime.rejections import RejectionCounter
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.node import Node
from std_msgs.msg import Header

from delfly_ssl_msgs.msg import DistanceEstimateArray, NearCollision

from .core.avoidance import (
    AvoidanceConfig,
    AvoidanceConfigError,
    AvoidanceController,
    estimate_value,
)
from .core.estimates import RegionEstimate
from .core.lockstep import FRAME, AvoidanceInputOrder, LockstepAnswers, stamp_ns

# The controller's parameters are AvoidanceConfig's fields (defaults, types, descriptions);
# AvoidanceConfig.validate checks their values (the table's `check`).
PARAMS = (
    ParamSpec('rate', 10.0, 'cmd_vel publish rate on the node clock, Hz', positive),
    ParamSpec(
        'command_on_estimate',
        False,
        'also publish cmd_vel as soon as an estimate is taken in (not only every 1/rate s): '
        'image -> cmd_vel without waiting up to one timer period (bench_live_latency.py)',
    ),
    ParamSpec(
        'lockstep',
        False,
        "the simulator's lockstep (docs/lockstep.md): no timer; one command per camera frame, "
        'once proximity/checked and its estimate (or textons/skipped, distance/skipped) have '
        'its stamp; published on cmd_vel and, stamped with the frame, on cmd_vel_stamped',
        None,
        True,  # read at start
    ),
    *config_specs(AvoidanceConfig),
    ParamSpec('diagnostics_period', 1.0, 'diagnostics publish period, s', positive, True),
)

_CONFIG_NAMES = {f.name for f in fields(AvoidanceConfig)}


class AvoidanceNode(Node):
    """Publishes cmd_vel from near collisions and distance estimates."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('avoidance', **kwargs)
        self.rejections = RejectionCounter(self.get_logger())
        self.params = ParameterTable(self, PARAMS, check=self._check, apply=self._apply)
        self.controller = AvoidanceController(self._config(self.params.values()))
        self.published = 0
        self._pub = self.create_publisher(Twist, 'cmd_vel', RELIABLE)
        # Near collisions first: when both are waiting, the executor takes them in this order.
        self.create_subscription(
            NearCollision, 'near_collision', self._on_near_collision, RELIABLE
        )
        hand_off_subscription(  # handed over by a learner in the same process (local.py)
            self, DistanceEstimateArray, 'distance/estimates', self._on_estimates, RELIABLE
        )
        self.lockstep: LockstepAnswers | None = None
        self._held: AvoidanceInputOrder[tuple[dict[str, RegionEstimate], float | None]] = (
            AvoidanceInputOrder()
        )
        self._rate = self.params['rate']
        self._timer = None
        if self.params['lockstep']:
            self.lockstep = LockstepAnswers()
            self._stamped_pub = self.create_publisher(TwistStamped, 'cmd_vel_stamped', RELIABLE)
            self.create_subscription(Header, 'proximity/checked', self._on_checked, RELIABLE)
            for skipped in ('textons/skipped', 'distance/skipped'):
                self.create_subscription(Header, skipped, self._on_skipped, RELIABLE)
        else:
            self._timer = self.create_timer(1.0 / self._rate, self._on_timer)
        self.diagnostics = DiagnosticsReporter(
            self, self._diagnostics, self.params['diagnostics_period']
        )

    # -- parameters ------------------------------------------------------------------------------

    @staticmethod
    def _config(values: dict[str, Any]) -> AvoidanceConfig:
        return AvoidanceConfig.from_mapping(
            {k: v for k, v in values.items() if k in _CONFIG_NAMES}
        )

    def _check(self, values: dict[str, Any]) -> str | None:
        try:
            self._config(values)
        except AvoidanceConfigError as error:
            return str(error)
        return None

    def _apply(self, values: dict[str, Any]) -> None:
        self.controller.reconfigure(self._config(values))
        if self.lockstep is None and values['rate'] != self._rate and self._timer is not None:
            self._rate = values['rate']
            self._timer.cancel()
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / self._rate, self._on_timer)

    # -- inputs and output -----------------------------------------------------------------------

    def _now(self) -> float:
        """The node clock (free-running; lockstep takes everything in at its frame's stamp)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_estimates(self, msg: DistanceEstimateArray) -> None:
        self._take_estimates(msg)
        if self.lockstep is not None:  # answered by the learner, whether usable or not
            self._answer(self.lockstep.on_vision(stamp_ns(msg.header)))

    def _on_checked(self, msg: Header) -> None:
        assert self.lockstep is not None, 'subscribed in lockstep only'
        self._answer(self.lockstep.on_checked(stamp_ns(msg)))

    def _on_skipped(self, msg: Header) -> None:
        assert self.lockstep is not None, 'subscribed in lockstep only'
        self._answer(self.lockstep.on_vision(stamp_ns(msg)))

    def _answer(self, frame: int | None) -> None:
        """The one command for a lockstep frame, computed at its stamp."""
        if frame is None:
            return
        now = frame * 1e-9  # the in-process loop's clock: the frame's stamp
        for kind, item in self._held.due(frame):
            if kind == FRAME:
                assert item is not None
                self._observe_estimates(now, *item)
            else:
                self.controller.observe_near_collision(now)
        twist = self._command(now)
        stamped = TwistStamped(twist=twist)
        stamped.header.stamp.sec, stamped.header.stamp.nanosec = divmod(frame, 10**9)
        stamped.header.frame_id = 'base_link'
        self._stamped_pub.publish(stamped)

    def _take_estimates(self, msg: DistanceEstimateArray) -> None:
        regions: dict[str, RegionEstimate] = {}
        for estimate in msg.estimates:
            if estimate.region in regions:
                self.rejections.reject('duplicate_region', f'region {estimate.region!r} twice')
                continue
            regions[estimate.region] = RegionEstimate(
                region=estimate.region,
                distance=float(estimate.distance),
                distance_filtered=float(estimate.distance_filtered),
                spread=float(estimate.spread),
            )
        if msg.training_samples > 0 and not self._carries_a_distance(regions):
            # NaN is an untrained learner's estimate (DESIGN §4); from a learner that has
            # samples, only NaN for the regions we steer by is no estimate at all: not fresh,
            # so the stale-estimate fallback fires when nothing else arrives.
            self.rejections.reject(
                'no_distance',
                f'only NaN distances from a learner with {msg.training_samples} samples',
            )
            return
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if self.lockstep is not None:  # taken in when its frame is answered
            self._held.on_estimates(stamp_ns(msg.header), (regions, stamp if stamp > 0 else None))
            return
        if self._observe_estimates(self._now(), regions, stamp if stamp > 0 else None):
            if self.params['command_on_estimate']:
                self._on_timer()

    def _observe_estimates(
        self, now: float, regions: dict[str, RegionEstimate], stamp: float | None
    ) -> bool:
        """Give the controller one estimate array; False (counted) if it held a negative one."""
        before = self.controller.counters.rejected_estimates
        self.controller.observe_estimates(now, regions, stamp)
        if self.controller.counters.rejected_estimates > before:
            self.rejections.reject('negative_estimate', 'negative distance estimate ignored')
            return False
        return True

    def _carries_a_distance(self, regions: dict[str, RegionEstimate]) -> bool:
        source = self.params['estimate_source']
        for name in (self.params['front_region'], self.params['left_region']):
            estimate = regions.get(name)
            if estimate is not None and not math.isnan(estimate_value(estimate, source)):
                return True
        return False

    def _on_near_collision(self, msg: NearCollision) -> None:
        if self.lockstep is not None:  # taken in when its frame is answered
            self._held.on_near_collision(stamp_ns(msg.header))
            return
        self.controller.observe_near_collision(self._now())

    def _on_timer(self) -> None:
        self._command(self._now())

    def _command(self, now: float) -> Twist:
        command = self.controller.update(now)
        twist = Twist()
        twist.linear.x = float(command.linear_x)
        twist.angular.z = float(command.angular_z)
        self._pub.publish(twist)
        self.published += 1
        return twist

    # -- diagnostics -----------------------------------------------------------------------------

    def _diagnostics(self) -> tuple[int, str, dict[str, Any]]:
        status = self.controller.status()
        values: dict[str, Any] = {
            'mode': status.mode,
            'behaviour': status.behaviour,
            'vision_active': status.vision_active,
            'estimates_stale': status.estimates_stale,
            'vision_informed': status.vision_informed,
            'front': status.front,
            'left': status.left,
            'turn_remaining': status.turn_remaining,
            'elapsed': status.elapsed,
            'cmd_vel_published': self.published,
            'estimate_age_ms_last': round(status.estimate_age.last * 1e3, 1),
            'estimate_age_ms_mean': round(status.estimate_age.mean * 1e3, 1),
            'estimate_age_ms_max': round(status.estimate_age.largest * 1e3, 1),
        }
        if self.lockstep is not None:
            values['lockstep_answers'] = self.lockstep.answers
            values['lockstep_held_inputs'] = self._held.held
        values.update(status.counters)
        values.update({f'rejected_{k}': v for k, v in self.rejections.counts.items()})
        if status.estimates_stale:
            return WARN, 'distance estimates stale: proximity-only at reduced speed', values
        if self.rejections.total:
            return WARN, f'{self.rejections.total} inputs rejected', values
        return OK, status.mode, values


ENTRY = NodeEntry(AvoidanceNode)


def main(args: list[str] | None = None) -> None:
    """Run the avoidance node until Ctrl-C or shutdown."""
    sys.exit(ENTRY.run(args))


if __name__ == '__main__':
    main()
