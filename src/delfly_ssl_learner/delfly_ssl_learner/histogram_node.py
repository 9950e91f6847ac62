"""ROS 2 node: `camera/image_raw` (sensor_msgs/Image) → `textons/histograms`.

Each image becomes one delfly_ssl_msgs/TextonHistogramArray with a histogram per configured
region (`full`, `front`, `left` by default), computed by core.HistogramExtractor with the
node's texton dictionary. Images with an unsupported encoding, a wrong step or size, or an
empty buffer are counted and logged (throttled) and dropped; the node keeps running.

The dictionary (`dictionary_mode`):
- `in_flight` (default): the robot learns in a room it has never seen, so the dictionary is
  made from that room. Random patches of the first `in_flight_seconds` of images are
  collected, the textons learned on a worker thread (the image callback never waits),
  checked (a dictionary of a lens cap or a dark room is not kept: collecting again, and
  diagnostics say why), frozen and saved with their fingerprint in
  `<dictionary_directory>/<vehicle>/textons_in_flight.json`, beside the learner's models;
  only then are histograms published.
  Images before that are counted, not published. At the next start the saved dictionary of
  this vehicle is reused (so the model of the last flight still fits), unless
  `relearn_dictionary` is set. Stamps going backwards before the freeze restart the
  collection. The state machine is core.InFlightDictionary's, the same one the offline
  tools run (learning inline there).
- `file`: the shipped dictionary, or a hand-made one (`dictionary_file`, `learn_textons`).

Either way the dictionary is published latched on `textons/dictionary` once it is fixed, and
repeated every `announce_period` s (delfly_runtime.latched says why).
"""

from __future__ import annotations

import datetime
import os
import sys
from typing import Any

import numpy as np
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from delfly_runtime.diagnostics import ERROR, OK, WARN, DiagnosticsReporter
from delfly_runtime.entry import NodeEntry
from delfly_runtime.latched import (
    DEFAULT_REPEAT_PERIOD_S,
    REPEAT_DESCRIPTION,
    RepeatedAnnouncement,
)
from delfly_runtime.local import hand_off_publisher, hand_off_subscription
from delfly_runtime.params import (
    ParameterTable,
    ParamSpec,
    at_least,
    between,
    non_empty,
    non_negative,
    one_of,
    positive,
)
from delfly_runtime.qos import DICTIONARY, RELIABLE, SENSOR_DATA
from delfly_runtime.rejections import RejectionCounter
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from delfly_ssl_msgs.msg import TextonDictionary as TextonDictionaryMsg
from delfly_ssl_msgs.msg import TextonHistogram, TextonHistogramArray

from .core.errors import ConfigurationError, CoreError, ImageError
from .core.histogram import (
    DEFAULT_BLUR_SIGMA,
    DEFAULT_GRID,
    HistogramExtractor,
    RegionSpec,
    default_regions,
    image_from_buffer,
    placeholder_dictionary,
)
from .core.in_flight import (
    COLLECTING,
    FROZEN,
    INLINE,
    LEARNING,
    WORKER,
    InFlightDictionary,
    reusable_dictionary,
)
from .core.textons import (
    DEFAULT_IN_FLIGHT_METHOD,
    DEFAULT_IN_FLIGHT_PATCHES_PER_FRAME,
    DEFAULT_IN_FLIGHT_SECONDS,
    DEFAULT_NORMALISATION,
    DEFAULT_NUM_TEXTONS,
    MAX_TEXTONS,
    MIN_TEXTONS,
    NORMALISATION_DESCRIPTION,
    NORMALISATIONS,
    InFlightSettings,
    TextonDictionary,
    in_flight_dictionary_path,
    load_dictionary,
)

PACKAGE = 'delfly_ssl_learner'
DEFAULT_DICTIONARY = 'textons_default.json'
DEFAULT_DICTIONARY_DIRECTORY = '~/.local/share/delfly_ssl/models'  # the learner's model_directory
DICTIONARY_MODES = ('in_flight', 'file')


