"""The exceptions of delfly_sim_bridge: one base, so a caller can catch exactly this package's.

Every error keeps its built-in kind as a second base (ValueError for bad values, RuntimeError
for files that cannot be read or written, LookupError for unknown types), so code that
expects that kind still sees it.
"""


class SimBridgeError(Exception):
    """Base class of every error delfly_sim_bridge raises on purpose."""
