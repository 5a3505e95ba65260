"""Shared fixtures: seeded random generators, the repository's folders, a deterministic hypothesis profile,
and the optional tools (headless Chromium): missing, they fail the test in CI (``CI=true``) and skip it
elsewhere with a line saying how to install them. Hard dependencies are imported, never skipped."""

import os
import shutil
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


IN_CI = os.environ.get("CI", "").lower() in ("true", "1", "yes")
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")


def missing(what: str, how: str):
    """Fail (in CI) or skip (elsewhere) the test that needs ``what``; ``how`` says how to install it."""
    if IN_CI:
        pytest.fail(f"{what} is missing, and CI=true runs every test: {how}", pytrace=False)
    pytest.skip(f"{what} is not installed: {how}")


@pytest.fixture(scope="session")
def chromium() -> str:
    """The headless Chromium binary on PATH (missing: see :func:`missing`)."""
    found = next((shutil.which(name) for name in CHROMIUM_NAMES if shutil.which(name)), None)
    if found is None:
        missing("headless Chromium", "./run test installs it (Debian/Ubuntu: apt-get install -y chromium)")
    return found


@pytest.fixture(scope="session")
def groundtruth_cache(tmp_path_factory) -> Path:
    """One ground-truth cache for the tests that render real references but do not test the cache:
    entries are keyed by content (scene, settings, code, versions), so sharing them changes no result,
    only how often the same reference is rendered."""
    return tmp_path_factory.mktemp("groundtruth-cache")


@pytest.fixture(scope="session")
def blender() -> None:
    """Blender's Cycles (``bpy``, the optional extra ``[cycles]``; missing: see :func:`missing`)."""
    from compare.truth import cycles
    reason = cycles.available()
    if reason is not None:
        missing("Blender's Cycles (bpy)", "./run test installs it (pip install '.[cycles]', CPython 3.11)")
