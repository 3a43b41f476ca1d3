"""The rule for tests that need a system (Debian) package: skip outside CI, fail in CI.

A test declares what it needs with ``@pytest.mark.requires_system("chromium")`` (or
``"egl"``, ``"osmesa"``, ``"gl"``: the backend this process renders with, ``MUJOCO_GL``,
``egl`` unless set); ``@pytest.mark.browser`` implies ``"chromium"``. tests/conftest.py
calls :func:`require` before the test's fixtures are set up. When something is missing
the test is skipped with ONE line naming the ``apt-get install`` command, or, when
``CI=true``, fails with that line (CI can never pass by skipping). The checks are the
ones of ``servotwin doctor`` (real probes: a GL context in a child process, the Chromium
executable at ``SERVOTWIN_CHROMIUM``, default /usr/bin/chromium).
"""

from __future__ import annotations

import functools
import os

import pytest

from servotwin import doctor

NEEDS = ("chromium", "egl", "osmesa", "gl")


def in_ci() -> bool:
    """True when the environment says CI (``CI=true``, as .ci/run's caller sets it)."""
    return os.environ.get("CI", "").strip().lower() == "true"


@functools.cache
def _gl(backend: str) -> doctor.Check:
    return {c.name.lower(): c for c in doctor.gl_checks((backend,))}[backend]


@functools.cache
def _chromium(path: str) -> doctor.Check:
    return doctor.chromium_check(path)


def check(need: str) -> doctor.Check:
    """The doctor's check of one need (GL probes are run once per session and backend)."""
    if need == "chromium":
        return _chromium(doctor.chromium_path())
    if need == "gl":
        need = os.environ.get("MUJOCO_GL", "").strip().lower() or "egl"
    if need in ("egl", "osmesa"):
        return _gl(need)
    raise ValueError(f"requires_system: unknown need {need!r}; valid: {', '.join(NEEDS)}")


def missing_message(checks: list[doctor.Check]) -> str:
    """One line: what is missing and the command that installs it."""
    what = "; ".join(f"{c.name}: {c.detail}" for c in checks)
    return (f"needs {what} -> apt-get install -y {' '.join(doctor.apt_packages(checks))}"
            f" (or: servotwin doctor --install)")


def require(*needs: str) -> None:
    """Skip (outside CI) or fail (``CI=true``) unless every need is there."""
    missing = [c for c in (check(n) for n in dict.fromkeys(needs)) if not c.ok]
    if not missing:
        return
    message = missing_message(missing)
    if in_ci():
        pytest.fail(f"CI=true, so not skipped: {message}", pytrace=False)
    pytest.skip(message)
