"""``servotwin doctor``: the real checks of this machine, its table, the install plan.

``--install`` itself is never run here (it would apt-get install); its plan is: the
``--dry-run`` output, the non-root refusal, and :func:`servotwin.doctor.apt_packages`.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from servotwin import doctor
from servotwin.cli import main as cli


def _doctor(*args: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "servotwin.cli", "doctor", *args], capture_output=True, text=True,
                          env=dict(os.environ, **env), timeout=300)


@pytest.mark.slow
def test_doctor_prints_every_section_within_80_columns_and_exits_0():
    done = _doctor()
    assert done.returncode == 0, done.stderr  # the core (mujoco, the kernel) works here
    out = done.stdout
    assert max(len(line) for line in out.splitlines()) <= 80
    for section in doctor.SECTIONS:
        assert section in out
    rows = {line.split()[0]: line.split()[1] for line in out.splitlines() if line.startswith("  ") and
            len(line.split()) > 1}
    for name in ("python", *doctor.PACKAGES, "twin.kernel", "EGL", "OSMesa", "Chromium", "MariaDB", "PostgreSQL"):
        assert name in rows, name
    for name in ("python", "mujoco", "numba", "numpy", "twin.kernel"):
        assert rows[name] == "ok", name
    # each row says what it found, as the real probes found it
    assert rows["EGL"] == ("ok" if doctor.gl_checks(("egl",))[0].ok else "missing")
    assert rows["Chromium"] == ("ok" if os.access(doctor.chromium_path(), os.X_OK) else "missing")
    # the databases of the test suite run on this machine kind (tests/twin/test_store.py)
    assert rows["MariaDB"] == rows["PostgreSQL"] == "ok"
    assert done.stderr == ""


@pytest.mark.slow
def test_missing_chromium_is_listed_with_its_apt_get_line_and_the_dry_run_plan(tmp_path):
    missing = str(tmp_path / "no-chromium")
    done = _doctor("--install", "--dry-run", SERVOTWIN_CHROMIUM=missing)
    assert done.returncode == 0, done.stderr  # an optional part is missing: not an error
    lines = done.stdout.splitlines()
    chromium = next(line for line in lines if line.split()[:1] == ["Chromium"])
    assert chromium.split()[1] == "missing" and missing[:40] in chromium
    plan = lines[lines.index("would run:") + 1:]
    assert plan[0] == "  apt-get update"
    assert plan[1].startswith("  apt-get install -y ") and "chromium" in plan[1].split()
    assert any("apt-get update && apt-get install -y" in line and "chromium" in line for line in lines)


@pytest.mark.slow
def test_install_without_root_prints_the_command_and_exits_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SERVOTWIN_CHROMIUM", str(tmp_path / "no-chromium"))
    monkeypatch.setattr(os, "geteuid", lambda: 1000)  # the only way to be non-root in a root test run
    assert cli(["doctor", "--install"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("servotwin doctor: error: --install needs root")
    assert "apt-get update && apt-get install -y" in err[0] and "chromium" in err[0]


def test_dry_run_without_install_is_a_usage_error(capsys):
    assert cli(["doctor", "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--dry-run goes with --install" in err[0]


def test_install_plan_collects_the_debian_packages_of_what_is_missing():
    checks = [
        doctor.Check(doctor.SECTIONS[1], "EGL", True, "works", apt=("libegl1", "libgl1-mesa-dri")),
        doctor.Check(doctor.SECTIONS[1], "OSMesa", False, "no library", apt=("libosmesa6",)),
        doctor.Check(doctor.SECTIONS[2], "Chromium", False, "not found", apt=("chromium",)),
        doctor.Check(doctor.SECTIONS[3], "MariaDB", False, "not reachable", fix="start it"),
    ]
    assert doctor.apt_packages(checks) == ["chromium", "libosmesa6"]  # only missing parts, sorted
    assert doctor.install_commands(doctor.apt_packages(checks)) == [
        ["apt-get", "update"], ["apt-get", "install", "-y", "chromium", "libosmesa6"]]
    assert doctor.install_commands(doctor.apt_packages(checks[:1])) == []  # nothing missing: nothing run
    table = doctor.format_table(checks)
    assert "MariaDB: start it" in table and max(map(len, table.splitlines())) <= 80
    with pytest.raises(ValueError, match="section"):
        doctor.Check("Somewhere", "x", True, "")
