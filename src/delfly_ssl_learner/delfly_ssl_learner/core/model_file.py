"""Model files: one learner per region, self-describing, checksummed, written atomically.

Layout (JSON): format, format_version, learner, parameters, dictionary_id, num_bins,
regions {name: {array name: {dtype, shape, data(base64)}}}, metadata, sha256. Arrays are
plain little-endian float64 (no pickle). Loading builds new learners and returns them;
nothing in memory is touched unless the whole file is valid.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ._fileio import decode_array, encode_array, read_document, write_document_atomically
from .errors import ConfigurationError, CoreError, DictionaryMismatchError, ModelFileError
from .learners import LEARNER_KINDS, Learner, checked_parameters, make_learner

MODEL_FORMAT = 'delfly-ssl-model'
MODEL_FORMAT_VERSION = 1
# A bound, so a forged file cannot make us allocate gigabytes (the learner parameters' bounds
# are those of their table, core.learners.LEARNER_PARAMETERS).
MAX_BINS = 4_096


@dataclass
class ModelContents:
    """What a model file holds, with freshly built learners (one per region)."""

    learner_kind: str
    parameters: dict[str, Any]
    dictionary_id: str
    num_bins: int
    learners: dict[str, Learner]
    metadata: dict[str, Any] = field(default_factory=dict)


def save_model(
    path: str | os.PathLike[str],
    learners: Mapping[str, Learner],
    dictionary_id: str,
    metadata: Mapping[str, Any] | None = None,
) -> None:
    """Write the learners of every region to one model file, atomically."""
    if not learners:
        raise ModelFileError('nothing to save: no learners')
    if not isinstance(dictionary_id, str) or not dictionary_id:
        raise ModelFileError('a model needs the dictionary_id of its histograms')
    first = next(iter(learners.values()))
    for region, learner in learners.items():
        if learner.kind != first.kind or learner.parameters() != first.parameters():
            raise ModelFileError(f'region {region!r} has a different learner or parameters')
        if learner.num_bins != first.num_bins:
            raise ModelFileError(f'region {region!r} has a different number of bins')
    document = {
        'format': MODEL_FORMAT,
        'format_version': MODEL_FORMAT_VERSION,
        'learner': first.kind,
        'parameters': first.parameters(),
        'dictionary_id': dictionary_id,
        'num_bins': first.num_bins,
        'regions': {
            region: {
                name: encode_array(value.astype('<f8')) for name, value in learner.state().items()
            }
            for region, learner in learners.items()
        },
        'metadata': dict(metadata or {}),
    }
    try:
        write_document_atomically(path, document)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f'cannot serialise the model: {exc}') from exc


def _checked_parameters(kind: str, parameters: Any) -> dict[str, Any]:
    """The file's learner parameters, checked against the kind's table."""
    if not isinstance(parameters, dict):
        raise ModelFileError(f'parameters for {kind} must be an object')
    try:
        return checked_parameters(kind, parameters)
    except ConfigurationError as exc:
        raise ModelFileError(str(exc)) from exc


def load_model(
    path: str | os.PathLike[str],
    expected_dictionary_id: str | None = None,
    expected_num_bins: int | None = None,
) -> ModelContents:
    """Read and fully validate a model file; raises ModelFileError with the reason.

    DictionaryMismatchError (a ModelFileError) when the file was made with another
    dictionary than `expected_dictionary_id`.
    """
    document = read_document(path, MODEL_FORMAT, ModelFileError)
    version = document.get('format_version')
    if version != MODEL_FORMAT_VERSION:
        raise ModelFileError(
            f'{path}: model format version {version!r} is not supported '
            f'(this build reads {MODEL_FORMAT_VERSION})'
        )
    kind = document.get('learner')
    if kind not in LEARNER_KINDS:
        raise ModelFileError(f'{path}: unknown learner {kind!r}')
    dictionary_id = document.get('dictionary_id')
    if not isinstance(dictionary_id, str) or not dictionary_id:
        raise ModelFileError(f'{path}: no dictionary_id')
    if expected_dictionary_id is not None and dictionary_id != expected_dictionary_id:
        raise DictionaryMismatchError(
            f'{path}: model was learned with texton dictionary {dictionary_id}, '
            f'but dictionary {expected_dictionary_id} is in use'
        )
    num_bins = document.get('num_bins')
    if (
        not isinstance(num_bins, int)
        or isinstance(num_bins, bool)
        or not 1 <= num_bins <= MAX_BINS
    ):
        raise ModelFileError(f'{path}: num_bins must be an integer within 1..{MAX_BINS}')
    if expected_num_bins is not None and num_bins != expected_num_bins:
        raise DictionaryMismatchError(
            f'{path}: model has {num_bins} bins, histograms in use have {expected_num_bins}'
        )
    try:
        parameters = _checked_parameters(kind, document.get('parameters'))
    except ModelFileError as exc:
        raise ModelFileError(f'{path}: {exc}') from exc
    regions = document.get('regions')
    if not isinstance(regions, dict) or not regions:
        raise ModelFileError(f'{path}: no regions')
    metadata = document.get('metadata', {})
    if not isinstance(metadata, dict):
        raise ModelFileError(f'{path}: metadata must be an object')
    learners: dict[str, Learner] = {}
    for region, arrays in regions.items():
        if not isinstance(arrays, dict):
            raise ModelFileError(f'{path}: region {region!r} must map array names to arrays')
        try:
            state = {
                name: decode_array(value, ('<f8',), ModelFileError)
                for name, value in arrays.items()
            }
            learner = make_learner(kind, num_bins, **parameters)
            learner.load_state(state)
        except CoreError as exc:
            raise ModelFileError(f'{path}: region {region!r}: {exc}') from exc
        learners[region] = learner
    return ModelContents(kind, parameters, dictionary_id, num_bins, learners, metadata)


def control_characters(text: str) -> str | None:
    """Why a path with control characters is refused (None: it has none). A NUL cuts a path
    short on its way through C strings: `x\\0y.json` arrived as `x`."""
    bad = sorted({f'{ord(char):#04x}' for char in text if ord(char) < 32 or ord(char) == 127})
    return f'{text!r} contains control characters ({", ".join(bad)})' if bad else None


def confined_model_path(
    model_directory: str | os.PathLike[str],
    requested: str,
    default_name: str = 'model.json',
    *,
    follow_last: bool = True,
) -> Path:
    """Resolve a path inside `model_directory` (the learner's, or one vehicle's folder of it).

    Empty means `default_name`; relative paths are taken inside the directory; anything that
    resolves outside it (.., absolute elsewhere, symlinks out) is refused, so a service
    caller cannot read or overwrite arbitrary files; so is a path with control characters.
    With `follow_last` False only the folders are resolved: a symlink as the file itself is
    returned as it is (the store refuses it as a model file, rather than reading its target).
    """
    problem = control_characters(requested)
    if problem is not None:
        raise ModelFileError(problem)
    base = Path(model_directory).expanduser().resolve()
    joined = base / (requested or default_name)
    if follow_last:
        candidate = joined.resolve()
    elif joined.name in ('', '.', '..'):
        raise ModelFileError(f'{requested!r} names no file')
    else:
        candidate = joined.parent.resolve() / joined.name
    if candidate == base or base not in candidate.parents:
        raise ModelFileError(f'{requested!r} is outside the model directory {base}')
    return candidate
