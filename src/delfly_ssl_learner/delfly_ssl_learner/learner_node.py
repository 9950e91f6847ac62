"""ROS 2 node: the self-supervised learner (core.LearningSession, around core.Pipeline and
core.OnlineSelfSupervisedLearner) on topics. The data callbacks turn messages into pipeline
events and its outcomes into messages; a refused input is counted under the reason the
pipeline returns.

In: `textons/histograms` (estimates for every frame, frames buffered for labelling),
`textons/dictionary` (latched: the dictionary the histograms are made with), `near_collision`
(retrograde labels, one learning iteration), `odom` (speed for labelling and heading
changes), `cmd_vel` (commanded turns are heading changes too), `ground_truth/range`
(optional: running correlation). Out: `distance/estimates` for every accepted frame,
`learner/status` at 1 Hz (transient local), `diagnostics`. Services `learner/save`,
`learner/load` (paths confined to this vehicle's folder, `<model_directory>/<vehicle>/`,
and ending in .json) and `learner/reset`.

Which dictionary: `dictionary_id`, or the fingerprint of `dictionary_file`, or else the
latched `textons/dictionary` announcement; never the first histogram that arrives.
Histograms before a dictionary is known, or of another one, are refused and counted
(`no_dictionary`, `wrong_dictionary`) and diagnostics say so. An announcement is read raw
and refused unread beyond MAX_ANNOUNCEMENT_BYTES; once a dictionary is in use, another
announced one is held until its histograms arrive and the current one's stop
(core.session, docs/trust.md), then the current model is saved and the new
dictionary's model is loaded (or a fresh one started).

Where the model lives (core.ModelStore): `<model_directory>/<vehicle>/<learner>-<dictionary>
.json` by default, the vehicle being the namespace, so vehicles, learner kinds and
dictionaries never share a file. It is loaded when the dictionary becomes known
(`autoload`; a file that does not fit is kept aside and the learner starts fresh with one
ERROR), and saved `autosave_period` seconds after it last changed, at a dictionary or
learner change and at shutdown (`autosave`), atomically, so a killed learner restarts from
its last autosave. `model_directory` and `model_file` are read-only after start.

All of that is core.LearningSession's (ROS-free, unit-tested): this node keeps the parameter
table, the message <-> event conversion and the wiring. File work runs in its own callback
group, which the node runtime's executor runs on a thread of its own, off the frame path
(frames run on the spinning thread: bench/bench_learner_node.py); a near collision's learning
runs in a callback group of its own too, so its batch insert never holds up frames
(bench/bench_learner_stalls.py); the session's locks make the three safe together.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import rclpy
from delfly_runtime.diagnostics import DiagnosticsReporter
from delfly_runtime.entry import NodeEntry
from delfly_runtime.executor import StartUp
from delfly_runtime.local import hand_off_publisher, hand_off_subscription
from delfly_runtime.params import ParameterTable
from delfly_runtime.qos import DICTIONARY, FRAMES_IN, RELIABLE, SENSOR_DATA, STATUS
from delfly_runtime.rejections import RejectionCounter, checked_stamp
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Range
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from delfly_ssl_msgs.msg import (
    DistanceEstimate,
    DistanceEstimateArray,
    LearnerStatus,
    NearCollision,
    TextonDictionary,
    TextonHistogramArray,
)
from delfly_ssl_msgs.srv import LoadModel, SaveModel

from .core import pipeline as events
from .core.errors import ConfigurationError, CoreError
from .core.folder_lock import FolderLock
from .core.heading import yaw_of
from .core.lockstep import NEAR_COLLISION, LearnerInputOrder, stamp_ns
from .core.model_store import ModelStore, vehicle_name
from .core.online import FrameEstimates, OnlineSelfSupervisedLearner
from .core.refusal import Refusal
from .core.session import (
    MAX_ANNOUNCEMENT_BYTES,
    LearningSession,
    announcement_problem,
    configured_dictionary,
)
from .learner_parameters import (
    PARAMETER_OF,
    PARAMS,
    file_policy,
    heading_detector,
    learner_origin,
    online_config,
)
from .range_outputs import RangeOutputs

__all__ = ['PARAMS', 'LearnerNode', 'main', 'online_config']


# Near collisions the trigger check refuses (core.proximity.TriggerCheck, the learner's doubt).
REFUSED_TRIGGERS = {
    Refusal.NO_APPROACH: 'no approach seen in the proximity readings before it (a spike)',
    Refusal.SEEN_FAR: 'the trained learner confidently saw the obstacle far away',
}


class LearnerNode(Node):
    """Learns distance from appearance at every near collision; estimates every frame."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('learner', **kwargs)
        self.rejections = RejectionCounter(self.get_logger())
        self.published = 0
        self.params = ParameterTable(self, PARAMS, check=self._check, apply=self._apply)
        values = self.params.values()
        store = ModelStore(
            values['model_directory'], vehicle_name(self.get_namespace()), values['model_file']
        )
        origin = learner_origin(self.get_fully_qualified_name())
        # One learner per model folder, on any domain of this machine (core.folder_lock): a
        # second one refuses to start here, naming the first.
        self.folder_lock = FolderLock(store.folders()[-1], origin)
        try:
            self.folder_lock.acquire()
        except OSError as exc:
            raise ConfigurationError(f'model folder {store.folders()[-1]}: {exc}') from exc
        self.session = LearningSession(
            events.Pipeline(
                OnlineSelfSupervisedLearner(online_config(values)),
                headings=heading_detector(values),
                detect_near_collisions=False,  # they come from the proximity node
            ),
            store,
            self.get_logger(),
            configured_dictionary(values['dictionary_id'], values['dictionary_file']),
            file_policy(values),
            origin=origin,
        )

        # Histograms and estimates straight between the nodes of one process too (local.py).
        self.estimates_pub = hand_off_publisher(
            self, DistanceEstimateArray, 'distance/estimates', RELIABLE
        )
        self.ranges = RangeOutputs(self)  # distance/range/<region>
        self.status_pub = self.create_publisher(LearnerStatus, 'learner/status', STATUS)
        # Learning at a near collision on a thread of its own (the node runtime's executor
        # runs each non-default group on one), so its batch insert never holds up frames; in
        # lockstep in turn with the frames (created first: taken first when both wait), so
        # the same flight learns the same.
        lockstep = values['lockstep']
        self.create_subscription(
            NearCollision,
            'near_collision',
            self._on_near_collision,
            RELIABLE,
            callback_group=None if lockstep else MutuallyExclusiveCallbackGroup(),
        )
        hand_off_subscription(
            self, TextonHistogramArray, 'textons/histograms', self._on_histograms, FRAMES_IN
        )
        self.skipped_pub = (
            self.create_publisher(Header, 'distance/skipped', RELIABLE) if lockstep else None
        )
        self.order: LearnerInputOrder[TextonHistogramArray, NearCollision] | None = None
        if lockstep:  # a frame's odometry, histograms and near collision in turn, as in process
            self.order = LearnerInputOrder()
            self.create_subscription(Header, 'proximity/checked', self._on_checked, RELIABLE)
            self.create_subscription(Header, 'textons/skipped', self._on_skipped, RELIABLE)
        self.create_subscription(Odometry, 'odom', self._on_odom, SENSOR_DATA)
        # The range readings themselves, for the check of each near collision's approach.
        self.create_subscription(Range, 'proximity', self._on_proximity, SENSOR_DATA)
        # A commanded turn, taken at the time it arrives. In lockstep turns come from odometry
        # only, as in the in-process loop: a command's arrival is in no frame's order.
        if not lockstep:
            self.create_subscription(Twist, 'cmd_vel', self._on_cmd_vel, RELIABLE)
        self.create_subscription(Range, 'ground_truth/range', self._on_ground_truth, SENSOR_DATA)
        self.create_timer(self.params['status_period'], self._publish_status)

        io_group = MutuallyExclusiveCallbackGroup()
        # Raw: an announcement's size is checked before a byte of it is deserialized.
        self.create_subscription(
            TextonDictionary,
            'textons/dictionary',
            self._on_dictionary,
            DICTIONARY,
            callback_group=io_group,
            raw=True,
        )
        self.create_service(SaveModel, 'learner/save', self._on_save, callback_group=io_group)
        self.create_service(LoadModel, 'learner/load', self._on_load, callback_group=io_group)
        self.create_service(Trigger, 'learner/reset', self._on_reset, callback_group=io_group)
        # Wall-clock autosave: a paused or stepped sim clock must not delay it.
        self.create_timer(
            0.5, self.session.autosave_tick, callback_group=io_group, clock=rclpy.clock.Clock()
        )
        # Cleaning and the autoload of a configured dictionary: file work, not in here. An
        # error out of it ends the process (the runtime's StartUp), never a learner up with
        # nothing to estimate with.
        self._start = StartUp(self, self.session.start, io_group)
        self.diagnostics = DiagnosticsReporter(
            self,
            self._health,
            self.params['diagnostics_period'],
        )

    def _health(self) -> tuple[int, str, dict[str, Any]]:
        level, message, values = self.session.health(self.rejections.total, self.published)
        if self.order is not None:  # lockstep: what waits for its turn, and overflows
            values = {
                **values,
                'lockstep_held': self.order.held,
                'lockstep_overflows': self.order.overflows,
            }
        return level, message, values

    # --- parameters ----------------------------------------------------------------------
    def _check(self, values: dict[str, Any]) -> str | None:
        try:
            online_config(values)
            ModelStore(values['model_directory'], 'default', values['model_file'])
        except ConfigurationError as exc:
            return str(exc)
        return None

    def _apply(self, values: dict[str, Any]) -> None:
        self.ranges.forget_views()  # camera_fov or front_split may have changed
        self.session.configure(
            online_config(values), heading_detector(values), file_policy(values), PARAMETER_OF
        )

    # --- model files and services (on the I/O group) --------------------------------------
    def _on_dictionary(self, raw: bytes) -> None:
        self._start()
        if self._start.failed:
            return  # the start failed: the process is ending
        if len(raw) > MAX_ANNOUNCEMENT_BYTES:
            self.rejections.reject(
                'dictionary_announcement',
                f'{len(raw)} bytes, more than the {MAX_ANNOUNCEMENT_BYTES} of the largest '
                'dictionary: not read',
            )
            return
        try:
            msg = deserialize_message(raw, TextonDictionary)
        except Exception as exc:  # noqa: BLE001 - rclpy raises its RCLError or a ValueError
            self.rejections.reject('dictionary_announcement', f'malformed: {exc}')
            return
        problem = announcement_problem(
            msg.dictionary_id, msg.num_textons, msg.patch_size, msg.textons
        ) or self.session.announce(msg.dictionary_id, int(msg.num_textons))
        if problem:
            self.rejections.reject('dictionary_announcement', problem)

    def _on_save(self, request: SaveModel.Request, response: SaveModel.Response) -> Any:
        try:
            path = self.session.save_as(request.path)
        except (CoreError, OSError) as exc:
            response.success, response.message = False, f'not saved: {exc}'
            self.get_logger().warning(response.message)
            return response
        response.success, response.message = True, f'saved {path}'
        self.get_logger().info(response.message)
        return response

    def _on_load(self, request: LoadModel.Request, response: LoadModel.Response) -> Any:
        try:
            path, samples = self.session.load_from(request.path)
        except (CoreError, OSError) as exc:
            response.success = False
            response.message = f'not loaded (the model in memory is unchanged): {exc}'
            self.get_logger().warning(response.message)
            return response
        response.success, response.message = True, f'loaded {path}: {samples} samples'
        self.get_logger().info(response.message)
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        self.session.reset()
        response.success, response.message = True, 'learner reset: no training samples'
        self.get_logger().info(response.message)
        return response

    # --- inputs ---------------------------------------------------------------------------
    def _on_histograms(self, msg: TextonHistogramArray) -> None:
        if self.order is None:
            self._estimate(msg)
        else:  # lockstep: after the frame's odometry
            self._take_in(self.order.on_frame(stamp_ns(msg.header), msg))

    def _on_skipped(self, msg: Header) -> None:
        assert self.order is not None, 'subscribed in lockstep only'
        self._take_in(self.order.on_skipped(stamp_ns(msg)))

    def _on_checked(self, msg: Header) -> None:
        assert self.order is not None, 'subscribed in lockstep only'
        self._take_in(self.order.on_checked(stamp_ns(msg)))

    def _take_in(self, ready: list[tuple[str, Any]]) -> None:
        """Lockstep: the held inputs now due, in the in-process loop's order."""
        assert self.skipped_pub is not None, 'made in lockstep'
        for kind, msg in ready:
            if kind == NEAR_COLLISION:
                self._learn_near_collision(msg)
            elif not self._estimate(msg):
                self.skipped_pub.publish(msg.header)  # answered without estimates

    def _estimate(self, msg: TextonHistogramArray) -> bool:
        """Estimates of a frame published (True), or none (refused, counted)."""
        histograms: dict[str, Any] = {}
        for histogram in msg.histograms:
            if histogram.region in histograms:
                self.rejections.reject('duplicate_region', f'region {histogram.region!r} twice')
                return False
            histograms[histogram.region] = histogram.bins
        stamp = checked_stamp(msg.header.stamp, self.rejections)
        if stamp is None:
            return False
        outcome, expected = self.session.frame(
            events.HistogramFrame(stamp, histograms, msg.dictionary_id),
            self.get_clock().now().nanoseconds,
        )
        if outcome.estimates is not None:
            self._publish_estimates(msg, outcome.estimates)
            return True
        if outcome.refused is not None:
            self._count_refused(msg.dictionary_id, outcome.refused, expected)
        return False

    def _count_refused(self, dictionary_id: str, reason: Refusal, expected: str | None) -> None:
        if reason is Refusal.NO_DICTIONARY:
            self.rejections.reject(
                'no_dictionary',
                f'histograms of dictionary {dictionary_id!r} before an expected dictionary '
                'is known: set dictionary_id or dictionary_file, or publish textons/dictionary',
            )
        elif reason is Refusal.WRONG_DICTIONARY:
            self.rejections.reject(
                'wrong_dictionary',
                f'histograms of dictionary {dictionary_id!r}, expecting {expected}',
            )
        else:  # counted by the pipeline's reason: wrong_length, not_finite, ...
            self.rejections.reject(
                reason.value, f'histograms of dictionary {dictionary_id!r}: {reason.value}'
            )

    def _publish_estimates(self, msg: TextonHistogramArray, frame: FrameEstimates) -> None:
        out = DistanceEstimateArray(header=msg.header)
        out.learner = frame.learner
        out.training_samples = frame.training_samples
        out.estimates = [
            DistanceEstimate(
                region=estimate.region,
                distance=float(estimate.distance),
                distance_filtered=float(estimate.distance_filtered),
                spread=float(estimate.spread),
            )
            for estimate in frame.estimates
        ]
        self.estimates_pub.publish(out)
        self.published += 1
        if self.params['range_outputs']:
            self.ranges.publish(msg.header, frame, self.params)

    def _on_near_collision(self, msg: NearCollision) -> None:
        if self.order is not None:
            self.order.on_near_collision(msg)  # lockstep: after its frame is taken in
        else:
            self._learn_near_collision(msg)

    def _learn_near_collision(self, msg: NearCollision) -> None:
        speed = msg.speed if self.params['speed_source'] == 'odom' else None
        stamp = checked_stamp(msg.header.stamp, self.rejections)
        if stamp is None:
            return
        outcome, samples = self.session.near_collision(
            events.NearCollision(stamp, msg.trigger_distance, speed)
        )
        doubted = REFUSED_TRIGGERS.get(outcome.refused) if outcome.refused else None
        if outcome.refused is not None and doubted is not None:
            self.rejections.reject(
                f'near_collision_{outcome.refused.value}',
                f'near collision at {msg.trigger_distance:.2f} m not learned from: {doubted}',
            )
            return
        if outcome.refused is not None:
            self.rejections.reject('near_collision', f'trigger_distance {msg.trigger_distance}')
            return
        waiting = (
            ' (no texton dictionary yet: nothing to learn from)'
            if self.session.online.dictionary_id is None
            else ''
        )
        self.get_logger().info(
            f'near collision at {msg.trigger_distance:.2f} m: {outcome.labelled} frames '
            f'labelled, {samples} training samples{waiting}'
        )

    def _on_odom(self, msg: Odometry) -> None:
        stamp = checked_stamp(msg.header.stamp, self.rejections)
        if stamp is None:
            return
        twist = msg.twist.twist
        event = events.Odometry(
            stamp,
            speed=math.hypot(twist.linear.x, twist.linear.y),
            yaw=yaw_of(msg.pose.pose.orientation),
            yaw_rate=twist.angular.z,
        )
        if self.session.feed(event).refused is Refusal.BAD_ODOMETRY:
            self.rejections.reject('odom', 'neither a finite speed nor a finite yaw')
        if self.order is not None:  # lockstep: the frame's histograms may follow now
            self._take_in(self.order.on_odom(stamp_ns(msg.header)))

    def _on_proximity(self, msg: Range) -> None:
        stamp = checked_stamp(msg.header.stamp, self.rejections)
        if stamp is None:
            return
        event = events.RangeReading(stamp, msg.range, msg.min_range, msg.max_range)
        if self.session.feed(event).refused is not None:
            self.rejections.reject('proximity', f'range {msg.range} (REP-117)')

    def _on_cmd_vel(self, msg: Twist) -> None:
        if not math.isfinite(msg.angular.z):
            self.rejections.reject('cmd_vel', 'non-finite angular.z')
            return
        if abs(msg.angular.z) >= self.params['heading_change_rate']:
            self.session.feed(events.HeadingChange(self.get_clock().now().nanoseconds * 1e-9))

    def _on_ground_truth(self, msg: Range) -> None:
        value = msg.range
        if math.isinf(value):
            return  # valid REP-117 readings (out of range), but no number to correlate with
        stamp = checked_stamp(msg.header.stamp, self.rejections)
        if stamp is None:
            return
        if self.session.feed(events.GroundTruth(stamp, value)).refused is not None:
            self.rejections.reject('ground_truth', f'range {value}')

    # --- outputs ----------------------------------------------------------------------------
    def _publish_status(self) -> None:
        status = self.session.status(self.get_clock().now().nanoseconds)
        msg = LearnerStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.learner = status.learner
        msg.dictionary_id = status.dictionary_id
        msg.training_samples = status.training_samples
        msg.capacity = status.capacity
        msg.near_collisions = status.near_collisions
        msg.labelled_total = status.labelled_total
        msg.correlation = float(status.correlation)
        msg.correlation_window = float(status.correlation_window)
        msg.rejected_near_collisions = status.rejected_near_collisions
        self.status_pub.publish(msg)

    def shutdown_save(self) -> None:
        """Save unsaved learning before the process ends."""
        self.session.shutdown_save()

    def destroy_node(self) -> None:
        """Give the model folder back (the process's end would too)."""
        super().destroy_node()
        self.folder_lock.release()


ENTRY = NodeEntry(LearnerNode, threads=2, before_exit=LearnerNode.shutdown_save)


def main(args: list[str] | None = None) -> None:
    """Run the learner node until Ctrl-C or shutdown."""
    sys.exit(ENTRY.run(args))


if __name__ == '__main__':
    main()
