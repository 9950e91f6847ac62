"""Model files: one learner per region, self-describing, checksummed, written atomically.

Layout (JSON): format, format_version, learner, parameters, dictionary_id, num_bins,
regions {name: {array name: {dtype, shape, data(base64)}}}, metadata, sha256. Arrays are
plain little-endian float64 (no pickle). Loading builds new learners and returns them;
nothing in memory is touched unless the whole file is valid.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ._fileio import decode_array, encode_array, read_document, write_document_atomically
from .errors import CoreError, DictionaryMismatchError, ModelFileError
from .learners import LEARNER_KINDS, MERGE_RULES, PAIRINGS, Learner, make_learner

MODEL_FORMAT = 'delfly-ssl-model'
MODEL_FORMAT_VERSION = 1
# Bounds on parameters read from a file, so a forged file cannot make us allocate gigabytes.
MAX_CAPACITY = 200_000
MAX_K = 1_000
MAX_BINS = 4_096
MAX_LABEL_WEIGHT = 1e6
ALLOWED_PARAMETERS = {
    'widrow_hoff': {'learning_rate'},
    'knn': {'k'},
    'knn_fifo': {'k', 'capacity'},
    'knn_clustered': {'k', 'capacity', 'label_weight', 'merge', 'pairing'},
}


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
    if not isinstance(parameters, dict) or set(parameters) - ALLOWED_PARAMETERS[kind]:
        raise ModelFileError(
            f'parameters for {kind} must be a subset of {sorted(ALLOWED_PARAMETERS[kind])}'
        )
    checked: dict[str, Any] = {}
    for name, value in parameters.items():
        if name == 'learning_rate':
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ModelFileError('learning_rate must be a number')
            if not (math.isfinite(value) and 0 < value <= 1):
                raise ModelFileError(f'learning_rate {value} outside (0, 1]')
            checked[name] = float(value)
        elif name == 'label_weight':
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ModelFileError('label_weight must be a number')
            if not (math.isfinite(value) and 0 <= value <= MAX_LABEL_WEIGHT):
                raise ModelFileError(f'label_weight {value} outside [0, {MAX_LABEL_WEIGHT}]')
            checked[name] = float(value)
        elif name in ('merge', 'pairing'):
            allowed = MERGE_RULES if name == 'merge' else PAIRINGS
            if value not in allowed:
                raise ModelFileError(f'{name} must be one of {allowed}, got {value!r}')
            checked[name] = value
        else:
            limit = MAX_K if name == 'k' else MAX_CAPACITY
            if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= limit:
                raise ModelFileError(f'{name} must be an integer within 1..{limit}')
            checked[name] = value
    return checked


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


def confined_model_path(
    model_directory: str | os.PathLike[str], requested: str, default_name: str = 'model.json'
) -> Path:
    """Resolve a save/load service path inside the configured model directory.

    Empty means the configured file; relative paths are taken inside the directory;
    anything that resolves outside it (.., absolute elsewhere, symlinks out) is refused,
    so a service caller cannot read or overwrite arbitrary files.
    """
    base = Path(model_directory).expanduser().resolve()
    candidate = (base / (requested or default_name)).resolve()
    if candidate == base or base not in candidate.parents:
        raise ModelFileError(f'{requested!r} is outside the model directory {base}')
    return candidate
