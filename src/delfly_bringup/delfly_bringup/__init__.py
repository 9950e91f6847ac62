"""Bringup: start a whole graph of nodes from a YAML file, without ROS launch (pure Python).

`load_graph` validates a graph file (every problem at once, before anything starts);
`Launcher(graph).run()` starts one OS process per entry and stops them all cleanly.

The names below are imported when first used (PEP 562), so `delfly node info`, which needs
none of them, does not pay for the graph and launcher modules at start.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from delfly_bringup.errors import (
        BringupError,
        ExecutableNotFoundError,
        GraphError,
        PackageNotFoundError,
        SubstitutionError,
    )
    from delfly_bringup.graph import (
        Graph,
        LaunchArgument,
        ProcessSpec,
        apply_overrides,
        find_graph,
        graph_arguments,
        installed_graphs,
        load_graph,
        parse_graph,
        parse_launch_arguments,
        show_arguments,
    )
    from delfly_bringup.launcher import Launcher, build_command
    from delfly_bringup.packages import (
        executable_path,
        package_executables,
        package_prefix,
        package_share,
    )

__all__ = [
    'BringupError',
    'ExecutableNotFoundError',
    'Graph',
    'GraphError',
    'LaunchArgument',
    'Launcher',
    'PackageNotFoundError',
    'ProcessSpec',
    'SubstitutionError',
    'apply_overrides',
    'build_command',
    'executable_path',
    'find_graph',
    'graph_arguments',
    'installed_graphs',
    'load_graph',
    'package_executables',
    'package_prefix',
    'package_share',
    'parse_graph',
    'parse_launch_arguments',
    'show_arguments',
]


_MODULES = {
    'BringupError': 'errors',
    'ExecutableNotFoundError': 'errors',
    'GraphError': 'errors',
    'PackageNotFoundError': 'errors',
    'SubstitutionError': 'errors',
    'Graph': 'graph',
    'LaunchArgument': 'graph',
    'ProcessSpec': 'graph',
    'apply_overrides': 'graph',
    'find_graph': 'graph',
    'graph_arguments': 'graph',
    'installed_graphs': 'graph',
    'load_graph': 'graph',
    'parse_graph': 'graph',
    'parse_launch_arguments': 'graph',
    'show_arguments': 'graph',
    'Launcher': 'launcher',
    'build_command': 'launcher',
    'executable_path': 'packages',
    'package_executables': 'packages',
    'package_prefix': 'packages',
    'package_share': 'packages',
}


def __getattr__(name: str) -> Any:
    module = _MODULES.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(f'{__name__}.{module}'), name)
    globals()[name] = value
    return value
