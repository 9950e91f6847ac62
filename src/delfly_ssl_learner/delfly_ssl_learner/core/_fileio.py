"""Shared helpers for the JSON-based dictionary and model files (atomic, checksummed)."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

# A model of k-NN with all points after hours of flight stays well below this; anything
# larger is refused instead of being read into memory.
MAX_FILE_BYTES = 256 * 1024 * 1024

CHECKSUM_FIELD = 'sha256'


def encode_array(array: np.ndarray) -> dict[str, Any]:
    """Encode an array as dtype, shape and base64 little-endian bytes (no pickle)."""
    array = np.ascontiguousarray(array)
    dtype = array.dtype.newbyteorder('<')
    return {
        'dtype': dtype.str,
        'shape': list(array.shape),
        'data': base64.b64encode(array.astype(dtype, copy=False).tobytes()).decode('ascii'),
    }


def decode_array(obj: Any, allowed_dtypes: tuple[str, ...], error: type[Exception]) -> np.ndarray:
    """Decode an array written by encode_array, checking dtype and size before trusting it."""
    if not isinstance(obj, dict) or set(obj) != {'dtype', 'shape', 'data'}:
        raise error('array entry must have exactly dtype, shape and data')
    dtype_str, shape, data = obj['dtype'], obj['shape'], obj['data']
    if dtype_str not in allowed_dtypes:
        raise error(f'array dtype {dtype_str!r} not allowed (expected one of {allowed_dtypes})')
    if not isinstance(shape, list) or not all(
        isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape
    ):
        raise error('array shape must be a list of non-negative integers')
    if not isinstance(data, str):
        raise error('array data must be a base64 string')
    try:
        raw = base64.b64decode(data.encode('ascii'), validate=True)
    except (ValueError, UnicodeEncodeError) as exc:
        raise error(f'array data is not valid base64: {exc}') from exc
    dtype = np.dtype(dtype_str)
    expected = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if len(raw) != expected:
        raise error(f'array data has {len(raw)} bytes, shape {shape} needs {expected}')
    return np.frombuffer(raw, dtype=dtype).reshape(shape).astype(dtype.newbyteorder('='))


def canonical_bytes(document: dict[str, Any]) -> bytes:
    """Serialise a document deterministically so its checksum does not depend on key order."""
    return json.dumps(document, sort_keys=True, separators=(',', ':'), allow_nan=False).encode()


def document_checksum(document: dict[str, Any]) -> str:
    """SHA-256 of a document without its checksum field."""
    body = {key: value for key, value in document.items() if key != CHECKSUM_FIELD}
    return hashlib.sha256(canonical_bytes(body)).hexdigest()


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_document_atomically(path: str | os.PathLike[str], document: dict[str, Any]) -> None:
    """Write a checksummed JSON document via temp file + fsync + rename.

    A reader (or a restart after a crash) sees either the old file or the complete new one.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    signed = dict(document)
    signed[CHECKSUM_FIELD] = document_checksum(document)
    payload = json.dumps(signed, sort_keys=True, indent=1, allow_nan=False).encode() + b'\n'
    fd, tmp_name = tempfile.mkstemp(prefix=f'.{target.name}.', suffix='.tmp', dir=target.parent)
    try:
        with os.fdopen(fd, 'wb') as handle:
            # mkstemp makes the file private (0600); give it the mode a plain open() would.
            os.fchmod(handle.fileno(), 0o666 & ~_current_umask())
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        try:
            os.unlink(tmp_name)
        except FileNotFoundError:
            pass
        raise
    try:
        dir_fd = os.open(target.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def read_document(
    path: str | os.PathLike[str], expected_format: str, error: type[Exception]
) -> dict[str, Any]:
    """Read and verify a checksummed JSON document; raise `error` with a clear reason."""
    target = Path(path)
    try:
        size = target.stat().st_size
        if size > MAX_FILE_BYTES:
            raise error(f'{target}: {size} bytes is larger than the limit of {MAX_FILE_BYTES}')
        raw = target.read_bytes()
    except OSError as exc:
        raise error(f'{target}: cannot read: {exc.strerror or exc}') from exc
    try:
        document = json.loads(raw.decode('utf-8'))
    except UnicodeDecodeError as exc:
        raise error(f'{target}: not a text file ({exc.reason})') from exc
    except json.JSONDecodeError as exc:
        raise error(f'{target}: truncated or not JSON ({exc.msg} at byte {exc.pos})') from exc
    if not isinstance(document, dict):
        raise error(f'{target}: top level must be an object')
    if document.get('format') != expected_format:
        raise error(
            f'{target}: format is {document.get("format")!r}, expected {expected_format!r}'
        )
    stored = document.get(CHECKSUM_FIELD)
    if not isinstance(stored, str):
        raise error(f'{target}: no checksum')
    try:
        actual = document_checksum(document)
    except ValueError as exc:
        raise error(f'{target}: contains non-finite numbers: {exc}') from exc
    if stored != actual:
        raise error(f'{target}: checksum mismatch (file edited, forged or damaged)')
    return document
