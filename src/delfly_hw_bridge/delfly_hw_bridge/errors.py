"""The exceptions of delfly_hw_bridge: one base, so a caller can catch exactly this package's.

Each error that is also a bad value keeps ValueError as a second base, so code that expects
the built-in kind (e.g. the link's handler guard) still sees it.
"""


class HwBridgeError(Exception):
    """Base class of every error delfly_hw_bridge raises on purpose."""


class BridgeConfigError(HwBridgeError):
    """A parameter combination the bridge cannot start with (e.g. an unreadable dictionary)."""
