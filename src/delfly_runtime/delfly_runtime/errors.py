"""Exception classes of the node runtime (no rclpy here: the cores derive from `ConfigError`).

`DelflyRuntimeError` is the runtime's one base. `ConfigError` is what a node's configuration
being refused means to the entry point: `entry.run_node` ends the process with one line and
EXIT_CONFIG (which the launcher never respawns) for any of its subclasses. A package's own
configuration errors derive from it (the learner core's ConfigurationError does), so the
runtime catches them without importing the package.
"""


class DelflyRuntimeError(Exception):
    """Base class of every error the node runtime raises on purpose."""


class ConfigError(DelflyRuntimeError):
    """A node refuses its configuration: the process ends with EXIT_CONFIG, never respawned."""
