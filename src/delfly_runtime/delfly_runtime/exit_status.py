"""Exit statuses of a node process (no rclpy here: the launcher reads them too)."""

# A node that refuses its configuration (sysexits' EX_CONFIG): the launcher does not respawn
# it, since the same parameters would be refused again.
EXIT_CONFIG = 78
# rcl cannot parse the command line (e.g. a --params-file that does not exist or parse).
EXIT_USAGE = 2
# A start-up callback of the node ended in an error it did not handle (sysexits'
# EX_SOFTWARE): the launcher respawns it (respawn, respawn_max), since the next start may
# find what failed (a file, a folder) fixed.
EXIT_STARTUP = 70
