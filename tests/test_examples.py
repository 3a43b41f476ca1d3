"""Run every numbered example as a user would (subprocess, PYTHONPATH = repo root) and check
its exit status, its output files and the numbers in them.

Each run is a fresh interpreter (imports, numba cache loads), 4-15 s on this 2-core
machine, so the runs are marked slow. ``01_monitor_replay.py`` serves a browser page
until Ctrl-C and is not run here (its parts are tested in tests/viewer/).
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_example(name: str, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run([sys.executable, str(EXAMPLES / name), *map(str, args)], check=False, cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=600)  # a hang guard, not a timing


def ok(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 0, f"exit {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    return proc.stdout


def assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path} is not a PNG"
    assert len(data) > 10_000, f"{path} is only {len(data)} bytes: an empty figure?"  # a plotted figure is > 20 kB


# ----------------------------------------------------------------------------- conventions (fast)

def numbered_examples() -> list[Path]:
    return sorted(EXAMPLES.glob("[0-9][0-9]_*.py"))


def test_each_example_opens_with_a_title_and_is_in_the_readme():
    readme = (EXAMPLES / "README.md").read_text(encoding="utf-8")
    files = numbered_examples()
    assert [f.name[:2] for f in files] == [f"{k:02d}" for k in range(1, len(files) + 1)]  # numbered 01.. without gaps
    for f in files:
        doc = ast.get_docstring(ast.parse(f.read_text(encoding="utf-8")))
        assert doc, f"{f.name} has no module docstring"
        title = doc.splitlines()[0]
        assert title.strip() and len(title) <= 120, f"{f.name}: first docstring line must be a one-line title"
        assert f"`{f.name}`" in readme, f"examples/README.md does not list {f.name}"


# ----------------------------------------------------------------------------- runs (slow)

@pytest.mark.slow
def test_03_fopi_step(tmp_path):
    out = ok(run_example("03_fopi_step.py", "--out", tmp_path))
    assert "init-IOPI" in out and "opt-FOPI" in out
    assert_png(tmp_path / "fopi_step.png")
    rows = json.loads((tmp_path / "fopi_step.json").read_text())["rows"]
    init, fopi = rows["init-IOPI"]["metrics"], rows["opt-FOPI"]["metrics"]
    # docs/table1.md (seed 0): init-IOPI 13.85 % / 0.1549 s / 0.3423 s, opt-FOPI 6.55 % / 0.0715 s / 0.1328 s.
    # The example's gains are those rounded to 4-5 digits: 0.1 pp on overshoot, 2 samples (2e-4 s) on peak time,
    # 2 ms on settling time (a band crossing moves with the rounding)
    assert init["overshoot_pct"] == pytest.approx(13.85, abs=0.1)
    assert init["peak_time_s"] == pytest.approx(0.1549, abs=2e-4)
    assert init["settling_time_s"] == pytest.approx(0.3423, abs=2e-3)
    assert fopi["overshoot_pct"] == pytest.approx(6.55, abs=0.1)
    assert fopi["peak_time_s"] == pytest.approx(0.0715, abs=2e-4)
    assert fopi["settling_time_s"] == pytest.approx(0.1328, abs=2e-3)
    assert rows["opt-FOPI"]["itae"] < rows["init-IOPI"]["itae"]


@pytest.mark.slow
def test_04_tune_fopi_smallest_budget(tmp_path):
    out = ok(run_example("04_tune_fopi.py", "--out", tmp_path, "--particles", 10, "--iterations", 3))
    assert "PI-PI" in out and "FOPI-FOPI" in out
    assert_png(tmp_path / "tune_fopi.png")
    doc = json.loads((tmp_path / "tune_fopi.json").read_text())
    pi, fopi = doc["pi"], doc["fopi"]
    assert pi["controller"] == "pi" and fopi["controller"] == "fopi"
    assert len(pi["history"]) == len(fopi["history"]) == 4  # initial swarm + 3 iterations: the same budget
    assert fopi["evaluations"] == 2 * pi["evaluations"]  # FOPI's own run + the PI run it was seeded with
    # the FOPI swarm is seeded with that PI (lambda = 1 is inside its scope): it cannot end worse
    assert fopi["itae"] <= pi["itae"]
    assert set(fopi["gains"]) == {"kp_i", "ki_i", "lambda_i", "kp_s", "ki_s", "lambda_s"}


@pytest.mark.slow
def test_05_match_emps(tmp_path, shared_data):
    out = ok(run_example("05_match_emps.py", "--emps", shared_data / "emps", "--out", tmp_path))
    assert "published" in out
    for name in ("DATA_EMPS", "DATA_EMPS_PULSES"):
        assert (tmp_path / "logs" / f"{name}.csv").is_file() and (tmp_path / "logs" / f"{name}.json").is_file()
    assert_png(tmp_path / "match_emps.png")
    fits = json.loads((tmp_path / "match_emps.json").read_text())["fits"]
    p = fits["M, Fv, Fc"]["params"]
    # published IDIM-LS (Janot et al. 2019); tolerances as in tests/tuning/test_match.py (another filter and
    # pre-processing than the authors'): 1 % on M, 3 % on Fv and Fc, 0.2 N on the offset
    assert p["J"] == pytest.approx(95.11, rel=0.01)
    assert p["B"] == pytest.approx(203.5, rel=0.03)
    assert p["coulomb.Fc"] == pytest.approx(20.39, rel=0.03)
    assert p["offset"] == pytest.approx(-3.16, abs=0.2)
    # relative force error: published 4.08 % / 5.98 %, within 0.5 percentage points
    assert fits["M, Fv, Fc"]["error"]["train"] == pytest.approx(0.0408, abs=0.005)
    assert fits["M, Fv, Fc"]["error"]["validation"] == pytest.approx(0.0598, abs=0.005)
    # without Coulomb friction the held-out error is much larger (measured 2.7x)
    assert fits["M, Fv"]["error"]["validation"] > 2.5 * fits["M, Fv, Fc"]["error"]["validation"]


@pytest.mark.slow
def test_06_diagnose_emps_coulomb_only(tmp_path, shared_data):
    out = ok(run_example("06_diagnose_emps.py", "--emps", shared_data / "emps", "--out", tmp_path,
                         "--effects", "coulomb_friction"))
    for word in ("WHERE:", "WHICH:", "HOW FAR:", "LEFT:"):
        assert word in out
    d = json.loads((tmp_path / "diagnose_emps.json").read_text())
    assert d["format"] == "gap-diagnosis/1" and d["selected"] == ["coulomb_friction"]
    # published: ~17 % relative error without Coulomb, 5.98 % with it; the diagnosis removes >= half the gap
    assert d["final"]["reduction"] >= 0.5
    assert d["final"]["nrmse"] < 0.07
    pngs = sorted((tmp_path / "plots").glob("*.png"))
    assert len(pngs) == 4
    for png in pngs:
        assert_png(png)


@pytest.mark.slow
def test_07_store_and_log(tmp_path):
    from twin import ER20C_AXIS4, Store, read_axis_log

    out = ok(run_example("07_store_and_log.py", "--out", tmp_path, "--particles", 5, "--iterations", 2))
    assert "bit for bit equal" in out and "identical" in out  # exit 0 already needs both
    log, back = read_axis_log(tmp_path / "axis4_step.csv"), read_axis_log(tmp_path / "axis4_from_store.csv")
    assert len(log) == len(back) == 5001  # 0.5 s at 10 kHz, t = 0 included
    with Store(f"sqlite:///{tmp_path / 'servotwin.sqlite'}") as store:
        runs = store.runs()
        assert [r["kind"] for r in runs] == ["simulated"]
        assert store.sample_count(runs[0]["id"]) == 5001
        drive, gains = store.params_history("drive"), store.params_history("gains")
    assert len(drive) == 1 and drive[0]["values"]["J"] == ER20C_AXIS4.J
    assert [len(g["values"]) for g in gains] == [4, 6]  # the PI, then the FOPI re-tuned around it
    assert gains[0]["time"] <= gains[1]["time"]


@pytest.mark.requires_system("gl")
@pytest.mark.slow
def test_02_report(tmp_path):
    ok(run_example("02_report.py", tmp_path))
    for part in ("tune", "diagnose"):
        html = (tmp_path / part / "index.html").read_text(encoding="utf-8")
        assert "data:image/png;base64" in html  # figures embedded, self-contained


@pytest.mark.slow
def test_bad_input_gives_exit_2_and_one_message(tmp_path):
    proc = run_example("05_match_emps.py", "--emps", tmp_path / "missing", "--out", tmp_path / "out")
    assert proc.returncode == 2 and proc.stderr.startswith("error:") and "not found" in proc.stderr
    proc = run_example("03_fopi_step.py", "--pi-gains", "1,2", "--out", tmp_path / "out3")
    assert proc.returncode == 2 and "needs 4 gains" in proc.stderr
    assert not (tmp_path / "out3" / "fopi_step.png").exists()
