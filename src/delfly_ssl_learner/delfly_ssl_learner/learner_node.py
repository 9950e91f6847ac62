"""ROS 2 node: the self-supervised learner (core.Pipeline and core.OnlineSelfSupervisedLearner)
on topics. The data callbacks turn messages into pipeline events and its outcomes into
messages; a refused input is counted under the reason the pipeline returns.

In: `textons/histograms` (estimates for every frame, frames buffered for labelling),
`textons/dictionary` (latched: the dictionary the histograms are made with), `near_collision`
(retrograde labels, one learning iteration), `odom` (speed for labelling and heading
changes), `cmd_vel` (commanded turns are heading changes too), `ground_truth/range`
(optional: running correlation). Out: `distance/estimates` for every accepted frame,
`learner/status` at 1 Hz (transient local), `diagnostics`. Services `learner/save`,
`learner/load` (paths confined to `model_directory`) and `learner/reset`.

Which dictionary: `dictionary_id`, or the fingerprint of `dictionary_file`, or else the
latched `textons/dictionary` announcement; never the first histogram that arrives.
Histograms before a dictionary is known, or of another one, are refused and counted
(`no_dictionary`, `wrong_dictionary`) and diagnostics say so. When the announced dictionary
changes in flight, the current model is saved and the new dictionary's model is loaded
(or a fresh one started).

Where the model lives (core.ModelStore): `<model_directory>/<vehicle>/<learner>-<dictionary>
.json` by default, the vehicle being the namespace, so vehicles, learner kinds and
dictionaries never share a file. It is loaded when the dictionary becomes known
(`autoload`; a file that does not fit is kept aside and the learner starts fresh with one
ERROR), and saved `autosave_period` seconds after it last changed, at a dictionary or
learner change and at shutdown (`autosave`), atomically, so a killed learner restarts from
its last autosave. `model_directory` and `model_file` are read-only after start. File work
runs in its own callback group, which the node runtime's executor runs on a thread of its
own, off the frame path (frames run on the spinning thread: bench/bench_learner_node.py);
the learner itself is guarded by one lock, model-file work by another. A near collision's
learning runs in a callback group of its own too: labelling under the learner lock, the batch
insert on copies of the learners outside it (tens of ms into a full store), then the copies
put in place under the lock, so frames are estimated meanwhile (bench/bench_learner_stalls.py).
"""

from __future__ import annotations

import copy
import math
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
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
    TextonDictionary,
    TextonHistogramArray,
)
from delfly_ssl_msgs.srv import LoadModel, SaveModel

from .core import pipeline as events
from .core.errors import ConfigurationError, CoreError
from .core.heading import HeadingChangeDetector, yaw_of
from .core.learners import (
    DEFAULT_CAPACITY,
    DEFAULT_K,
    DEFAULT_LABEL_WEIGHT,
    DEFAULT_LEARNING_RATE,
    DEFAULT_MERGE,
    DEFAULT_PAIRING,
    LEARNER_KINDS,
    MERGE_RULES,
    PAIRINGS,
)
from .core.model_store import (
    DEFAULT_MODEL_FILE,
    AutoloadOutcome,
    ModelSnapshot,
    ModelStore,
    vehicle_name,
)
from .core.online import FrameEstimates, OnlineConfig, OnlineSelfSupervisedLearner
from .core.textons import TextonDictionary as CoreTextonDictionary
from .core.textons import load_dictionary
from .runtime.diagnostics import ERROR, OK, WARN, DiagnosticsReporter
from .runtime.entry import run_node
from .runtime.params import (
    ParameterTable,
    ParamSpec,
    at_least,
    non_empty,
    non_negative,
    one_of,
    positive,
)
from .runtime.qos import DICTIONARY, FRAMES_IN, RELIABLE, SENSOR_DATA, STATUS
from .runtime.rejections import RejectionCounter, checked_stamp

# Defaults are the core's (OnlineConfig, the learners, the heading detector), never copies.
_ONLINE = OnlineConfig()
_HEADING = HeadingChangeDetector()

