"""Bringup: start a whole graph of nodes from a YAML file, without ROS launch (pure Python).

`load_graph` validates a graph file (every problem at once, before anything starts);
`Launcher(graph).run()` starts one OS process per entry and stops them all cleanly.
"""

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
