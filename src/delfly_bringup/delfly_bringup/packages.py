"""Find packages and executables the way ament_index and `ros2 run` do, without ROS imports.

A package is installed in the first prefix of AMENT_PREFIX_PATH that has the marker file
share/ament_index/resource_index/packages/<package>; its executables live in
<prefix>/lib/<package>/. This keeps `delfly run` and `delfly launch` usable (and fast) in a
shell where rclpy is not importable.
"""

from __future__ import annotations

import os
from pathlib import Path

from delfly_bringup.errors import ExecutableNotFoundError, PackageNotFoundError

_MARKER = Path('share', 'ament_index', 'resource_index', 'packages')


def _prefixes() -> list[Path]:
    return [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]


def package_prefix(package: str) -> Path:
    """The install prefix of `package` (first match on AMENT_PREFIX_PATH)."""
    if not package or '/' in package or package.startswith('.'):
        raise PackageNotFoundError(f'invalid package name {package!r}')
    for prefix in _prefixes():
        if (prefix / _MARKER / package).is_file():
            return prefix
    if not _prefixes():
        raise PackageNotFoundError(
            f'package {package!r} not found: AMENT_PREFIX_PATH is empty (source env.sh)'
        )
    raise PackageNotFoundError(f'package {package!r} not found on AMENT_PREFIX_PATH')


def package_share(package: str) -> Path:
    """share/<package> of an installed package (where graphs and config files go)."""
    return package_prefix(package) / 'share' / package


def package_executables(package: str) -> list[str]:
    """Names of the executables in lib/<package>/, sorted."""
    folder = package_prefix(package) / 'lib' / package
    if not folder.is_dir():
        return []
    return sorted(p.name for p in folder.iterdir() if p.is_file() and os.access(p, os.X_OK))


def executable_path(package: str, executable: str) -> Path:
    """<prefix>/lib/<package>/<executable>, checked to exist and be executable."""
    if not executable or '/' in executable:
        raise ExecutableNotFoundError(f'invalid executable name {executable!r}')
    path = package_prefix(package) / 'lib' / package / executable
    if path.is_file() and os.access(path, os.X_OK):
        return path
    known = ', '.join(package_executables(package)) or 'none'
    raise ExecutableNotFoundError(
        f'package {package!r} has no executable {executable!r} (it has: {known})'
    )
