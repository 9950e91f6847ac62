"""Integration tests: the helper modules beside them are importable, and each test gets a
ROS domain of its own, so nodes a previous test left shutting down never answer it."""

import itertools
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
# the bringup tests' helpers: Foxglove's JavaScript client (web_clients), raw sockets (ws_peer)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'src' / 'delfly_bringup' / 'test'))

_domains = itertools.count()


@pytest.fixture(autouse=True)
def own_ros_domain(monkeypatch):
    """A domain id per test (the process's own, from the root conftest, plus an offset)."""
    base = int(os.environ.get('ROS_DOMAIN_ID', '1'))
    monkeypatch.setenv('ROS_DOMAIN_ID', str(1 + (base + 17 * next(_domains)) % 200))
    yield
