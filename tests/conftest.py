"""Shared fixtures.

The real photometric-stereo data (DiLiGenT objects) is not part of the
repository. Tests that need it use the ``data_dir`` fixture, which looks at
``$RGBNWARP_DATA`` first and then at ``../shared/data`` beside the checkout,
and skips with a clear reason when neither exists.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

# The test files live in tests/<package>/; their shared helpers (naive.py, the scenes)
# stay here, importable by name from every folder.
sys.path.insert(0, str(Path(__file__).parent))
REPO = Path(__file__).resolve().parents[1]

# A clean checkout compiles every kernel during the run: the first-run compile lines would land
# in the outputs the tests compare (the tests of those lines turn them back on).
os.environ.setdefault("RGBNWARP_COMPILE_NOTES", "0")


@pytest.fixture
def compile_notes(monkeypatch):
    """The compile lines on, as a user's first run prints them."""
    monkeypatch.setenv("RGBNWARP_COMPILE_NOTES", "1")


def find_data_dir():
    """Return the DiLiGenT data folder, or None when it is absent."""
    candidates = []
    if os.environ.get("RGBNWARP_DATA"):
        candidates.append(Path(os.environ["RGBNWARP_DATA"]))
    candidates.append(REPO.parent / "shared" / "data")
    for path in candidates:
        if (path / "ball" / "normal_gt.npy").is_file():
            return path
    return None


@pytest.fixture(scope="session")
def data_dir():
    """Folder holding the DiLiGenT objects (``ball``, ``cat``, ``pot1``, ``ball_full16``)."""
    path = find_data_dir()
    if path is None:
        pytest.skip(
            "DiLiGenT data not found: set RGBNWARP_DATA to a folder holding ball/, cat/, pot1/ "
            "or place it at ../shared/data beside the checkout"
        )
    return path


@pytest.fixture
def rng():
    """A seeded random generator, so failures reproduce."""
    return np.random.default_rng(20261212)


_IMPLY_SLOW = ("browser", "cluster", "subprocess")


# The files that take longest, longest first (seconds summed over a file's tests, fresh clone
# on 2 cores, 2026-12-25). pytest-xdist's ``--dist loadfile`` hands whole files to the workers
# in collection order (pyproject.toml turns off its own order, by number of tests, which left
# these few-test files to the end): started first, no worker ends the run alone on one of them.
LONGEST_FIRST = (
    "apps/test_editor_browser_work.py",
    "apps/test_editor_browser_pins.py",
    "apps/test_editor_browser_gpu.py",
    "apps/test_editor_browser_gpu_depth.py",
    "apps/test_editor_browser.py",
    "apps/test_editor_browser_a11y.py",
    "warp/test_warp_tiled.py",
    "test_adversarial.py",
    "io/test_adversarial_io.py",
    "apps/test_notebook_browser.py",
    "apps/test_editor_browser_normals.py",
    "constraints/test_constraints.py",
    "transport/test_depth.py",
    "apps/test_editor_browser_scale.py",
)


def _start_rank(item):
    try:
        name = item.path.relative_to(REPO / "tests").as_posix()
    except ValueError:
        return len(LONGEST_FIRST)
    return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)


def pytest_collection_modifyitems(config, items):
    """Browser, cluster and fresh-process tests are slow too: ``-m "not slow"`` skips them all.
    The longest files come first (``LONGEST_FIRST``; the others keep their order)."""
    for item in items:
        if any(item.get_closest_marker(name) for name in _IMPLY_SLOW) and not item.get_closest_marker("slow"):
            item.add_marker(pytest.mark.slow)
    items[:] = sorted(items, key=_start_rank)  # (stable: a file's tests stay in their order)
