"""Foxglove's own JavaScript client (@foxglove/ws-protocol) run from the tests: tools/web/
probe.mjs subscribes and decodes, tools/web/call.mjs gets and sets parameters, calls services
and publishes, each printing one JSON result. Node.js is a test dependency like Chromium:
without it these tests skip, visibly, and in CI (DELFLY_REQUIRE_BROWSER) they fail."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[3]
WEB = REPO / 'tools' / 'web'


def skip_for(missing: str | None) -> None:
    """Skip with the reason, visibly; CI (.ci/run sets DELFLY_REQUIRE_BROWSER) fails instead."""
    if missing is None:
        return
    if os.environ.get('DELFLY_REQUIRE_BROWSER'):
        pytest.fail(f'this test must run here (DELFLY_REQUIRE_BROWSER is set): {missing}')
    pytest.skip(missing)


def node_client_missing() -> str | None:
    if shutil.which('node') is None:
        return 'node is not installed (apt-get install nodejs npm)'
    if not (WEB / 'node_modules' / '@foxglove' / 'ws-protocol').is_dir():
        return 'tools/web/node_modules is missing (tools/setup runs npm ci when npm exists)'
    return None


def run_script(script: str, arguments: list[str], timeout: float) -> dict[str, Any]:
    """Run tools/web/<script> (it gives up after `timeout` s); its JSON result and 'status'."""
    result = subprocess.run(
        ['node', str(WEB / script), *arguments, '--timeout', str(timeout)],
        capture_output=True,
        text=True,
        timeout=timeout + 20,
        check=False,
        cwd=WEB,
    )
    assert result.stdout, result.stderr[-2000:]
    return {'status': result.returncode, **json.loads(result.stdout)}


def probe(
    url: str,
    topics: list[str],
    count: int,
    timeout: float = 40.0,
    subprotocol: str | None = None,
    keep: bool = False,
) -> dict[str, Any]:
    """probe.mjs: subscribe to `topics` until each had `count` messages (`keep`: all of them
    in the result, else the first and the last)."""
    extra = ['--subprotocol', subprotocol] if subprotocol else []
    extra += ['--keep'] if keep else []
    return run_script('probe.mjs', [url, *topics, '--count', str(count), *extra], timeout)


def call(url: str, steps: list[dict[str, Any]], timeout: float = 30.0) -> dict[str, Any]:
    """call.mjs: the steps (get, set, watch, call, publish, wait) in order."""
    return run_script('call.mjs', [url, json.dumps(steps)], timeout)
