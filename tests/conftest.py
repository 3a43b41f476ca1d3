"""Shared test fixtures. Each package's tests live in tests/<package>/."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before any `import mujoco`: headless rendering

import numpy as np
import pytest

from tests import system  # noqa: E402  (after MUJOCO_GL is set)

REPO_ROOT = Path(__file__).resolve().parents[1]
# Real measured data lives beside the repository (never copied into it).
SHARED_DATA = Path(os.environ.get("SERVOTWIN_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))


@pytest.fixture
def shared_data() -> Path:
    """Folder of the real measured data (EMPS, KUKA KR300)."""
    if not SHARED_DATA.is_dir():
        pytest.fail(f"real data folder {SHARED_DATA} not found; set SERVOTWIN_SHARED_DATA")
    return SHARED_DATA


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator (same seed, same result)."""
    return np.random.default_rng(12345)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """System packages a test needs (``requires_system`` / ``browser`` markers): before
    its fixtures, skip it outside CI or fail it with CI=true when one is missing
    (tests/system.py)."""
    needs = [need for mark in item.iter_markers("requires_system") for need in mark.args]
    if item.get_closest_marker("browser") is not None:
        needs.append("chromium")
    if needs:
        system.require(*needs)
