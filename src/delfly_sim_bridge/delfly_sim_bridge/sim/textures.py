"""Texture loading: photographs from scikit-image's bundled samples or from image files.

A texture source is a string:
  'skimage:NAME'          an image bundled with scikit-image (skimage.data.NAME)
  '/path/to/photo.png'    any image file OpenCV can read
  '#rrggbb'               a flat colour (useful for geometry tests)
  'procedural:KIND[:SEED]' a texture generated from a seed (KIND in PROCEDURAL_KINDS), so
                          rooms can have walls that no photograph and no dictionary has seen
and may end in '#rrggbb' to tint it (a grey photo becomes a coloured one), e.g.
'skimage:brick#d08060'.
"""

from __future__ import annotations

import importlib.util
import os
import re

import cv2
import numpy as np
from numpy.typing import NDArray

from delfly_sim_bridge.errors import SimBridgeError

_COLOUR = re.compile(r'^[0-9a-fA-F]{6}$')
MIN_MIP_SIZE = 4


Float32Image = NDArray[np.float32]  # what the procedural generators paint in


class TextureError(SimBridgeError, ValueError):
    """A texture source cannot be loaded."""


def _parse_colour(text: str) -> np.ndarray:
    if not _COLOUR.match(text):
        raise TextureError(f'bad colour {text!r}: expected rrggbb hex digits')
    return np.array([int(text[i : i + 2], 16) for i in (0, 2, 4)], dtype=np.float32)


def _to_rgb(image: np.ndarray) -> np.ndarray:
    if image.dtype == bool:
        image = image.astype(np.uint8) * 255
    if image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8)
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = image[:, :, :3]
    elif image.ndim == 3 and image.shape[2] == 1:
        image = np.repeat(image, 3, axis=2)
    if image.ndim != 3 or image.shape[2] != 3 or min(image.shape[:2]) < 1:
        raise TextureError(f'texture has unusable shape {image.shape}')
    return np.ascontiguousarray(image)


def load_texture(source: str) -> np.ndarray:
    """Load one texture source as an HxWx3 uint8 RGB array."""
    if not isinstance(source, str) or not source:
        raise TextureError(f'texture source must be a non-empty string, got {source!r}')
    base, tint = source, None
    if '#' in source:
        base, _, tint_text = source.rpartition('#')
        tint = _parse_colour(tint_text)
    if base == '' and tint is not None:  # '#rrggbb': a plain colour
        return np.broadcast_to(tint.astype(np.uint8), (1, 1, 3)).copy()
    image: np.ndarray  # any dtype and channel count; _to_rgb makes it HxWx3 uint8
    if base.startswith('procedural:'):
        image = procedural_texture(base.split(':', 1)[1])
    elif base.startswith('skimage:'):
        name = base.split(':', 1)[1]
        bundled = _bundled_skimage_png(name)
        if bundled is not None:
            image = bundled
        else:
            image = _skimage_image(name)
    else:
        bgr = cv2.imread(base, cv2.IMREAD_COLOR)
        if bgr is None:
            raise TextureError(f'cannot read image file {base!r}')
        image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    rgb = _to_rgb(image)
    if tint is not None:
        rgb = np.clip(rgb.astype(np.float32) * (tint / 255.0), 0, 255).astype(np.uint8)
    return rgb


# scikit-image images whose skimage.data loader only reads data/<name>.png (a test compares
# each with skimage.data itself): read here with OpenCV, because importing skimage.data brings
# scipy, PIL and imageio into every simulator process (bench/README.md: memory per vehicle).
PLAIN_SKIMAGE_PNGS = frozenset(
    ('astronaut', 'brick', 'camera', 'chelsea', 'coffee', 'coins', 'grass', 'gravel', 'moon')
    + ('page', 'text')
)


