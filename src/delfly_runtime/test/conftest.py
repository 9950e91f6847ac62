"""Test set-up for the node runtime: make the package importable before colcon installs it,
and the helper module beside the tests (runtime_fakes) importable by the tests."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

if importlib.util.find_spec('delfly_runtime') is None:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
