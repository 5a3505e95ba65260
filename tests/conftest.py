"""Shared fixtures: seeded random generators, the repository's folders, a deterministic hypothesis profile."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

REPO = Path(__file__).resolve().parent.parent
SCENES = REPO / "scenes"

settings.register_profile("deterministic", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("deterministic")


@pytest.fixture
def rng():
    """A numpy generator with a fixed seed: every test sees the same numbers."""
    return np.random.default_rng(20261213)


@pytest.fixture
def scenes_dir() -> Path:
    return SCENES
