"""package.xml says exactly what each package's code imports, and the packages form one order.

The layering (DESIGN.md section 3, kept beside the repository): messages <- node runtime <-
learner (core, nodes) <- sim bridge <- hw bridge <- bringup (graphs, launcher, the `delfly`
command, the emulator's process, experiments). A user who puts the learner on another robot
installs neither the simulator nor MAVLink, and one who flies a real DelFly installs no
simulator, so an import that points up this order, or a declared dependency the code does not
use, is a bug even when everything is installed here. There is no exception list: every
package is checked against the same order.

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

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parent.parent
SRC = REPO / 'src'

# Lowest first: a package may depend only on packages before it.
LAYERS = [
    'delfly_ssl_msgs',
    'delfly_runtime',
    'delfly_ssl_learner',
    'delfly_sim_bridge',
    'delfly_hw_bridge',
    'delfly_bringup',
]
PYTHON_PACKAGES = LAYERS[1:]

# Import name -> the rosdep key package.xml uses for it (ROS packages are their own key; a
# library only on PyPI gets rosdep's `-pip` key).
ROSDEP_KEYS = {
    'apsw': 'python3-apsw',
    'argcomplete': 'python3-argcomplete',
    'backports': 'python3-backports-zstd-pip',
    'cv2': 'python3-opencv',
    'dask': 'python3-dask',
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


def test_the_hw_bridge_needs_no_simulator() -> None:
    # A real DelFly flies without the simulator: the emulator's simulator vehicle is bringup's.
    assert 'delfly_sim_bridge' not in exec_depends('delfly_hw_bridge')
    assert 'delfly_sim_bridge' not in imported_roots('delfly_hw_bridge')


def test_every_package_is_in_the_layers() -> None:
    on_disk = sorted(p.parent.name for p in SRC.glob('*/package.xml'))
    assert on_disk == sorted(LAYERS)


# Modules of the runtime that import nothing outside the standard library: the launcher reads
# the exit statuses without starting ROS, and the ROS-free cores of every package derive their
# configuration errors from `errors` and describe their config fields with `fields`.
PLAIN_RUNTIME_MODULES = ('exit_status', 'errors', 'fields')


@pytest.mark.parametrize('module', PLAIN_RUNTIME_MODULES)
def test_the_runtimes_plain_modules_need_no_rclpy(module: str) -> None:
    path = SRC / 'delfly_runtime' / 'delfly_runtime' / f'{module}.py'
    tree = ast.parse(path.read_text())
    imported = {
        (alias.name if isinstance(n, ast.Import) else n.module or '').split('.')[0]
        for n in ast.walk(tree)
        if isinstance(n, ast.Import | ast.ImportFrom)
        for alias in n.names
    }
    assert imported <= set(sys.stdlib_module_names) | {'__future__'}, imported


def test_the_runtime_package_imports_nothing_on_import() -> None:
    # `import delfly_runtime.errors` from a core must not pull rclpy in through __init__.
    init = ast.parse((SRC / 'delfly_runtime' / 'delfly_runtime' / '__init__.py').read_text())
    assert not [n for n in ast.walk(init) if isinstance(n, ast.Import | ast.ImportFrom)]