PARAMS = (
    ParamSpec(
        'learner', _ONLINE.learner, f'one of {", ".join(LEARNER_KINDS)}', one_of(*LEARNER_KINDS)
    ),
    ParamSpec('k', DEFAULT_K, 'neighbours averaged by the k-NN learners', at_least(1), True),
    ParamSpec(
        'capacity',
        DEFAULT_CAPACITY,
        'stored points of knn_clustered and knn_fifo',
        at_least(1),
        True,
    ),
    ParamSpec(
        'merge',
        DEFAULT_MERGE,
        'knn_clustered, how pairs are chosen and merged: ward (least added squared error, means '
        'weighted by samples), weighted, plain (the paper: closest pair, plain mean)',
        one_of(*MERGE_RULES),
        True,
    ),
    ParamSpec(
        'label_weight',
        DEFAULT_LABEL_WEIGHT,
        'knn_clustered: weight per metre of the label difference of two points in the merge '
        'cost (0: histograms only, as the paper)',
        non_negative,
        True,
    ),
    ParamSpec(
        'pairing',
        DEFAULT_PAIRING,
        'knn_clustered: disjoint (one closest pair per new sample, as the firmware) or '
        'sequential (the closest pair again and again)',
        one_of(*PAIRINGS),
        True,
    ),
    ParamSpec(
        'learning_rate', DEFAULT_LEARNING_RATE, 'Widrow-Hoff learning rate alpha', positive, True
    ),
    ParamSpec(
        'buffer_size',
        _ONLINE.buffer_size,
        'frames kept for retrograde labelling',
        at_least(1),
        True,
    ),
    ParamSpec(
        'default_speed',
        _ONLINE.default_speed,
        'speed for labelling without odometry, m/s',
        positive,
    ),
    ParamSpec(
        'speed_source',
        'odom' if _ONLINE.use_odometry_speed else 'constant',
        'odom: integrate odometry speeds when fresh (else default_speed); constant',
        one_of('odom', 'constant'),
        True,
    ),
    ParamSpec(
        'max_label_distance',
        _ONLINE.max_label_distance,
        'labels beyond this are dropped, m',
        positive,
        True,
    ),
    ParamSpec(
        'filter_time_constant',
        _ONLINE.filter_time_constant_s,
        'low-pass filter of estimates, s (its lag costs the avoidance controller v * tau)',
        non_negative,
        True,
    ),
    ParamSpec(
        'filter_follows_motion',
        _ONLINE.filter_follows_motion,
        'the filtered estimate shrinks at the forward speed between frames and restarts at a '
        'heading change (false: a plain low-pass, which lags every approach)',
        None,
        True,
    ),
    ParamSpec(
        'correlation_window',
        _ONLINE.correlation_window_s,
        'running correlation window, s',
        positive,
        True,
    ),
    ParamSpec(
        'correlation_region',
        _ONLINE.correlation_region,
        'region compared with ground truth',
        None,
        True,
    ),
    ParamSpec(
        'heading_change_yaw',
        _HEADING.yaw_threshold,
        'yaw (rad) away from the straight segment that counts as a heading change',
        positive,
    ),
    ParamSpec(
        'heading_change_rate',
        _HEADING.rate_threshold,
        'yaw rate (rad/s, odom or cmd_vel) that counts as a heading change',
        positive,
    ),
    ParamSpec(
        'dictionary_id',
        '',
        'fingerprint of the texton dictionary histograms must be made with; empty: the '
        'fingerprint of dictionary_file, or else the latched textons/dictionary announcement',
        None,
        True,
    ),
    ParamSpec(
        'dictionary_file',
        '',
        'texton dictionary file whose fingerprint and number of textons are expected; empty: '
        'dictionary_id or textons/dictionary',
        None,
        True,
    ),
    ParamSpec(
        'model_directory',
        '~/.local/share/delfly_ssl/models',
        'model files live here; service paths are confined to it (read-only after start)',
        non_empty,
        True,
    ),
    ParamSpec(
        'model_file',
        DEFAULT_MODEL_FILE,
        'model file relative to model_directory; {vehicle} (the namespace, default for /), '
        '{learner} and {dictionary} are filled in (read-only after start)',
        non_empty,
        True,
    ),
    ParamSpec('autoload', True, 'load the model file when the dictionary becomes known'),
    ParamSpec('autosave', True, 'save the model file after changes and at shutdown'),
    ParamSpec('autosave_period', 5.0, 'seconds (wall) after a change before saving', positive),
    ParamSpec('status_period', 1.0, 'learner/status period, s (node clock)', positive, True),
    ParamSpec('diagnostics_period', 1.0, 'diagnostics publish period, s', positive, True),
)