def default_dictionary_path() -> str:
    """The dictionary shipped in this package's share folder (learned in the default room)."""
    try:
        share = get_package_share_directory(PACKAGE)
    except PackageNotFoundError:
        return ''
    return os.path.join(share, 'config', DEFAULT_DICTIONARY)


def regions_from_parameters(names: list[str], front_split: float) -> tuple[RegionSpec, ...]:
    """Region specs for the names `full`, `front` and `left` (the core's default regions: the
    whole image and the camera's two halves)."""
    known = {spec.name: spec for spec in default_regions(front_split)}
    unknown = [name for name in names if name not in known]
    if unknown or not names:
        raise ConfigurationError(f'regions must be a non-empty subset of {sorted(known)}')
    return tuple(known[name] for name in names)


PARAMS = (
    ParamSpec(
        'dictionary_mode',
        'in_flight',
        'in_flight: learn the dictionary from the first in_flight_seconds of images (or reuse '
        'the one this vehicle learned before), freeze it, then publish; file: dictionary_file',
        one_of(*DICTIONARY_MODES),
        True,
    ),
    ParamSpec(
        'dictionary_file',
        '',
        'file mode: texton dictionary file; empty: the one shipped in '
        'share/delfly_ssl_learner/config (learned in the default simulated room)',
    ),
    ParamSpec(
        'dictionary_directory',
        DEFAULT_DICTIONARY_DIRECTORY,
        'in_flight mode: learned dictionaries are saved as <this>/<namespace or default>/'
        "textons_in_flight.json, beside the learner's models",
        non_empty,
        True,
    ),
    ParamSpec(
        'relearn_dictionary',
        False,
        'in_flight mode: learn a new dictionary even when this vehicle saved one (the saved '
        'one is kept aside under its id once the new one is frozen)',
        None,
        True,
    ),
    ParamSpec(
        'in_flight_seconds',
        DEFAULT_IN_FLIGHT_SECONDS,
        'in_flight mode: seconds of image stamps to collect patches from before learning',
        positive,
        True,
    ),
    ParamSpec(
        'in_flight_textons',
        DEFAULT_NUM_TEXTONS,
        f"in_flight mode: R, textons to learn (the paper's 24; {MIN_TEXTONS} to {MAX_TEXTONS})",
        between(MIN_TEXTONS, MAX_TEXTONS),
        True,
    ),
    ParamSpec(
        'in_flight_method',
        DEFAULT_IN_FLIGHT_METHOD,
        'in_flight mode: kmeans, or competitive (winner-take-all, as on board)',
        one_of('kmeans', 'competitive'),
        True,
    ),
    ParamSpec(
        'in_flight_patches_per_frame',
        DEFAULT_IN_FLIGHT_PATCHES_PER_FRAME,
        'in_flight mode: random patches taken from each collected image',
        at_least(1),
        True,
    ),
    ParamSpec(
        'normalisation',
        DEFAULT_NORMALISATION,
        NORMALISATION_DESCRIPTION,
        one_of(*NORMALISATIONS),
        True,
    ),
    ParamSpec(
        'regions',
        [spec.name for spec in default_regions()],
        'image regions to describe (full/front/left)',
    ),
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
    ParamSpec(
        'seed',
        0,
        'seed of random patch sampling (sampling: random, and the in-flight dictionary)',
        at_least(0),
    ),
    ParamSpec(
        'blur_sigma',
        DEFAULT_BLUR_SIGMA,
        'Gaussian pre-smoothing before texton matching, px (0: none); robustness to sensor '
        'noise. Learn the dictionary from images smoothed the same way',
        non_negative,
    ),
    ParamSpec('announce_period', DEFAULT_REPEAT_PERIOD_S, REPEAT_DESCRIPTION, non_negative, True),
    ParamSpec(
        'lockstep',
        False,
        "the simulator's lockstep (docs/lockstep.md): the in-flight dictionary learned in the "
        'image callback (the simulator waits), and each image without histograms answered on '
        'textons/skipped (std_msgs/Header)',
        None,
        True,
    ),
    ParamSpec('diagnostics_period', 1.0, 'diagnostics publish period, s', positive, True),
)


