"""Conversions between the bridge's core samples and delfly_ssl_msgs / the learner's files.

delfly_ssl_msgs and delfly_ssl_learner's dictionary reader are imported lazily, so the link,
odometry and proximity run without them.
"""

from __future__ import annotations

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
