"""ROS 2 node: the self-supervised learner (core.OnlineSelfSupervisedLearner) on topics.

In: `textons/histograms` (estimates for every frame, frames buffered for labelling),
`near_collision` (retrograde labels, one learning iteration), `odom` (speed for labelling and
heading changes), `cmd_vel` (commanded turns are heading changes too), `ground_truth/range`
(optional: running correlation). Out: `distance/estimates` for every accepted frame,
`learner/status` at 1 Hz (transient local), `diagnostics`. Services `learner/save`,
`learner/load` (paths confined to `model_directory`) and `learner/reset`.

The model is loaded from `model_file` at start when it exists (`autoload`), and saved there
`autosave_period` seconds after it last changed, and at shutdown (`autosave`), atomically,
so a killed learner restarts from its last autosave. File I/O runs in its own callback group,
which the node runtime's executor runs on a thread of its own, off the frame path (frames run
on the spinning thread: bench/bench_learner_node.py); the learner is guarded by one lock.
"""

from __future__ import annotations

import copy
import datetime as dt
import math
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import Range
from std_srvs.srv import Trigger

from delfly_ssl_msgs.msg import (
    DistanceEstimate,
    DistanceEstimateArray,
    LearnerStatus,
    NearCollision,
    TextonHistogramArray,
)
from delfly_ssl_msgs.srv import LoadModel, SaveModel

from .core.errors import ConfigurationError, CoreError, ModelFileError
from .core.heading import HeadingChangeDetector
from .core.learners import LEARNER_KINDS
from .core.model_file import save_model
from .core.online import FrameEstimates, OnlineConfig, OnlineSelfSupervisedLearner
from .node_common import (
    OK,
    WARN,
    DiagnosticsReporter,
    ParameterTable,
    ParamSpec,
    RejectionCounter,
    at_least,
    checked_stamp,
    non_negative,
    one_of,
    positive,
    run_node,
)
from .qos import FRAMES_IN, RELIABLE, SENSOR_DATA, STATUS

PARAMS = (
    ParamSpec(
        'learner', 'knn_clustered', f'one of {", ".join(LEARNER_KINDS)}', one_of(*LEARNER_KINDS)
    ),
    ParamSpec('k', 5, 'neighbours averaged by the k-NN learners', at_least(1), True),
    ParamSpec('capacity', 500, 'stored points of knn_clustered and knn_fifo', at_least(1), True),
    ParamSpec('learning_rate', 0.05, 'Widrow-Hoff learning rate alpha', positive, True),
    ParamSpec('buffer_size', 64, 'frames kept for retrograde labelling', at_least(1), True),
    ParamSpec('default_speed', 0.55, 'speed for labelling without odometry, m/s', positive),
    ParamSpec(
        'speed_source',
        'odom',
        'odom: integrate odometry speeds when fresh (else default_speed); constant',
        one_of('odom', 'constant'),
        True,
    ),
    ParamSpec('max_label_distance', 5.0, 'labels beyond this are dropped, m', positive, True),
    ParamSpec(
        'filter_time_constant',
        0.3,
        'low-pass filter of estimates, s (its lag costs the avoidance controller v * tau)',
        non_negative,
        True,
    ),
    ParamSpec('correlation_window', 60.0, 'running correlation window, s', positive, True),
    ParamSpec('correlation_region', 'front', 'region compared with ground truth', None, True),
    ParamSpec(
        'heading_change_yaw',
        0.2,
        'yaw (rad) away from the straight segment that counts as a heading change',
        positive,
    ),
    ParamSpec(
        'heading_change_rate',
        0.6,
        'yaw rate (rad/s, odom or cmd_vel) that counts as a heading change',
        positive,
    ),
    ParamSpec('model_directory', '~/.local/share/delfly_ssl/models', 'model files live here'),
    ParamSpec('model_file', 'model.json', 'model file, relative to model_directory'),
    ParamSpec('autoload', True, 'load model_file at start when it exists'),
    ParamSpec('autosave', True, 'save model_file after changes and at shutdown'),
    ParamSpec('autosave_period', 5.0, 'seconds (wall) after a change before saving', positive),
    ParamSpec('status_period', 1.0, 'learner/status period, s (node clock)', positive, True),
    ParamSpec('diagnostics_period', 1.0, 'diagnostics publish period, s', positive, True),
)

