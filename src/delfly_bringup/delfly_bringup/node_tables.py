"""The parameter table of a node executable, for the launcher's checks before anything starts.

Every delfly-ssl node module declares its parameters once, in a module-level `PARAMS` tuple
of the runtime's ParamSpecs (the table the node declares from, and test/test_config_files.py
reads). The executable `lib/<package>/<name>` that a graph runs is a console script; the
script names its entry point (setuptools: `load_entry_point('dist==1.0', 'console_scripts',
'name')`; pip: `from module import main`), and so the module. Importing it (rclpy, the
node's core) costs about half a second for all of a graph's nodes together, once per
launch, and is done only here. An executable without such a table (a plain script, a test's
probe node) gets no checks: None.
"""

from __future__ import annotations

import functools
import importlib
import re
from importlib import metadata
from pathlib import Path
from typing import Any

_SETUPTOOLS = re.compile(r"load_entry_point\('([^'=]+)[^']*', 'console_scripts', '([^']+)'\)")
_PIP = re.compile(r'^from ([\w.]+) import main$', re.MULTILINE)

# Parameters every node has besides its table: rclpy's use_sim_time, and the runtime's
# read-only `executor` (runtime.executor.make_executor), with their defaults.
BUILTIN_DEFAULTS: dict[str, Any] = {'use_sim_time': False, 'executor': 'group_threads'}


def entry_module(executable: Path) -> str | None:
    """The module whose `main` the console script `executable` runs, or None."""
    try:
        text = executable.read_text(encoding='utf-8', errors='replace')[:4096]
    except OSError:
        return None
    match = _SETUPTOOLS.search(text)
    if match is not None:
        try:
            entries = metadata.distribution(match.group(1)).entry_points
        except metadata.PackageNotFoundError:
            return None
        for entry in entries:
            if entry.group == 'console_scripts' and entry.name == match.group(2):
                return entry.value.partition(':')[0].strip()
        return None
    found = _PIP.search(text)
    return found.group(1) if found else None


@functools.cache
def node_table(executable: Path) -> dict[str, Any] | None:
    """{name: default} of every parameter the node the executable starts takes (its PARAMS
    and the built-in ones), or None when there is no table to check against."""
    module_name = entry_module(executable)
    if module_name is None:
        return None
    try:
        module = importlib.import_module(module_name)
    except ImportError:
        return None  # not importable here: the node's own start reports why
    specs = getattr(module, 'PARAMS', None)
    if specs is None:
        return None
    table = dict(BUILTIN_DEFAULTS)
    for spec in specs:
        table[spec.name] = spec.default
    return table
