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
if importlib.util.find_spec('delfly_runtime') is None:  # the core's errors and fields
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / 'delfly_runtime'))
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
