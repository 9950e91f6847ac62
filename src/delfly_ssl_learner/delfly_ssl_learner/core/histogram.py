"""Texton histograms of image regions, vectorised (one gather + one matrix product a frame).

The camera is yawed 15° to the left of the flight direction, so the flight direction lies in
the right part of the image: `front` is the right part, `left` the left part, `full` the
whole image. Where the split lies is a parameter (`front_split`, fraction of the width).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from .errors import (
    ConfigurationError,
    DictionaryError,
    EmptyImageError,
    ImageBufferError,
    ImageEncodingError,
    ImageError,
    ImageStepError,
)
from .textons import (
    ColourGains,
    InFlightSettings,
    TextonDictionary,
    check_normalisation,
    image_channel_means,
    normalise_patches,
)

SUPPORTED_ENCODINGS = ('rgb8', 'bgr8', 'mono8')
# columns × rows. The paper's and the camera board's N = 10 × 7 = 70 patches per region is
# bounded by its 168 MHz processor (ON_BOARD_GRID: the board and the paper preset). Off
# board, the default, DENSE_GRID's four times as many patches halve the sampling noise of the
# frequencies and measured best across the rooms (docs/defaults.md).
ON_BOARD_GRID = (10, 7)
DENSE_GRID = (20, 14)
DEFAULT_GRID = DENSE_GRID
_MATCH_BLOCK_ROWS = 256  # patches matched per matrix product (see compute_bins)
DEFAULT_BLUR_SIGMA = 0.0  # px; 0: patches are matched on the raw image, as on board


@dataclass(frozen=True)
class RegionSpec:
    """A vertical strip of the image, from x_start to x_end as fractions of the width."""

    name: str
    x_start: float
    x_end: float

    def __post_init__(self) -> None:
        if not self.name:
            raise ConfigurationError('a region needs a name')
        if not (0.0 <= self.x_start < self.x_end <= 1.0):
            raise ConfigurationError(
                f'region {self.name!r}: need 0 <= x_start < x_end <= 1, '
                f'got {self.x_start}..{self.x_end}'
            )


def default_regions(front_split: float = 0.5) -> tuple[RegionSpec, ...]:
    """`full`, `front` (right of the split) and `left` (left of the split)."""
    if not 0.0 < front_split < 1.0:
        raise ConfigurationError(f'front_split must be within (0, 1), got {front_split}')
    return (
        RegionSpec('full', 0.0, 1.0),
        RegionSpec('front', front_split, 1.0),
        RegionSpec('left', 0.0, front_split),
    )


@dataclass(frozen=True)
class RegionHistogram:
    """Texton frequencies of one region (sum 1) and how many patches were matched."""

    region: str
    bins: np.ndarray
    num_patches: int


def gaussian_kernel(sigma: float) -> np.ndarray:
    """Normalised 1-D Gaussian taps over ±ceil(2.5 σ) pixels (at least ±1)."""
    if not (np.isfinite(sigma) and sigma > 0):
        raise ConfigurationError(f'blur sigma must be > 0, got {sigma}')
    radius = max(1, int(np.ceil(2.5 * sigma)))
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    kernel: np.ndarray = (taps / taps.sum()).astype(np.float32)
    return kernel


def smooth_image(image: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur of an (H, W[, C]) uint8 image, edges replicated, uint8 out.

    Sensor noise flips the nearest texton of low-contrast patches from frame to frame;
    averaging each pixel with its neighbours first makes the assignment follow the texture
    instead of the noise. Rounded back to uint8 so the matching sees the same value range.
    """
    taps = gaussian_kernel(sigma)
    radius = len(taps) // 2
    values = np.asarray(image).astype(np.float32)
    for axis in (0, 1):
        pad = [(0, 0)] * values.ndim
        pad[axis] = (radius, radius)
        padded = np.pad(values, pad, mode='edge')
        length = values.shape[axis]
        values = sum(
            weight * np.take(padded, np.arange(i, i + length), axis=axis)
            for i, weight in enumerate(taps)
        )
    return np.clip(np.rint(values), 0, 255).astype(np.uint8)


