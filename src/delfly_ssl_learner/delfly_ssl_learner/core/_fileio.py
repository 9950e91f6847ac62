"""Shared helpers for the JSON-based dictionary and model files (atomic, checksummed), and
the one way a file that was refused is kept aside (models and in-flight dictionaries alike)."""

from __future__ import annotations

import base64
import datetime as dt
import errno
import hashlib
import json
import math
import os
import re
import stat
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

# The largest model a flight can make, with margin (bench/bench_files.py measures it, the
# sizes are in bench/README.md): k-NN with all points, R = 48 bins, 3 regions, every frame
# of one hour at 10 Hz labelled. Anything larger is refused before a byte of it is read.
MAX_FILE_BYTES = 64 * 1024 * 1024
# Model and dictionary documents nest 5 deep; a deeper file is refused before parsing, so
# a crafted `[[[[...` cannot reach the parser's recursion limit.
MAX_JSON_DEPTH = 32

CHECKSUM_FIELD = 'sha256'
# A refused file is kept as `<name>.refused-<UTC time>`, the newest KEEP_REFUSED of a folder.
REFUSED_MARK = '.refused-'
KEEP_REFUSED = 5
# Arrays in these files are 1-4 dimensional; bounds so a forged shape is an error, not an
# OverflowError in numpy.
MAX_ARRAY_DIMS = 8
MAX_ARRAY_DIM = 2**31 - 1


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
    if (
        not isinstance(shape, list)
        or len(shape) > MAX_ARRAY_DIMS
        or not all(
            isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= MAX_ARRAY_DIM
            for n in shape
        )
    ):
        raise error(
            f'array shape must be a list of at most {MAX_ARRAY_DIMS} integers '
            f'within 0..{MAX_ARRAY_DIM}'
        )
    if not isinstance(data, str):
        raise error('array data must be a base64 string')
    try:
        raw = base64.b64decode(data.encode('ascii'), validate=True)
    except (ValueError, UnicodeEncodeError) as exc:
        raise error(f'array data is not valid base64: {exc}') from exc
    dtype = np.dtype(dtype_str)
    expected = math.prod(shape) * dtype.itemsize  # Python ints: no overflow on a forged shape
    if len(raw) != expected:
        raise error(f'array data has {len(raw)} bytes, shape {shape} needs {expected}')
    return np.frombuffer(raw, dtype=dtype).reshape(shape).astype(dtype.newbyteorder('='))


def canonical_bytes(document: dict[str, Any]) -> bytes:
    """Serialise a document deterministically so its checksum does not depend on key order."""
    return json.dumps(document, sort_keys=True, separators=(',', ':'), allow_nan=False).encode()


def document_checksum(document: dict[str, Any]) -> str:
    """SHA-256 of a document without its checksum field (the bytes of canonical_bytes).

    Hashed piece by piece as the encoder makes them, so checking a large model does not
    hold a second serialised copy of it in memory.
    """
    body = {key: value for key, value in document.items() if key != CHECKSUM_FIELD}
    encoder = json.JSONEncoder(sort_keys=True, separators=(',', ':'), allow_nan=False)
    digest = hashlib.sha256()
    for piece in encoder.iterencode(body):
        digest.update(piece.encode())
    return digest.hexdigest()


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


def _read_regular_file(target: Path, limit: int, error: type[Exception]) -> bytes:
    """The bytes of a regular file of at most `limit` bytes, never blocking on a FIFO.

    O_NONBLOCK makes opening a FIFO (or a device that would wait) return at once, and fstat
    on the opened descriptor refuses anything but a regular file before a byte is read, so
    the check cannot race with a file swapped in between a stat and the open.
    """
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, 'O_CLOEXEC', 0)
    try:
        fd = os.open(target, flags)
    except OSError as exc:
        raise error(f'{target}: cannot read: {exc.strerror or exc}') from exc
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(f'{target}: not a regular file ({_file_kind(info.st_mode)}); refused')
        if info.st_size > limit:
            raise error(f'{target}: {info.st_size} bytes is larger than the limit of {limit}')
        parts = []
        total = 0
        while True:  # bounded even if the file grows after the fstat
            part = os.read(fd, min(1 << 20, limit + 1 - total))
            if not part:
                break
            parts.append(part)
            total += len(part)
            if total > limit:
                raise error(f'{target}: grew beyond the limit of {limit} bytes while read')
        return b''.join(parts)
    except OSError as exc:
        raise error(f'{target}: cannot read: {exc.strerror or exc}') from exc
    finally:
        os.close(fd)


