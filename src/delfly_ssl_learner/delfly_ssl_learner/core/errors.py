"""Exception classes of delfly_ssl_learner, so callers can catch exactly what they expect.

`DelflySslError` is the one base of the package: every error it raises on purpose (core and
nodes) derives from it, so a top-level handler needs one clause. The other packages have
their own bases (delfly_runtime's DelflyRuntimeError, SimBridgeError, HwBridgeError, and
BringupError for the graphs, the CLI and the experiments), which test/test_error_hierarchy.py
walks.
Errors that are also a bad value or a failed run keep ValueError/RuntimeError as a second
base for callers that expect the built-in kind. `ConfigurationError` is also the node
runtime's `ConfigError`, so a node that refuses its configuration ends with EXIT_CONFIG
(delfly_runtime.errors is plain Python: the core stays free of ROS).
"""

from delfly_runtime.errors import ConfigError


class DelflySslError(Exception):
    """Base class of every error delfly_ssl_learner raises on purpose."""


class CoreError(DelflySslError):
    """Base class of every error raised on purpose by the learning core."""


class ImageError(CoreError):
    """An image cannot be turned into texton histograms (encoding, size, dtype, step).

    `reason` is the short key nodes count rejections under; each kind of bad image has its
    own subclass, so nobody has to read it out of the message text.
    """

    reason = 'image'


class ImageEncodingError(ImageError):
    """An encoding the histograms cannot be made from."""

    reason = 'encoding'


class EmptyImageError(ImageError):
    """An image of zero width or height."""

    reason = 'empty'


class ImageStepError(ImageError):
    """A row step shorter than width x channels."""

    reason = 'step'


class ImageBufferError(ImageError):
    """A data buffer shorter than step x height."""

    reason = 'size'


class DictionaryError(CoreError):
    """A texton dictionary is invalid, or a dictionary file is damaged or forged."""


class LearnerError(CoreError):
    """A learner was given samples of the wrong shape or content."""


class ModelFileError(CoreError):
    """A model file is truncated, forged, of an unknown version or otherwise unusable."""


class DictionaryMismatchError(ModelFileError):
    """A model file was made with another texton dictionary than the one in use."""


class ConfigurationError(CoreError, ConfigError):
    """A parameter value is outside what the core can work with."""
