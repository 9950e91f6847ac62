"""The texton dictionary made in flight: one state machine for the histogram node and every
offline tool (the room suite, the in-process loop, `delfly evaluate`).

The robot learns in a room it has never seen, so its dictionary is made from that room:

    collecting -> learning -> frozen

Collecting: random patches of every image until `settings.seconds` of stamps have passed
(core.textons.InFlightPatchCollector). Learning: k-means (or competitive learning) over the
patches. Frozen: every later image gets histograms. Images before the freeze get none, as
live, and stamps going back before the freeze (a bag that loops, a restarted simulator)
restart the collection. Given a dictionary (a file's, or one this vehicle learned before)
it is frozen from the start.

How it learns is the one thing that differs, and it is chosen when it is made:
- `INLINE` (the offline tools, and the histogram node in the simulator's lockstep): at the
  image that completes the collection, in the caller's thread, so the same images always
  give the same histograms from the same frame on; an error in learning is raised to the
  caller (unless `raise_errors` is False: then as WORKER's).
- `WORKER` (the histogram node): on a thread of its own, so the image callback never waits.
  Images during learning are dropped; stamps going back while it learns throw that learn
  away (a generation counter), and a learn that fails starts the collection again.

Either way a learned dictionary is checked before it is kept (core.textons.dictionary_quality:
distinct textons, the contrast of the collected images, the histogram bins they fill): one
that fails (a lens cap, the lights off) is never saved nor frozen; the collection starts
again and `quality_problem` says why. Then it is saved (`save_to`, keeping an earlier one
aside) and frozen, and `on_frozen(dictionary)` announces each freeze (the node publishes it).
A saved dictionary is reused only when its textons pass the same check (`reusable_dictionary`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._fileio import keep_refused
from .errors import ConfigurationError, DictionaryError, ImageError
from .histogram import HistogramExtractor, placeholder_dictionary
from .log import Log
from .pipeline import HistogramFrame
from .textons import (
    InFlightPatchCollector,
    InFlightSettings,
    LearningCancelledError,
    TextonDictionary,
    dictionary_quality,
    learn_in_flight,
    load_dictionary,
    save_in_flight_dictionary,
)

COLLECTING, LEARNING, FROZEN = 'collecting', 'learning', 'frozen'
INLINE, WORKER = 'inline', 'worker'
STOP_TIMEOUT_S = 10.0


class InFlightDictionary:
    """The dictionary of one flight, collected, learned (INLINE or on a WORKER) and frozen;
    histograms of every image once it is. `extractor_options` are HistogramExtractor
    keyword arguments (regions, grid, ...), checked at once, not after the seconds of flight
    the dictionary takes."""

    def __init__(
        self,
        settings: InFlightSettings | None = None,
        dictionary: TextonDictionary | None = None,
        *,
        learning: str = INLINE,
        save_to: Path | None = None,
        on_frozen: Callable[[TextonDictionary], None] | None = None,
        log: Log | None = None,
        progress: Callable[[str], None] | None = None,
        raise_errors: bool | None = None,
        **extractor_options: Any,
    ) -> None:
        if learning not in (INLINE, WORKER):
            raise ValueError(f'learning must be {INLINE} or {WORKER}, got {learning!r}')
        self.settings = (settings or InFlightSettings()).validate()
        self.learning = learning
        # A learn that fails: raised to the caller (INLINE's default), or logged and the
        # collection started again (WORKER's; the histogram node's lockstep learns INLINE).
        self.raise_errors = learning == INLINE if raise_errors is None else raise_errors
        self.save_to = save_to
        self.extractor_options = dict(extractor_options)
        self._on_frozen = on_frozen
        self._log = log
        self._progress = progress
        # None when frozen from the start: nothing is collected then.
        self.collector = InFlightPatchCollector(self.settings) if dictionary is None else None
        self.state = COLLECTING
        self.extractor: HistogramExtractor | None = None
        self.frames_before_frozen = 0
        self.frozen_stamp: float | None = None
        self.learning_seconds: float | None = None
        self.saved_path: Path | None = None
        self.save_error = ''
        self.quality_problem = ''  # why the last learned dictionary was not kept
        self.quality_failures = 0
        self._lock = threading.Lock()
        self._generation = 0  # bumped when a collection restarts: a running learn is stale
        self._stopping = threading.Event()
        self._worker: threading.Thread | None = None
        self._make_extractor(dictionary or placeholder_dictionary(self.settings))
        if dictionary is not None:
            self.freeze(dictionary)

    @property
    def dictionary(self) -> TextonDictionary | None:
        """The frozen dictionary, or None before the freeze."""
        extractor = self.extractor
        return extractor.dictionary if extractor is not None else None

    def _make_extractor(self, dictionary: TextonDictionary) -> HistogramExtractor:
        return HistogramExtractor(dictionary, **self.extractor_options)

    def configure(self, **extractor_options: Any) -> None:
        """Other histogram options from now on (a frozen dictionary's extractor is made again
        with them; raises CoreError, nothing changed, when they are bad)."""
        with self._lock:
            current = self.extractor.dictionary if self.extractor is not None else None
            extractor = HistogramExtractor(
                current or placeholder_dictionary(self.settings), **extractor_options
            )
            self.extractor_options = dict(extractor_options)
            if current is not None and self.extractor is not None:
                extractor.colour.seed(self.extractor.colour)  # the flight's white balance
                self.extractor = extractor

    def freeze(self, dictionary: TextonDictionary, stamp: float | None = None) -> None:
        """Use this dictionary from now on (a file's, or another flight's)."""
        with self._lock:
            self._freeze(dictionary, stamp)

    def _freeze(self, dictionary: TextonDictionary, stamp: float | None) -> None:
        self.extractor = self._make_extractor(dictionary)
        collector = self.collector
        if collector is not None and collector.colour.count:
            # Learned here: the white balance it was learned with, held for the flight. A
            # file's or another flight's dictionary sets its balance from this flight.
            self.extractor.colour.seed(collector.colour)
            self.extractor.colour.lock()
        self.state = FROZEN
        self.frozen_stamp = stamp
        if self._on_frozen is not None:
            self._on_frozen(dictionary)

    def describe(self) -> str:
        """The histograms it makes, in words (for log lines)."""
        extractor = self.extractor
        if extractor is None:
            return 'no texton dictionary yet'
        return (
            f'regions {list(extractor.region_names)}, {extractor.patches_per_region} patches '
            'per region'
        )

    # --- images -----------------------------------------------------------------------------
    def add(self, stamp: float, image: np.ndarray, encoding: str = 'rgb8') -> np.ndarray | None:
        """(regions, R) frequencies once the dictionary is frozen, None before (the image is
        collected); ImageError for an image that cannot be used."""
        extractor = self.extractor
        if extractor is not None:
            return extractor.compute_bins(image, encoding)
        self.collect(stamp, image, encoding)
        return None

    def frame(
        self, stamp: float, image: np.ndarray, encoding: str = 'rgb8'
    ) -> HistogramFrame | None:
        """`add` as a pipeline describer (core.pipeline.Pipeline): the frame's histograms by
        region with the dictionary's id, None before the freeze."""
        bins = self.add(stamp, image, encoding)
        extractor = self.extractor
        if bins is None or extractor is None:
            return None
        histograms = dict(zip(extractor.region_names, bins, strict=True))
        return HistogramFrame(stamp, histograms, extractor.dictionary.dictionary_id)

    def collect(self, stamp: float, image: np.ndarray, encoding: str = 'rgb8') -> None:
        """One image before the freeze: its patches in, learning started when the collection
        is complete (ImageError, nothing collected, for an image that cannot be used)."""
        with self._lock:
            collector = self.collector
            if collector is None or self.state == FROZEN:
                return
            self.frames_before_frozen += 1
            going_back = collector.last_stamp is not None and stamp < collector.last_stamp
            if self.state == LEARNING:
                if not going_back:
                    return
                self._generation += 1  # the running learn is of another flight's beginning
                collector.restart()
                collector.restarts += 1
                self.state = COLLECTING
            complete = collector.add(stamp, image, encoding)  # restarts when going back
            if going_back and self._log is not None:
                self._log.warning(
                    f'image stamps went back to {stamp:.3f} s before the dictionary was '
                    f'frozen: collection restarted ({collector.restarts} restarts)'
                )
            if not complete:
                return
            self.state = LEARNING
            generation = self._generation
            patches = collector.patches()
            frames = collector.frames
            seconds = collector.seconds_collected
        if self._log is not None:
            self._log.info(
                f'collected {patches.shape[0]} patches from {frames} images ({seconds:.1f} s): '
                'learning the in-flight dictionary'
            )
        if self.learning == INLINE:
            self._learn(generation, patches, frames, stamp)
            return
        self._worker = threading.Thread(
            target=self._learn, args=(generation, patches, frames, stamp), name='textons'
        )
        self._worker.daemon = True
        self._worker.start()

    # --- learning -----------------------------------------------------------------------------
    def _stale(self, generation: int) -> bool:
        return generation != self._generation or self._stopping.is_set()

    def _learn(self, generation: int, patches: np.ndarray, frames: int, stamp: float) -> None:
        """Learn, save, freeze (on the worker thread, or inline)."""

        def progress(text: str) -> None:
            if self._stale(generation):
                raise LearningCancelledError('learning stopped')
            if self._progress is not None:
                self._progress(text)

        started = time.monotonic()
        try:
            dictionary = learn_in_flight(patches, self.settings, frames, progress)
        except LearningCancelledError:
            return
        except DictionaryError as exc:
            if self.raise_errors:
                raise
            if self._log is not None:
                self._log.error(
                    f'in-flight dictionary could not be learned, collecting again: {exc}'
                )
            self._collect_again(generation)
            return
        elapsed = time.monotonic() - started
        if self._stale(generation):
            return  # of a collection that restarted meanwhile: not this room's, not saved
        problem = dictionary_quality(dictionary, patches).problem()
        if problem is not None:
            self.quality_failures += 1
            self.quality_problem = problem
            if self._log is not None:
                self._log.warning(
                    f'in-flight dictionary {dictionary.dictionary_id} not good enough to keep '
                    f'({problem}): not saved, not used; collecting again '
                    f'({self.quality_failures} refused so far)'
                )
            self._collect_again(generation)
            return
        self.quality_problem = ''
        self._save(dictionary)
        with self._lock:
            if self._stale(generation):
                return
            self.learning_seconds = elapsed
            self._freeze(dictionary, stamp)
        if self._log is not None:
            where = str(self.saved_path) if self.saved_path is not None else 'nowhere'
            self._log.info(
                f'dictionary {dictionary.dictionary_id}: LEARNED in flight and frozen '
                f'({dictionary.num_textons} textons by {dictionary.method}, '
                f'{dictionary.parameters["frames"]} frames, {patches.shape[0]} patches, '
                f'{elapsed:.1f} s of learning), saved to {where}; '
                f'publishing histograms now. {self.describe()}'
            )

    def _collect_again(self, generation: int) -> None:
        """Start the collection again after a learn that gave no dictionary to keep."""
        with self._lock:
            if generation == self._generation and self.collector is not None:
                self._generation += 1
                self.collector.restart()
                self.state = COLLECTING

    def _save(self, dictionary: TextonDictionary) -> None:
        """Save a learned dictionary to `save_to` (an earlier one there is kept aside); a
        failure is kept in `save_error` and logged: the dictionary is used all the same."""
        path = self.save_to
        if path is None:
            return
        try:
            kept = save_in_flight_dictionary(dictionary, path)
        except (OSError, DictionaryError) as exc:
            self.save_error = str(exc)
            if self._log is not None:
                self._log.error(
                    f'in-flight dictionary {dictionary.dictionary_id} NOT saved ({exc}): it is '
                    'used for this flight, the next start learns again'
                )
            return
        self.saved_path = path
        if kept is not None and self._log is not None:
            self._log.info(f'the previously saved in-flight dictionary is kept as {kept}')

    def stop(self) -> None:
        """Stop a running learn (it checks between rounds) and wait for it."""
        self._stopping.set()
        worker = self._worker
        if worker is not None and worker is not threading.current_thread():
            worker.join(timeout=STOP_TIMEOUT_S)