def in_flight_settings(values: dict[str, Any]) -> InFlightSettings:
    """The core's in-flight settings the parameters describe (raises DictionaryError)."""
    return InFlightSettings.from_parameters(values)


def dictionary_file(values: dict[str, Any]) -> str:
    """The file mode's dictionary path (the shipped one when none is set)."""
    path = values['dictionary_file'] or default_dictionary_path()
    if not path:
        raise ConfigurationError('no dictionary_file set and no shipped dictionary found')
    return path


def extractor_options(values: dict[str, Any]) -> dict[str, Any]:
    """HistogramExtractor's keyword arguments for the parameters (raises ConfigurationError)."""
    return {
        'regions': regions_from_parameters(list(values['regions']), values['front_split']),
        'grid': (values['grid_columns'], values['grid_rows']),
        'sampling': values['sampling'],
        'seed': values['seed'],
        'blur_sigma': values['blur_sigma'],
        'normalisation': values['normalisation'],  # a dictionary of another is refused
    }


def make_extractor(
    values: dict[str, Any], dictionary: TextonDictionary | None = None
) -> HistogramExtractor:
    """The extractor the parameters describe; raises CoreError subclasses when they are bad.

    Without a dictionary: file mode loads dictionary_file; in_flight mode checks the options
    with a placeholder of the dictionary it will learn.
    """
    if dictionary is None:
        if values['dictionary_mode'] == 'file':
            dictionary = load_dictionary(dictionary_file(values))
        else:
            dictionary = placeholder_dictionary(in_flight_settings(values))
    return HistogramExtractor(dictionary, **extractor_options(values))


def check_parameters(values: dict[str, Any]) -> None:
    """Raise a CoreError subclass (or OSError) for parameters the node cannot run with."""
    if values['dictionary_mode'] == 'in_flight' and values['dictionary_file']:
        raise ConfigurationError(
            'dictionary_file is set but dictionary_mode is in_flight: set dictionary_mode: '
            'file to use that file'
        )
    make_extractor(values)


def dictionary_message(
    dictionary: TextonDictionary, source: str, stamp: Any
) -> TextonDictionaryMsg:
    """The latched `textons/dictionary` message of a fixed dictionary."""
    return TextonDictionaryMsg(
        header=Header(stamp=stamp),
        dictionary_id=dictionary.dictionary_id,
        method=dictionary.method,
        source=source,
        num_textons=dictionary.num_textons,
        patch_size=dictionary.patch_size,
        textons=dictionary.textons.astype(np.float32).ravel().tolist(),
    )


