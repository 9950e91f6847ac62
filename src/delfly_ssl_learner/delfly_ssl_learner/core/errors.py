"""Exception classes of the learning core, so callers can catch exactly what they expect."""


class CoreError(Exception):
    """Base class of every error raised on purpose by the learning core."""


class ImageError(CoreError):
    """An image cannot be turned into texton histograms (encoding, size, dtype, step)."""


class DictionaryError(CoreError):
    """A texton dictionary is invalid, or a dictionary file is damaged or forged."""


class LearnerError(CoreError):
    """A learner was given samples of the wrong shape or content."""


class ModelFileError(CoreError):
    """A model file is truncated, forged, of an unknown version or otherwise unusable."""


class DictionaryMismatchError(ModelFileError):
    """A model file was made with another texton dictionary than the one in use."""


class ConfigurationError(CoreError):
    """A parameter value is outside what the core can work with."""
