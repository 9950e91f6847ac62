"""A learner's life between messages, without ROS: the learning session the learner node wraps.

The node turns messages into pipeline events and calls the session; the session owns what is
stateful behind them: the pipeline (core.pipeline) and its online learner, the model store
(core.model_store), the two locks, each near collision's learning, the dictionary that is
expected, the switch to another dictionary or learner kind, the autosave, the save, load and
reset services and the health that diagnostics report. So the whole model lifecycle is
tested here, without a ROS graph (test_core_session.py).

Threads. Frames, odometry, ground truth and status requests come on the caller's data thread
and take the learner lock only (`frame`, `feed`, `status`). A near collision
(`near_collision`, on a thread of its own) labels under the learner lock, runs the batch
insert on copies of the learners outside it (tens of ms into a full store) and puts the
copies in place under it again, so frames are estimated meanwhile
(bench/bench_learner_stalls.py). File work (`start`, `announce`, `autosave_tick`, `save_as`,
`load_from`, `shutdown_save`) runs on one more thread and takes the file lock, then the
learner lock only briefly: the model is copied under the learner lock and written outside it.
A change of learner kind (`configure`) is noted under the learner lock and carried out by the
next `autosave_tick`, on the file thread.

What an autoload (or a load) does to configured learner parameters: the model's values win,
since its stored points were made with them; each one that differs from the configuration is
named in one WARN, and the configured values apply again to a fresh model (`reset`, or a
dictionary without a model file).

Which dictionary announcement is believed (docs/trust.md). Anyone on the ROS domain
can publish a self-consistent `textons/dictionary`, so an announcement alone changes nothing
once a dictionary is in use: a configured dictionary is never replaced; with none configured,
the first valid announcement is used while there is no dictionary yet, and any later one is
held (counted, logged throttled, said in `health`) until histograms of it arrive in numbers
(SWITCH_FRAMES of them, all after the current dictionary's last histogram) while the current
dictionary's stop (none for SWITCH_QUIET_S of the data clock). So a switch needs the same
evidence as learning itself: the histograms.
"""

from __future__ import annotations

import copy
import datetime
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigurationError, CoreError
from .heading import HeadingChangeDetector
from .log import Log
from .model_file import ModelContents
from .model_store import AutoloadOutcome, ModelSnapshot, ModelStore
from .online import LearnerStatusSnapshot, OnlineConfig, OnlineSelfSupervisedLearner
from .pipeline import Event, HistogramFrame, NearCollision, Outcome, Pipeline, TimeJump
from .proximity import NearCollisionEvent
from .refusal import Refusal
from .textons import (
    MAX_PATCH_SIZE,
    MAX_TEXTONS,
    TextonDictionary,
    dictionary_size_problem,
    load_dictionary,
)

# The levels of diagnostic_msgs/DiagnosticStatus, which `health` reports.
OK, WARN, ERROR = 0, 1, 2
TIME_JUMP_LOG_PERIOD_S = 5.0
HELD_LOG_PERIOD_S = 5.0
# A held announcement is switched to after this many histograms of it, all after the current
# dictionary's last one, and once the current dictionary's have stopped for this long (data
# clock): at 10 Hz a genuine change costs about a second of frames.
SWITCH_FRAMES = 5
SWITCH_QUIET_S = 1.0
MAX_HELD = 4  # announcements held at once (the newest; a flood of them costs no memory)
# The largest textons/dictionary message a valid dictionary makes (its texton values, and a
# margin for the header and strings); a larger one is refused before it is deserialized.
MAX_ANNOUNCEMENT_BYTES = MAX_TEXTONS * MAX_PATCH_SIZE**2 * 3 * 4 + 64 * 1024


@dataclass
class HeldAnnouncement:
    """An announced dictionary not (yet) in use, and the evidence for it."""

    num_textons: int
    frames: int = 0  # histograms of it since the current dictionary's last one


@dataclass(frozen=True)
class ConfiguredDictionary:
    """The dictionary the configuration names (its id, the number of textons when a file
    gave it, where from), or none (`dictionary_id` None): then the announcements decide."""

    dictionary_id: str | None = None
    num_bins: int | None = None
    source: str = ''