_ONLINE_FIELDS = {
    'buffer_size': 'buffer_size',
    'default_speed': 'default_speed',
    'max_label_distance': 'max_label_distance',
    'filter_time_constant': 'filter_time_constant_s',
    'filter_follows_motion': 'filter_follows_motion',
    'correlation_window': 'correlation_window_s',
    'correlation_region': 'correlation_region',
}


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
    if kind == 'knn_clustered':
        for name in ('merge', 'label_weight', 'pairing'):
            learner_parameters[name] = values[name]
    config = OnlineConfig(
        learner=kind,
        learner_parameters=learner_parameters,
        use_odometry_speed=values['speed_source'] == 'odom',
        **{field: values[name] for name, field in _ONLINE_FIELDS.items()},
    )
    config.validate()
    return config


def configured_dictionary(values: dict[str, Any]) -> tuple[str | None, int | None, str]:
    """(dictionary_id, number of textons or None, where from) of the configuration;
    (None, None, '') when the dictionary is to come from textons/dictionary."""
    dictionary_id, path = values['dictionary_id'], values['dictionary_file']
    if not path:
        return (dictionary_id, None, 'dictionary_id') if dictionary_id else (None, None, '')
    try:
        dictionary = load_dictionary(os.path.expanduser(path))
    except (CoreError, OSError, RecursionError) as exc:
        raise ConfigurationError(f'dictionary_file {path!r}: {exc}') from exc
    if dictionary_id and dictionary_id != dictionary.dictionary_id:
        raise ConfigurationError(
            f'dictionary_id {dictionary_id} contradicts dictionary_file {path} '
            f'({dictionary.dictionary_id})'
        )
    return dictionary.dictionary_id, dictionary.num_textons, f'dictionary_file {path}'


def announcement_problem(msg: TextonDictionary) -> str | None:
    """Why a textons/dictionary message cannot be used (None: it can): its textons must be
    there and give the fingerprint it announces."""
    count, size = msg.num_textons, msg.patch_size
    if not msg.dictionary_id:
        return 'no dictionary_id'
    if count < 1 or size < 1 or len(msg.textons) != count * size * size * 3:
        return f'{len(msg.textons)} texton values do not make {count} textons of {size}x{size}x3'
    try:
        textons = np.asarray(msg.textons, dtype=np.float32).reshape(count, size, size, 3)
        actual = CoreTextonDictionary(textons).dictionary_id
    except CoreError as exc:
        return str(exc)
    if actual != msg.dictionary_id:
        return f'announces {msg.dictionary_id} but its textons are dictionary {actual}'
    return None


def model_snapshot(online: OnlineSelfSupervisedLearner) -> ModelSnapshot | None:
    """A copy of the model in use, to write outside the learner lock (taken under it, on the
    frame path's time); None before anything is learned."""
    if not online.learners or online.dictionary_id is None:
        return None
    metadata = {
        'regions': list(online.regions or ()),
        'near_collisions': online.near_collisions,
        'labelled_total': online.labelled_total,
    }
    return ModelSnapshot(
        online.config.learner, copy.deepcopy(online.learners), online.dictionary_id, metadata
    )


