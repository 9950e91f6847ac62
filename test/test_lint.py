"""The repository's one linter and formatter configuration (ruff, pyproject.toml) as a test."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def run_ruff(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, '-m', 'ruff', *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=False,
    )


def test_ruff_check_is_clean() -> None:
    result = run_ruff('check', '--no-cache', '.')
    assert result.returncode == 0, result.stdout + result.stderr


def test_ruff_format_is_clean() -> None:
    result = run_ruff('format', '--no-cache', '--check', '.')
    assert result.returncode == 0, result.stdout + result.stderr
