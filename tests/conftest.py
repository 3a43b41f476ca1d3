"""Shared test fixtures. Each package's tests live in tests/<package>/."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before any `import mujoco`: headless rendering

import numpy as np
import pytest

from tests import system  # noqa: E402  (after MUJOCO_GL is set)

REPO_ROOT = Path(__file__).resolve().parents[1]


def _shared_data_candidates() -> list[Path]:
    """Where the real measured data may be (never copied into the repository): the
    ``SERVOTWIN_SHARED_DATA`` folder if set, else ``../shared/data`` beside this checkout,
    then beside the checkout this one was cloned from (a local ``origin``, as in a fresh
    clone made for a check)."""
    if os.environ.get("SERVOTWIN_SHARED_DATA"):
        return [Path(os.environ["SERVOTWIN_SHARED_DATA"])]
    found = [REPO_ROOT.parent / "shared" / "data"]
    try:
        origin = subprocess.run(["git", "-C", str(REPO_ROOT), "remote", "get-url", "origin"],
                                capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        origin = ""
    if origin and "://" not in origin and ":" not in origin.split("/")[0] and Path(origin).is_dir():
        found.append(Path(origin).resolve().parent / "shared" / "data")
    return found


SHARED_DATA = next((p for p in _shared_data_candidates() if p.is_dir()), _shared_data_candidates()[0])


# The independent drive simulator lives in the same shared/ folder (tools/drivezoo);
# bench scripts read DRIVEZOO, so a test run finds the one beside the data.
DRIVEZOO = Path(os.environ.setdefault("DRIVEZOO", str(SHARED_DATA.parent / "tools" / "drivezoo")))


def _require_shared(path: Path, what: str, env: str) -> Path:
    """``path``, or (missing) a skip outside CI / a failure with CI=true (tests/system.py's rule)."""
    if not path.exists():
        message = (f"{what} {path} not found: put the project's shared/ folder beside the checkout "
                   f"or set {env}")
        if system.in_ci():
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture
def shared_data() -> Path:
    """Folder of the real measured data (EMPS, KUKA KR300)."""
    return _require_shared(SHARED_DATA, "real data folder", "SERVOTWIN_SHARED_DATA to its data/ folder")


@pytest.fixture
def drivezoo() -> Path:
    """The independent drive simulator ``shared/tools/drivezoo`` (an executable script)."""
    return _require_shared(DRIVEZOO, "drivezoo", "DRIVEZOO to the script")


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
