"""package.xml says exactly what each package's code imports, and the packages form one order.

The layering (DESIGN.md section 3): messages <- learner (core, nodes, node runtime) <- sim bridge
<- hw bridge <- bringup (graphs, launcher, the `delfly` command, experiments). A user who puts
the learner on another robot installs neither the simulator nor MAVLink, so an import that
points up this order is a bug even when everything is installed here.

The imports are read with `ast` from each package's modules (not its tests), including the
ones made inside functions, so an optional import is declared too.
"""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SRC = REPO / 'src'

# Lowest first: a package may depend only on packages before it.
LAYERS = [
    'delfly_ssl_msgs',
    'delfly_ssl_learner',
    'delfly_sim_bridge',
    'delfly_hw_bridge',
    'delfly_bringup',
]
PYTHON_PACKAGES = LAYERS[1:]

# Import name -> the rosdep key package.xml uses for it (ROS packages are their own key; a
# library only on PyPI gets rosdep's `-pip` key).
ROSDEP_KEYS = {
    'argcomplete': 'python3-argcomplete',
    'backports': 'python3-backports-zstd-pip',
    'cv2': 'python3-opencv',
    'foxglove': 'python3-foxglove-sdk-pip',
    'lz4': 'python3-lz4',
    'matplotlib': 'python3-matplotlib',
    'mcap': 'python3-mcap-pip',
    'numpy': 'python3-numpy',
    'pymavlink': 'python3-pymavlink',
    'rosbags': 'python3-rosbags-pip',
    'skimage': 'python3-skimage',
    'sklearn': 'python3-sklearn',
    'yaml': 'python3-yaml',
    'zstandard': 'python3-zstandard',
}
# Run-time dependencies a package uses without importing them, and why.
USED_WITHOUT_IMPORT = {
    # the bag typestore reads delfly_ssl_msgs' .msg files from the package's share folder
    'delfly_sim_bridge': {'delfly_ssl_msgs'},
}


def imported_roots(package: str) -> dict[str, set[str]]:
    """Top-level names a package's own modules import -> the files that import them."""
    found: dict[str, set[str]] = {}
    for path in sorted((SRC / package / package).rglob('*.py')):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                root = name.split('.')[0]
                if root != package and root not in sys.stdlib_module_names:
                    found.setdefault(root, set()).add(str(path.relative_to(SRC)))
    return found


GRAPH_REFERENCE = re.compile(
    r'^\s*package:\s*(\w+)|\$\((?:exec|find-pkg-share|find-pkg-prefix)\s+(\w+)', re.M
)


def started_packages(package: str) -> set[str]:
    """Packages whose executables or files a package's graphs start or read (not imported)."""
    found: set[str] = set()
    for path in (SRC / package).glob('graphs/*.yaml'):
        for match in GRAPH_REFERENCE.finditer(path.read_text()):
            found.add(match.group(1) or match.group(2))
    return found - {package}


def exec_depends(package: str) -> set[str]:
    """The <depend> and <exec_depend> entries of a package.xml."""
    root = ElementTree.parse(SRC / package / 'package.xml').getroot()
    return {e.text.strip() for tag in ('depend', 'exec_depend') for e in root.iter(tag) if e.text}


@pytest.mark.parametrize('package', PYTHON_PACKAGES)
def test_package_xml_lists_exactly_what_the_code_imports(package: str) -> None:
    imports = imported_roots(package)
    wanted = {ROSDEP_KEYS.get(name, name): files for name, files in imports.items()}
    declared = exec_depends(package)
    missing = {key: sorted(files) for key, files in wanted.items() if key not in declared}
    unused = sorted(
        declared
        - set(wanted)
        - started_packages(package)
        - USED_WITHOUT_IMPORT.get(package, set())
    )
    assert not missing, f'{package}: imported but not in package.xml: {missing}'
    assert not unused, f'{package}: in package.xml but never imported: {unused}'


@pytest.mark.parametrize('package', PYTHON_PACKAGES)
def test_graphs_start_only_declared_packages(package: str) -> None:
    undeclared = sorted(started_packages(package) - exec_depends(package))
    assert not undeclared, f'{package}: its graphs start packages package.xml lacks: {undeclared}'


@pytest.mark.parametrize('package', PYTHON_PACKAGES)
def test_dependencies_point_down_the_layers(package: str) -> None:
    rank = LAYERS.index(package)
    ours = {name for name in exec_depends(package) if name in LAYERS}
    upward = sorted(name for name in ours if LAYERS.index(name) >= rank)
    assert not upward, f'{package} depends on {upward}, which are not below it in {LAYERS}'
    imports = imported_roots(package)
    upward_imports = {
        name: sorted(files)
        for name, files in imports.items()
        if name in LAYERS and LAYERS.index(name) > rank
    }
    assert not upward_imports, f'{package} imports packages above it: {upward_imports}'


def test_every_package_is_in_the_layers() -> None:
    on_disk = sorted(p.parent.name for p in SRC.glob('*/package.xml'))
    assert on_disk == sorted(LAYERS)


def test_the_launchers_exit_statuses_need_no_rclpy() -> None:
    # The launcher (bringup) reads the node runtime's exit statuses without starting ROS.
    path = SRC / 'delfly_ssl_learner/delfly_ssl_learner/runtime/exit_status.py'
    tree = ast.parse(path.read_text())
    assert not [n for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom)]
