"""`learn_textons`: learn a texton dictionary from images, folders or recorded flights.

The learning itself is the learner core's (`delfly_ssl_learner.core.textons`); this command
reads its inputs, which for a flight bag needs the simulator bridge's bag reader, so it lives
in the bringup package and the core stays free of it.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from delfly_ssl_learner.core.errors import CoreError, ImageError
from delfly_ssl_learner.core.textons import (
    DEFAULT_NUM_TEXTONS,
    DEFAULT_PATCH_SIZE,
    learn_dictionary,
    rgb_for_encoding,
    save_dictionary,
)

IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg', '.bmp', '.ppm', '.pgm', '.tif', '.tiff')


def find_image_files(paths: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Image files named directly or found (recursively, sorted) inside folders."""
    found: list[Path] = []
    for entry in paths:
        path = Path(entry)
        if path.is_dir():
            found.extend(sorted(p for p in path.rglob('*') if p.suffix.lower() in IMAGE_SUFFIXES))
        elif path.is_file():
            found.append(path)
        else:
            raise FileNotFoundError(f'{path}: no such file or folder')
    return found


def read_image_rgb(path: Path) -> np.ndarray:
    """Read an image file as RGB uint8 with OpenCV."""
    import cv2  # imported here so the core itself does not need OpenCV

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ImageError(f'{path}: not a readable image')
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def is_flight_log(path: Path) -> bool:
    """A rosbag2 folder (metadata.yaml, .mcap or .db3 files inside) or a bare storage file."""
    if path.is_dir():
        return (path / 'metadata.yaml').is_file() or any(
            any(path.glob(pattern)) for pattern in ('*.mcap', '*.db3')
        )
    return path.name.endswith(('.mcap', '.db3', '.mcap.zstd', '.db3.zstd'))


def images_of_flight(
    path: Path, topic: str, stride: int, seconds: float | None
) -> tuple[list[np.ndarray], str]:
    """Every `stride`-th RGB image of one topic of a recorded flight (its first `seconds`).

    Bags are read with the simulator bridge's reader and typestore (flight_log).
    """
    from .flight_log import FlightLogError, FlightLogReader

    try:
        reader = FlightLogReader(path)
        images, first, total = [], None, 0
        for index, (stamp, pixels, encoding) in enumerate(reader.images(topic)):
            first = stamp if first is None else first
            if seconds is not None and stamp - first > seconds:
                break
            total += 1
            if index % stride == 0:
                images.append(rgb_for_encoding(pixels, encoding))
    except FlightLogError as exc:
        raise ImageError(f'{path}: {exc}') from exc
    if not images:
        found = sorted(t for t, kind in reader.reader.topics.items() if 'Image' in kind)
        raise ImageError(
            f'{path}: no images on a topic ending in {topic!r} (image topics: {found})'
        )
    return images, f'{len(images)} of {total} images of {topic} in {path}'


def read_inputs(args: argparse.Namespace, progress: Any) -> list[np.ndarray]:
    """The RGB images of every input: image files, folders of them, or recorded flights."""
    images: list[np.ndarray] = []
    files: list[Path] = []
    for entry in args.inputs:
        path = Path(entry)
        if path.exists() and is_flight_log(path):
            found, text = images_of_flight(path, args.topic, args.stride, args.seconds)
            progress(f'read {text}')
            images.extend(found)
        else:
            files.extend(find_image_files([path]))
    if files:
        progress(f'reading {len(files)} images')
        images.extend(read_image_rgb(path) for path in files[:: args.stride])
    return images


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: learn a texton dictionary from images, folders or recorded flights."""
    parser = argparse.ArgumentParser(
        description='Learn a texton dictionary (delfly-ssl) from images or recorded flights '
        '(rosbag2 bag folders, MCAP or sqlite3, or .mcap / .db3 files).'
    )
    parser.add_argument(
        'inputs', nargs='+', help='image files, folders (searched recursively) or flight bags'
    )
    parser.add_argument('-o', '--output', required=True, help='dictionary file to write (.json)')
    parser.add_argument('--textons', type=int, default=DEFAULT_NUM_TEXTONS, help='R (24)')
    parser.add_argument('--patch-size', type=int, default=DEFAULT_PATCH_SIZE, help='pixels (5)')
    parser.add_argument('--method', choices=('competitive', 'kmeans'), default='competitive')
    parser.add_argument('--patches-per-image', type=int, default=500)
    parser.add_argument(
        '--iterations',
        type=int,
        default=None,
        help='learning steps (competitive) or rounds (k-means)',
    )
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument(
        '--topic',
        default='camera/image_raw',
        help='image topic of a flight bag, matched without namespace (camera/image_raw)',
    )
    parser.add_argument(
        '--stride', type=int, default=1, help='use every N-th image (1: all), bags and files'
    )
    parser.add_argument(
        '--seconds', type=float, default=None, help="only a bag's first seconds of images"
    )
    args = parser.parse_args(argv)
    if args.stride < 1:
        parser.error('--stride must be >= 1')
    if args.seconds is not None and not (np.isfinite(args.seconds) and args.seconds > 0):
        parser.error('--seconds must be > 0')

    def progress(message: str) -> None:
        print(message, flush=True)

    try:
        images = read_inputs(args, progress)
        if not images:
            print('error: no image files found', file=sys.stderr)
            return 2
        dictionary = learn_dictionary(
            images,
            num_textons=args.textons,
            patch_size=args.patch_size,
            method=args.method,
            patches_per_image=args.patches_per_image,
            iterations=args.iterations,
            seed=args.seed,
            progress=progress,
        )
        save_dictionary(dictionary, args.output)
    except (CoreError, OSError) as exc:  # ours (image, dictionary) or the file system's
        print(f'error: {exc}', file=sys.stderr)
        return 1
    progress(
        f'wrote {args.output}: {dictionary.num_textons} textons, '
        f'dictionary_id {dictionary.dictionary_id}'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