@dataclass(frozen=True)
class FilePolicy:
    """When model files are read and written (the node's autoload/autosave parameters)."""

    autoload: bool = True
    autosave: bool = True
    autosave_period: float = 5.0  # s after the first unsaved change


def configured_dictionary(dictionary_id: str, path: str) -> ConfiguredDictionary:
    """The dictionary `dictionary_id` or the dictionary file at `path` names (empty: not
    given); ConfigurationError when the file cannot be read or contradicts the id."""
    if not path:
        return (
            ConfiguredDictionary(dictionary_id, None, 'dictionary_id')
            if dictionary_id
            else (ConfiguredDictionary())
        )
    try:
        dictionary = load_dictionary(os.path.expanduser(path))
    except (CoreError, OSError, RecursionError) as exc:
        raise ConfigurationError(f'dictionary_file {path!r}: {exc}') from exc
    if dictionary_id and dictionary_id != dictionary.dictionary_id:
        raise ConfigurationError(
            f'dictionary_id {dictionary_id} contradicts dictionary_file {path} '
            f'({dictionary.dictionary_id})'
        )
    return ConfiguredDictionary(
        dictionary.dictionary_id, dictionary.num_textons, f'dictionary_file {path}'
    )


def announcement_problem(
    dictionary_id: str, num_textons: int, patch_size: int, textons: Sequence[float]
) -> str | None:
    """Why an announced dictionary cannot be used (None: it can): its textons must be there
    and give the fingerprint it announces."""
    count, size = num_textons, patch_size
    if not dictionary_id:
        return 'no dictionary_id'
    bounds = dictionary_size_problem(count, size)
    if bounds is not None:
        return bounds
    if len(textons) != count * size * size * 3:
        return f'{len(textons)} texton values do not make {count} textons of {size}x{size}x3'
    try:
        values = np.asarray(textons, dtype=np.float32).reshape(count, size, size, 3)
        actual = TextonDictionary(values).dictionary_id
    except CoreError as exc:
        return str(exc)
    if actual != dictionary_id:
        return f'announces {dictionary_id} but its textons are dictionary {actual}'
    return None


def model_snapshot(
    online: OnlineSelfSupervisedLearner, origin: Mapping[str, Any] | None = None
) -> ModelSnapshot | None:
    """A copy of the model in use, to write outside the learner lock (taken under it, on the
    frame path's time); None before anything is learned. `origin` (who learns: the node,
    its graph, ROS domain, host) goes into the file's metadata as `saved_by`, with the time,
    so the next learner that reuses the model can say where it came from."""
    if not online.learners or online.dictionary_id is None:
        return None
    metadata: dict[str, Any] = {
        'regions': list(online.regions or ()),
        'near_collisions': online.near_collisions,
        'labelled_total': online.labelled_total,
    }
    if origin is not None:
        saved_at = datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%d %H:%M:%S UTC')
        metadata['saved_by'] = {**origin, 'time': saved_at}
    return ModelSnapshot(
        online.config.learner, copy.deepcopy(online.learners), online.dictionary_id, metadata
    )


def provenance(metadata: Mapping[str, Any]) -> str:
    """Where a model file came from, from its `saved_by` metadata (model_snapshot)."""
    record = metadata.get('saved_by')
    if not isinstance(record, dict):
        return 'saved by an earlier version, which did not say where'
    text = f'saved {record.get("time", "at an unknown time")}'
    who = [f'by {record["node"]}'] if record.get('node') else []
    if record.get('graph'):
        who.append(f'of graph {record["graph"]}')
    if record.get('ros_domain') not in (None, ''):
        who.append(f'on ROS domain {record["ros_domain"]}')
    if record.get('host'):
        who.append(f'on {record["host"]}')
    return ' '.join([text, *who])