def reusable_dictionary(
    path: Path, settings: InFlightSettings, relearn: bool, log: Log
) -> tuple[TextonDictionary | None, str]:
    """The vehicle's saved in-flight dictionary at `path` when `settings` would learn one
    like it (so the model of its last flight still fits), else None and why a new one is to
    be learned. A saved file that cannot be read, or whose textons fail the check a learned
    one must pass (distinct textons), is kept aside (one ERROR); one that cannot even be
    moved is a ConfigurationError: the node cannot start without overwriting it."""
    if relearn:
        return None, 'relearn_dictionary is set'
    if not path.exists():
        return None, f'no in-flight dictionary saved for this vehicle at {path}'
    try:
        saved = load_dictionary(path)
        problem = dictionary_quality(saved).problem()
        if problem is not None:
            raise DictionaryError(f'{path}: not good enough to reuse: {problem}')
    except DictionaryError as exc:
        try:
            kept = keep_refused(path)
        except OSError as move:
            raise ConfigurationError(
                f'{exc}; and it cannot be moved aside ({move}): fix or remove it, or set '
                'relearn_dictionary'
            ) from move
        log.error(f'saved in-flight dictionary refused, kept as {kept}: {exc}')
        return None, 'the saved one was refused'
    if settings.matches(saved):
        return saved, ''
    return None, (
        f'the one saved at {path} has {saved.num_textons} textons by {saved.method} (patches '
        f'normalised {saved.normalisation!r}), the settings ask {settings.num_textons} by '
        f'{settings.method} ({settings.normalisation!r})'
    )


