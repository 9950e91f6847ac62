"""Texton dictionaries: learning, fingerprinting, files, and the `learn textons` command.

A texton is a small RGB patch; a dictionary of R textons turns an image into a histogram
of which texton each sampled patch resembles most (paper §III-A.1). Dictionaries are
learned off-line from images by competitive (winner-take-all) learning with a decaying
learning rate, as the DelFly group's tools do, or by k-means.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from delfly_runtime.fields import described

from ._fileio import (
    decode_array,
    encode_array,
    keep_refused,
    read_document,
    write_document_atomically,
)
from .errors import DictionaryError, ImageEncodingError, ImageError
from .model_store import vehicle_name

DICTIONARY_FORMAT = 'delfly-ssl-textons'
DICTIONARY_FORMAT_VERSION = 1
# R: the paper's 24 (also the camera board's) lose the distance in rooms with low-contrast
# walls (one texton at every distance); 48 measured best across the choosing rooms, clean and
# troubled (docs/defaults.md). The paper's value stays a preset (--paper-defaults).
PAPER_NUM_TEXTONS = 24
DEFAULT_NUM_TEXTONS = 48
DEFAULT_PATCH_SIZE = 5
# What a dictionary may be, wherever one comes from (a file, an announcement, the in-flight
# settings): one texton gives one-bin histograms (nothing to learn from), and a dictionary of
# 2,000,000 textons (a 96 MB announcement) cost the learner 451 MB and 20 s. 256 textons of
# 16 x 16 pixels are 786 KB of texton values; the paper's are 24 of 5 x 5.
MIN_TEXTONS, MAX_TEXTONS = 2, 256
MIN_PATCH_SIZE, MAX_PATCH_SIZE = 2, 16


def dictionary_size_problem(num_textons: int, patch_size: int) -> str | None:
    """Why a dictionary of this many textons of this size is refused (None: it is not)."""
    if not MIN_TEXTONS <= num_textons <= MAX_TEXTONS:
        return f'{num_textons} textons: a dictionary has {MIN_TEXTONS} to {MAX_TEXTONS}'
    if not MIN_PATCH_SIZE <= patch_size <= MAX_PATCH_SIZE:
        return (
            f'textons of {patch_size}x{patch_size} pixels: {MIN_PATCH_SIZE}x{MIN_PATCH_SIZE} '
            f'to {MAX_PATCH_SIZE}x{MAX_PATCH_SIZE}'
        )
    return None


# How patches are normalised before they are learned into textons and matched with them. A
# real camera's gain drifts and steps (auto-exposure, a light switched), its light is uneven
# and coloured: raw RGB patches of one wall then match other textons under another light.
NORMALISATIONS = (
    'none',
    'patch_gain',
    'patch_contrast',
    'grey_world',
    'grey_world_patch_gain',
    'white_balance',
    'white_balance_patch_gain',
    'frame_gain',
    'frame_gain_balance',
    'running_balance',
    'running_balance_patch_gain',
)
# Normalisations whose gains follow the light from image to image (a running estimate), and
# those whose gains are each image's own (nothing carried from one image to the next).
FOLLOWING_NORMALISATIONS = ('frame_gain_balance', 'running_balance', 'running_balance_patch_gain')
PER_IMAGE_NORMALISATIONS = ('grey_world', 'grey_world_patch_gain', 'frame_gain')
# The defaults' normalisation: raw RGB, as the paper. white_balance keeps the clean figures
# and is the only one that holds up under another light, but a balance set from a flight's
# first seconds depends on what they saw, and a held-out flight of the same room then
# transfers worse (docs/defaults.md).
DEFAULT_NORMALISATION = 'none'
NORMALISATION_DESCRIPTION = (
    'how patches are normalised before texton learning and matching: none (raw RGB, as the '
    "paper and the camera board); patch_gain (each patch's mean brightness to 100: a gain, a "
    'drift, a gradient do not change it); patch_contrast (each patch to mean 128 and a fixed '
    "contrast: gain and offset); grey_world (each image's colour channels to mean 100: a "
    'global gain and the colour of the light); white_balance (the colour channels to mean 100 '
    "by the mean of a flight's first 30 s of images, then held, as a camera's white balance: "
    "the light's colour and level without the content of one view); grey_world_patch_gain, "
    'white_balance_patch_gain (both); frame_gain (one gain per image, its geometric-mean '
    'brightness to 100: a global gain, drift or step is removed exactly, colour is kept); '
    'frame_gain_balance (frame_gain and a colour balance that follows the light: the running '
    "mean of the images' log chromaticity, time constant 2 min, divided out); running_balance "
    '(each colour channel by the running mean of its log level, time constant 2 min: the '
    "light followed, one view's brightness kept); running_balance_patch_gain (both: the "
    "light's colour followed, each patch's brightness to 100). The dictionary file records "
    'it; a dictionary is only used with its own'
)
NORMALISED_MEAN = 100.0  # grey level a normalised patch's (or image channel's) mean goes to
WHITE_BALANCE_FRAMES = 300  # images the white balance is set from, then held (30 s at 10 Hz)
# Time constant of the following balances (frame_gain_balance, running_balance), in images:
# long enough to average the content of many views (2 min at 10 Hz: it measured better than
# 30 s, docs/defaults.md), short enough to follow a new light within minutes. The first
# images are averaged with equal weights (1/n).
BALANCE_TIME_CONSTANT_FRAMES = 1200
CONTRAST_SCALE = 32.0  # grey levels per standard deviation of a contrast-normalised patch
# A patch's standard deviation counts as at least this share of its mean (plus one grey
# level), so a plain wall's sensor noise is not stretched into texture (gain-invariant).
CONTRAST_FLOOR = 0.04


def compute_dictionary_id(textons: np.ndarray) -> str:
    """Fingerprint of a dictionary: the same textons give the same id on every machine."""
    canonical = np.ascontiguousarray(textons, dtype='<f4')
    digest = hashlib.sha256()
    digest.update(f'{DICTIONARY_FORMAT}-v{DICTIONARY_FORMAT_VERSION}:'.encode())
    digest.update(repr(tuple(canonical.shape)).encode())
    digest.update(canonical.tobytes())
    return digest.hexdigest()[:16]


def check_normalisation(normalisation: str) -> str:
    """The normalisation if it is one of NORMALISATIONS; DictionaryError otherwise."""
    if normalisation not in NORMALISATIONS:
        raise DictionaryError(
            f'unknown patch normalisation {normalisation!r} (one of {", ".join(NORMALISATIONS)})'
        )
    return normalisation


def image_channel_means(images: np.ndarray) -> np.ndarray:
    """(..., 3) mean of each colour channel of (..., H, W, 3) uint8 images (grey_world).

    Summed as exact integers, channel by channel (a strided float reduction over the pixels
    is many times slower), so one image alone and in a block of images give the same means.
    """
    array = np.asarray(images)
    flat = array.reshape(*array.shape[:-3], -1, 3)
    sums = np.stack(
        [flat[..., channel].sum(axis=-1, dtype=np.uint64) for channel in range(3)], axis=-1
    )
    means: np.ndarray = sums / float(flat.shape[-2])
    return means


def uses_colour_gains(normalisation: str) -> bool:
    """Whether a normalisation scales the colour channels by per-image gains (ColourGains)."""
    return normalisation.startswith(('grey_world', 'white_balance', 'frame_gain')) or (
        normalisation in FOLLOWING_NORMALISATIONS
    )


class ColourGains:
    """The per-image channel gains of a normalisation, from each image's channel means.

    grey_world: the image's own means to NORMALISED_MEAN. white_balance: the mean of the
    channel means of the flight's first WHITE_BALANCE_FRAMES images (30 s at 10 Hz), then
    held (`locked`), as a camera's white balance set once for the light of the room: the
    light's colour and level, not one view's content, and no drift afterwards. frame_gain:
    one gain for the three channels, the image's geometric-mean level to NORMALISED_MEAN.
    frame_gain_balance: that gain, and the running mean of the images' log chromaticity (log
    channel mean less the mean of the three) divided out; running_balance: each channel by
    the running mean of its log level. The running means (FOLLOWING_NORMALISATIONS) weigh an
    image 1/n for the first `frames` images, then 1/`frames` (an exponential mean with a time
    constant of `frames` images): a constant light's colour is a constant in the log domain
    and cancels exactly once seen, a new one is followed within a few time constants, and one
    view's colour moves the balance by 1/`frames` of itself. Images must come in time order;
    a block of images gives the same gains as the same images one by one.
    """

    def __init__(self, normalisation: str, frames: int | None = None) -> None:
        check_normalisation(normalisation)
        following = normalisation in FOLLOWING_NORMALISATIONS
        if frames is None:
            frames = BALANCE_TIME_CONSTANT_FRAMES if following else WHITE_BALANCE_FRAMES
        if frames < 1:
            raise DictionaryError(f'white balance frames must be >= 1, got {frames}')
        self.normalisation = normalisation
        self.frames = frames
        self.following = following
        self.reset()

    @property
    def active(self) -> bool:
        """Whether images get gains at all."""
        return uses_colour_gains(self.normalisation)

    @property
    def locked(self) -> bool:
        """Whether the white balance is held (no image changes it any more); only a
        white_balance is ever held, a following balance follows every image."""
        if not self.normalisation.startswith('white_balance'):
            return False
        return self._locked or self.count >= self.frames

    def reset(self) -> None:
        """Forget the light seen so far (a new flight, a restarted collection)."""
        self.means: np.ndarray | None = None  # following: the running log means
        self.count = 0
        self._locked = False

    def lock(self) -> None:
        """Hold the white balance as it is (the in-flight dictionary was learned with it);
        a following balance is not held."""
        self._locked = True

    def seed(self, other: ColourGains) -> None:
        """Go on from another's white balance (and hold it if that one is held)."""
        self.means = None if other.means is None else other.means.copy()
        self.count = other.count
        self._locked = other._locked

    def current(self) -> np.ndarray:
        """(3,) gains of the balance as it stands (all ones before any image; for
        frame_gain_balance the balance's colour alone, at the level it leaves)."""
        if self.following:
            logs = np.full(3, math.log(NORMALISED_MEAN)) if self.means is None else self.means
            if self.normalisation == 'frame_gain_balance':
                logs = logs + math.log(NORMALISED_MEAN)
            return self._gains(np.exp(logs))
        means = np.full(3, NORMALISED_MEAN) if self.means is None else self.means
        return self._gains(means)

    def of(self, channel_means: np.ndarray) -> np.ndarray:
        """(3,) gains of one image, or (F, 3) of F images in order, from their channel means
        (for white_balance and the following balances: the balance after each image)."""
        means = np.asarray(channel_means, dtype=np.float64)
        if self.following or self.normalisation == 'frame_gain':
            return self._follow(means)
        if self.normalisation.startswith('white_balance'):
            rows = means.reshape(-1, 3)
            balance = np.empty_like(rows)
            for index, row in enumerate(rows):
                if not self.locked:
                    self.count += 1
                    if self.means is None:
                        self.means = row.copy()
                    else:
                        self.means = self.means + (row - self.means) / self.count
                assert self.means is not None
                balance[index] = self.means
            means = balance.reshape(means.shape)
        return self._gains(means)

    def _follow(self, means: np.ndarray) -> np.ndarray:
        """Gains of frame_gain and the following balances, image by image in order."""
        logs = np.log(np.maximum(means.reshape(-1, 3), 1.0))
        level = logs.mean(axis=1, keepdims=True)  # log of the geometric-mean level
        if self.normalisation == 'frame_gain':
            return self._gains(np.exp(np.repeat(level, 3, axis=1)).reshape(means.shape))
        seen = logs - level if self.normalisation == 'frame_gain_balance' else logs
        balance = np.empty_like(seen)
        for index, row in enumerate(seen):
            self.count += 1
            if self.means is None:
                self.means = row.copy()
            else:
                weight = 1.0 / min(self.count, self.frames)
                self.means = self.means + weight * (row - self.means)
            balance[index] = self.means
        if self.normalisation == 'frame_gain_balance':
            balance = balance + level
        return self._gains(np.exp(balance).reshape(means.shape))

    @staticmethod
    def _gains(means: np.ndarray) -> np.ndarray:
        gains: np.ndarray = (NORMALISED_MEAN / np.maximum(means, 1.0)).astype(np.float32)
        return gains