_ONLINE_FIELDS = {
    'buffer_size': 'buffer_size',
    'default_speed': 'default_speed',
    'max_label_distance': 'max_label_distance',
    'filter_time_constant': 'filter_time_constant_s',
    'correlation_window': 'correlation_window_s',
    'correlation_region': 'correlation_region',
}


class ServicePathError(ValueError):
    """A service asked for a model path outside the configured model directory."""


def online_config(values: dict[str, Any]) -> OnlineConfig:
    """The core's configuration for the node's parameters."""
    kind = values['learner']
    learner_parameters: dict[str, Any] = {}
    if kind == 'widrow_hoff':
        learner_parameters['learning_rate'] = values['learning_rate']
    else:
        learner_parameters['k'] = values['k']
    if kind in ('knn_clustered', 'knn_fifo'):
        learner_parameters['capacity'] = values['capacity']
    config = OnlineConfig(
        learner=kind,
        learner_parameters=learner_parameters,
        use_odometry_speed=values['speed_source'] == 'odom',
        **{field: values[name] for name, field in _ONLINE_FIELDS.items()},
    )
    config.validate()
    return config


def yaw_of(orientation: Any) -> float:
    """Yaw (rad) of a geometry_msgs/Quaternion."""
    q = orientation
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class LearnerNode(Node):
    """Learns distance from appearance at every near collision; estimates every frame."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('learner', **kwargs)
        self.rejections = RejectionCounter(self.get_logger())
        self._lock = threading.Lock()
        self.params = ParameterTable(self, PARAMS, check=self._check, apply=self._apply)
        self.online = OnlineSelfSupervisedLearner(online_config(self.params.values()))
        self._model_changed_at: float | None = None  # time.monotonic() of the first unsaved change
        self._headings = HeadingChangeDetector(
            self.params['heading_change_yaw'], self.params['heading_change_rate']
        )
        self._last_clock_ns: int | None = None
        self.saves = 0
        self.save_failures = 0
        self._autosave_blocked = False
        self.published = 0

        self.estimates_pub = self.create_publisher(
            DistanceEstimateArray, 'distance/estimates', RELIABLE
        )
        self.status_pub = self.create_publisher(LearnerStatus, 'learner/status', STATUS)
        self.create_subscription(
            TextonHistogramArray, 'textons/histograms', self._on_histograms, FRAMES_IN
        )
        self.create_subscription(
            NearCollision, 'near_collision', self._on_near_collision, RELIABLE
        )
        self.create_subscription(Odometry, 'odom', self._on_odom, SENSOR_DATA)
        self.create_subscription(Twist, 'cmd_vel', self._on_cmd_vel, RELIABLE)
        self.create_subscription(Range, 'ground_truth/range', self._on_ground_truth, SENSOR_DATA)
        self.create_timer(self.params['status_period'], self._publish_status)

        io_group = MutuallyExclusiveCallbackGroup()
        self.create_service(SaveModel, 'learner/save', self._on_save, callback_group=io_group)
        self.create_service(LoadModel, 'learner/load', self._on_load, callback_group=io_group)
        self.create_service(Trigger, 'learner/reset', self._on_reset, callback_group=io_group)
        # Wall-clock autosave: a paused or stepped sim clock must not delay it.
        self._autosave_timer = self.create_timer(
            0.5, self._autosave_tick, callback_group=io_group, clock=rclpy.clock.Clock()
        )
        self.diagnostics = DiagnosticsReporter(
            self, self._diagnostics, self.params['diagnostics_period']
        )
        if self.params['autoload']:
            self._autoload()
        self.get_logger().info(
            f'learner {self.online.config.learner}, model file {self.model_path()}'
        )

    # --- parameters ----------------------------------------------------------------------
    def _check(self, values: dict[str, Any]) -> str | None:
        try:
            online_config(values)
            self._resolve(values['model_file'], values)
        except (ConfigurationError, ServicePathError) as exc:
            return str(exc)
        return None

    def _apply(self, values: dict[str, Any]) -> None:
        online = getattr(self, 'online', None)
        if online is None:
            return
        with self._lock:
            config = online_config(values)
            if config.learner != online.config.learner:
                # Another learner is another model: start it empty (the old one was autosaved).
                self._save_now('learner changed')
                self.online = OnlineSelfSupervisedLearner(config)
            else:
                online.config.default_speed = config.default_speed
            self._headings = HeadingChangeDetector(
                values['heading_change_yaw'], values['heading_change_rate']
            )

    # --- model files ---------------------------------------------------------------------
    def model_directory(self, values: dict[str, Any] | None = None) -> Path:
        """The folder that service paths are confined to."""
        values = values or self.params.values()
        return Path(os.path.expanduser(values['model_directory'])).resolve()

    def _resolve(self, path: str, values: dict[str, Any] | None = None) -> Path:
        """A model path inside the model directory (relative paths are taken from it)."""
        directory = self.model_directory(values)
        candidate = (directory / os.path.expanduser(path)).resolve()
        if candidate != directory and directory not in candidate.parents:
            raise ServicePathError(f'{path!r} lies outside the model directory {directory}')
        if candidate == directory:
            raise ServicePathError(f'{path!r} names the model directory, not a file')
        return candidate

    def model_path(self) -> Path:
        """The configured model file."""
        return self._resolve(self.params['model_file'])

    def _autoload(self) -> None:
        path = self.model_path()
        if not path.exists():
            self.get_logger().info(f'no model at {path} yet: starting empty')
            return
        try:
            with self._lock:
                self.online.load(path)
        except (CoreError, OSError) as exc:
            # Keep the refused file: the next autosave must not overwrite a trained model.
            kept = path.with_name(f'{path.name}.refused-{dt.datetime.now():%Y%m%d-%H%M%S}')
            try:
                path.rename(kept)
            except OSError as rename_error:
                self._autosave_blocked = True
                self.get_logger().error(
                    f'autoload of {path} refused ({exc}) and it cannot be moved aside '
                    f'({rename_error}): autosave is off so it is not overwritten'
                )
                return
            self.get_logger().error(
                f'autoload of {path} refused, starting empty; the file is kept as {kept}: {exc}'
            )
            return
        status = self.online.status()
        self.get_logger().info(
            f'loaded {path}: {status.training_samples} samples, '
            f'{status.near_collisions} near collisions so far'
        )

    def _snapshot(self) -> tuple[dict, str, dict] | None:
        """A copy of the model to write outside the lock (None: nothing learned yet)."""
        online = self.online
        if not online.learners or online.dictionary_id is None:
            return None
        metadata = {
            'regions': list(online.regions or ()),
            'near_collisions': online.near_collisions,
            'labelled_total': online.labelled_total,
        }
        return copy.deepcopy(online.learners), online.dictionary_id, metadata

    def _write(self, path: Path, snapshot: tuple[dict, str, dict]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_model(path, snapshot[0], snapshot[1], metadata=snapshot[2])

    def _save_now(self, why: str) -> bool:
        """Save the model to model_file now (caller may hold the lock)."""
        snapshot = self._snapshot()
        if snapshot is None:
            return False
        path = self.model_path()
        try:
            self._write(path, snapshot)
        except (CoreError, OSError) as exc:
            self.save_failures += 1
            self.get_logger().error(f'saving {path} ({why}) failed: {exc}')
            return False
        self.saves += 1
        self._model_changed_at = None
        return True

    def _autosave_tick(self) -> None:
        changed = self._model_changed_at
        if not self.params['autosave'] or self._autosave_blocked or changed is None:
            return
        if time.monotonic() - changed < self.params['autosave_period']:
            return
        with self._lock:
            snapshot = self._snapshot()
            self._model_changed_at = None
        if snapshot is None:
            return
        path = self.model_path()
        try:
            self._write(path, snapshot)
            self.saves += 1
        except (CoreError, OSError) as exc:
            self.save_failures += 1
            self._model_changed_at = time.monotonic()
            self.get_logger().error(f'autosave to {path} failed: {exc}')

    def _on_save(self, request: SaveModel.Request, response: SaveModel.Response) -> Any:
        try:
            path = self._resolve(request.path) if request.path else self.model_path()
            with self._lock:
                snapshot = self._snapshot()
            if snapshot is None:
                raise ModelFileError('nothing to save yet: no histograms received')
            self._write(path, snapshot)
        except (ServicePathError, CoreError, OSError) as exc:
            response.success, response.message = False, f'not saved: {exc}'
            self.get_logger().warning(response.message)
            return response
        self.saves += 1
        response.success, response.message = True, f'saved {path}'
        self.get_logger().info(response.message)
        return response

    def _on_load(self, request: LoadModel.Request, response: LoadModel.Response) -> Any:
        try:
            path = self._resolve(request.path) if request.path else self.model_path()
            with self._lock:
                self.online.load(path)
                status = self.online.status()
        except (ServicePathError, CoreError, OSError) as exc:
            response.success = False
            response.message = f'not loaded (the model in memory is unchanged): {exc}'
            self.get_logger().warning(response.message)
            return response
        response.success = True
        response.message = f'loaded {path}: {status.training_samples} samples'
        self.get_logger().info(response.message)
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        with self._lock:
            self.online.reset()
            self._model_changed_at = None
        response.success, response.message = True, 'learner reset: no training samples'
        self.get_logger().info(response.message)
        return response

    # --- inputs ---------------------------------------------------------------------------
    def _check_time_jump(self) -> None:
        """Time going backwards (a bag loop, a restarted sim) invalidates buffers, not models."""
        now = self.get_clock().now().nanoseconds
        if self._last_clock_ns is not None and now < self._last_clock_ns:
            self.get_logger().warning('time jumped back: clearing buffers, keeping the model')
            self.online.time_jumped_back()
            self._headings.reset()
        self._last_clock_ns = now

    def _on_histograms(self, msg: TextonHistogramArray) -> None:
        histograms: dict[str, Any] = {}
        for histogram in msg.histograms:
            if histogram.region in histograms:
                self.rejections.reject('duplicate_region', f'region {histogram.region!r} twice')
                return
            histograms[histogram.region] = histogram.bins
        stamp = checked_stamp(msg.header.stamp, self.rejections)
        if stamp is None:
            return
        with self._lock:
            self._check_time_jump()
            before = self.online.counters.rejected_frames
            frame = self.online.add_histograms(stamp, histograms, msg.dictionary_id)
        if frame is None:
            if self.online.counters.rejected_frames > before:
                self.rejections.reject('histograms', self._rejection_detail(msg))
            return
        self._publish_estimates(msg, frame)

    def _rejection_detail(self, msg: TextonHistogramArray) -> str:
        counters = {k: v for k, v in self.online.counters.as_dict().items() if v}
        return f'dictionary {msg.dictionary_id!r}; counters {counters}'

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

    def _on_near_collision(self, msg: NearCollision) -> None:
        speed = msg.speed if self.params['speed_source'] == 'odom' else None
        stamp = checked_stamp(msg.header.stamp, self.rejections)
        if stamp is None:
            return
        with self._lock:
            before = self.online.counters.bad_near_collision
            labelled = self.online.near_collision(stamp, msg.trigger_distance, speed)
            rejected = self.online.counters.bad_near_collision > before
            if labelled and self._model_changed_at is None:
                self._model_changed_at = time.monotonic()
            samples = self.online.status().training_samples
        if rejected:
            self.rejections.reject('near_collision', f'trigger_distance {msg.trigger_distance}')
            return
        self.get_logger().info(
            f'near collision at {msg.trigger_distance:.2f} m: {labelled} frames labelled, '
            f'{samples} training samples'
        )

    def _heading_changed(self, stamp: float) -> None:
        with self._lock:
            self.online.heading_changed(stamp)

    def _on_odom(self, msg: Odometry) -> None:
        # Each part is used when it is finite: an autopilot that reports attitude but no
        # velocity (NaN) still tells heading changes.
        twist = msg.twist.twist
        speed = math.hypot(twist.linear.x, twist.linear.y)
        yaw = yaw_of(msg.pose.pose.orientation)
        stamp = checked_stamp(msg.header.stamp, self.rejections)
        if stamp is None:
            return
        usable_speed = math.isfinite(speed) and math.isfinite(stamp)
        usable_yaw = math.isfinite(yaw) and math.isfinite(stamp)
        if not (usable_speed or usable_yaw):
            self.rejections.reject('odom', 'neither a finite speed nor a finite yaw')
            return
        if usable_speed:
            with self._lock:
                self.online.odometry_speed(stamp, speed)
        yaw_rate = twist.angular.z if math.isfinite(twist.angular.z) else 0.0
        if usable_yaw and self._headings.update(yaw, yaw_rate):
            self._heading_changed(stamp)

    def _on_cmd_vel(self, msg: Twist) -> None:
        if not math.isfinite(msg.angular.z):
            self.rejections.reject('cmd_vel', 'non-finite angular.z')
            return
        if abs(msg.angular.z) >= self.params['heading_change_rate']:
            self._heading_changed(self.get_clock().now().nanoseconds * 1e-9)

    def _on_ground_truth(self, msg: Range) -> None:
        value = msg.range
        if not math.isfinite(value) or value < 0:
            # +inf is a valid REP-117 reading but carries no number to correlate with.
            if math.isnan(value) or (value < 0 and value != -math.inf):
                self.rejections.reject('ground_truth', f'range {value}')
            return
        stamp = checked_stamp(msg.header.stamp, self.rejections)
        if stamp is None:
            return
        with self._lock:
            self.online.ground_truth(stamp, value)

    # --- outputs ----------------------------------------------------------------------------
    def _publish_status(self) -> None:
        with self._lock:
            self._check_time_jump()
            status = self.online.status()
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
        self.status_pub.publish(msg)

    def _diagnostics(self) -> tuple[int, str, dict[str, Any]]:
        with self._lock:
            status = self.online.status()
            counters = self.online.counters.as_dict()
        values = {
            'learner': status.learner,
            'training_samples': status.training_samples,
            'near_collisions': status.near_collisions,
            'labelled_total': status.labelled_total,
            'correlation': status.correlation,
            'estimates_published': self.published,
            'saves': self.saves,
            'save_failures': self.save_failures,
            'rejected': self.rejections.total,
            **{f'input_{name}': value for name, value in counters.items()},
        }
        if self.save_failures or self.rejections.total:
            return WARN, f'{self.rejections.total} inputs rejected', values
        return OK, 'ok', values

    def shutdown_save(self) -> None:
        """Save unsaved learning before the process ends."""
        autosave = self.params['autosave'] and not self._autosave_blocked
        if autosave and self._model_changed_at is not None:
            with self._lock:
                if self._save_now('shutdown'):
                    self.get_logger().info(f'saved {self.model_path()} at shutdown')


def main(args: list[str] | None = None) -> None:
    """Run the learner node until Ctrl-C or shutdown."""
    sys.exit(run_node(LearnerNode, args, threads=2, before_shutdown=LearnerNode.shutdown_save))


if __name__ == '__main__':
    main()
