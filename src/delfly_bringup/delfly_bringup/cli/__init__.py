"""The `delfly` command: launch a graph, run one executable, inspect topics (no ros2cli here)."""

from delfly_bringup.cli.main import main

__all__ = ['main']