def _file_kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, 'a directory'),
        (stat.S_ISFIFO, 'a FIFO'),
        (stat.S_ISCHR, 'a character device'),
        (stat.S_ISBLK, 'a block device'),
        (stat.S_ISSOCK, 'a socket'),
    ):
        if test(mode):
            return name
    return 'not a plain file'


# Strings are skipped as a whole (the unrolled form needs no backtracking stack), so only
# brackets outside strings count towards the depth.
_JSON_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)
_DEPTH_BLOCK = 1 << 20


def json_depth(text: str) -> int:
    """Deepest nesting of [ and { outside strings (unbalanced input gives a bound too)."""
    structure = _JSON_STRING.sub('', text).encode('ascii', 'replace')
    depth = 0
    deepest = 0
    for start in range(0, len(structure), _DEPTH_BLOCK):  # bounded memory for any size
        block = np.frombuffer(
            structure, np.uint8, min(_DEPTH_BLOCK, len(structure) - start), start
        )
        steps = (
            (block == ord('[')).astype(np.int32)
            + (block == ord('{'))
            - (block == ord(']'))
            - (block == ord('}'))
        )
        if not steps.any():
            continue
        running = np.cumsum(steps, dtype=np.int64) + depth
        deepest = max(deepest, int(running.max()))
        depth = int(running[-1])
    return deepest


def read_document(
    path: str | os.PathLike[str],
    expected_format: str,
    error: type[Exception],
    max_bytes: int = MAX_FILE_BYTES,
) -> dict[str, Any]:
    """Read and verify a checksummed JSON document; raise `error` with a clear reason.

    Every way a file can be wrong (not a regular file, too large, not UTF-8, not JSON,
    nested deeper than MAX_JSON_DEPTH, wrong format, checksum) raises `error`, never a
    RecursionError, a MemoryError from an oversized file or a hang on a FIFO.
    """
    target = Path(path)
    raw = _read_regular_file(target, max_bytes, error)
    try:
        text = raw.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise error(f'{target}: not a text file ({exc.reason})') from exc
    del raw  # keep one copy of the file in memory, not two
    depth = json_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise error(f'{target}: nested {depth} deep, more than the limit of {MAX_JSON_DEPTH}')
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f'{target}: truncated or not JSON ({exc.msg} at byte {exc.pos})') from exc
    except RecursionError as exc:  # the depth check bounds it; kept as a last guard
        raise error(f'{target}: nested too deep to parse') from exc
    del text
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


# --- refused files ------------------------------------------------------------------------------


def keep_refused(path: Path, keep: int = KEEP_REFUSED) -> Path:
    """Move a refused file aside as `<name>.refused-<UTC time>` (never over an earlier one,
    so whatever it held can still be looked at) and keep only the newest `keep` refused
    files of its folder; returns where it went. OSError when it cannot be moved."""
    kept = _move_aside(path)
    cap_refused(path.parent, keep)
    return kept


def _move_aside(path: Path) -> Path:
    stamp = dt.datetime.now(dt.UTC).strftime('%Y%m%dT%H%M%S%fZ')
    for attempt in range(100):
        suffix = f'{stamp}-{attempt}' if attempt else stamp
        kept = path.with_name(f'{path.name}{REFUSED_MARK}{suffix}')
        try:
            os.link(path, kept, follow_symlinks=False)  # fails if `kept` exists
        except FileExistsError:
            continue
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
                raise
            if kept.exists() or kept.is_symlink():
                continue
            os.rename(path, kept)  # a file system without hard links
            return kept
        os.unlink(path)
        return kept
    raise FileExistsError(errno.EEXIST, 'no free name to keep the refused file', str(path))


def cap_refused(folder: Path, keep: int = KEEP_REFUSED) -> list[Path]:
    """Keep the newest `keep` refused files of a folder, delete the older ones; returns the
    ones deleted."""
    refused = [
        entry
        for entry in folder_entries(folder)
        if REFUSED_MARK in entry.name
        and (entry.is_file(follow_symlinks=False) or entry.is_symlink())
    ]
    # The UTC time in the name orders them (older `-YYYYmmdd-HHMMSS` names sort first).
    refused.sort(key=lambda entry: (entry.name.rsplit(REFUSED_MARK, 1)[1], entry.name))
    removed: list[Path] = []
    for entry in refused[: max(0, len(refused) - keep)]:
        try:
            os.unlink(entry.path)
        except FileNotFoundError:
            continue
        removed.append(Path(entry.path))
    return removed


def folder_entries(folder: Path) -> list[os.DirEntry[str]]:
    """The entries of a folder (none when it does not exist)."""
    try:
        with os.scandir(folder) as entries:
            return list(entries)
    except (FileNotFoundError, NotADirectoryError):
        return []
