"""Where a learner's model files live, and what happens to a file that does not fit.

A model belongs to a vehicle (the learner's namespace), a learner kind and a texton
dictionary, so its default path says all three:
`<model_directory>/<vehicle>/<learner>-<dictionary>.json` (`default` for the root
namespace). Two vehicles in one graph, or two learner kinds of one vehicle, never share a
file, and a model of another dictionary is never even looked at: a new dictionary starts
its own file. An explicit `model_file` (relative to the directory, may use the same
`{vehicle}`, `{learner}` and `{dictionary}` placeholders) is still possible; every path,
the configured one and every service request, stays inside the directory.

An autoload that does not fit (damaged, forged, too deep to parse, another learner kind or
dictionary, not a regular file, unreadable) never stops the learner: the file is moved
aside as `<name>.refused-<UTC time>` (never overwriting an earlier one, so the next
autosave cannot destroy a trained model) and the learner starts fresh; the outcome says
in one line what happened and what would have fitted. At start, temp files of saves that
were interrupted (a killed process) are removed and only the newest `keep_refused`
refused files of each folder are kept, so neither piles up.

Saving: a model whose save fails while the learner moves on to another dictionary or
learner kind is kept in memory (`unsaved`), retried (`retry_unsaved`) and handed back
(`model_for`) when its dictionary returns, newer than its file; no model is lost. Service
calls (`save_as`, `load_from`) go through the same confinement and checks. No ROS in here.
"""

from __future__ import annotations

import os
import re
import stat
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ._fileio import KEEP_REFUSED, cap_refused, folder_entries, keep_refused
from .errors import ConfigurationError, CoreError, ModelFileError
from .learners import Learner
from .model_file import (
    ModelContents,
    confined_model_path,
    load_model,
    save_model,
)

DEFAULT_MODEL_FILE = '{vehicle}/{learner}-{dictionary}.json'
DEFAULT_VEHICLE = 'default'
DEFAULT_KEEP_REFUSED = KEEP_REFUSED
# A temp file younger than this may belong to a save running right now (another process
# writing into the same directory); older ones are left-overs of a killed save.
DEFAULT_TEMP_MIN_AGE_S = 10.0
PLACEHOLDERS = ('vehicle', 'learner', 'dictionary')
# write_document_atomically writes `.<target name>.<mkstemp random>.tmp` beside the target.
_TEMP_NAME = re.compile(r'^\.(?P<target>.+\.json)\.[A-Za-z0-9_]{6,16}\.tmp$')
_UNSAFE = re.compile(r'[^A-Za-z0-9_.-]')
_MAX_PART = 64


def safe_part(value: str, fallback: str = '_') -> str:
    """One path component made of letters, digits, `_`, `.` and `-` only (no `..`, no `/`)."""
    text = _UNSAFE.sub('_', value)[:_MAX_PART].lstrip('.')
    return text or fallback


def vehicle_name(namespace: str) -> str:
    """The vehicle a namespace stands for: `/delfly1` -> `delfly1`, `/` -> `default`,
    `/fleet/delfly2` -> `fleet.delfly2` (ROS names have no dots, so this is unambiguous)."""
    parts = [part for part in namespace.split('/') if part]
    return safe_part('.'.join(parts), DEFAULT_VEHICLE) if parts else DEFAULT_VEHICLE


@dataclass(frozen=True)
class AutoloadOutcome:
    """What an autoload found: `loaded` (contents set), `absent`, or `refused` (moved aside
    to `kept`, or left in place with `kept` None when it could not be moved)."""

    state: str
    path: Path
    reason: str = ''
    kept: Path | None = None
    fits: str = ''
    contents: ModelContents | None = field(default=None, repr=False)
    unsaved: bool = False  # `loaded` from memory: a model whose save had failed, still to write

    @property
    def message(self) -> str:
        """The one log line that says what happened and what would have fitted."""
        if self.state == 'loaded':
            return f'loaded {self.path}'
        if self.state == 'absent':
            return f'no model at {self.path} yet: starting fresh'
        where = (
            f'kept as {self.kept.name}'
            if self.kept is not None
            else 'it could not be moved aside, so it is not overwritten (autosave off for it)'
        )
        return (
            f'autoload of {self.path} refused ({self.reason}); {where}; starting fresh. '
            f'A model that fits: {self.fits}'
        )