class HistogramNode(Node):
    """Describes every camera image by texton histograms of its regions."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('histogram', **kwargs)
        self.rejections = RejectionCounter(self.get_logger())
        self.images = 0
        self.published = 0
        self.dictionary_source = ''
        self.params = ParameterTable(self, PARAMS, check=self._check, apply=self._apply)
        values = self.params.values()
        self.mode = values['dictionary_mode']
        self.dictionary_path = in_flight_dictionary_path(
            values['dictionary_directory'], self.get_namespace()
        )
        self.announcement = RepeatedAnnouncement(
            self,
            self.create_publisher(TextonDictionaryMsg, 'textons/dictionary', DICTIONARY),
            values['announce_period'],
        )
        # Straight to a learner in the same process too (a composed vehicle: local.py).
        self.publisher = hand_off_publisher(
            self, TextonHistogramArray, 'textons/histograms', RELIABLE
        )
        self.skipped_pub = (
            self.create_publisher(Header, 'textons/skipped', RELIABLE)
            if values['lockstep']
            else None
        )
        self.in_flight = self._dictionary(values)
        hand_off_subscription(self, Image, 'camera/image_raw', self._on_image, SENSOR_DATA)
        self.diagnostics = DiagnosticsReporter(
            self, self._diagnostics, self.params['diagnostics_period']
        )

    # -- dictionary ---------------------------------------------------------------------------

    def _dictionary(self, values: dict[str, Any]) -> InFlightDictionary:
        """The file's dictionary, this vehicle's saved in-flight one, or a new one to learn
        from the first seconds of images (on a worker thread)."""
        settings, options = in_flight_settings(values), extractor_options(values)
        log = self.get_logger()
        if self.mode == 'file':
            file = dictionary_file(values)
            self.dictionary_source = file
            made = InFlightDictionary(
                settings, load_dictionary(file), on_frozen=self._announce, **options
            )
            log.info(f'{describe(made.dictionary)} from the file {file}. {made.describe()}')
            return made
        path = self.dictionary_path
        saved, reason = reusable_dictionary(path, settings, values['relearn_dictionary'], log)
        if saved is not None:
            self.dictionary_source = f'in_flight, reused from {path}'
            made = InFlightDictionary(settings, saved, on_frozen=self._announce, **options)
            log.info(
                f'dictionary {saved.dictionary_id}: REUSED the in-flight dictionary this '
                f'vehicle learned before ({saved.num_textons} textons, {saved.method}) from '
                f'{path}{saved_when(path)}; relearn_dictionary:=true (--fresh at launch) '
                f'learns a new one. {made.describe()}'
            )
            return made
        log.info(
            f'LEARNING a new in-flight dictionary ({reason}): {settings.num_textons} textons by '
            f'{settings.method} from the first {settings.seconds:g} s of images; histograms '
            f'are published once it is frozen and saved to {path}'
        )
        return InFlightDictionary(
            settings,
            # In lockstep the simulator waits for the learn; so the same frames always get
            # the same histograms, as offline (INLINE).
            learning=INLINE if values['lockstep'] else WORKER,
            raise_errors=False,
            save_to=path,
            on_frozen=self._learned,
            log=log,
            **options,
        )

    def _learned(self, dictionary: TextonDictionary) -> None:
        self.dictionary_source = 'in_flight, learned in this flight'
        self._announce(dictionary)

    def _announce(self, dictionary: TextonDictionary) -> None:
        """Announce a frozen dictionary on textons/dictionary (latched)."""
        source = 'in_flight' if self.mode == 'in_flight' else self.dictionary_source
        stamp = self.get_clock().now().to_msg()
        self.announcement.publish(dictionary_message(dictionary, source, stamp))

    # -- parameters ---------------------------------------------------------------------------

    def _check(self, values: dict[str, Any]) -> str | None:
        try:
            check_parameters(values)
        except (CoreError, OSError) as exc:
            return str(exc)
        return None

    def _apply(self, values: dict[str, Any]) -> None:
        self.in_flight.configure(**extractor_options(values))
        if values['dictionary_mode'] != 'file':
            return
        path = dictionary_file(values)
        dictionary = load_dictionary(path)
        previous = self.in_flight.dictionary
        if previous is None or previous.dictionary_id != dictionary.dictionary_id:
            self.dictionary_source = path
            self.in_flight.freeze(dictionary)
            self.get_logger().info(
                f'{describe(dictionary)} from the file {path}. {self.in_flight.describe()}'
            )

    # -- images -------------------------------------------------------------------------------

    def _on_image(self, msg: Image) -> None:
        if not self._describe(msg) and self.skipped_pub is not None:
            self.skipped_pub.publish(msg.header)  # lockstep: answered without histograms

    def _describe(self, msg: Image) -> bool:
        """Histograms of an image published (True), or none: collected for the dictionary,
        dropped while it is learned, or refused (counted)."""
        self.images += 1
        try:
            pixels = image_from_buffer(msg.data, msg.height, msg.width, msg.step, msg.encoding)
        except ImageError as exc:
            self.rejections.reject(exc.reason, str(exc))
            return False
        extractor = self.in_flight.extractor
        if extractor is None:
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            try:
                self.in_flight.collect(stamp, pixels, msg.encoding)
            except ImageError as exc:
                self.rejections.reject('image', str(exc))
            return False
        try:
            bins = extractor.compute_bins(pixels, msg.encoding)
        except ImageError as exc:
            self.rejections.reject(exc.reason, str(exc))
            return False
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
        return True

    def _diagnostics(self) -> tuple[int, str, dict[str, Any]]:
        in_flight = self.in_flight
        extractor, collector, state = in_flight.extractor, in_flight.collector, in_flight.state
        values: dict[str, Any] = {
            'images': self.images,
            'published': self.published,
            'rejected': self.rejections.total,
            'dictionary_mode': self.mode,
            'dictionary_state': state,
            'dictionary_id': extractor.dictionary.dictionary_id if extractor else '',
            'dictionary_source': self.dictionary_source,
            **{f'rejected_{reason}': count for reason, count in self.rejections.counts.items()},
        }
        if self.mode == 'in_flight':
            values['dictionary_path'] = str(self.dictionary_path)
            values['images_before_frozen'] = in_flight.frames_before_frozen
            if collector is not None:
                values['collected_seconds'] = collector.seconds_collected
                values['in_flight_seconds'] = collector.settings.seconds
                values['collection_restarts'] = collector.restarts
            if in_flight.learning_seconds is not None:
                values['learning_seconds'] = in_flight.learning_seconds
            if in_flight.save_error:
                values['save_error'] = in_flight.save_error
            values['dictionary_quality_failures'] = in_flight.quality_failures
            values['dictionary_quality_problem'] = in_flight.quality_problem
        if state == COLLECTING and collector is not None:
            message = (
                f'collecting the in-flight dictionary: {collector.seconds_collected:.1f}/'
                f'{collector.settings.seconds:g} s (no histograms yet)'
            )
        elif state == LEARNING:
            message = 'learning the in-flight dictionary (no histograms yet)'
        else:
            message = f'frozen, dictionary {values["dictionary_id"]}'
        if in_flight.save_error:
            return ERROR, f'{message}; the in-flight dictionary could not be saved', values
        if in_flight.quality_problem and state != FROZEN:
            refused = f'the last one learned was refused: {in_flight.quality_problem}'
            return WARN, f'{message}; {refused}', values
        if self.rejections.total:
            return WARN, f'{message}; {self.rejections.total} images rejected', values
        return OK, message, values

    def destroy_node(self) -> None:
        """Stop a running learn (it checks between rounds) before the node goes away."""
        self.in_flight.stop()
        super().destroy_node()


def saved_when(path: os.PathLike[str] | str) -> str:
    """`, saved <UTC time>` of a file (its modification time), '' when unknown."""
    try:
        stamp = os.stat(path).st_mtime
    except OSError:
        return ''
    moment = datetime.datetime.fromtimestamp(stamp, datetime.UTC)
    return f', saved {moment:%Y-%m-%d %H:%M:%S} UTC'


def describe(dictionary: TextonDictionary | None) -> str:
    """`dictionary <id> (<R> textons)`, for log lines."""
    if dictionary is None:
        return 'no dictionary'
    return f'dictionary {dictionary.dictionary_id} ({dictionary.num_textons} textons)'


ENTRY = NodeEntry(HistogramNode)


def main(args: list[str] | None = None) -> None:
    """Run the histogram node until Ctrl-C or shutdown."""
    sys.exit(ENTRY.run(args))


if __name__ == '__main__':
    main()
