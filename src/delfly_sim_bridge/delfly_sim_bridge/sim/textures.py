"""Texture loading: photographs from scikit-image's bundled samples or from image files.

A texture source is a string:
  'skimage:NAME'          an image bundled with scikit-image (skimage.data.NAME)
  '/path/to/photo.png'    any image file OpenCV can read
  '#rrggbb'               a flat colour (useful for geometry tests)
and may end in '#rrggbb' to tint it (a grey photo becomes a coloured one), e.g.
'skimage:brick#d08060'.
"""

from __future__ import annotations

import re

import cv2
import numpy as np

_COLOUR = re.compile(r'^[0-9a-fA-F]{6}$')
MIN_MIP_SIZE = 4


class TextureError(ValueError):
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
    if base == '':
        return np.broadcast_to(tint.astype(np.uint8), (1, 1, 3)).copy()
    if base.startswith('skimage:'):
        name = base.split(':', 1)[1]
        try:
            import skimage.data
        except ImportError as exc:
            raise TextureError('scikit-image is needed for skimage: textures') from exc
        loader = getattr(skimage.data, name, None)
        if loader is None or not callable(loader):
            raise TextureError(f'skimage.data has no image {name!r}')
        try:
            image = np.asarray(loader())
        except (OSError, ValueError) as exc:
            raise TextureError(f'skimage.data.{name} could not be loaded: {exc}') from exc
    else:
        bgr = cv2.imread(base, cv2.IMREAD_COLOR)
        if bgr is None:
            raise TextureError(f'cannot read image file {base!r}')
        image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    rgb = _to_rgb(image)
    if tint is not None:
        rgb = np.clip(rgb.astype(np.float32) * (tint / 255.0), 0, 255).astype(np.uint8)
    return rgb


def mip_pyramid(texture: np.ndarray) -> list[np.ndarray]:
    """Area-averaged levels, each half the previous, so far surfaces are not aliased."""
    levels = [texture]
    while min(levels[-1].shape[:2]) >= 2 * MIN_MIP_SIZE:
        prev = levels[-1]
        h, w = prev.shape[:2]
        levels.append(cv2.resize(prev, (w // 2, h // 2), interpolation=cv2.INTER_AREA))
    return levels