@dataclass(frozen=True)
class ModelSnapshot:
    """A copy of a learner's model, taken under the learner's lock and written outside it."""

    learner_kind: str
    learners: dict[str, Learner]
    dictionary_id: str
    metadata: dict[str, Any] = field(default_factory=dict)

    def contents(self) -> ModelContents:
        """The snapshot as a model read from a file, to adopt again."""
        first = next(iter(self.learners.values()))
        return ModelContents(
            self.learner_kind,
            first.parameters(),
            self.dictionary_id,
            first.num_bins,
            self.learners,
            self.metadata,
        )


@dataclass
class CleanupReport:
    """What `clean_at_start` removed."""

    temp_files: list[Path] = field(default_factory=list)
    refused_files: list[Path] = field(default_factory=list)


class ModelStore:
    """The model-file policy of one learner: paths, reading, saving, refusing, cleaning."""

    def __init__(
        self,
        directory: str | os.PathLike[str],
        vehicle: str = DEFAULT_VEHICLE,
        model_file: str = DEFAULT_MODEL_FILE,
        keep_refused: int = DEFAULT_KEEP_REFUSED,
        temp_min_age_s: float = DEFAULT_TEMP_MIN_AGE_S,
    ) -> None:
        if not str(directory):
            raise ConfigurationError('model_directory must not be empty')
        if keep_refused < 1:
            raise ConfigurationError(f'keep_refused must be >= 1, got {keep_refused}')
        self.directory = Path(os.path.expanduser(os.fspath(directory))).resolve()
        self.vehicle = safe_part(vehicle, DEFAULT_VEHICLE)
        self.model_file = model_file or DEFAULT_MODEL_FILE
        self.keep_refused = keep_refused
        self.temp_min_age_s = temp_min_age_s
        self._blocked: set[Path] = set()  # refused files that could not be moved aside
        # Models whose save at a dictionary or learner change failed, by their file.
        self.unsaved: dict[Path, ModelSnapshot] = {}
        unknown = set(re.findall(r'{([^{}]*)}', self.model_file)) - set(PLACEHOLDERS)
        if unknown or self.model_file.count('{') != self.model_file.count('}'):
            raise ConfigurationError(
                f'model_file {self.model_file!r}: only the placeholders '
                f'{", ".join("{" + name + "}" for name in PLACEHOLDERS)} are known'
            )
        # Refuse a model_file that leaves the directory now, not at the first save.
        self.path('knn', '0' * 16)

    # --- paths -------------------------------------------------------------------------
    def path(self, learner_kind: str, dictionary_id: str) -> Path:
        """The model file of this vehicle, learner kind and dictionary (inside the directory)."""
        name = self.model_file
        for key, value in (
            ('vehicle', self.vehicle),
            ('learner', safe_part(learner_kind)),
            ('dictionary', safe_part(dictionary_id)),
        ):
            name = name.replace('{' + key + '}', value)
        try:
            # The file itself is not resolved: a symlink there is refused as a model file
            # (autoload moves it aside), never followed out of the directory.
            return confined_model_path(self.directory, name, follow_last=False)
        except ModelFileError as exc:
            raise ConfigurationError(f'model_file {self.model_file!r}: {exc}') from exc

    @property
    def vehicle_folder(self) -> Path:
        """`<directory>/<vehicle>`: where this vehicle's service calls read and write."""
        return self.directory / self.vehicle

    def service_path(self, requested: str, learner_kind: str, dictionary_id: str | None) -> Path:
        """The file a save/load service call means: empty is the current model file, any
        other path is taken inside this vehicle's folder (`delfly2/x.json` from delfly1 is
        `delfly1/delfly2/x.json`, never delfly2's file) and must end in .json;
        ModelFileError when it would leave that folder or has control characters."""
        if requested:
            path = confined_model_path(self.vehicle_folder, requested)  # control characters too
            if path.suffix != '.json':
                raise ModelFileError(f'{requested!r}: a model file name ends in .json')
            return path
        if not dictionary_id:
            raise ModelFileError('no expected texton dictionary yet, so no model file either')
        return self.path(learner_kind, dictionary_id)

    def save_path(self, learner_kind: str, dictionary_id: str) -> Path | None:
        """The file to write this model to, or None while a refused model that could not be
        moved aside is still there (it is never overwritten)."""
        path = self.path(learner_kind, dictionary_id)
        return None if path in self._blocked else path

    def folders(self) -> list[Path]:
        """The folders this store writes into (for cleaning): the directory itself and the
        folder of the configured model file."""
        own = self.path('knn', '0' * 16).parent
        return [self.directory] if own == self.directory else [self.directory, own]

    # --- reading -----------------------------------------------------------------------
    def read(
        self,
        path: Path,
        learner_kind: str,
        dictionary_id: str,
        num_bins: int | None = None,
    ) -> ModelContents:
        """Read and check a model for this learner; ModelFileError for anything unusable.

        The reader (core._fileio) opens only a regular file (a FIFO or device would block),
        bounds size and nesting, and reports every failure as ModelFileError; anything else
        that escapes it still becomes one here, so an autoload can always move the file aside."""
        try:
            contents = load_model(path, dictionary_id, num_bins)
        except ModelFileError:
            raise
        except (CoreError, OSError, RecursionError, ValueError, MemoryError) as exc:
            raise ModelFileError(f'{path}: unreadable ({type(exc).__name__}: {exc})') from exc
        if contents.learner_kind != learner_kind:
            raise ModelFileError(
                f'it holds a {contents.learner_kind} model, this learner is {learner_kind}'
            )
        return contents

    def autoload(
        self, learner_kind: str, dictionary_id: str, num_bins: int | None = None
    ) -> AutoloadOutcome:
        """Read this learner's model file if there is one; a file that does not fit is
        moved aside (`refuse`) and the outcome says the learner starts fresh."""
        path = self.path(learner_kind, dictionary_id)
        try:
            info = os.lstat(path)
        except FileNotFoundError:
            return AutoloadOutcome('absent', path)
        except OSError as exc:
            return self.refuse(path, learner_kind, dictionary_id, f'cannot stat: {exc}')
        if stat.S_ISLNK(info.st_mode):
            try:
                target = f' to {os.readlink(path)}'
            except OSError:
                target = ''
            return self.refuse(
                path,
                learner_kind,
                dictionary_id,
                f'a symbolic link{target}, not a model file: a model is a regular file in '
                'its vehicle folder',
            )
        try:
            contents = self.read(path, learner_kind, dictionary_id, num_bins)
        except ModelFileError as exc:
            return self.refuse(path, learner_kind, dictionary_id, str(exc))
        return AutoloadOutcome('loaded', path, contents=contents)

    def model_for(
        self, learner_kind: str, dictionary_id: str, num_bins: int | None, autoload: bool
    ) -> AutoloadOutcome | None:
        """The model to continue with: one kept in memory because its save failed (newer
        than its file, `unsaved`), else the file's (`autoload`), else None (start fresh)."""
        path = self.path(learner_kind, dictionary_id)
        snapshot = self.unsaved.pop(path, None)
        if snapshot is not None:
            return AutoloadOutcome('loaded', path, contents=snapshot.contents(), unsaved=True)
        if not autoload:
            return None
        return self.autoload(learner_kind, dictionary_id, num_bins)

    def load_from(
        self,
        requested: str,
        learner_kind: str,
        dictionary_id: str | None,
        num_bins: int | None = None,
    ) -> tuple[Path, ModelContents]:
        """A load service call: the confined file and its checked contents (ModelFileError
        when there is no path, no dictionary yet, or the file does not fit)."""
        path = self.service_path(requested, learner_kind, dictionary_id)
        if dictionary_id is None:
            raise ModelFileError('no expected texton dictionary yet')
        return path, self.read(path, learner_kind, dictionary_id, num_bins)

    def refuse(
        self, path: Path, learner_kind: str, dictionary_id: str, reason: str
    ) -> AutoloadOutcome:
        """Move a model file that does not fit aside (never over an earlier refused file)
        and cap the refused files of its folder; the outcome describes it."""
        fits = f'a {learner_kind} model of texton dictionary {dictionary_id}'
        reason = reason.replace(f'{path}: ', '')
        try:
            kept = keep_refused(path, self.keep_refused)
        except OSError as exc:
            self._blocked.add(path)
            return AutoloadOutcome(
                'refused', path, f'{reason}; move aside failed: {exc}', None, fits
            )
        self._blocked.discard(path)
        return AutoloadOutcome('refused', path, reason, kept, fits)

    def is_blocked(self, path: Path) -> bool:
        """A refused file is still at `path` (could not be moved): do not write there."""
        return path in self._blocked

    # --- writing -----------------------------------------------------------------------
    def save(
        self,
        path: Path,
        learners: Mapping[str, Learner],
        dictionary_id: str,
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        """Write a model atomically; refuses to overwrite a refused file left in place."""
        if path in self._blocked:
            raise ModelFileError(
                f'{path} holds a refused model that could not be moved aside; not overwritten'
            )
        path.parent.mkdir(parents=True, exist_ok=True)
        save_model(path, learners, dictionary_id, metadata=metadata)

    def write(self, path: Path, snapshot: ModelSnapshot, keep_if_failed: bool = False) -> None:
        """Write a snapshot (`save`); when it fails and `keep_if_failed` (the learner is moving
        on to another model), the snapshot is kept in `unsaved` before the error goes on."""
        try:
            self.save(path, snapshot.learners, snapshot.dictionary_id, snapshot.metadata)
        except (CoreError, OSError):
            if keep_if_failed:
                self.unsaved[path] = snapshot
            raise
        self.unsaved.pop(path, None)

    def retry_unsaved(self) -> tuple[list[Path], list[tuple[Path, Exception]]]:
        """Write the kept models again: (the files written, the ones that failed again)."""
        written: list[Path] = []
        failed: list[tuple[Path, Exception]] = []
        for path, snapshot in list(self.unsaved.items()):
            try:
                self.write(path, snapshot)
            except (CoreError, OSError) as exc:
                failed.append((path, exc))
            else:
                written.append(path)
        return written, failed

    def save_as(
        self,
        requested: str,
        learner_kind: str,
        dictionary_id: str | None,
        snapshot: ModelSnapshot | None,
    ) -> Path:
        """A save service call: write the snapshot to the confined file (ModelFileError when
        the path leaves the directory or there is nothing learned to save)."""
        path = self.service_path(requested, learner_kind, dictionary_id)
        if snapshot is None:
            raise ModelFileError('nothing to save yet: no histograms received')
        self.write(path, snapshot)
        return path

    # --- cleaning ----------------------------------------------------------------------
    def clean_at_start(self) -> CleanupReport:
        """Remove temp files of interrupted saves and cap the refused files, in every folder
        this store writes to (other vehicles' folders are theirs to clean)."""
        report = CleanupReport()
        for folder in self.folders():
            report.temp_files += self.remove_interrupted_saves(folder)
            report.refused_files += self.cap_refused(folder)
        return report

    def remove_interrupted_saves(self, folder: Path) -> list[Path]:
        """Delete `.<name>.json.<random>.tmp` files older than `temp_min_age_s`."""
        removed: list[Path] = []
        now = time.time()  # compared with file modification times, not a timeout
        for entry in folder_entries(folder):
            if not _TEMP_NAME.match(entry.name) or not entry.is_file(follow_symlinks=False):
                continue
            try:
                if now - entry.stat(follow_symlinks=False).st_mtime < self.temp_min_age_s:
                    continue
                os.unlink(entry.path)
            except FileNotFoundError:
                continue  # its save finished or another cleaner was first
            removed.append(Path(entry.path))
        return removed

    def cap_refused(self, folder: Path) -> list[Path]:
        """Keep the newest `keep_refused` refused files of a folder, delete the older ones."""
        return cap_refused(folder, self.keep_refused)