def _bundled_skimage_png(name: str) -> np.ndarray | None:
    """The image of skimage.data.<name> read from scikit-image's own data folder without
    importing it (None: not one of PLAIN_SKIMAGE_PNGS, or scikit-image is not installed)."""
    if name not in PLAIN_SKIMAGE_PNGS:
        return None
    spec = importlib.util.find_spec('skimage')  # finds the package, does not import it
    if spec is None or not spec.submodule_search_locations:
        return None
    path = os.path.join(spec.submodule_search_locations[0], 'data', f'{name}.png')
    image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if image is None:
        return None
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    return np.asarray(image)


def _skimage_image(name: str) -> np.ndarray:
    """skimage.data.<name>(), through scikit-image."""
    try:
        import skimage.data
    except ImportError as exc:
        raise TextureError('scikit-image is needed for skimage: textures') from exc
    loader = getattr(skimage.data, name, None)
    if loader is None or not callable(loader):
        raise TextureError(f'skimage.data has no image {name!r}')
    try:
        return np.asarray(loader())
    except (OSError, ValueError) as exc:
        raise TextureError(f'skimage.data.{name} could not be loaded: {exc}') from exc


def mip_pyramid(texture: np.ndarray) -> list[np.ndarray]:
    """Area-averaged levels, each half the previous, so far surfaces are not aliased."""
    levels = [texture]
    while min(levels[-1].shape[:2]) >= 2 * MIN_MIP_SIZE:
        prev = levels[-1]
        h, w = prev.shape[:2]
        levels.append(cv2.resize(prev, (w // 2, h // 2), interpolation=cv2.INTER_AREA))
    return levels


PROCEDURAL_SIZE = 512


def _value_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Smoothly interpolated random values on a cells × cells lattice, tiled, in [0, 1]."""
    lattice = rng.random((cells, cells)).astype(np.float32)
    tiled = np.pad(lattice, ((0, 1), (0, 1)), mode='wrap')
    return cv2.resize(
        tiled, (size + size // cells, size + size // cells), interpolation=cv2.INTER_CUBIC
    )[:size, :size]


def _fractal_noise(
    rng: np.random.Generator, size: int, octaves: int = 5, base: int = 4
) -> Float32Image:
    """Sum of value-noise octaves (each twice as fine, half as strong), normalised to [0, 1]."""
    total = np.zeros((size, size), np.float32)
    weight = 1.0
    for octave in range(octaves):
        total += weight * _value_noise(rng, size, base * 2**octave)
        weight *= 0.5
    total -= total.min()
    return total / max(float(total.max()), 1e-6)


def _palette(rng: np.random.Generator, count: int) -> Float32Image:
    """`count` random but not garish RGB colours (0..255)."""
    return (60 + 160 * rng.random((count, 3))).astype(np.float32)


def _tiles(rng: np.random.Generator, size: int) -> Float32Image:
    tiles = int(rng.integers(4, 9))
    pitch = size // tiles
    colours = _palette(rng, tiles * tiles).reshape(tiles, tiles, 3)
    ys, xs = np.mgrid[0:size, 0:size]
    image = colours[np.minimum(ys // pitch, tiles - 1), np.minimum(xs // pitch, tiles - 1)]
    grout = ((ys % pitch) < 4) | ((xs % pitch) < 4)
    image[grout] = 235.0
    painted: Float32Image = image * (0.85 + 0.3 * _fractal_noise(rng, size)[:, :, None])
    return painted


def _bricks(rng: np.random.Generator, size: int) -> Float32Image:
    rows = int(rng.integers(8, 14))
    height = size // rows
    width = 2 * height + int(rng.integers(0, height))
    base = _palette(rng, 1)[0]
    ys, xs = np.mgrid[0:size, 0:size]
    row = ys // height
    shifted = xs + (row % 2) * (width // 2)
    brick = row * 97 + shifted // width
    shade = 0.75 + 0.5 * rng.random(int(brick.max()) + 1).astype(np.float32)
    image = base[None, None, :] * shade[brick][:, :, None]
    mortar = ((ys % height) < 3) | ((shifted % width) < 3)
    image[mortar] = 200.0
    painted: Float32Image = image * (0.8 + 0.4 * _fractal_noise(rng, size, base=8)[:, :, None])
    return painted


def _stripes(rng: np.random.Generator, size: int) -> Float32Image:
    widths = rng.integers(6, 40, 64)
    edges = np.cumsum(widths)
    colours = _palette(rng, 3)[rng.integers(0, 3, 64)]
    index = np.minimum(np.searchsorted(edges, np.arange(size), side='right'), 63)
    row = colours[index]
    return np.broadcast_to(row[None, :, :], (size, size, 3)) * (
        0.9 + 0.2 * _fractal_noise(rng, size)[:, :, None]
    )


def _marble(rng: np.random.Generator, size: int) -> Float32Image:
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float32)
    turbulence = _fractal_noise(rng, size, octaves=6)
    veins = 0.5 + 0.5 * np.sin((xs + ys) * (2 * np.pi / size) * 3 + 12.0 * turbulence)
    low, high = _palette(rng, 2)
    painted: Float32Image = (
        low[None, None, :] + (high - low)[None, None, :] * veins[:, :, None] ** 0.6
    )
    return painted


def _noise(rng: np.random.Generator, size: int) -> Float32Image:
    channels = [
        _fractal_noise(rng, size, octaves=6, base=int(rng.integers(3, 9))) for _ in range(3)
    ]
    return 40.0 + 190.0 * np.stack(channels, axis=2)


def _dots(rng: np.random.Generator, size: int) -> Float32Image:
    background, *colours = _palette(rng, 4)
    image = np.broadcast_to(background, (size, size, 3)).copy()
    for _ in range(int(rng.integers(40, 90))):
        centre = (int(rng.integers(0, size)), int(rng.integers(0, size)))
        radius = int(rng.integers(6, 40))
        colour = colours[int(rng.integers(0, 3))]
        cv2.circle(image, centre, radius, colour.tolist(), -1, lineType=cv2.LINE_AA)
    return image


def _plain(rng: np.random.Generator, size: int) -> Float32Image:
    """A painted wall: one colour with faint unevenness, as plain as real walls get."""
    colour = _palette(rng, 1)[0]
    painted: Float32Image = colour[None, None, :] * (
        0.95 + 0.1 * _fractal_noise(rng, size)[:, :, None]
    )
    return painted


PROCEDURAL_KINDS = {
    'tiles': _tiles,
    'bricks': _bricks,
    'stripes': _stripes,
    'marble': _marble,
    'noise': _noise,
    'dots': _dots,
    'plain': _plain,
}


def _procedural_spec(spec: str) -> tuple[str, int]:
    """(kind, seed) of `KIND[:SEED]`; TextureError for an unknown kind or a bad seed."""
    kind, _, seed_text = spec.partition(':')
    if kind not in PROCEDURAL_KINDS:
        raise TextureError(
            f'unknown procedural texture {kind!r} (one of {sorted(PROCEDURAL_KINDS)})'
        )
    try:
        seed = int(seed_text) if seed_text else 0
    except ValueError as exc:
        raise TextureError(f'procedural seed must be an integer, got {seed_text!r}') from exc
    if seed < 0:
        raise TextureError(f'procedural seed must be >= 0, got {seed}')
    return kind, seed


def check_texture(source: str) -> None:
    """TextureError when `source` cannot be loaded, without painting a procedural texture:
    a room file's textures are checked before a simulator starts."""
    base = source.rpartition('#')[0] if isinstance(source, str) and '#' in source else source
    if isinstance(base, str) and base.startswith('procedural:'):
        if '#' in source:
            _parse_colour(source.rpartition('#')[2])
        _procedural_spec(base.split(':', 1)[1])
        return
    load_texture(source)


def procedural_texture(spec: str, size: int = PROCEDURAL_SIZE) -> NDArray[np.uint8]:
    """The texture `KIND[:SEED]` as an RGB uint8 image; the same spec gives the same pixels."""
    kind, seed = _procedural_spec(spec)
    generator = PROCEDURAL_KINDS[kind]
    rng = np.random.default_rng([seed, sorted(PROCEDURAL_KINDS).index(kind)])
    image = generator(rng, size)
    texture: NDArray[np.uint8] = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    return texture
