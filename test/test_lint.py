"""The repository's static checks as tests, each with its one configuration in pyproject.toml:
ruff (lint and format) and mypy --strict.

mypy's checked files are listed once, in [tool.mypy] files, so `mypy` on the command line and
this test check the same code. The list names the package directories, so a new module is
checked without being listed; a new package is caught by the coverage test below.
"""

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]


def run_tool(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    """`python -m <module> <args>` in the repository, its output kept for the message."""
    return subprocess.run(
        [sys.executable, '-m', module, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=False,
    )


def test_ruff_check_is_clean() -> None:
    result = run_tool('ruff', 'check', '--no-cache', '.')
    assert result.returncode == 0, result.stdout + result.stderr


def test_ruff_format_is_clean() -> None:
    result = run_tool('ruff', 'format', '--no-cache', '--check', '.')
    assert result.returncode == 0, result.stdout + result.stderr


def test_checked_files_exist_and_strict_mode_is_on() -> None:
    config = tomllib.loads((REPO / 'pyproject.toml').read_text())['tool']['mypy']
    assert config['strict'] is True
    missing = [name for name in config['files'] if not (REPO / name).exists()]
    assert not missing, f'[tool.mypy] files names paths that do not exist: {missing}'


def test_every_python_package_of_src_is_checked() -> None:
    """Each src/<package>/<package>/ Python package lies under one of the checked paths."""
    config = tomllib.loads((REPO / 'pyproject.toml').read_text())['tool']['mypy']
    checked = [(REPO / name).resolve() for name in config['files']]
    packages = [
        init.parent
        for init in sorted(REPO.glob('src/*/*/__init__.py'))
        if init.parent.name == init.parent.parent.name  # the ament_python layout, no tests
    ]
    assert packages, 'no Python packages found under src/'
    unchecked = [
        str(package.relative_to(REPO))
        for package in packages
        if not any(package == path or path in package.parents for path in checked)
    ]
    assert not unchecked, f'Python packages outside [tool.mypy] files: {unchecked}'


def test_mypy_strict_is_clean() -> None:
    result = run_tool('mypy')
    assert result.returncode == 0, result.stdout + result.stderr