def image_from_buffer(
    data: bytes | bytearray | memoryview | np.ndarray,
    height: int,
    width: int,
    step: int,
    encoding: str,
) -> np.ndarray:
    """View a raw image buffer (as in sensor_msgs/Image) as an (H, W[, C]) uint8 array.

    Checks encoding, size and step against the buffer so a malformed message is refused
    with a clear reason instead of producing garbage.
    """
    if encoding not in SUPPORTED_ENCODINGS:
        raise ImageEncodingError(
            f'unsupported encoding {encoding!r} (supported: {SUPPORTED_ENCODINGS})'
        )
    channels = 1 if encoding == 'mono8' else 3
    if height <= 0 or width <= 0:
        raise EmptyImageError(f'image size {width}×{height} is empty')
    if step < width * channels:
        raise ImageStepError(f'step {step} is smaller than width × channels = {width * channels}')
    buffer = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data
    buffer = buffer.reshape(-1).view(np.uint8)
    if buffer.size < step * height:
        raise ImageBufferError(
            f'buffer has {buffer.size} bytes, step × height needs {step * height}'
        )
    rows = buffer[: step * height].reshape(height, step)[:, : width * channels]
    if channels == 1:
        return rows
    return rows.reshape(height, width, 3)


class HistogramExtractor:
    """Turns images into per-region texton histograms with a fixed dictionary.

    Patch positions are a regular grid (columns × rows) inside each region, or random
    positions drawn anew for every image when sampling='random'. The gather indices for a
    given image shape and encoding are computed once and cached. With `blur_sigma` > 0 the
    image is smoothed by a Gaussian of that many pixels before matching (robustness to
    sensor noise); the dictionary should then be learned from images smoothed the same way.
    Patches are normalised as the dictionary's were (`TextonDictionary.normalisation`,
    core.textons.normalise_patches) before they are matched; `normalisation`, when given,
    must be the dictionary's (a dictionary learned with one is never matched with another).
    """

    def __init__(
        self,
        dictionary: TextonDictionary,
        regions: Sequence[RegionSpec] | None = None,
        grid: tuple[int, int] = DEFAULT_GRID,
        sampling: str = 'grid',
        seed: int | None = None,
        blur_sigma: float = DEFAULT_BLUR_SIGMA,
        normalisation: str | None = None,
    ) -> None:
        if normalisation is not None and check_normalisation(normalisation) != (
            dictionary.normalisation
        ):
            raise DictionaryError(
                f'dictionary {dictionary.dictionary_id} was learned from patches normalised '
                f'{dictionary.normalisation!r}, not {normalisation!r}: use a dictionary learned '
                f'with {normalisation!r}, or set the normalisation to '
                f'{dictionary.normalisation!r}'
            )
        self.normalisation = dictionary.normalisation
        # The colour gains of grey_world / white_balance; a white balance is set from the
        # first frames (in time order) and then held, so one extractor describes one flight.
        self.colour = ColourGains(self.normalisation)
        self.dictionary = dictionary
        self.regions = tuple(regions) if regions is not None else default_regions()
        if not self.regions:
            raise ConfigurationError('at least one region is needed')
        names = [region.name for region in self.regions]
        if len(set(names)) != len(names):
            raise ConfigurationError(f'region names must be unique, got {names}')
        if len(grid) != 2 or grid[0] < 1 or grid[1] < 1:
            raise ConfigurationError(f'grid must be (columns, rows) >= 1, got {grid}')
        if sampling not in ('grid', 'random'):
            raise ConfigurationError(f"sampling must be 'grid' or 'random', got {sampling!r}")
        if not (np.isfinite(blur_sigma) and blur_sigma >= 0):
            raise ConfigurationError(f'blur_sigma must be >= 0 pixels, got {blur_sigma}')
        self.grid = (int(grid[0]), int(grid[1]))
        self.blur_sigma = float(blur_sigma)
        self.sampling = sampling
        self._rng = np.random.default_rng(seed)
        flat = dictionary.flat().astype(np.float32)
        # -2 t, so a product gives -2 p·t at once: exactly -2 (p·t) (a power-of-two scale).
        self._textons_t = np.ascontiguousarray(flat.T) * np.float32(-2.0)
        self._texton_norms = (flat.astype(np.float64) ** 2).sum(1).astype(np.float32)
        # Integer textons matched with raw (integer) patches: every product and partial sum
        # of |t|² - 2 p·t is an integer below 2^24, exact in float32 in any order, so |t|²
        # rides in the same product (a ones column on the patches, a |t|² row on the
        # textons) and a frame takes one BLAS call for its distances, same results.
        values = flat.shape[1]
        self._exact_rows: np.ndarray | None = None
        if (
            self.normalisation == 'none'
            and np.array_equal(flat, np.rint(flat))
            and flat.min(initial=0.0) >= 0.0
            and flat.max(initial=0.0) <= 255.0
            and 3 * values * 255 * 255 < 1 << 24
        ):
            self._exact_rows = np.vstack([self._textons_t, self._texton_norms[None, :]])
        # compute_bins' [patches, 1] work array, taken out of the instance while in use (a
        # dict pop is atomic), so two threads never share it; kept between frames.
        self._exact_patches: np.ndarray | None = None
        # Frequencies of every count of patches, divided once: c / N as the division gives it.
        self._frequencies = np.arange(self.patches_per_region + 1) / float(self.patches_per_region)
        self._bin_offsets = np.repeat(
            np.arange(len(self.regions)) * dictionary.num_textons, self.patches_per_region
        )
        self._total_bins = len(self.regions) * dictionary.num_textons
        self._cache: dict[tuple[int, int, str], tuple[np.ndarray, np.ndarray]] = {}

    @property
    def patches_per_region(self) -> int:
        """N, the number of patches matched in each region."""
        return self.grid[0] * self.grid[1]

    @property
    def region_names(self) -> tuple[str, ...]:
        """Region names in output order."""
        return tuple(region.name for region in self.regions)

    def patch_origins(self, height: int, width: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Top-left (ys, xs) of the grid patches of each region, evenly spread."""
        patch = self.dictionary.patch_size
        columns, rows = self.grid
        origins = []
        for region in self.regions:
            x_lo = int(round(region.x_start * width))
            x_hi = int(round(region.x_end * width)) - patch
            if x_hi < x_lo or height < patch:
                raise ImageError(
                    f'region {region.name!r} of a {width}×{height} image is narrower than '
                    f'the {patch}px patch'
                )
            xs = np.rint(np.linspace(x_lo, x_hi, columns)).astype(np.int64)
            ys = np.rint(np.linspace(0, height - patch, rows)).astype(np.int64)
            grid_y, grid_x = np.meshgrid(ys, xs, indexing='ij')
            origins.append((grid_y.ravel(), grid_x.ravel()))
        return origins

    def _random_origins(self, height: int, width: int) -> list[tuple[np.ndarray, np.ndarray]]:
        patch = self.dictionary.patch_size
        count = self.patches_per_region
        origins = []
        for region in self.regions:
            x_lo = int(round(region.x_start * width))
            x_hi = int(round(region.x_end * width)) - patch
            if x_hi < x_lo or height < patch:
                raise ImageError(f'region {region.name!r} is narrower than the patch')
            origins.append(
                (
                    self._rng.integers(0, height - patch + 1, count),
                    self._rng.integers(x_lo, x_hi + 1, count),
                )
            )
        return origins

    def _offsets(self, width: int, encoding: str) -> np.ndarray:
        """Flat offsets of one patch's values in (y, x, channel) order, in RGB order."""
        patch = self.dictionary.patch_size
        channels = 1 if encoding == 'mono8' else 3
        dy, dx, colour = np.meshgrid(
            np.arange(patch), np.arange(patch), np.arange(3), indexing='ij'
        )
        if encoding == 'mono8':
            source_channel = np.zeros_like(colour)  # grey replicates into R, G and B
        elif encoding == 'bgr8':
            source_channel = 2 - colour
        else:
            source_channel = colour
        return (dy * width * channels + dx * channels + source_channel).ravel()

    def _gather_index(self, height: int, width: int, encoding: str) -> np.ndarray:
        key = (height, width, encoding)
        cached = self._cache.get(key)
        if cached is not None and self.sampling == 'grid':
            return cached[0]
        channels = 1 if encoding == 'mono8' else 3
        if self.sampling == 'grid':
            origins = self.patch_origins(height, width)
        else:
            origins = self._random_origins(height, width)
        ys = np.concatenate([o[0] for o in origins])
        xs = np.concatenate([o[1] for o in origins])
        base = ys * width * channels + xs * channels
        index: np.ndarray = (base[:, None] + self._offsets(width, encoding)[None, :]).astype(
            np.intp
        )
        if self.sampling == 'grid':
            if len(self._cache) > 16:
                self._cache.clear()
            self._cache[key] = (index, base)
        return index

    def compute_bins(self, image: np.ndarray, encoding: str) -> np.ndarray:
        """(num_regions, R) frequencies for an (H, W, 3) rgb8/bgr8 or (H, W) mono8 image."""
        pixels = self._validated(image, encoding)
        if self.blur_sigma > 0:
            pixels = smooth_image(pixels, self.blur_sigma)
        height, width = pixels.shape[:2]
        index = self._gather_index(height, width, encoding)
        exact = self._exact_rows
        if exact is not None and index.shape[0] <= _MATCH_BLOCK_ROWS:
            # One product: [p, 1]·[-2t; |t|²] (see __init__).
            patches = self.__dict__.pop('_exact_patches', None)
            if patches is None or patches.shape != (index.shape[0], index.shape[1] + 1):
                patches = np.empty((index.shape[0], index.shape[1] + 1), dtype=np.float32)
                patches[:, -1] = 1.0
            np.copyto(patches[:, :-1], pixels.reshape(-1).take(index))
            nearest = patches.dot(exact).argmin(axis=1)
            self._exact_patches = patches
        else:
            patches = pixels.reshape(-1).take(index).astype(np.float32)
            normalise_patches(patches, self.normalisation, self._gains(pixels, encoding))
            nearest = self._nearest(patches)
        if len(self.regions) > 1:
            nearest += self._bin_offsets
        counts = np.bincount(nearest, minlength=self._total_bins)
        frequencies: np.ndarray = self._frequencies.take(counts.reshape(len(self.regions), -1))
        return frequencies

    def compute_bins_many(
        self, images: np.ndarray | Sequence[np.ndarray], encoding: str = 'rgb8'
    ) -> np.ndarray:
        """(N, num_regions, R) frequencies of N images of one shape, in matrix blocks.

        The offline path (a whole flight at once): one gather and one stacked product per
        block of frames instead of a Python round per frame, with the same products and
        comparisons per frame as compute_bins, so every frame's bins equal its
        compute_bins (pinned in test_histogram_batch). Random sampling draws each frame's
        positions in order, as frame-by-frame calls would.
        """
        stacked = isinstance(images, np.ndarray) and images.ndim in (3, 4)
        # A stacked (N, H, W[, 3]) array indexes, slices and iterates as a sequence of frames.
        frames = cast(Sequence[np.ndarray], images) if stacked else list(images)
        count = len(frames)
        if count == 0:
            return np.zeros((0, len(self.regions), self.dictionary.num_textons))
        shapes = set() if stacked else {np.shape(frame) for frame in frames}
        if len(shapes) > 1:
            raise ImageError(f'images of one block must share a shape, got {sorted(shapes)}')
        first = self._validated(frames[0], encoding)  # encoding, dtype and shape of a frame
        if self.blur_sigma > 0 or self.sampling != 'grid':
            return np.stack([self.compute_bins(frame, encoding) for frame in frames])
        height, width = first.shape[:2]
        index = self._gather_index(height, width, encoding)
        result = np.empty((count, len(self.regions), self.dictionary.num_textons))
        # Frames per block: about a quarter of a million pixel values gathered at once (1 MB
        # as float32, in cache), so a list of frames is stacked block by block, never the
        # whole flight at once; the work arrays are reused from block to block (fresh
        # arrays of that size cost page faults).
        step = max(1, (1 << 18) // index.size)
        offsets = self._bin_offsets[None, :]
        frame_bins = np.arange(step)[:, None] * self._total_bins
        gathered = np.empty((step, *index.shape), dtype=np.uint8)
        exact = self._exact_rows if index.shape[0] <= _MATCH_BLOCK_ROWS else None
        if exact is not None:  # one product per frame (see __init__): a ones column
            patches = np.empty((step, index.shape[0], index.shape[1] + 1), dtype=np.float32)
            patches[..., -1] = 1.0
        else:
            patches = np.empty(gathered.shape, dtype=np.float32)
        scores = np.empty(
            (step, min(index.shape[0], _MATCH_BLOCK_ROWS), len(self._texton_norms)),
            dtype=np.float32,
        )
        nearest = np.empty((step, index.shape[0]), dtype=np.intp)
        for start in range(0, count, step):
            part = frames[start : start + step]
            chunk = np.asarray(part) if stacked else np.stack(part)
            if chunk.dtype != np.uint8:
                raise ImageError(f'image dtype must be uint8, got {chunk.dtype}')
            rows = chunk.shape[0]
            np.take(chunk.reshape(rows, -1), index, axis=1, out=gathered[:rows])
            if exact is not None:
                np.copyto(patches[:rows, :, :-1], gathered[:rows])
                np.matmul(patches[:rows], exact, out=scores[:rows])
                scores[:rows].argmin(axis=-1, out=nearest[:rows])
            else:
                np.copyto(patches[:rows], gathered[:rows])
                normalise_patches(
                    patches[:rows], self.normalisation, self._gains(chunk, encoding, True)
                )
                self._nearest(patches[:rows], scores[:rows], nearest[:rows])
            counts = np.bincount(
                (nearest[:rows] + offsets + frame_bins[:rows]).ravel(),
                minlength=rows * self._total_bins,
            )
            result[start : start + rows] = counts.reshape(rows, len(self.regions), -1)
        result /= float(self.patches_per_region)
        return result

    def _gains(
        self, pixels: np.ndarray, encoding: str, batched: bool = False
    ) -> np.ndarray | None:
        """(3,) RGB channel gains of one image, or (frames, 3) of a block of images in order
        (`batched`), for the colour modes (None for the others: nothing to compute)."""
        if not self.colour.active:
            return None
        if encoding == 'mono8':
            flat = pixels.reshape(pixels.shape[0], -1) if batched else pixels.reshape(-1)
            grey = flat.sum(axis=-1, dtype=np.uint64) / float(flat.shape[-1])
            means = np.repeat(np.asarray(grey, dtype=np.float64)[..., None], 3, axis=-1)
        else:
            means = image_channel_means(pixels)
            if encoding == 'bgr8':
                means = means[..., ::-1]
        return self.colour.of(means)

    def _nearest(
        self,
        patches: np.ndarray,
        scores: np.ndarray | None = None,
        nearest: np.ndarray | None = None,
    ) -> np.ndarray:
        """Index of the nearest texton of every patch of (P, values) or (F, P, values)
        float32 patches (into `nearest`; `scores`: a work array of (F, block rows, R)).

        argmin_t |p - t|² = argmin_t (|t|² - 2 p·t); exact for integer-valued textons.
        In blocks of rows: above roughly a million multiply-adds the BLAS splits a product
        over threads, which on a busy 2-core machine made one frame's product many
        times slower (bench/README.md); each block stays below that size, the result is
        the same. The same
        blocks of each frame's rows whether one frame or many are matched (a stacked
        product is one product per frame), so batched and single frames agree exactly.
        """
        count = patches.shape[-2]
        if nearest is None:
            nearest = np.empty(patches.shape[:-1], dtype=np.intp)
        for start in range(0, count, _MATCH_BLOCK_ROWS):
            block = patches[..., start : start + _MATCH_BLOCK_ROWS, :]
            if scores is None:
                out = block @ self._textons_t  # -2 p·t (the textons hold -2 t)
            else:
                out = scores[..., : block.shape[-2], :]
                np.matmul(block, self._textons_t, out=out)
            out += self._texton_norms  # |t|² + (-2 p·t) is |t|² - 2 p·t bit for bit
            out.argmin(axis=-1, out=nearest[..., start : start + block.shape[-2]])
        return nearest

    def compute(self, image: np.ndarray, encoding: str = 'rgb8') -> dict[str, RegionHistogram]:
        """Histograms of every configured region, keyed by region name."""
        bins = self.compute_bins(image, encoding)
        return {
            region.name: RegionHistogram(region.name, bins[i], self.patches_per_region)
            for i, region in enumerate(self.regions)
        }

    @staticmethod
    def _validated(image: np.ndarray, encoding: str) -> np.ndarray:
        if encoding not in SUPPORTED_ENCODINGS:
            raise ImageEncodingError(
                f'unsupported encoding {encoding!r} (supported: {SUPPORTED_ENCODINGS})'
            )
        pixels = np.asarray(image)
        if pixels.dtype != np.uint8:
            raise ImageError(f'image dtype must be uint8, got {pixels.dtype}')
        if encoding == 'mono8':
            if pixels.ndim == 3 and pixels.shape[2] == 1:
                pixels = pixels[:, :, 0]
            if pixels.ndim != 2:
                raise ImageError(f'mono8 image must be (H, W), got shape {pixels.shape}')
        elif pixels.ndim != 3 or pixels.shape[2] != 3:
            raise ImageError(f'{encoding} image must be (H, W, 3), got shape {pixels.shape}')
        if not pixels.flags.c_contiguous:
            pixels = np.ascontiguousarray(pixels)
        return pixels


def histograms_as_arrays(
    histograms: Mapping[str, RegionHistogram],
) -> dict[str, np.ndarray]:
    """Plain {region: bins} mapping as the online learner takes it."""
    return {name: hist.bins for name, hist in histograms.items()}


def placeholder_dictionary(settings: InFlightSettings) -> TextonDictionary:
    """A dictionary of the settings' shape, to check histogram options before one is learned."""
    size = settings.patch_size
    return TextonDictionary(
        np.zeros((settings.num_textons, size, size, 3)),
        method='placeholder',
        normalisation=settings.normalisation,
    )