def normalise_collected(
    blocks: Sequence[np.ndarray], means: Sequence[np.ndarray], colour: ColourGains
) -> np.ndarray:
    """Patches collected image by image (`blocks`, raw (n_i, p*p*3) rows, and each image's
    channel means), normalised as textons are learned: grey_world, frame_gain and the
    following balances by each image's gains in turn (`colour` a fresh one, replayed over
    `means` from the first image: each image gets the gains it had when it was seen),
    white_balance by the balance after the last image (`colour`, fed with `means` already
    when given a balance that ran over them), the rest patch by patch. Returns a new array."""
    normalisation = colour.normalisation
    patches = np.concatenate(blocks).astype(np.float32)
    if normalisation == 'none':
        return patches
    if normalisation in PER_IMAGE_NORMALISATIONS or colour.following:
        start = 0
        for block, image_means in zip(blocks, means, strict=True):
            stop = start + block.shape[0]
            normalise_patches(patches[start:stop], normalisation, colour.of(image_means))
            start = stop
        return patches
    gains = colour.current() if normalisation.startswith('white_balance') else None
    return normalise_patches(patches, normalisation, gains)


def normalise_patches(
    patches: np.ndarray, normalisation: str, gains: np.ndarray | None = None
) -> np.ndarray:
    """Patches (..., P, p*p*3) float32 in (y, x, channel) order, normalised in place.

    gains: (..., 3) the image's channel gains (one image per leading index; ColourGains),
    needed by the grey_world and white_balance modes. Every operation is per patch or per
    image and elementwise, so a frame normalised alone and in a block of frames gives the
    same values bit for bit. Values stay within 0..255, the range of textons.
    """
    if normalisation == 'none':
        return patches
    check_normalisation(normalisation)
    values = patches.shape[-1]
    if uses_colour_gains(normalisation):
        if gains is None:
            raise DictionaryError(f'{normalisation} needs the image channel gains')
        grouped = patches.reshape(*patches.shape[:-1], values // 3, 3)
        grouped *= np.asarray(gains, dtype=np.float32)[..., None, None, :]
    if normalisation.endswith('patch_gain'):
        total = patches.sum(axis=-1, keepdims=True)
        patches *= np.float32(NORMALISED_MEAN * values) / np.maximum(total, np.float32(values))
    elif normalisation == 'patch_contrast':
        mean = patches.sum(axis=-1, keepdims=True) / np.float32(values)
        patches -= mean
        spread = np.sqrt(np.square(patches).sum(axis=-1, keepdims=True) / np.float32(values))
        floor = np.float32(CONTRAST_FLOOR) * mean + np.float32(1.0)
        patches *= np.float32(CONTRAST_SCALE) / np.maximum(spread, floor)
        patches += np.float32(128.0)
        np.maximum(patches, np.float32(0.0), out=patches)
    np.minimum(patches, np.float32(255.0), out=patches)  # never below 0 but for contrast
    return patches


@dataclass(frozen=True)
class TextonDictionary:
    """R textons of patch_size×patch_size RGB pixels (values 0..255) and their fingerprint,
    and the normalisation of the patches they were learned from (and must be matched with).

    The fingerprint is of the textons alone (a learner checks an announcement by recomputing
    it from the textons); textons learned from differently normalised patches differ anyway,
    and an extractor refuses a dictionary of another normalisation than it is set to."""

    textons: np.ndarray  # (R, patch, patch, 3) float32
    method: str = 'unknown'
    parameters: dict[str, Any] = field(default_factory=dict)
    normalisation: str = 'none'

    def __post_init__(self) -> None:
        check_normalisation(self.normalisation)
        textons = np.asarray(self.textons, dtype=np.float32)
        if textons.ndim != 4 or textons.shape[3] != 3 or textons.shape[1] != textons.shape[2]:
            raise DictionaryError(
                f'textons must have shape (R, p, p, 3), got {tuple(np.shape(self.textons))}'
            )
        if textons.shape[0] < 1 or textons.shape[1] < 1:
            raise DictionaryError('a dictionary needs at least one texton of at least 1×1 pixels')
        if not np.all(np.isfinite(textons)) or textons.min() < 0 or textons.max() > 255:
            raise DictionaryError('texton values must be finite and within 0..255')
        textons = textons.copy()
        textons.setflags(write=False)
        object.__setattr__(self, 'textons', textons)

    @property
    def num_textons(self) -> int:
        """R, the number of histogram bins this dictionary produces."""
        return int(self.textons.shape[0])

    @property
    def patch_size(self) -> int:
        """Side length of a texton in pixels."""
        return int(self.textons.shape[1])

    @property
    def dictionary_id(self) -> str:
        """Fingerprint carried in every histogram message and model file."""
        return compute_dictionary_id(self.textons)

    def flat(self) -> np.ndarray:
        """Textons as (R, p*p*3) rows in row-major (y, x, channel) order."""
        return self.textons.reshape(self.num_textons, -1)


def save_dictionary(dictionary: TextonDictionary, path: str | os.PathLike[str]) -> None:
    """Write a versioned, checksummed dictionary file atomically."""
    document = {
        'format': DICTIONARY_FORMAT,
        'format_version': DICTIONARY_FORMAT_VERSION,
        'dictionary_id': dictionary.dictionary_id,
        'num_textons': dictionary.num_textons,
        'patch_size': dictionary.patch_size,
        'channels': 'rgb',
        'method': dictionary.method,
        'normalisation': dictionary.normalisation,
        'parameters': dictionary.parameters,
        'textons': encode_array(dictionary.textons.astype('<f4')),
    }
    write_document_atomically(path, document)


def load_dictionary(path: str | os.PathLike[str]) -> TextonDictionary:
    """Read a dictionary file, refusing damaged, forged or inconsistent ones."""
    document = read_document(path, DICTIONARY_FORMAT, DictionaryError)
    if document.get('format_version') != DICTIONARY_FORMAT_VERSION:
        raise DictionaryError(
            f'{path}: dictionary format version {document.get("format_version")!r} '
            f'is not supported (this build reads {DICTIONARY_FORMAT_VERSION})'
        )
    textons = decode_array(document.get('textons'), ('<f4',), DictionaryError)
    parameters = document.get('parameters', {})
    if not isinstance(parameters, dict):
        raise DictionaryError(f'{path}: parameters must be an object')
    normalisation = document.get('normalisation', 'none')  # files before it: raw patches
    if not isinstance(normalisation, str):
        raise DictionaryError(f'{path}: normalisation must be a string')
    try:
        dictionary = TextonDictionary(
            textons=textons,
            method=str(document.get('method', 'unknown')),
            parameters=parameters,
            normalisation=normalisation,
        )
    except DictionaryError as exc:
        raise DictionaryError(f'{path}: {exc}') from exc
    if dictionary.dictionary_id != document.get('dictionary_id'):
        raise DictionaryError(f'{path}: stored dictionary_id does not match its textons')
    if document.get('num_textons') != dictionary.num_textons:
        raise DictionaryError(f'{path}: num_textons does not match the texton array')
    problem = dictionary_size_problem(dictionary.num_textons, dictionary.patch_size)
    if problem is not None:
        raise DictionaryError(f'{path}: {problem}')
    return dictionary


def sample_patches(
    images: Iterable[np.ndarray],
    patch_size: int,
    patches_per_image: int,
    rng: np.random.Generator,
    normalisation: str = 'none',
) -> np.ndarray:
    """Random patch_size² RGB patches from each image, as (n, p*p*3) float32 rows,
    normalised as the textons of those images are learned (`normalise_collected`)."""
    colour = ColourGains(normalisation)
    blocks, means = [], []
    for image in images:
        rgb = as_rgb(image)
        height, width = rgb.shape[:2]
        if height < patch_size or width < patch_size:
            raise ImageError(f'image {width}×{height} is smaller than the {patch_size}px patch')
        ys = rng.integers(0, height - patch_size + 1, patches_per_image)
        xs = rng.integers(0, width - patch_size + 1, patches_per_image)
        offsets = np.arange(patch_size)
        yy = ys[:, None, None] + offsets[None, :, None]
        xx = xs[:, None, None] + offsets[None, None, :]
        blocks.append(rgb[yy, xx].reshape(patches_per_image, -1).astype(np.float32))
        if colour.active:
            means.append(image_channel_means(rgb))
    if not blocks:
        raise ImageError('no images to learn textons from')
    if normalisation.startswith('white_balance'):
        colour.of(np.stack(means))  # the balance of these images
    return normalise_collected(blocks, means, colour)


def as_rgb(image: np.ndarray) -> np.ndarray:
    """Return an RGB uint8 (H, W, 3) view of a grey, RGB or RGBA image (no colour reorder)."""
    array = np.asarray(image)
    if array.dtype != np.uint8:
        if np.issubdtype(array.dtype, np.floating) and array.size and array.max() <= 1.0:
            array = np.clip(array * 255.0 + 0.5, 0, 255).astype(np.uint8)
        else:
            array = np.clip(array, 0, 255).astype(np.uint8)
    if array.ndim == 2:
        return np.repeat(array[:, :, None], 3, axis=2)
    if array.ndim == 3 and array.shape[2] == 1:
        return np.repeat(array, 3, axis=2)
    if array.ndim == 3 and array.shape[2] in (3, 4):
        return array[:, :, :3]
    raise ImageError(f'cannot interpret an array of shape {array.shape} as an image')


def learn_competitive(
    patches: np.ndarray,
    num_textons: int = DEFAULT_NUM_TEXTONS,
    iterations: int | None = None,
    initial_rate: float = 0.2,
    final_rate: float = 0.005,
    rng: np.random.Generator | None = None,
    progress: Any = None,
) -> np.ndarray:
    """Winner-take-all (Kohonen without neighbourhood) learning with a decaying rate.

    Each step draws one patch, finds the nearest texton and moves only that texton toward
    the patch; the rate decays exponentially so early steps organise and late steps refine.
    Textons start as distinct random patches, which keeps every texton in use.
    """
    rng = rng or np.random.default_rng(0)
    samples = np.asarray(patches, dtype=np.float64)
    if samples.ndim != 2 or samples.shape[0] < num_textons:
        raise DictionaryError(
            f'need at least {num_textons} patches as rows, got shape {samples.shape}'
        )
    iterations = iterations or max(20 * num_textons, 2 * samples.shape[0])
    textons = samples[rng.choice(samples.shape[0], num_textons, replace=False)].copy()
    order = rng.integers(0, samples.shape[0], iterations)
    decay = (final_rate / initial_rate) ** (1.0 / max(iterations - 1, 1))
    rate = initial_rate
    report_every = max(iterations // 10, 1)
    for step, index in enumerate(order):
        patch = samples[index]
        diff = patch - textons
        winner = int(np.argmin(np.einsum('ij,ij->i', diff, diff)))
        textons[winner] += rate * diff[winner]
        rate *= decay
        if progress is not None and (step + 1) % report_every == 0:
            progress(f'competitive learning: {step + 1}/{iterations} steps, rate {rate:.4f}')
    return textons


_NEAREST_BLOCK_ROWS = 256  # as core.histogram: small products stay on one BLAS thread


def _nearest_centres(
    samples: np.ndarray, sample_norms: np.ndarray, centres: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Index of and squared distance to the nearest centre of every sample row.

    In blocks of rows: one large product is split over BLAS threads, which on a busy
    2-core machine is several times slower than the same work in blocks (core.histogram).
    """
    centre_norms = (centres**2).sum(1)
    transposed = np.ascontiguousarray(centres.T)
    assignment = np.empty(samples.shape[0], dtype=np.intp)
    nearest = np.empty(samples.shape[0])
    for start in range(0, samples.shape[0], _NEAREST_BLOCK_ROWS):
        stop = start + _NEAREST_BLOCK_ROWS
        dists = centre_norms - 2.0 * (samples[start:stop] @ transposed)
        best = dists.argmin(axis=1)
        assignment[start:stop] = best
        nearest[start:stop] = dists[np.arange(len(best)), best] + sample_norms[start:stop]
    return assignment, nearest


def learn_kmeans(
    patches: np.ndarray,
    num_textons: int = DEFAULT_NUM_TEXTONS,
    iterations: int = 50,
    rng: np.random.Generator | None = None,
    progress: Any = None,
) -> np.ndarray:
    """Lloyd's k-means with k-means++ seeding; empty clusters are re-seeded from far points."""
    rng = rng or np.random.default_rng(0)
    samples = np.asarray(patches, dtype=np.float64)
    if samples.ndim != 2 or samples.shape[0] < num_textons:
        raise DictionaryError(
            f'need at least {num_textons} patches as rows, got shape {samples.shape}'
        )
    centres = np.empty((num_textons, samples.shape[1]))
    centres[0] = samples[rng.integers(samples.shape[0])]
    closest = ((samples - centres[0]) ** 2).sum(1)
    for index in range(1, num_textons):
        total = closest.sum()
        if total <= 0:
            choice = int(rng.integers(samples.shape[0]))
        else:
            choice = rng.choice(samples.shape[0], p=closest / total)
        centres[index] = samples[choice]
        closest = np.minimum(closest, ((samples - centres[index]) ** 2).sum(1))
    sample_norms = (samples**2).sum(1)
    columns = np.ascontiguousarray(samples.T)  # contiguous rows for the bincounts below
    previous: np.ndarray | None = None
    for step in range(iterations):
        assignment, nearest = _nearest_centres(samples, sample_norms, centres)
        if previous is not None and np.array_equal(assignment, previous):
            # Same assignment, same means: converged exactly (the centres cannot move).
            if progress is not None:
                progress(f'k-means: converged after {step} iterations')
            break
        previous = assignment
        counts = np.bincount(assignment, minlength=num_textons)
        # Per-column bincount: the same sums as np.add.at, several times faster (an in-flight
        # dictionary is learned from ~30,000 patches while the robot flies).
        sums = np.stack(
            [np.bincount(assignment, weights=row, minlength=num_textons) for row in columns],
            axis=1,
        )
        moved = centres.copy()
        filled = counts > 0
        moved[filled] = sums[filled] / counts[filled, None]
        if not filled.all():
            far = np.argsort(nearest)[::-1]
            moved[~filled] = samples[far[: int((~filled).sum())]]
        shift = float(np.abs(moved - centres).max())
        centres = moved
        if progress is not None:
            progress(f'k-means: iteration {step + 1}/{iterations}, largest shift {shift:.3f}')
        if shift < 1e-3:
            break
    return centres


def learn_dictionary(
    images: Sequence[np.ndarray],
    num_textons: int = DEFAULT_NUM_TEXTONS,
    patch_size: int = DEFAULT_PATCH_SIZE,
    method: str = 'competitive',
    patches_per_image: int = 500,
    iterations: int | None = None,
    seed: int = 0,
    progress: Any = None,
    normalisation: str = 'none',
) -> TextonDictionary:
    """Learn a dictionary from RGB (or grey) images; deterministic for a given seed (raw
    patches unless told a normalisation; the in-flight settings default to the defaults')."""
    if num_textons < 1 or patch_size < 1:
        raise DictionaryError('num_textons and patch_size must be positive')
    rng = np.random.default_rng(seed)
    patches = sample_patches(images, patch_size, patches_per_image, rng, normalisation)
    if progress is not None:
        progress(f'sampled {patches.shape[0]} patches of {patch_size}×{patch_size} pixels')
    if method == 'competitive':
        flat = learn_competitive(
            patches, num_textons, iterations=iterations, rng=rng, progress=progress
        )
    elif method == 'kmeans':
        flat = learn_kmeans(
            patches, num_textons, iterations=iterations or 50, rng=rng, progress=progress
        )
    else:
        raise DictionaryError(f'unknown method {method!r} (competitive or kmeans)')
    textons = np.clip(flat, 0, 255).reshape(num_textons, patch_size, patch_size, 3)
    return TextonDictionary(
        textons=textons,
        method=method,
        parameters={
            'seed': seed,
            'patches_per_image': patches_per_image,
            'iterations': iterations,
            'num_images': len(images),
        },
        normalisation=normalisation,
    )


DEFAULT_IN_FLIGHT_SECONDS = 30.0
DEFAULT_IN_FLIGHT_PATCHES_PER_FRAME = 100
DEFAULT_IN_FLIGHT_METHOD = 'kmeans'
IN_FLIGHT_FILE = 'textons_in_flight.json'  # the vehicle's in-flight dictionary, beside its model


class LearningCancelledError(DictionaryError):
    """Learning was stopped from outside (the node shuts down, or the collection restarted)."""


@dataclass(frozen=True)
class InFlightSettings:
    """How a dictionary is learned in flight from the first seconds of images."""

    num_textons: int = DEFAULT_NUM_TEXTONS
    patch_size: int = DEFAULT_PATCH_SIZE
    seconds: float = DEFAULT_IN_FLIGHT_SECONDS  # of image stamps from the first frame
    patches_per_frame: int = DEFAULT_IN_FLIGHT_PATCHES_PER_FRAME
    method: str = DEFAULT_IN_FLIGHT_METHOD
    seed: int = 0
    normalisation: str = described(DEFAULT_NORMALISATION, NORMALISATION_DESCRIPTION)

    def validate(self) -> InFlightSettings:
        """Raise DictionaryError for settings no dictionary can be learned with."""
        if self.patches_per_frame < 1:
            raise DictionaryError('patches_per_frame must be >= 1')
        problem = dictionary_size_problem(self.num_textons, self.patch_size)
        if problem is not None:
            raise DictionaryError(problem)
        if not (np.isfinite(self.seconds) and self.seconds > 0):
            raise DictionaryError(f'in-flight seconds must be > 0, got {self.seconds}')
        if self.method not in ('competitive', 'kmeans'):
            raise DictionaryError(f'unknown method {self.method!r} (competitive or kmeans)')
        if self.seed < 0:
            raise DictionaryError(f'seed must be >= 0, got {self.seed}')
        check_normalisation(self.normalisation)
        return self

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> InFlightSettings:
        """From the histogram node's parameter names (in_flight_*, seed); missing: defaults.

        One mapping for the node and the offline paths, so both learn the same dictionary.
        """
        defaults = cls()
        return cls(
            num_textons=int(values.get('in_flight_textons', defaults.num_textons)),
            seconds=float(values.get('in_flight_seconds', defaults.seconds)),
            patches_per_frame=int(
                values.get('in_flight_patches_per_frame', defaults.patches_per_frame)
            ),
            method=str(values.get('in_flight_method', defaults.method)),
            seed=int(values.get('seed', defaults.seed)),
            normalisation=str(values.get('normalisation', defaults.normalisation)),
        ).validate()

    def matches(self, dictionary: TextonDictionary) -> bool:
        """Whether a saved dictionary is what these settings would learn (R, p, method,
        normalisation)."""
        return (
            dictionary.num_textons == self.num_textons
            and dictionary.patch_size == self.patch_size
            and dictionary.method == self.method
            and dictionary.normalisation == self.normalisation
        )


def rgb_for_encoding(image: np.ndarray, encoding: str) -> np.ndarray:
    """RGB (H, W, 3) uint8 of an rgb8, bgr8 or mono8 image (textons are RGB patches)."""
    if encoding == 'bgr8':
        array = np.asarray(image)
        if array.ndim != 3 or array.shape[2] != 3:
            raise ImageError(f'bgr8 image must be (H, W, 3), got shape {array.shape}')
        return as_rgb(array[:, :, ::-1])
    if encoding in ('rgb8', 'mono8'):
        return as_rgb(image)
    raise ImageEncodingError(f'unsupported encoding {encoding!r} (rgb8, bgr8 or mono8)')


class InFlightPatchCollector:
    """Collects random patches from the images of a flight's first seconds (no learning).

    The robot learns in a room it has never seen, so its dictionary is made from that room:
    `add` takes each image until `settings.seconds` of stamps have passed since the first,
    then `complete` is True and `learn` turns the patches into a frozen dictionary. Learning
    is separate from collecting so a node can run it off its image callback.
    """

    def __init__(self, settings: InFlightSettings | None = None) -> None:
        self.settings = (settings or InFlightSettings()).validate()
        self._rng = np.random.default_rng(self.settings.seed)
        # The white balance (white_balance modes) of the collected images; the extractor of
        # the dictionary goes on from it (core.in_flight.InFlightDictionary).
        self.colour = ColourGains(self.settings.normalisation)
        self._patches: list[np.ndarray] = []  # raw, normalised when learned
        self._means: list[np.ndarray] = []
        self.first_stamp: float | None = None
        self.last_stamp: float | None = None
        self.frames = 0
        self.restarts = 0
        self.complete = False

    @property
    def patch_count(self) -> int:
        """Patches collected so far."""
        return sum(block.shape[0] for block in self._patches)

    @property
    def seconds_collected(self) -> float:
        """Seconds of image stamps covered so far (0 before the first image)."""
        if self.first_stamp is None or self.last_stamp is None:
            return 0.0
        return self.last_stamp - self.first_stamp

    def restart(self) -> None:
        """Forget every patch; the next image starts a new collection (same seed)."""
        self._rng = np.random.default_rng(self.settings.seed)
        self.colour.reset()
        self._patches.clear()
        self._means.clear()
        self.first_stamp = self.last_stamp = None
        self.frames = 0
        self.complete = False

    def add(self, stamp: float, image: np.ndarray, encoding: str = 'rgb8') -> bool:
        """Take one rgb8, bgr8 or mono8 image; returns True once enough seconds are collected.

        A stamp earlier than the previous image's (a bag that loops, a simulator restarted)
        restarts the collection: patches from two flights' beginnings are not one room's.
        A bad image raises ImageError and changes nothing.
        """
        if self.complete:
            return True
        if not np.isfinite(stamp):
            raise ImageError(f'image stamp must be finite, got {stamp}')
        rgb = rgb_for_encoding(image, encoding)
        if self.last_stamp is not None and stamp < self.last_stamp:
            self.restart()
            self.restarts += 1
        patches = sample_patches(
            [rgb], self.settings.patch_size, self.settings.patches_per_frame, self._rng
        )
        if self.colour.active:
            means = image_channel_means(rgb)
            self._means.append(means)
            self.colour.of(means)
        if self.first_stamp is None:
            self.first_stamp = float(stamp)
        self.last_stamp = float(stamp)
        self._patches.append(patches)
        self.frames += 1
        if stamp - self.first_stamp >= self.settings.seconds:
            self.complete = self.patch_count >= self.settings.num_textons
        return self.complete

    def patches(self) -> np.ndarray:
        """All collected patches as (n, p*p*3) rows, normalised as the settings say (a new
        array a worker thread may own)."""
        if not self._patches:
            raise DictionaryError('no images collected to learn textons from')
        colour = ColourGains(self.colour.normalisation, self.colour.frames)
        if not colour.following:  # a following balance is replayed from the first image
            colour.seed(self.colour)  # the balance as it stands, not moved by this call
        return normalise_collected(self._patches, self._means, colour)

    def learn(self, progress: Any = None) -> TextonDictionary:
        """Learn and freeze the dictionary from the collected patches (seconds of CPU)."""
        return learn_in_flight(self.patches(), self.settings, self.frames, progress)


def learn_in_flight(
    patches: np.ndarray, settings: InFlightSettings, frames: int, progress: Any = None
) -> TextonDictionary:
    """The frozen dictionary of collected patches; deterministic for the settings' seed.

    `progress(text)` is called every learning round; it may raise LearningCancelledError to stop.
    """
    rng = np.random.default_rng(settings.seed)
    if settings.method == 'kmeans':
        flat = learn_kmeans(patches, settings.num_textons, rng=rng, progress=progress)
    else:
        flat = learn_competitive(patches, settings.num_textons, rng=rng, progress=progress)
    textons = np.clip(flat, 0, 255).reshape(
        settings.num_textons, settings.patch_size, settings.patch_size, 3
    )
    return TextonDictionary(
        textons=textons,
        method=settings.method,
        parameters={
            'source': 'in_flight',
            'seconds': settings.seconds,
            'frames': frames,
            'patches': int(patches.shape[0]),
            'patches_per_frame': settings.patches_per_frame,
            'seed': settings.seed,
        },
        normalisation=settings.normalisation,
    )


# What a dictionary learned in flight must show before it is frozen, saved or reused (issue
# 20: 30 s of black, white or grey images made 24 identical textons, saved and reused at
# every start). Measured on the six simulated rooms (30 s of each, 24 textons): image
# contrast 36 to 61 grey levels, nearest other texton 3.9 to 16 (RMS per value), 13 to 20
# bins in effect; black, white and grey images give 0, 0 and 1, and images of sensor noise
# only give their noise (2 to 5) as contrast.
MIN_CONTRAST = 8.0  # standard deviation of the collected patches' values, grey levels
MIN_TEXTON_DISTANCE = 2.0  # RMS difference per value below which two textons are one
MIN_DISTINCT_SHARE = 0.5  # of the textons must be distinct
MAX_EFFECTIVE_BINS_ASKED = 3.0  # bins in effect the collected patches must fill (R/2 if less)


@dataclass(frozen=True)
class DictionaryQuality:
    """How usable a dictionary is: its distinct textons, and, given the patches it was
    learned from, their contrast and how many histogram bins they fill in effect (the
    exponential of the entropy of their texton counts)."""

    num_textons: int
    distinct_textons: int
    contrast: float | None = None
    effective_bins: float | None = None

    def problem(self) -> str | None:
        """Why the dictionary is not good enough to keep (None: it is)."""
        if self.contrast is not None and self.contrast < MIN_CONTRAST:
            return (
                f'the images have a contrast of {self.contrast:.1f} grey levels, less than '
                f'{MIN_CONTRAST:g} (a lens cap, the lights off, a blank view?)'
            )
        if self.distinct_textons < math.ceil(MIN_DISTINCT_SHARE * self.num_textons):
            return (
                f'only {self.distinct_textons} of its {self.num_textons} textons are distinct '
                f'(closer than {MIN_TEXTON_DISTANCE:g} grey levels RMS count as one)'
            )
        wanted = min(MAX_EFFECTIVE_BINS_ASKED, self.num_textons / 2)
        if self.effective_bins is not None and self.effective_bins < wanted:
            return (
                f'the images fill {self.effective_bins:.1f} histogram bins in effect, fewer '
                f'than {wanted:g}: every histogram would look alike'
            )
        return None


def distinct_textons(dictionary: TextonDictionary) -> int:
    """Textons left when those closer than MIN_TEXTON_DISTANCE (RMS per value) to an earlier
    kept one are counted as that one."""
    flat = dictionary.flat().astype(np.float64)
    norms = (flat**2).sum(1)
    squared = np.maximum(norms[:, None] + norms[None, :] - 2.0 * flat @ flat.T, 0.0)
    rms = np.sqrt(squared / flat.shape[1])
    kept: list[int] = []
    for index in range(len(flat)):
        if not kept or rms[index, kept].min() >= MIN_TEXTON_DISTANCE:
            kept.append(index)
    return len(kept)


def dictionary_quality(
    dictionary: TextonDictionary, patches: np.ndarray | None = None
) -> DictionaryQuality:
    """The quality of a dictionary, and of the (n, p*p*3) patches it was learned from when
    given (a saved dictionary has none: its textons alone are checked)."""
    distinct = distinct_textons(dictionary)
    if patches is None or len(patches) == 0:
        return DictionaryQuality(dictionary.num_textons, distinct)
    samples = np.asarray(patches, dtype=np.float64)
    contrast = float(samples.std())
    assignment, _ = _nearest_centres(
        samples, (samples**2).sum(1), dictionary.flat().astype(np.float64)
    )
    counts = np.bincount(assignment, minlength=dictionary.num_textons)
    shares = counts[counts > 0] / len(assignment)
    effective = float(np.exp(-(shares * np.log(shares)).sum()))
    return DictionaryQuality(dictionary.num_textons, distinct, contrast, effective)


def in_flight_dictionary_path(directory: str | os.PathLike[str], namespace: str) -> Path:
    """A vehicle's in-flight dictionary: <directory>/<vehicle>/textons_in_flight.json, in the
    folder of the vehicle's models (core.model_store.vehicle_name)."""
    return Path(directory).expanduser() / vehicle_name(namespace) / IN_FLIGHT_FILE


def keep_aside(path: Path, tag: str) -> Path:
    """Rename a superseded (not refused) file to `<name>.<tag>` (a free name), e.g. a
    dictionary under its id, so nothing overwrites it; returns it. Refused files are kept
    with core._fileio.keep_refused instead."""
    candidate = path.with_name(f'{path.name}.{tag}')
    number = 1
    while candidate.exists():
        number += 1
        candidate = path.with_name(f'{path.name}.{tag}-{number}')
    os.replace(path, candidate)
    return candidate


def save_in_flight_dictionary(dictionary: TextonDictionary, path: Path) -> Path | None:
    """Save atomically; another dictionary saved there before is kept, not overwritten.

    A model learned with the previous dictionary needs it to be read again, so it moves to
    `textons_in_flight.json.<its id>` (or, unreadable, is kept as a refused file:
    `.refused-<UTC time>`, the newest 5 of the folder, as refused models). Returns where it
    went.
    """
    kept = None
    if path.exists():
        try:
            previous: TextonDictionary | None = load_dictionary(path)
        except DictionaryError:
            previous = None
        if previous is None:
            kept = keep_refused(path)
        elif previous.dictionary_id != dictionary.dictionary_id:
            kept = keep_aside(path, previous.dictionary_id)
    save_dictionary(dictionary, path)
    return kept
