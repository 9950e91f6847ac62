"""ROS 2 node: `camera/image_raw` (sensor_msgs/Image) → `textons/histograms`.

Each image becomes one delfly_ssl_msgs/TextonHistogramArray with a histogram per configured
region (`full`, `front`, `left` by default), computed by core.HistogramExtractor with the
node's texton dictionary. Images with an unsupported encoding, a wrong step or size, or an
empty buffer are counted and logged (throttled) and dropped; the node keeps running.

The dictionary (`dictionary_mode`):
- `in_flight` (default): the robot learns in a room it has never seen, so the dictionary is
  made from that room. Random patches of the first `in_flight_seconds` of images are
  collected, the textons learned on a worker thread (the image callback never waits),
  frozen and saved with their fingerprint in `<dictionary_directory>/<vehicle>/
  textons_in_flight.json`, beside the learner's models; only then are histograms published.
  Images before that are counted, not published. At the next start the saved dictionary of
  this vehicle is reused (so the model of the last flight still fits), unless
  `relearn_dictionary` is set. Stamps going backwards before the freeze restart the
  collection.
- `file`: the shipped dictionary, or a hand-made one (`dictionary_file`, `learn_textons`).

Either way the dictionary is published latched on `textons/dictionary` once it is fixed.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from typing import Any

import numpy as np
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from delfly_ssl_msgs.msg import TextonDictionary as TextonDictionaryMsg
from delfly_ssl_msgs.msg import TextonHistogram, TextonHistogramArray

from .core.errors import ConfigurationError, CoreError, DictionaryError, ImageError
from .core.histogram import (
    DEFAULT_BLUR_SIGMA,
    DEFAULT_GRID,
    HistogramExtractor,
    RegionSpec,
    default_regions,
    image_from_buffer,
    placeholder_dictionary,
)
from .core.textons import (
    DEFAULT_IN_FLIGHT_METHOD,
    DEFAULT_IN_FLIGHT_PATCHES_PER_FRAME,
    DEFAULT_IN_FLIGHT_SECONDS,
    DEFAULT_NUM_TEXTONS,
    InFlightPatchCollector,
    InFlightSettings,
    LearningCancelledError,
    TextonDictionary,
    in_flight_dictionary_path,
    keep_aside,
    learn_in_flight,
    load_dictionary,
    save_in_flight_dictionary,
)
from .runtime.diagnostics import ERROR, OK, WARN, DiagnosticsReporter
from .runtime.entry import run_node
from .runtime.params import (
    ParameterTable,
    ParamSpec,
    at_least,
    non_empty,
    non_negative,
    one_of,
    positive,
)
from .runtime.qos import DICTIONARY, RELIABLE, SENSOR_DATA
from .runtime.rejections import RejectionCounter

PACKAGE = 'delfly_ssl_learner'
DEFAULT_DICTIONARY = 'textons_default.json'
DEFAULT_DICTIONARY_DIRECTORY = '~/.local/share/delfly_ssl/models'  # the learner's model_directory
DICTIONARY_MODES = ('in_flight', 'file')
COLLECTING, LEARNING, FROZEN = 'collecting', 'learning', 'frozen'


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
        "in_flight mode: R, textons to learn (the paper's 24)",
        at_least(1),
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
    return HistogramExtractor(
        dictionary,
        regions=regions_from_parameters(list(values['regions']), values['front_split']),
        grid=(values['grid_columns'], values['grid_rows']),
        sampling=values['sampling'],
        seed=values['seed'],
        blur_sigma=values['blur_sigma'],
    )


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
        self.images_before_frozen = 0
        self.learning_seconds: float | None = None
        self.save_error = ''
        self.saved_path = ''
        self.dictionary_source = ''
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._generation = 0  # bumped when a collection restarts: a running learn is stale
        self._worker: threading.Thread | None = None
        self._extractor: HistogramExtractor | None = None
        self._collector: InFlightPatchCollector | None = None
        self._state = COLLECTING
        self.params = ParameterTable(self, PARAMS, check=self._check, apply=self._apply)
        values = self.params.values()
        self.mode = values['dictionary_mode']
        self.dictionary_path = in_flight_dictionary_path(
            values['dictionary_directory'], self.get_namespace()
        )
        self.dictionary_publisher = self.create_publisher(
            TextonDictionaryMsg, 'textons/dictionary', DICTIONARY
        )
        self.publisher = self.create_publisher(
            TextonHistogramArray, 'textons/histograms', RELIABLE
        )
        if self.mode == 'file':
            self._apply(values)
        else:
            self._start_in_flight(values)
        self.create_subscription(Image, 'camera/image_raw', self._on_image, SENSOR_DATA)
        self.diagnostics = DiagnosticsReporter(
            self, self._diagnostics, self.params['diagnostics_period']
        )

    # -- dictionary ---------------------------------------------------------------------------

    def _start_in_flight(self, values: dict[str, Any]) -> None:
        """Reuse this vehicle's saved in-flight dictionary, or start collecting for one."""
        settings = in_flight_settings(values)
        path = self.dictionary_path
        log = self.get_logger()
        reason = ''
        if values['relearn_dictionary']:
            reason = 'relearn_dictionary is set'
        elif not path.exists():
            reason = f'no in-flight dictionary saved for this vehicle at {path}'
        else:
            try:
                saved = load_dictionary(path)
            except DictionaryError as exc:
                try:
                    kept = keep_aside(path, 'refused')
                except OSError as move:
                    raise ConfigurationError(
                        f'{exc}; and it cannot be moved aside ({move}): fix or remove it, or '
                        'set relearn_dictionary'
                    ) from move
                log.error(f'saved in-flight dictionary refused, kept as {kept}: {exc}')
                reason = 'the saved one was refused'
            else:
                if settings.matches(saved):
                    self.dictionary_source = f'in_flight, reused from {path}'
                    self._freeze(saved, values, 'in_flight')
                    log.info(
                        f'dictionary {saved.dictionary_id}: REUSED the in-flight dictionary '
                        f'this vehicle learned before ({saved.num_textons} textons, '
                        f'{saved.method}) from {path}; relearn_dictionary:=true learns a new '
                        f'one. {self._describe()}'
                    )
                    return
                reason = (
                    f'the one saved at {path} has {saved.num_textons} textons by '
                    f'{saved.method}, the settings ask {settings.num_textons} by '
                    f'{settings.method}'
                )
        self._collector = InFlightPatchCollector(settings)
        log.info(
            f'LEARNING a new in-flight dictionary ({reason}): {settings.num_textons} textons by '
            f'{settings.method} from the first {settings.seconds:g} s of images; histograms '
            f'are published once it is frozen and saved to {path}'
        )

    def _freeze(self, dictionary: TextonDictionary, values: dict[str, Any], source: str) -> None:
        """Use this dictionary from now on and announce it on textons/dictionary."""
        self._extractor = make_extractor(values, dictionary)
        self._state = FROZEN
        self.dictionary_publisher.publish(
            dictionary_message(dictionary, source, self.get_clock().now().to_msg())
        )

    def _describe(self) -> str:
        extractor = self._extractor
        if extractor is None:
            return 'no texton dictionary yet'
        return (
            f'regions {list(extractor.region_names)}, {extractor.patches_per_region} patches '
            'per region'
        )

    def _learn(
        self, settings: InFlightSettings, patches: np.ndarray, frames: int, generation: int
    ) -> None:
        """Worker thread: learn, save, freeze. Never runs on the executor."""
        log = self.get_logger()

        def progress(_: str) -> None:
            if self._stopping.is_set() or generation != self._generation:
                raise LearningCancelledError('learning stopped')

        started = time.monotonic()
        try:
            dictionary = learn_in_flight(patches, settings, frames, progress)
        except LearningCancelledError:
            return
        except DictionaryError as exc:
            log.error(f'in-flight dictionary could not be learned, collecting again: {exc}')
            with self._lock:
                if generation == self._generation and self._collector is not None:
                    self._generation += 1
                    self._collector.restart()
                    self._state = COLLECTING
            return
        elapsed = time.monotonic() - started
        if generation != self._generation or self._stopping.is_set():
            return  # of a collection that restarted meanwhile: not this room's, not saved
        try:
            kept = save_in_flight_dictionary(dictionary, self.dictionary_path)
        except (OSError, DictionaryError) as exc:
            self.save_error = str(exc)
            log.error(
                f'in-flight dictionary {dictionary.dictionary_id} NOT saved ({exc}): it is used '
                'for this flight, the next start learns again'
            )
        else:
            self.saved_path = str(self.dictionary_path)
            if kept is not None:
                log.info(f'the previously saved in-flight dictionary is kept as {kept}')
        with self._lock:
            if generation != self._generation or self._stopping.is_set():
                return
            self.learning_seconds = elapsed
            self.dictionary_source = 'in_flight, learned in this flight'
            self._freeze(dictionary, self.params.values(), 'in_flight')
        log.info(
            f'dictionary {dictionary.dictionary_id}: LEARNED in flight and frozen '
            f'({dictionary.num_textons} textons by {dictionary.method}, '
            f'{dictionary.parameters["frames"]} frames, {patches.shape[0]} patches, '
            f'{elapsed:.1f} s of learning), saved to {self.saved_path or "nowhere"}; '
            f'publishing histograms now. {self._describe()}'
        )

    def _collect(self, stamp: float, pixels: np.ndarray, encoding: str) -> None:
        """One image of the collection phase: patches in, learning started when complete."""
        with self._lock:
            collector = self._collector
            if collector is None or self._state == FROZEN:
                return
            self.images_before_frozen += 1
            going_back = collector.last_stamp is not None and stamp < collector.last_stamp
            if self._state == LEARNING:
                if not going_back:
                    return
                self._generation += 1  # the running learn is of another flight's beginning
                collector.restart()
                collector.restarts += 1
                self._state = COLLECTING
            try:
                complete = collector.add(stamp, pixels, encoding)  # restarts when going back
            except ImageError as exc:
                self.rejections.reject('image', str(exc))
                return
            if going_back:
                self.get_logger().warning(
                    f'image stamps went back to {stamp:.3f} s before the dictionary was '
                    f'frozen: collection restarted ({collector.restarts} restarts)'
                )
            if not complete:
                return
            self._state = LEARNING
            generation = self._generation
            patches = collector.patches()
            frames = collector.frames
            settings = collector.settings
        self.get_logger().info(
            f'collected {patches.shape[0]} patches from {frames} images '
            f'({collector.seconds_collected:.1f} s): learning the in-flight dictionary'
        )
        self._worker = threading.Thread(
            target=self._learn,
            args=(settings, patches, frames, generation),
            name='textons',
            daemon=True,
        )
        self._worker.start()

    # -- parameters ---------------------------------------------------------------------------

    def _check(self, values: dict[str, Any]) -> str | None:
        try:
            check_parameters(values)
        except (CoreError, OSError) as exc:
            return str(exc)
        return None

    def _apply(self, values: dict[str, Any]) -> None:
        with self._lock:
            if values['dictionary_mode'] == 'file':
                path = dictionary_file(values)
                dictionary = load_dictionary(path)
                previous = self._extractor.dictionary if self._extractor else None
                if previous is None or previous.dictionary_id != dictionary.dictionary_id:
                    self.dictionary_source = path
                    self._freeze(dictionary, values, path)
                    self.get_logger().info(
                        f'dictionary {dictionary.dictionary_id} ({dictionary.num_textons} '
                        f'textons) from the file {path}. {self._describe()}'
                    )
                    return
                self._extractor = make_extractor(values, dictionary)
            elif self._extractor is not None:
                self._extractor = make_extractor(values, self._extractor.dictionary)

    # -- images -------------------------------------------------------------------------------

    def _on_image(self, msg: Image) -> None:
        self.images += 1
        try:
            pixels = image_from_buffer(msg.data, msg.height, msg.width, msg.step, msg.encoding)
        except ImageError as exc:
            self.rejections.reject(exc.reason, str(exc))
            return
        extractor = self._extractor
        if extractor is None:
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            self._collect(stamp, pixels, msg.encoding)
            return
        try:
            bins = extractor.compute_bins(pixels, msg.encoding)
        except ImageError as exc:
            self.rejections.reject(exc.reason, str(exc))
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
        extractor = self._extractor
        collector = self._collector
        values: dict[str, Any] = {
            'images': self.images,
            'published': self.published,
            'rejected': self.rejections.total,
            'dictionary_mode': self.mode,
            'dictionary_state': self._state,
            'dictionary_id': extractor.dictionary.dictionary_id if extractor else '',
            'dictionary_source': self.dictionary_source,
            **{f'rejected_{reason}': count for reason, count in self.rejections.counts.items()},
        }
        if self.mode == 'in_flight':
            values['dictionary_path'] = str(self.dictionary_path)
            values['images_before_frozen'] = self.images_before_frozen
            if collector is not None:
                values['collected_seconds'] = collector.seconds_collected
                values['in_flight_seconds'] = collector.settings.seconds
                values['collection_restarts'] = collector.restarts
            if self.learning_seconds is not None:
                values['learning_seconds'] = self.learning_seconds
            if self.save_error:
                values['save_error'] = self.save_error
        if self._state == COLLECTING and collector is not None:
            message = (
                f'collecting the in-flight dictionary: {collector.seconds_collected:.1f}/'
                f'{collector.settings.seconds:g} s (no histograms yet)'
            )
        elif self._state == LEARNING:
            message = 'learning the in-flight dictionary (no histograms yet)'
        else:
            message = f'frozen, dictionary {values["dictionary_id"]}'
        if self.save_error:
            return ERROR, f'{message}; the in-flight dictionary could not be saved', values
        if self.rejections.total:
            return WARN, f'{message}; {self.rejections.total} images rejected', values
        return OK, message, values

    def destroy_node(self) -> None:
        """Stop a running learn (it checks between rounds) before the node goes away."""
        self._stopping.set()
        worker = self._worker
        if worker is not None and worker is not threading.current_thread():
            worker.join(timeout=10.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the histogram node until Ctrl-C or shutdown."""
    sys.exit(run_node(HistogramNode, args))


if __name__ == '__main__':
    main()