class BlockDescriber:
    """Images in one at a time; once the dictionary is frozen, their histograms `block_frames`
    at a time (HistogramExtractor.compute_bins_many: the same bins as frame by frame, in
    matrix blocks). A block ends early where the image size or encoding changes."""

    def __init__(self, dictionary: InFlightDictionary, block_frames: int = 256) -> None:
        self.dictionary = dictionary
        self.block_frames = block_frames
        self._block: list[tuple[float, np.ndarray]] = []
        self._kind: tuple[tuple[int, ...], str] = ((), '')

    def add(
        self, stamp: float, image: np.ndarray, encoding: str = 'rgb8'
    ) -> Iterator[tuple[float, np.ndarray]]:
        """Take one image (collected while the dictionary is not frozen); returns the
        (stamp, (regions, R) bins) of the block it completed, if any."""
        if self.dictionary.extractor is None:
            self.dictionary.add(float(stamp), image, encoding)  # collecting: None until frozen
            return iter(())
        kind = (np.shape(image), encoding)
        done: Iterator[tuple[float, np.ndarray]] = iter(())
        if self._block and (kind != self._kind or len(self._block) >= self.block_frames):
            done = self.flush()
        self._kind = kind
        self._block.append((float(stamp), image))
        return done

    def flush(self) -> Iterator[tuple[float, np.ndarray]]:
        """The frames still waiting in a block."""
        block, self._block = self._block, []
        return self._described(block, self._kind[1]) if block else iter(())

    def _described(
        self, block: list[tuple[float, np.ndarray]], encoding: str
    ) -> Iterator[tuple[float, np.ndarray]]:
        extractor = self.dictionary.extractor
        assert extractor is not None  # a block holds frames of a frozen dictionary
        try:
            rows = extractor.compute_bins_many([image for _, image in block], encoding)
        except ImageError:  # a bad frame: frame by frame, so it fails where it lies
            rows = None
        for index, (stamp, image) in enumerate(block):
            bins = rows[index] if rows is not None else extractor.compute_bins(image, encoding)
            yield stamp, bins