class LearnerNode(Node):
    """Learns distance from appearance at every near collision; estimates every frame."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('learner', **kwargs)
        self.rejections = RejectionCounter(self.get_logger())
        self._lock = threading.Lock()  # the learner
        self._io_lock = threading.Lock()  # model-file work: switches, saves, loads
        self.params = ParameterTable(self, PARAMS, check=self._check, apply=self._apply)
        values = self.params.values()
        self.pipeline = events.Pipeline(
            OnlineSelfSupervisedLearner(online_config(values)),
            headings=HeadingChangeDetector(
                values['heading_change_yaw'], values['heading_change_rate']
            ),
        )
        self.store = ModelStore(
            values['model_directory'], vehicle_name(self.get_namespace()), values['model_file']
        )
        self._configured = configured_dictionary(values)
        self._dictionary_source = ''
        self._model_changed_at: float | None = None  # time.monotonic() of the first unsaved change
        self._model_state = 'no dictionary'  # loaded | fresh | refused
        self._model_problem = ''  # the refused autoload, until the operator acts
        self._pending_config: OnlineConfig | None = None  # a learner change to carry out
        self._started = False
        self._last_wrong_dictionary = ''
        self._last_clock_ns: int | None = None
        self.saves = 0
        self.save_failures = 0
        self.published = 0
        self.dictionary_changes = 0
        self.announcements_ignored = 0
        self._retry_at = 0.0  # when the store's unsaved models are written again
        self.temp_files_removed = 0
        self.refused_files_removed = 0

        self.estimates_pub = self.create_publisher(
            DistanceEstimateArray, 'distance/estimates', RELIABLE
        )
        self.status_pub = self.create_publisher(LearnerStatus, 'learner/status', STATUS)
        self.create_subscription(
            TextonHistogramArray, 'textons/histograms', self._on_histograms, FRAMES_IN
        )
        # Learning at a near collision on a thread of its own (the node runtime's executor
        # runs each non-default group on one), so its batch insert never holds up frames.
        self.create_subscription(
            NearCollision,
            'near_collision',
            self._on_near_collision,
            RELIABLE,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        self.create_subscription(Odometry, 'odom', self._on_odom, SENSOR_DATA)
        self.create_subscription(Twist, 'cmd_vel', self._on_cmd_vel, RELIABLE)
        self.create_subscription(Range, 'ground_truth/range', self._on_ground_truth, SENSOR_DATA)
        self.create_timer(self.params['status_period'], self._publish_status)

        io_group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(
            TextonDictionary,
            'textons/dictionary',
            self._on_dictionary,
            DICTIONARY,
            callback_group=io_group,
        )
        self.create_service(SaveModel, 'learner/save', self._on_save, callback_group=io_group)
        self.create_service(LoadModel, 'learner/load', self._on_load, callback_group=io_group)
        self.create_service(Trigger, 'learner/reset', self._on_reset, callback_group=io_group)
        # Wall-clock autosave: a paused or stepped sim clock must not delay it.
        self._autosave_timer = self.create_timer(
            0.5, self._autosave_tick, callback_group=io_group, clock=rclpy.clock.Clock()
        )
        # Cleaning and the autoload of a configured dictionary: file work, not in here.
        self._start_timer = self.create_timer(
            0.0, self._start, callback_group=io_group, clock=rclpy.clock.Clock()
        )
        self.diagnostics = DiagnosticsReporter(
            self, self._diagnostics, self.params['diagnostics_period']
        )

    # --- parameters ----------------------------------------------------------------------
    def _check(self, values: dict[str, Any]) -> str | None:
        try:
            online_config(values)
            ModelStore(values['model_directory'], 'default', values['model_file'])
        except ConfigurationError as exc:
            return str(exc)
        return None

    def _apply(self, values: dict[str, Any]) -> None:
        pipeline = getattr(self, 'pipeline', None)
        if pipeline is None:
            return
        config = online_config(values)
        online = pipeline.online
        with self._lock:
            if config.learner != online.config.learner:
                # Another learner kind is another model file: switched on the I/O group.
                self._pending_config = config
            else:
                online.config.default_speed = config.default_speed
            self.pipeline.headings = HeadingChangeDetector(
                values['heading_change_yaw'], values['heading_change_rate']
            )

    # --- model files ---------------------------------------------------------------------
    def model_path(self) -> Path | None:
        """The current model file (None before a dictionary is known)."""
        online = self.online
        if online.dictionary_id is None:
            return None
        return self.store.path(online.config.learner, online.dictionary_id)

    def _start(self) -> None:
        """Once, on the I/O group: clean the model folders, then switch to a configured
        dictionary (which autoloads its model)."""
        self._start_timer.cancel()
        if self._started:
            return
        self._started = True
        report = self.store.clean_at_start()
        self.temp_files_removed += len(report.temp_files)
        self.refused_files_removed += len(report.refused_files)
        if report.temp_files or report.refused_files:
            self.get_logger().info(
                f'model directory cleaned: {len(report.temp_files)} temp files of interrupted '
                f'saves, {len(report.refused_files)} old refused files removed'
            )
        dictionary_id, num_bins, source = self._configured
        if dictionary_id is None:
            self.get_logger().info(
                f'learner {self.online.config.learner}, models in {self.store.directory}: '
                'waiting for textons/dictionary (no dictionary_id or dictionary_file set)'
            )
            return
        self._switch(dictionary_id, num_bins, source)

    def _on_dictionary(self, msg: TextonDictionary) -> None:
        self._start()
        problem = announcement_problem(msg)
        if problem:
            self.rejections.reject('dictionary_announcement', problem)
            return
        configured = self._configured[0]
        if configured is not None:
            if msg.dictionary_id != configured:
                self.announcements_ignored += 1
                self.rejections.reject(
                    'dictionary_announcement',
                    f'textons/dictionary announces {msg.dictionary_id}, but {configured} is '
                    f'configured ({self._configured[2]}): ignored',
                )
            return
        self._switch(msg.dictionary_id, int(msg.num_textons), 'textons/dictionary')

    def _switch(
        self,
        dictionary_id: str | None,
        num_bins: int | None,
        source: str,
        config: OnlineConfig | None = None,
    ) -> None:
        """Make `dictionary_id` (and `config`'s learner kind) the model in use: save the
        current model, then autoload the new one's file or start fresh. Frames that arrive
        meanwhile are refused as no_dictionary, so nothing is learned into a model that is
        being replaced."""
        with self._io_lock:
            with self._lock:
                old = self.online
                old_id, old_kind = old.dictionary_id, old.config.learner
                kind = config.learner if config is not None else old_kind
                if (
                    kind == old_kind
                    and dictionary_id == old_id
                    and (num_bins is None or num_bins == old.num_bins)
                ):
                    return
                pending = self._take_unsaved()
                if kind != old_kind:
                    self.online = OnlineSelfSupervisedLearner(config)
                else:
                    old.expect_dictionary(None)
            saved = self._write(pending, 'switch') if pending is not None else None
            outcome: AutoloadOutcome | None = None
            if dictionary_id is not None:
                outcome = self._model_for(kind, dictionary_id, num_bins)
            with self._lock:
                self.online.expect_dictionary(dictionary_id, num_bins)
                if (
                    outcome is not None
                    and outcome.contents is not None
                    and dictionary_id is not None
                ):
                    try:
                        self.online.adopt_model(outcome.contents, outcome.path)
                    except CoreError as exc:
                        outcome = self.store.refuse(outcome.path, kind, dictionary_id, str(exc))
            self._dictionary_source = source
            self._report(outcome, dictionary_id, kind)
            if old_id is not None and dictionary_id != old_id:
                self.dictionary_changes += 1
                what = 'saved' if saved else 'nothing unsaved in'
                now = outcome.message if outcome is not None else 'starting fresh'
                self.get_logger().warning(
                    f'texton dictionary changed in flight from {old_id} to {dictionary_id} '
                    f'({source}): {what} the model of {old_id}; {now}'
                )
            elif kind != old_kind:
                self.get_logger().info(f'learner changed from {old_kind} to {kind}')

    def _model_for(
        self, kind: str, dictionary_id: str, num_bins: int | None
    ) -> AutoloadOutcome | None:
        """The store's choice (a kept unsaved model, the file, or fresh); a kept one is
        still to be written."""
        outcome = self.store.model_for(kind, dictionary_id, num_bins, self.params['autoload'])
        if outcome is not None and outcome.unsaved:
            with self._lock:
                self._model_changed_at = time.monotonic()
        return outcome

    def _report(
        self, outcome: AutoloadOutcome | None, dictionary_id: str | None, kind: str
    ) -> None:
        """Log where the model of the new dictionary/kind came from (one line) and keep it
        for diagnostics."""
        if dictionary_id is None:
            self._model_state, self._model_problem = 'no dictionary', ''
            return
        if outcome is None or outcome.state == 'absent':
            self._model_state, self._model_problem = 'fresh', ''
            self.get_logger().info(
                f'learner {kind}, dictionary {dictionary_id} ({self._dictionary_source}): '
                f'fresh model, file {self.model_path()}'
            )
        elif outcome.state == 'loaded':
            self._model_state, self._model_problem = 'loaded', ''
            status = self.online.status()
            self.get_logger().info(
                f'learner {kind}, dictionary {dictionary_id} ({self._dictionary_source}): '
                f'loaded {outcome.path}: {status.training_samples} samples, '
                f'{status.near_collisions} near collisions so far'
            )
        else:
            self._model_state, self._model_problem = 'refused', outcome.message
            self.get_logger().error(outcome.message)

    def _take_unsaved(self) -> tuple[Path, ModelSnapshot] | None:
        """The model's file and a copy of it to write outside the learner lock, when it has
        unsaved changes and the store lets it be written (caller holds the lock)."""
        online = self.online
        dictionary_id = online.dictionary_id
        if self._model_changed_at is None or not online.learners or dictionary_id is None:
            return None
        path = self.store.save_path(online.config.learner, dictionary_id)
        snapshot = model_snapshot(self.online) if path is not None else None
        if path is None or snapshot is None:
            return None
        self._model_changed_at = None
        return path, snapshot

    def _write(self, pending: tuple[Path, ModelSnapshot], why: str) -> bool:
        """Write a taken snapshot; a failure is counted and logged; at a switch the store
        keeps the model (retried), otherwise it stays marked as changed (autosave again)."""
        path, snapshot = pending
        try:
            self.store.write(path, snapshot, keep_if_failed=why == 'switch')
        except (CoreError, OSError) as exc:
            self._save_failed(path, why, exc)
            if why != 'switch':
                with self._lock:
                    if self._model_changed_at is None:
                        self._model_changed_at = time.monotonic()
            return False
        self.saves += 1
        return True

    def _save_failed(self, path: Path, why: str, exc: Exception) -> None:
        self.save_failures += 1
        self.get_logger().error(f'saving {path} ({why}) failed: {exc}')

    def _retry_unsaved(self, force: bool = False) -> None:
        """Write the models whose save at a switch failed (every autosave_period)."""
        now = time.monotonic()
        if not self.store.unsaved or (not force and now < self._retry_at):
            return
        self._retry_at = now + self.params['autosave_period']
        written, failed = self.store.retry_unsaved()
        for path, exc in failed:
            self._save_failed(path, 'retry', exc)
        for path in written:
            self.saves += 1
            self.get_logger().info(f'saved {path} (its save at the switch had failed)')

    def _autosave_tick(self) -> None:
        with self._lock:
            config, self._pending_config = self._pending_config, None
        if config is not None:
            online = self.online
            self._switch(
                online.dictionary_id, online.expected_num_bins, self._dictionary_source, config
            )
        with self._io_lock:
            self._retry_unsaved()
        changed = self._model_changed_at
        if not self.params['autosave'] or changed is None:
            return
        if time.monotonic() - changed < self.params['autosave_period']:
            return
        with self._io_lock:
            with self._lock:
                pending = self._take_unsaved()
            if pending is not None:
                self._write(pending, 'autosave')

    def _on_save(self, request: SaveModel.Request, response: SaveModel.Response) -> Any:
        try:
            with self._io_lock:
                with self._lock:
                    kind, dictionary_id = self.online.config.learner, self.online.dictionary_id
                    snapshot = model_snapshot(self.online)
                path = self.store.save_as(request.path, kind, dictionary_id, snapshot)
        except (CoreError, OSError) as exc:
            response.success, response.message = False, f'not saved: {exc}'
            self.get_logger().warning(response.message)
            return response
        self.saves += 1
        response.success, response.message = True, f'saved {path}'
        self.get_logger().info(response.message)
        return response

    def _on_load(self, request: LoadModel.Request, response: LoadModel.Response) -> Any:
        try:
            with self._io_lock:
                with self._lock:
                    online = self.online
                    kind, dictionary_id = online.config.learner, online.dictionary_id
                    num_bins = online.num_bins
                path, contents = self.store.load_from(request.path, kind, dictionary_id, num_bins)
                with self._lock:
                    self.online.adopt_model(contents, path)
                    self._model_changed_at = None
                    self._model_state, self._model_problem = 'loaded', ''
                    status = self.online.status()
        except (CoreError, OSError) as exc:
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
            if self.online.dictionary_id is not None:
                self._model_state, self._model_problem = 'fresh', ''
        response.success, response.message = True, 'learner reset: no training samples'
        self.get_logger().info(response.message)
        return response

    # --- inputs ---------------------------------------------------------------------------
    @property
    def online(self) -> OnlineSelfSupervisedLearner:
        """The learner the pipeline feeds (replaced at a learner-kind switch)."""
        return self.pipeline.online

    @online.setter
    def online(self, online: OnlineSelfSupervisedLearner) -> None:
        self.pipeline.online = online

    def _check_time_jump(self) -> None:
        """Time going backwards (a bag loop, a restarted sim) invalidates buffers, not models."""
        now = self.get_clock().now().nanoseconds
        if self._last_clock_ns is not None and now < self._last_clock_ns:
            self.get_logger().warning(
                'time jumped back: clearing buffers, keeping the model (counted: time_jumps)',
                throttle_duration_sec=5.0,
            )
            self.pipeline.feed(events.TimeJump(now * 1e-9))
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
            outcome = self.pipeline.feed(
                events.HistogramFrame(stamp, histograms, msg.dictionary_id)
            )
            expected = self.online.dictionary_id
        if outcome.estimates is not None:
            self._publish_estimates(msg, outcome.estimates)
        elif outcome.refused is not None:
            self._count_refused(msg, outcome.refused, expected)

    def _count_refused(
        self, msg: TextonHistogramArray, reason: events.Refusal, expected: str | None
    ) -> None:
        if reason is events.Refusal.NO_DICTIONARY:
            self.rejections.reject(
                'no_dictionary',
                f'histograms of dictionary {msg.dictionary_id!r} before an expected dictionary '
                'is known: set dictionary_id or dictionary_file, or publish textons/dictionary',
            )
        elif reason is events.Refusal.WRONG_DICTIONARY:
            self._last_wrong_dictionary = msg.dictionary_id
            self.rejections.reject(
                'wrong_dictionary',
                f'histograms of dictionary {msg.dictionary_id!r}, expecting {expected}',
            )
        else:  # counted by the pipeline's reason: wrong_length, not_finite, ...
            self.rejections.reject(
                reason.value, f'histograms of dictionary {msg.dictionary_id!r}: {reason.value}'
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

    def _on_near_collision(self, msg: NearCollision) -> None:
        speed = msg.speed if self.params['speed_source'] == 'odom' else None
        stamp = checked_stamp(msg.header.stamp, self.rejections)
        if stamp is None:
            return
        event = events.NearCollision(stamp, msg.trigger_distance, speed)
        with self._lock:  # labelling: cheap, under the lock
            step = self.pipeline.label(event)
        if not isinstance(step, events.Outcome):
            # The batch insert (tens of ms into a full store) on copies, outside the lock:
            # frames go on being estimated meanwhile (bench/bench_learner_stalls.py).
            step.run()
        with self._lock:
            outcome = (
                step if isinstance(step, events.Outcome) else self.pipeline.commit(event, step)
            )
            if outcome.labelled and self._model_changed_at is None:
                self._model_changed_at = time.monotonic()
            samples = self.online.status().training_samples
        if outcome.refused is not None:
            self.rejections.reject('near_collision', f'trigger_distance {msg.trigger_distance}')
            return
        self.get_logger().info(
            f'near collision at {msg.trigger_distance:.2f} m: {outcome.labelled} frames '
            f'labelled, {samples} training samples'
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
        with self._lock:
            outcome = self.pipeline.feed(event)
        if outcome.refused is events.Refusal.BAD_ODOMETRY:
            self.rejections.reject('odom', 'neither a finite speed nor a finite yaw')

    def _on_cmd_vel(self, msg: Twist) -> None:
        if not math.isfinite(msg.angular.z):
            self.rejections.reject('cmd_vel', 'non-finite angular.z')
            return
        if abs(msg.angular.z) >= self.params['heading_change_rate']:
            with self._lock:
                self.pipeline.feed(events.HeadingChange(self.get_clock().now().nanoseconds * 1e-9))

    def _on_ground_truth(self, msg: Range) -> None:
        value = msg.range
        if math.isinf(value):
            return  # valid REP-117 readings (out of range), but no number to correlate with
        stamp = checked_stamp(msg.header.stamp, self.rejections)
        if stamp is None:
            return
        with self._lock:
            outcome = self.pipeline.feed(events.GroundTruth(stamp, value))
        if outcome.refused is not None:
            self.rejections.reject('ground_truth', f'range {value}')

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
            path = self.model_path()
        values = {
            'learner': status.learner,
            'expected_dictionary': status.dictionary_id,
            'dictionary_source': self._dictionary_source,
            'model_file': str(path or ''),
            'model_state': self._model_state,
            'model_problem': self._model_problem,
            'dictionary_changes': self.dictionary_changes,
            'unsaved_models': len(self.store.unsaved),
            'dictionary_announcements_ignored': self.announcements_ignored,
            'temp_files_removed': self.temp_files_removed,
            'refused_files_removed': self.refused_files_removed,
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
        return self._health(status.dictionary_id, counters) + (values,)

    def _health(self, expected: str, counters: dict[str, int]) -> tuple[int, str]:
        """Level and message: ERROR for a refused model, WARN for refused histograms (by
        cause) and other rejected inputs, else OK."""
        level, messages = OK, []
        if self._model_problem:
            level = ERROR
            messages.append(self._model_problem)
        if not expected:
            level = max(level, WARN)
            messages.append(
                f'no expected texton dictionary yet: {counters["no_dictionary"]} histograms '
                'refused (set dictionary_id or dictionary_file, or publish textons/dictionary)'
            )
        elif counters['no_dictionary']:
            level = max(level, WARN)
            messages.append(
                f'{counters["no_dictionary"]} histograms refused before the expected '
                'dictionary was known'
            )
        if counters['wrong_dictionary']:
            level = max(level, WARN)
            messages.append(
                f'{counters["wrong_dictionary"]} histograms of another dictionary '
                f'({self._last_wrong_dictionary}) refused, expecting {expected}'
            )
        if self.store.unsaved:
            level = max(level, WARN)
            messages.append(
                f'{len(self.store.unsaved)} models of an earlier dictionary or learner not saved '
                'yet (kept in memory, retried)'
            )
        other = self.rejections.total - counters['no_dictionary'] - counters['wrong_dictionary']
        if self.save_failures or other > 0:
            level = max(level, WARN)
            messages.append(f'{other} inputs rejected, {self.save_failures} saves failed')
        return level, '; '.join(messages) or 'ok'

    def shutdown_save(self) -> None:
        """Save unsaved learning before the process ends."""
        with self._io_lock:
            self._retry_unsaved(force=True)  # switches always save, autosave or not
            if not self.params['autosave']:
                return
            with self._lock:
                pending = self._take_unsaved()
            if pending is not None and self._write(pending, 'shutdown'):
                self.get_logger().info(f'saved {pending[0]} at shutdown')


def main(args: list[str] | None = None) -> None:
    """Run the learner node until Ctrl-C or shutdown."""
    sys.exit(run_node(LearnerNode, args, threads=2, before_exit=LearnerNode.shutdown_save))


if __name__ == '__main__':
    main()