class LearningSession:
    """One learner's pipeline, model files and model lifecycle, safe to call from a data
    thread, a near-collision thread and a file thread at once (see the module docstring)."""

    def __init__(
        self,
        pipeline: Pipeline,
        store: ModelStore,
        log: Log,
        configured: ConfiguredDictionary = ConfiguredDictionary(),
        files: FilePolicy = FilePolicy(),
        clock: Callable[[], float] = time.monotonic,
        origin: Mapping[str, Any] | None = None,
    ) -> None:
        self.pipeline = pipeline
        self.origin = dict(origin or {})  # who learns here, written into every model saved
        self.store = store
        self.log = log
        self.configured = configured
        self.files = files
        self._clock = clock  # seconds, for the autosave and the retries (never the data clock)
        self._lock = threading.Lock()  # the learner
        self._io_lock = threading.Lock()  # model-file work: switches, saves, loads
        self.dictionary_source = ''
        self._changed_at: float | None = None  # clock() of the first unsaved change
        self.model_state = 'no dictionary'  # loaded | fresh | refused
        self.model_problem = ''  # the refused autoload, until the operator acts
        self._pending_config: OnlineConfig | None = None  # a learner change to carry out
        self.started = False
        self._last_wrong_dictionary = ''
        self._last_data_ns: int | None = None
        self._time_jump_logged_at: float | None = None
        self._retry_at = 0.0  # when the store's unsaved models are written again
        self.saves = 0
        self.save_failures = 0
        self.dictionary_changes = 0
        self.announcements_ignored = 0
        self.announcements_held = 0
        self._held: dict[str, HeldAnnouncement] = {}  # oldest first
        self._current_seen_ns: int | None = None  # data clock of the current one's last frame
        self._switch_to: str | None = None  # a held dictionary the evidence chose
        self._held_logged_at: float | None = None
        self.temp_files_removed = 0
        self.refused_files_removed = 0

    @property
    def online(self) -> OnlineSelfSupervisedLearner:
        """The learner the pipeline feeds (replaced at a learner-kind switch)."""
        return self.pipeline.online

    # --- the data path ----------------------------------------------------------------------
    def frame(self, event: HistogramFrame, now_ns: int) -> tuple[Outcome, str | None]:
        """One frame's histograms, at `now_ns` of the data clock: (what came of it, the
        dictionary expected)."""
        with self._lock:
            self._check_time(now_ns)
            outcome = self.pipeline.feed(event)
            current = self.online.dictionary_id
            if current is not None and event.dictionary_id == current:
                self._current_seen_ns = now_ns
                for held in self._held.values():
                    held.frames = 0
            elif outcome.refused is Refusal.WRONG_DICTIONARY:
                self._last_wrong_dictionary = event.dictionary_id
                self._evidence(event, now_ns)
            return outcome, current

    def _evidence(self, event: HistogramFrame, now_ns: int) -> None:
        """A frame of a held dictionary counts towards switching to it (caller holds the
        learner lock); enough of them, with the current dictionary's stopped, choose it."""
        held = self._held.get(event.dictionary_id)
        if held is None or not event.histograms:
            return
        if any(len(bins) != held.num_textons for bins in event.histograms.values()):
            return
        held.frames += 1
        seen = self._current_seen_ns
        quiet = seen is None or now_ns - seen >= SWITCH_QUIET_S * 1e9
        if held.frames >= SWITCH_FRAMES and quiet and self._switch_to is None:
            self._switch_to = event.dictionary_id

    def feed(self, event: Event) -> Outcome:
        """Any other pipeline event (odometry, heading changes, ground truth)."""
        with self._lock:
            return self.pipeline.feed(event)

    def near_collision(self, event: NearCollision) -> tuple[Outcome, int]:
        """Label and learn; (what came of it, training samples afterwards). Labelling and
        the commit take the learner lock, the batch insert runs outside it on copies."""
        with self._lock:
            job = self.online.near_collision(
                event.stamp, event.trigger_distance, event.speed, copy=True
            )
        if not isinstance(job, Refusal):
            job.run()
        with self._lock:
            if isinstance(job, Refusal):
                outcome = Outcome(refused=job)
            else:
                trigger = NearCollisionEvent(event.stamp, event.trigger_distance)
                outcome = Outcome(near_collision=trigger, labelled=job.commit())
            if outcome.labelled and self._changed_at is None:
                self._changed_at = self._clock()
            return outcome, self.online.status().training_samples

    def status(self, now_ns: int) -> LearnerStatusSnapshot:
        """What learner/status publishes, at `now_ns` of the data clock."""
        with self._lock:
            self._check_time(now_ns)
            return self.online.status()

    def _check_time(self, now_ns: int) -> None:
        """Time going backwards (a bag loop, a restarted sim) invalidates buffers, not models
        (caller holds the learner lock)."""
        if self._last_data_ns is not None and now_ns < self._last_data_ns:
            now = self._clock()
            logged = self._time_jump_logged_at
            if logged is None or now - logged >= TIME_JUMP_LOG_PERIOD_S:
                self._time_jump_logged_at = now
                self.log.warning(
                    'time jumped back: clearing buffers, keeping the model (counted: time_jumps)'
                )
            self.pipeline.feed(TimeJump(now_ns * 1e-9))
            if self._current_seen_ns is not None:
                self._current_seen_ns = now_ns  # the quiet time starts again on the new clock
        self._last_data_ns = now_ns

    def configure(
        self,
        config: OnlineConfig,
        headings: HeadingChangeDetector,
        files: FilePolicy,
        names: Mapping[str, str] | None = None,
    ) -> None:
        """New settings at run time: another learner kind is another model file, switched to
        by the next `autosave_tick`; the run-time settings (`OnlineSelfSupervisedLearner.
        retune`: k, label_weight, the filter, ...) and the heading detector apply now, to
        the model in use too, and each change is logged in one line (under the caller's
        name for each setting, `names`: the node's parameter names)."""
        changes: dict[str, Any] = {}
        with self._lock:
            if config.learner != self.online.config.learner:
                self._pending_config = config
            else:
                changes = self.online.retune(config)
                if changes and self._changed_at is None and self.online.learners:
                    self._changed_at = self._clock()  # the model file keeps k and the like
            self.pipeline.headings = headings
            self.files = files
        if changes:
            called = names or {}
            named = ', '.join(
                f'{called.get(name, name)} {value!r}' for name, value in changes.items()
            )
            self.log.info(f'set at run time: {named} (applied to the model in use)')

    # --- model files ------------------------------------------------------------------------
    def model_path(self) -> Path | None:
        """The current model file (None before a dictionary is known)."""
        online = self.online
        if online.dictionary_id is None:
            return None
        return self.store.path(online.config.learner, online.dictionary_id)

    def start(self) -> None:
        """Once, on the file thread: clean the model folders, then switch to a configured
        dictionary (which autoloads its model)."""
        with self._io_lock:
            if self.started:
                return
            self.started = True
            report = self.store.clean_at_start()
            self.temp_files_removed += len(report.temp_files)
            self.refused_files_removed += len(report.refused_files)
        if report.temp_files or report.refused_files:
            self.log.info(
                f'model directory cleaned: {len(report.temp_files)} temp files of interrupted '
                f'saves, {len(report.refused_files)} old refused files removed'
            )
        configured = self.configured
        if configured.dictionary_id is None:
            self.log.info(
                f'learner {self.online.config.learner}, models in {self.store.directory}: '
                'waiting for textons/dictionary (no dictionary_id or dictionary_file set)'
            )
            return
        self._switch(configured.dictionary_id, configured.num_bins, configured.source)

    def announce(self, dictionary_id: str, num_textons: int) -> str | None:
        """An announced dictionary (checked with `announcement_problem`): used at once only
        when none is configured and none is in use yet; otherwise held until its histograms
        arrive and the current one's stop (see the module docstring; counted and logged
        here, throttled), or ignored when the configuration names another. Returns why it
        is ignored, for the caller to count (None: used or held)."""
        self.start()
        configured = self.configured.dictionary_id
        if configured is not None:
            if dictionary_id == configured:
                return None
            self.announcements_ignored += 1
            return (
                f'textons/dictionary announces {dictionary_id}, but {configured} is configured '
                f'({self.configured.source}): ignored'
            )
        with self._io_lock:  # not while a switch is being made
            with self._lock:
                current = self.online.dictionary_id
                if current == dictionary_id:
                    self._held.pop(dictionary_id, None)
                    return None
                if current is not None:
                    self._hold(dictionary_id, num_textons, current)
                    return None
        self._switch(dictionary_id, num_textons, 'textons/dictionary')
        return None

    def _hold(self, dictionary_id: str, num_textons: int, current: str) -> None:
        """Keep an announcement of another dictionary than the current one until the
        histograms decide (caller holds the learner lock); counted, logged throttled."""
        self.announcements_held += 1
        self._held.pop(dictionary_id, None)
        self._held[dictionary_id] = HeldAnnouncement(num_textons)
        while len(self._held) > MAX_HELD:
            del self._held[next(iter(self._held))]
        now = self._clock()
        logged = self._held_logged_at
        if logged is not None and now - logged < HELD_LOG_PERIOD_S:
            return
        self._held_logged_at = now
        self.log.warning(
            f'textons/dictionary announces {dictionary_id} while {current} is in use: held '
            f'({self.announcements_held} so far); used only once {SWITCH_FRAMES} histograms of '
            f'it arrive with none of {current} for {SWITCH_QUIET_S:g} s'
        )

    def switch_if_chosen(self) -> None:
        """On the file thread (each `autosave_tick`): carry out a switch to a held
        dictionary once its histograms chose it."""
        with self._lock:
            target, self._switch_to = self._switch_to, None
            held = self._held.pop(target, None) if target is not None else None
            old = self.online.dictionary_id
        if target is None or held is None:
            return
        self.log.info(
            f'histograms of the announced dictionary {target} arrive and none of {old} for '
            f'{SWITCH_QUIET_S:g} s: switching to {target}'
        )
        self._switch(target, held.num_textons, 'textons/dictionary')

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
                if config is not None and kind != old_kind:
                    self.pipeline.online = OnlineSelfSupervisedLearner(config)
                else:
                    old.expect_dictionary(None)
            saved = self._write(pending, 'switch') if pending is not None else None
            outcome: AutoloadOutcome | None = None
            if dictionary_id is not None:
                outcome = self._model_for(kind, dictionary_id, num_bins)
            with self._lock:
                self.online.expect_dictionary(dictionary_id, num_bins)
                if dictionary_id != old_id:
                    self._current_seen_ns = None  # no frame of the new one yet
                    self._held.pop(dictionary_id or '', None)
                if (
                    outcome is not None
                    and outcome.contents is not None
                    and dictionary_id is not None
                ):
                    try:
                        self._adopt(outcome.contents, outcome.path)
                    except CoreError as exc:
                        outcome = self.store.refuse(outcome.path, kind, dictionary_id, str(exc))
            self.dictionary_source = source
            self._report(outcome, dictionary_id, kind)
            if old_id is not None and dictionary_id != old_id:
                self.dictionary_changes += 1
                what = 'saved' if saved else 'nothing unsaved in'
                now = outcome.message if outcome is not None else 'starting fresh'
                self.log.warning(
                    f'texton dictionary changed in flight from {old_id} to {dictionary_id} '
                    f'({source}): {what} the model of {old_id}; {now}'
                )
            elif kind != old_kind:
                self.log.info(f'learner changed from {old_kind} to {kind}')

    def _adopt(self, contents: ModelContents, path: Path) -> None:
        """Use a model read from `path` (caller holds the learner lock); its learner
        parameters win over the configured ones, and each that differs is named in a WARN."""
        differing = self.online.adopt_model(contents, path)
        if differing:
            named = ', '.join(
                f'{name} {model!r} (configured {configured!r})'
                for name, (configured, model) in differing.items()
            )
            self.log.warning(
                f'{path}: the model keeps the learner parameters it was learned with, not the '
                f'configured ones: {named}; the configured values apply to a fresh model '
                '(learner/reset)'
            )

    def _model_for(
        self, kind: str, dictionary_id: str, num_bins: int | None
    ) -> AutoloadOutcome | None:
        """The store's choice (a kept unsaved model, the file, or fresh); a kept one is
        still to be written."""
        outcome = self.store.model_for(kind, dictionary_id, num_bins, self.files.autoload)
        if outcome is not None and outcome.unsaved:
            with self._lock:
                self._changed_at = self._clock()
        return outcome

    def _report(
        self, outcome: AutoloadOutcome | None, dictionary_id: str | None, kind: str
    ) -> None:
        """Log where the model of the new dictionary/kind came from (one line) and keep it
        for diagnostics."""
        if dictionary_id is None:
            self.model_state, self.model_problem = 'no dictionary', ''
            return
        if outcome is None or outcome.state == 'absent':
            self.model_state, self.model_problem = 'fresh', ''
            self.log.info(
                f'learner {kind}, dictionary {dictionary_id} ({self.dictionary_source}): '
                f'fresh model, file {self.model_path()}'
            )
        elif outcome.state == 'loaded':
            self.model_state, self.model_problem = 'loaded', ''
            status = self.online.status()
            where = (
                'kept in memory since its save failed'
                if outcome.unsaved
                else provenance(outcome.contents.metadata if outcome.contents else {})
            )
            self.log.info(
                f'learner {kind}, dictionary {dictionary_id} ({self.dictionary_source}): '
                f'REUSED the model this vehicle learned before, {outcome.path} '
                f'({status.training_samples} samples, {status.near_collisions} near '
                f'collisions; {where}); learner/reset, or --fresh at launch, starts from '
                'nothing'
            )
        else:
            self.model_state, self.model_problem = 'refused', outcome.message
            self.log.error(outcome.message)

    def _take_unsaved(self) -> tuple[Path, ModelSnapshot] | None:
        """The model's file and a copy of it to write outside the learner lock, when it has
        unsaved changes and the store lets it be written (caller holds the lock)."""
        online = self.online
        dictionary_id = online.dictionary_id
        if self._changed_at is None or not online.learners or dictionary_id is None:
            return None
        path = self.store.save_path(online.config.learner, dictionary_id)
        snapshot = model_snapshot(online, self.origin) if path is not None else None
        if path is None or snapshot is None:
            return None
        self._changed_at = None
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
                    if self._changed_at is None:
                        self._changed_at = self._clock()
            return False
        self.saves += 1
        return True

    def _save_failed(self, path: Path, why: str, exc: Exception) -> None:
        self.save_failures += 1
        self.log.error(f'saving {path} ({why}) failed: {exc}')

    def _retry_unsaved(self, force: bool = False) -> None:
        """Write the models whose save at a switch failed (every autosave_period)."""
        now = self._clock()
        if not self.store.unsaved or (not force and now < self._retry_at):
            return
        self._retry_at = now + self.files.autosave_period
        written, failed = self.store.retry_unsaved()
        for path, exc in failed:
            self._save_failed(path, 'retry', exc)
        for path in written:
            self.saves += 1
            self.log.info(f'saved {path} (its save at the switch had failed)')

    def autosave_tick(self) -> None:
        """On the file thread, often (the node: every 0.5 s of wall time): carry out a
        learner change, retry failed saves, and autosave once the model has been unsaved
        for `autosave_period`."""
        self.switch_if_chosen()
        with self._lock:
            config, self._pending_config = self._pending_config, None
        if config is not None:
            online = self.online
            self._switch(
                online.dictionary_id, online.expected_num_bins, self.dictionary_source, config
            )
        with self._io_lock:
            self._retry_unsaved()
        changed = self._changed_at
        if not self.files.autosave or changed is None:
            return
        if self._clock() - changed < self.files.autosave_period:
            return
        with self._io_lock:
            with self._lock:
                pending = self._take_unsaved()
            if pending is not None:
                self._write(pending, 'autosave')

    def save_as(self, requested: str) -> Path:
        """The save service: the model to `requested` inside the model directory (empty:
        its own file); raises CoreError or OSError with the reason."""
        with self._io_lock:
            with self._lock:
                kind, dictionary_id = self.online.config.learner, self.online.dictionary_id
                snapshot = model_snapshot(self.online, self.origin)
            path = self.store.save_as(requested, kind, dictionary_id, snapshot)
        self.saves += 1
        return path

    def load_from(self, requested: str) -> tuple[Path, int]:
        """The load service: (the file, its training samples) once its model is in use;
        raises CoreError or OSError, the model in memory unchanged."""
        with self._io_lock:
            with self._lock:
                online = self.online
                kind, dictionary_id = online.config.learner, online.dictionary_id
                num_bins = online.num_bins
            path, contents = self.store.load_from(requested, kind, dictionary_id, num_bins)
            with self._lock:
                self._adopt(contents, path)
                self._changed_at = None
                self.model_state, self.model_problem = 'loaded', ''
                return path, self.online.status().training_samples

    def reset(self) -> None:
        """The reset service: forget everything learned (the dictionary stays)."""
        with self._lock:
            self.online.reset()
            self._changed_at = None
            if self.online.dictionary_id is not None:
                self.model_state, self.model_problem = 'fresh', ''

    def shutdown_save(self) -> None:
        """Save unsaved learning before the process ends."""
        with self._io_lock:
            self._retry_unsaved(force=True)  # switches always save, autosave or not
            if not self.files.autosave:
                return
            with self._lock:
                pending = self._take_unsaved()
            if pending is not None and self._write(pending, 'shutdown'):
                self.log.info(f'saved {pending[0]} at shutdown')

    # --- health -----------------------------------------------------------------------------
    def health(self, rejected: int, published: int) -> tuple[int, str, dict[str, Any]]:
        """(level, message, values) for diagnostics, given the caller's count of rejected
        inputs and of published estimates. ERROR for a refused model, WARN for refused
        histograms (by cause), unsaved models, failed saves and other rejected inputs."""
        with self._lock:
            status = self.online.status()
            counters = self.online.counters.as_dict()
            path = self.model_path()
            held = list(self._held)
        values = {
            'learner': status.learner,
            'expected_dictionary': status.dictionary_id,
            'dictionary_source': self.dictionary_source,
            'model_file': str(path or ''),
            'model_state': self.model_state,
            'model_problem': self.model_problem,
            'dictionary_changes': self.dictionary_changes,
            'unsaved_models': len(self.store.unsaved),
            'dictionary_announcements_ignored': self.announcements_ignored,
            'dictionary_announcements_held': self.announcements_held,
            'dictionary_held': ' '.join(held),
            'temp_files_removed': self.temp_files_removed,
            'refused_files_removed': self.refused_files_removed,
            'training_samples': status.training_samples,
            'near_collisions': status.near_collisions,
            'rejected_near_collisions': status.rejected_near_collisions,
            'labelled_total': status.labelled_total,
            'correlation': status.correlation,
            'estimates_published': published,
            'saves': self.saves,
            'save_failures': self.save_failures,
            'rejected': rejected,
            **{f'input_{name}': value for name, value in counters.items()},
        }
        level, messages = OK, []
        if self.model_problem:
            level = ERROR
            messages.append(self.model_problem)
        refused_before = counters['no_dictionary']
        if not status.dictionary_id:
            level = max(level, WARN)
            messages.append(
                f'no expected texton dictionary yet: {refused_before} histograms refused (set '
                'dictionary_id or dictionary_file, or publish textons/dictionary)'
            )
        elif refused_before:
            level = max(level, WARN)
            messages.append(
                f'{refused_before} histograms refused before the expected dictionary was known'
            )
        if held:
            level = max(level, WARN)
            messages.append(
                f'announced dictionaries not used ({", ".join(held)}): histograms of '
                f'{status.dictionary_id} keep arriving'
            )
        if counters['wrong_dictionary']:
            level = max(level, WARN)
            messages.append(
                f'{counters["wrong_dictionary"]} histograms of another dictionary '
                f'({self._last_wrong_dictionary}) refused, expecting {status.dictionary_id}'
            )
        if self.store.unsaved:
            level = max(level, WARN)
            messages.append(
                f'{len(self.store.unsaved)} models of an earlier dictionary or learner not saved '
                'yet (kept in memory, retried)'
            )
        other = rejected - counters['no_dictionary'] - counters['wrong_dictionary']
        if self.save_failures or other > 0:
            level = max(level, WARN)
            messages.append(f'{other} inputs rejected, {self.save_failures} saves failed')
        return level, '; '.join(messages) or 'ok', values