def in_flight_histograms(
    frames: Iterable[Sequence[Any]],
    stream: InFlightDictionary,
    block_frames: int = 256,
) -> Iterator[tuple[float, dict[str, np.ndarray], str]]:
    """(stamp, {region: bins}, dictionary_id) of every frame after the dictionary froze.

    frames: (stamp, image, encoding) in time order, as FlightLogReader.images() yields; they
    are matched `block_frames` at a time (BlockDescriber), so this reads that many ahead. The
    stream keeps its state (dictionary, frames before the freeze) for the caller to report;
    to read the same flight again with it, skip its first `frames_before_frozen` frames.
    Raises DictionaryError when the frames end before the dictionary could be learned.
    """
    blocks = BlockDescriber(stream, block_frames)

    def named(
        described: Iterator[tuple[float, np.ndarray]],
    ) -> Iterator[tuple[float, dict[str, np.ndarray], str]]:
        for stamp, bins in described:
            extractor = stream.extractor
            assert extractor is not None  # described frames are of a frozen dictionary
            names, dictionary_id = extractor.region_names, extractor.dictionary.dictionary_id
            yield stamp, dict(zip(names, bins, strict=True)), dictionary_id

    for stamp, image, encoding in frames:
        yield from named(blocks.add(stamp, image, encoding))
    yield from named(blocks.flush())
    if stream.dictionary is None:
        collector = stream.collector
        assert collector is not None  # a stream frozen from the start has a dictionary
        raise DictionaryError(
            f'the images end after {collector.seconds_collected:.1f} s '
            f'({collector.frames} frames), before the {stream.settings.seconds:g} s the '
            'in-flight dictionary is learned from: no histograms (fly longer, lower the '
            'in-flight seconds, or use a dictionary file)'
        )
