"""The rule for a missing system package (tests/system.py): the real tests that need one
are skipped with one line naming the apt-get command outside CI, and fail with CI=true.

Missing packages are simulated: the Chromium path points at a file that does not exist
(``SERVOTWIN_CHROMIUM``) and libglvnd is pointed at no EGL driver, so MUJOCO_GL=egl cannot
make a context; a pytest of the real browser and render tests runs in a subprocess.
"""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FILES = ("tests/viewer/monitor/test_app.py", "tests/viewer/test_render.py", "tests/viewer/test_report.py")


def _inner_pytest(tmp_path: Path, ci: bool) -> tuple[int, dict[str, tuple[str, str]], str]:
    """Run the tests that need Chromium or GL with both missing.

    Returns:
        (exit status, {test name: (outcome, message)}, output).
    """
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "PYOPENGL_PLATFORM")}
    env.update(SERVOTWIN_CHROMIUM=str(tmp_path / "no-chromium"), MUJOCO_GL="egl",
               __EGL_VENDOR_LIBRARY_FILENAMES=str(tmp_path / "no-egl-vendor.json"))
    if ci:
        env["CI"] = "true"
    xml = tmp_path / f"ci-{ci}.xml"
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "browser or requires_system",
           f"--junitxml={xml}", *FILES]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    outcomes = {}
    for case in ET.parse(xml).getroot().iter("testcase"):
        kids = [k for k in case if k.tag in ("skipped", "failure", "error")]
        # the element's text is the whole reason (its message attribute is shortened)
        name = f"{case.get('classname').rsplit('.', 1)[-1]}::{case.get('name')}"
        outcomes[name] = (kids[0].tag, (kids[0].text or "").strip()) if kids else ("passed", "")
    return done.returncode, outcomes, done.stdout + done.stderr


@pytest.mark.slow
@pytest.mark.parametrize("ci", [False, True], ids=["no-ci", "ci"])
def test_missing_system_package_skips_outside_ci_and_fails_in_ci(tmp_path, ci):
    rc, outcomes, output = _inner_pytest(tmp_path, ci)
    # the monitor's browser tests, the renders, the OSMesa test, the report with renders and PDF
    monitor = [name for name in outcomes if name.startswith("test_app::")]
    assert len(monitor) >= 3, output[-2000:]
    for name in ("test_render::test_render_is_not_blank_deterministic_and_moves",
                 "test_render::test_osmesa_renders_the_same_arm", "test_report::test_demo_report_end_to_end"):
        assert name in outcomes, output[-2000:]
    expected = "error" if ci else "skipped"  # CI: pytest.fail in the setup hook, before any fixture
    assert {kind for kind, _ in outcomes.values()} == {expected}, outcomes
    assert rc == (1 if ci else 0), output[-2000:]
    for name, (_, message) in outcomes.items():
        assert "\n" not in message.strip(), (name, message)  # ONE line
        assert "apt-get install -y " in message and "servotwin doctor --install" in message, (name, message)
        assert ("CI=true, so not skipped" in message) == ci, (name, message)
    for name in monitor:
        assert str(tmp_path / "no-chromium") in outcomes[name][1] and "apt-get install -y chromium" in outcomes[name][1]
    render = outcomes["test_render::test_render_is_not_blank_deterministic_and_moves"][1]
    assert "EGL" in render and "apt-get install -y libegl1 libgl1-mesa-dri" in render
    both = outcomes["test_report::test_demo_report_end_to_end"][1]
    assert "chromium" in both and "libegl1" in both  # every missing need of a test, in one line
