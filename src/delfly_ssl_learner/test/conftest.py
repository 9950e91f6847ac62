"""Test set-up for the learner core: make the package importable before colcon installs it,
and share a synthetic "histograms that depend on distance" generator."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

if importlib.util.find_spec('delfly_ssl_learner') is None:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))  # helper modules (node_harness)

NUM_BINS = 24


class SyntheticScene:
    """Histograms whose shape changes smoothly with distance, plus a little noise, like
    texton histograms of a wall seen from further away."""

    def __init__(self, seed: int = 0, num_bins: int = NUM_BINS, noise: float = 0.01) -> None:
        rng = np.random.default_rng(seed)
        self.near = rng.dirichlet(np.ones(num_bins))
        self.far = rng.dirichlet(np.ones(num_bins))
        self.noise = noise
        self.rng = np.random.default_rng(seed + 1)

    def histogram(self, distance: float) -> np.ndarray:
        share = float(np.clip(distance / 4.0, 0.0, 1.0))
        mixed = (1 - share) * self.near + share * self.far
        mixed = np.clip(mixed + self.rng.normal(0, self.noise, mixed.size), 0, None)
        return mixed / mixed.sum()


@pytest.fixture
def scene() -> SyntheticScene:
    return SyntheticScene()


@pytest.fixture
def make_scene():
    """Factory for independent synthetic scenes (e.g. one per image region)."""
    return SyntheticScene


def _within_seconds(call, seconds: float = 20.0):
    """Run `call` in a thread and return (or raise) its outcome; fail instead of hanging."""
    import threading

    outcome = {}

    def run():
        try:
            outcome['value'] = call()
        except BaseException as exc:  # handed back to the test
            outcome['error'] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f'no answer within {seconds} s (hangs)'
    if 'error' in outcome:
        raise outcome['error']
    return outcome.get('value')


@pytest.fixture
def within_seconds():
    """`within_seconds(call, seconds)`: a hang (a FIFO read, a deadlock) fails the test."""
    return _within_seconds
