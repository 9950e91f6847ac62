"""Repair what the ROS 2 Jazzy PyPI wheels get wrong, inside one virtual environment only.

The wheels are built in a manylinux container whose interpreter lives in
``/opt/python/cp311-cp311``; their CMake export files keep that interpreter's include and
numpy paths, so any rosidl build against them fails with "non-existent path". This rewrites
those paths to the running interpreter's own. It only touches files under the given prefix
and is idempotent: a second run finds nothing to change.
"""

from __future__ import annotations

import argparse
import sys
import sysconfig
from pathlib import Path

BUILD_PREFIX = '/opt/python/cp311-cp311'


def replacement_paths() -> dict[str, str]:
    """Map each baked-in build-container path to this interpreter's equivalent."""
    import numpy

    return {
        f'{BUILD_PREFIX}/lib/python3.11/site-packages/numpy/_core/include': numpy.get_include(),
        f'{BUILD_PREFIX}/include/python3.11': sysconfig.get_paths()['include'],
    }


def repair(prefix: Path) -> list[Path]:
    """Rewrite the baked-in paths in every CMake file under ``prefix/share``."""
    if Path(sys.prefix).resolve() != prefix.resolve():
        raise SystemExit(f"refusing to repair {prefix}: run this with that environment's python")
    changed = []
    mapping = replacement_paths()
    for cmake_file in sorted((prefix / 'share').glob('*/cmake/*.cmake')):
        text = cmake_file.read_text(encoding='utf-8')
        if BUILD_PREFIX not in text:
            continue
        for old, new in mapping.items():
            text = text.replace(old, new)
        if BUILD_PREFIX in text:
            raise SystemExit(f'{cmake_file}: unknown {BUILD_PREFIX} path left (DESIGN §6)')
        cmake_file.write_text(text, encoding='utf-8')
        changed.append(cmake_file)
    return changed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--prefix', type=Path, default=Path(sys.prefix))
    args = parser.parse_args()
    changed = repair(args.prefix)
    print(f'repair_ros_wheels: {len(changed)} CMake file(s) rewritten under {args.prefix}')


if __name__ == '__main__':
    main()
