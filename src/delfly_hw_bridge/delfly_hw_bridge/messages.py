"""Conversions between the bridge's core samples and delfly_ssl_msgs / the learner's files.

delfly_ssl_msgs and delfly_ssl_learner's dictionary reader are imported lazily, so the link,
odometry and proximity run without them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from std_msgs.msg import Header

from .errors import BridgeConfigError
from .mavlink.mapping import HistogramSample


def read_dictionary_fingerprint(path: str) -> tuple[str, int]:
    """(dictionary_id, number of bins) of a delfly_ssl_learner texton dictionary file."""
    dictionary = _load_dictionary(path)
    return dictionary.dictionary_id, dictionary.num_textons


def _load_dictionary(path: str) -> Any:
    """The texton dictionary in `path`; BridgeConfigError when it cannot be read."""
    try:
        from delfly_ssl_learner.core.errors import DictionaryError
        from delfly_ssl_learner.core.textons import load_dictionary
    except ImportError as exc:
        raise BridgeConfigError('dictionary_file needs delfly_ssl_learner installed') from exc
    try:
        return load_dictionary(path)
    except (DictionaryError, OSError) as exc:
        raise BridgeConfigError(f'cannot read texton dictionary {path!r}: {exc}') from exc


@dataclass(frozen=True)
class ExpectedDictionary:
    """The dictionary on-board histograms must be made with: its id ('' when only the board
    says, by the fingerprint it sends) and its number of bins (None when not known)."""

    dictionary_id: str = ''
    num_bins: int | None = None

    @classmethod
    def configured(cls, dictionary_id: str, path: str) -> ExpectedDictionary:
        """From the bridge's dictionary_id and dictionary_file (BridgeConfigError when they
        contradict each other or the file cannot be read)."""
        if not path:
            return cls(dictionary_id)
        file_id, bins = read_dictionary_fingerprint(path)
        if dictionary_id and dictionary_id != file_id:
            raise BridgeConfigError(
                f'dictionary_id {dictionary_id} contradicts dictionary_file {path} ({file_id})'
            )
        return cls(file_id, bins)

    def refusal(self, sample: HistogramSample) -> tuple[str, str] | None:
        """(counter key, reason) when a frame's histograms must be refused, else None.

        The camera board sends its own fingerprint with every region. Both present and
        different: the board uses another dictionary than the graph expects, and a learner
        fed those bins would learn nonsense, so the frame is refused. Neither present: nobody
        can tell, refused too. Bins of another count than the expected dictionary's as well.
        """
        sent, expected = sample.dictionary_id, self.dictionary_id
        if sent and expected and sent != expected:
            return (
                'dictionary_mismatch',
                f'dictionary mismatch: camera board sends {sent}, expected {expected}',
            )
        if not (sent or expected):
            return (
                'dictionary_unknown',
                'no dictionary fingerprint: set dictionary_file or dictionary_id',
            )
        if self.num_bins is not None and any(len(r.bins) != self.num_bins for r in sample.regions):
            return (
                'histogram_length',
                f'histogram length differs from the dictionary ({self.num_bins})',
            )
        return None

    def published_id(self, sample: HistogramSample) -> str:
        """The dictionary_id a frame that was not refused is published with."""
        return self.dictionary_id or sample.dictionary_id


def histograms_to_msg(sample: HistogramSample, header: Header, dictionary_id: str) -> Any:
    """The one place that needs delfly_ssl_msgs; imported lazily so the rest runs without it."""
    from delfly_ssl_msgs.msg import TextonHistogram, TextonHistogramArray

    msg = TextonHistogramArray()
    msg.header = header
    msg.dictionary_id = dictionary_id
    msg.histograms = [
        TextonHistogram(region=r.region, num_patches=r.num_patches, bins=list(r.bins))
        for r in sample.regions
    ]
    return msg


def dictionary_to_msg(path: str, header: Header, expected_id: str) -> Any:
    """The latched textons/dictionary announcement of the board's dictionary file, so a
    learner expects what the on-board histograms are made with (None without the msgs)."""
    try:
        from delfly_ssl_msgs.msg import TextonDictionary
    except ImportError:
        return None
    dictionary = _load_dictionary(path)
    if dictionary.dictionary_id != expected_id:
        raise BridgeConfigError(f'{path} changed while the bridge started')
    return TextonDictionary(
        header=header,
        dictionary_id=dictionary.dictionary_id,
        method=dictionary.method,
        source=path,
        num_textons=dictionary.num_textons,
        patch_size=dictionary.patch_size,
        textons=dictionary.textons.ravel().tolist(),
    )
