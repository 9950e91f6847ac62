"""ROS 2 node: `camera/image_raw` (sensor_msgs/Image) → `textons/histograms`.

Each image becomes one delfly_ssl_msgs/TextonHistogramArray with a histogram per configured
region (`full`, `front`, `left` by default), computed by core.HistogramExtractor with the
configured texton dictionary. Images with an unsupported encoding, a wrong step or size, or
an empty buffer are counted and logged (throttled) and dropped; the node keeps running.
"""

from __future__ import annotations

import os
import sys
from typing import Any

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from rclpy.node import Node
from sensor_msgs.msg import Image

from delfly_ssl_msgs.msg import TextonHistogram, TextonHistogramArray

from .core.errors import ConfigurationError, DictionaryError, ImageError
from .core.histogram import (
    DEFAULT_BLUR_SIGMA,
    DEFAULT_GRID,
    HistogramExtractor,
    RegionSpec,
    image_from_buffer,
)
from .core.textons import load_dictionary
from .node_common import (
    OK,
    WARN,
    DiagnosticsReporter,
    ParameterTable,
    ParamSpec,
    RejectionCounter,
    at_least,
    non_negative,
    one_of,
    positive,
    run_node,
)
from .qos import RELIABLE, SENSOR_DATA

PACKAGE = 'delfly_ssl_learner'
DEFAULT_DICTIONARY = 'textons_default.json'


def default_dictionary_path() -> str:
    """The dictionary shipped in this package's share folder (learned in the default room)."""
    try:
        share = get_package_share_directory(PACKAGE)
    except PackageNotFoundError:
        return ''
    return os.path.join(share, 'config', DEFAULT_DICTIONARY)


def regions_from_parameters(names: list[str], front_split: float) -> tuple[RegionSpec, ...]:
    """Region specs for the names `full`, `front` and `left` (the camera's two halves)."""
    known = {
        'full': (0.0, 1.0),
        'front': (front_split, 1.0),
        'left': (0.0, front_split),
    }
    unknown = [name for name in names if name not in known]
    if unknown or not names:
        raise ConfigurationError(f'regions must be a non-empty subset of {sorted(known)}')
    return tuple(RegionSpec(name, *known[name]) for name in names)


PARAMS = (
    ParamSpec(
        'dictionary_file',
        '',
        'texton dictionary file; empty: the one shipped in share/delfly_ssl_learner/config',
    ),
    ParamSpec('regions', ['full', 'front', 'left'], 'image regions to describe (full/front/left)'),
    ParamSpec(
        'front_split',
        0.5,
        'fraction of the width where `left` ends and `front` begins (camera yawed 15° left)',
        lambda v: None if 0.0 < v < 1.0 else f'must lie within (0, 1), got {v}',
    ),
    ParamSpec(
        'grid_columns',
        DEFAULT_GRID[0],
        'patch grid columns per region (10×7 = 70 patches, as on board; 20×14 off board)',
        at_least(1),
    ),
    ParamSpec('grid_rows', DEFAULT_GRID[1], 'patch grid rows per region', at_least(1)),
    ParamSpec('sampling', 'grid', 'grid: evenly spread patches; random', one_of('grid', 'random')),
    ParamSpec('seed', 0, 'seed of random patch sampling', at_least(0)),
    ParamSpec(
        'blur_sigma',
        DEFAULT_BLUR_SIGMA,
        'Gaussian pre-smoothing before texton matching, px (0: none); robustness to sensor '
        'noise. Learn the dictionary from images smoothed the same way',
        non_negative,
    ),
    ParamSpec('diagnostics_period', 1.0, 'diagnostics publish period, s', positive, True),
)


def make_extractor(values: dict[str, Any]) -> HistogramExtractor:
    """The extractor the parameters describe; raises CoreError subclasses when they are bad."""
    path = values['dictionary_file'] or default_dictionary_path()
    if not path:
        raise ConfigurationError('no dictionary_file set and no shipped dictionary found')
    return HistogramExtractor(
        load_dictionary(path),
        regions=regions_from_parameters(list(values['regions']), values['front_split']),
        grid=(values['grid_columns'], values['grid_rows']),
        sampling=values['sampling'],
        seed=values['seed'],
        blur_sigma=values['blur_sigma'],
    )


class HistogramNode(Node):
    """Describes every camera image by texton histograms of its regions."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('histogram', **kwargs)
        self.rejections = RejectionCounter(self.get_logger())
        self.images = 0
        self.published = 0
        self._extractor: HistogramExtractor | None = None
        self.params = ParameterTable(self, PARAMS, check=self._check, apply=self._apply)
        self._apply(self.params.values())
        self.publisher = self.create_publisher(
            TextonHistogramArray, 'textons/histograms', RELIABLE
        )
        self.create_subscription(Image, 'camera/image_raw', self._on_image, SENSOR_DATA)
        self.diagnostics = DiagnosticsReporter(
            self, self._diagnostics, self.params['diagnostics_period']
        )
        self.get_logger().info(
            f'dictionary {self._extractor.dictionary.dictionary_id} '
            f'({self._extractor.dictionary.num_textons} textons), regions '
            f'{list(self._extractor.region_names)}, {self._extractor.patches_per_region} '
            'patches per region'
        )

    def _check(self, values: dict[str, Any]) -> str | None:
        try:
            make_extractor(values)
        except (ConfigurationError, DictionaryError, OSError) as exc:
            return str(exc)
        return None

    def _apply(self, values: dict[str, Any]) -> None:
        self._extractor = make_extractor(values)

    def _on_image(self, msg: Image) -> None:
        self.images += 1
        extractor = self._extractor
        try:
            pixels = image_from_buffer(msg.data, msg.height, msg.width, msg.step, msg.encoding)
            bins = extractor.compute_bins(pixels, msg.encoding)
        except ImageError as exc:
            self.rejections.reject(_reason(exc), str(exc))
            return
        out = TextonHistogramArray(header=msg.header)
        out.dictionary_id = extractor.dictionary.dictionary_id
        out.histograms = [
            TextonHistogram(
                region=name,
                num_patches=extractor.patches_per_region,
                bins=row.astype('float32').tolist(),
            )
            for name, row in zip(extractor.region_names, bins, strict=True)
        ]
        self.publisher.publish(out)
        self.published += 1

    def _diagnostics(self) -> tuple[int, str, dict[str, Any]]:
        values = {
            'images': self.images,
            'published': self.published,
            'rejected': self.rejections.total,
            'dictionary_id': self._extractor.dictionary.dictionary_id,
            **{f'rejected_{reason}': count for reason, count in self.rejections.counts.items()},
        }
        if self.rejections.total:
            return WARN, f'{self.rejections.total} images rejected', values
        return OK, 'ok', values


def _reason(exc: ImageError) -> str:
    """A short reason key for the rejection counters."""
    text = str(exc)
    if 'encoding' in text:
        return 'encoding'
    if 'empty' in text:
        return 'empty'
    if 'buffer' in text:
        return 'size'
    if 'step' in text:
        return 'step'
    return 'image'


def main(args: list[str] | None = None) -> None:
    """Run the histogram node until Ctrl-C or shutdown."""
    sys.exit(run_node(HistogramNode, args))


if __name__ == '__main__':
    main()
