"""Outputs are planned before work, written all or nothing; report inputs are validated.

Each case runs the real CLI (``servotwin.cli.main`` in this process, and one case per
command also as a subprocess, as a user would) in a folder holding a small
axis log written by ``servotwin simulate``, result JSONs, a regular file ``FILE``, a
folder ``DIR`` and an earlier demo in ``EARLIER/``. Every case must exit 2 with exactly
one line on stderr, no traceback, and leave that folder exactly as it was: same paths,
sizes, modification times and bytes (the earlier demo's store included). The bad output
paths are all checked before the work, so every case here is fast (no case reaches a
simulation, a PSO, a diagnosis or the demo's run).
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

EARLIER_STORE = b"SQLite format 3\x00 an earlier demo's store: must never be deleted or changed"

MATCH_DOC = {  # the fields tuning.match.MatchResult.as_dict writes (values of a small run)
    "format": "match/1", "params": {"J": 1.6e-4, "B": 2.1e-4, "R": 0.42, "L": 1.1e-3},
    "ci95": {"J": [1.5e-4, 1.7e-4], "B": None, "R": [0.4, 0.44], "L": [1.0e-3, 1.2e-3]},
    "units": {"J": "kg m^2", "B": "N m s/rad", "R": "ohm", "L": "H"},
    "nominal": {"J": 1.59e-4, "B": 2e-4, "R": 0.4, "L": 1e-3},
    "train": {"rms": 0.5, "nrmse": 0.01}, "validation": {"rms": 0.6, "nrmse": 0.012}, "channel": "speed",
    "wall_s": 1.5, "method": "closed_loop", "history": [3.0, 2.0, 1.0], "log": None, "notes": [],
}
DIAG_DOC = {  # ../shared/spec/gap-report.md, with the fields tuning.diagnose writes
    "format": "gap-diagnosis/1", "log": None, "validation": "time split", "channel": "i_q", "unit": "A",
    "baseline": {"rms": 0.2, "nrmse": 0.1},
    "where": [{"regime": "low_speed", "time_share": 0.4, "gap_share": 0.7, "rms_before": 0.3, "rms_after": 0.1,
               "reduction": 0.6},
              {"regime": "constant_speed", "time_share": 0.6, "gap_share": 0.3, "rms_before": 0.1, "rms_after": 0.08,
               "reduction": 0.2}],
    "candidates": [{"effect": "coulomb_friction", "params": {"tau_c": 0.1}, "rms_after": 0.1, "reduction": 0.5,
                    "significant": True, "p_value": 1e-6}],
    "selected": ["coulomb_friction"], "final": {"rms": 0.1, "nrmse": 0.05, "reduction": 0.5},
    "notes": [],
}


def _with(doc: dict, path: str, value) -> dict:
    """A copy of ``doc`` with the value at the dotted ``path`` replaced."""
    doc = copy.deepcopy(doc)
    *parents, last = path.split(".")
    cur = doc
    for p in parents:
        cur = cur[int(p)] if isinstance(cur, list) else cur[p]
    if isinstance(cur, list):
        cur[int(last)] = value
    else:
        cur[last] = value
    return doc


BAD_INPUTS = {
    "M_J_abc.json": _with(MATCH_DOC, "params.J", "abc"),
    "M_ci_short.json": _with(MATCH_DOC, "ci95.J", [1.0]),
    "D_rms_nan.json": _with(DIAG_DOC, "baseline.rms", float("nan")),  # json.dumps writes NaN, json.loads reads it
    "D_where_obj.json": _with(DIAG_DOC, "where", {"regime": "low_speed"}),
    "D_where_share.json": _with(DIAG_DOC, "where.0.gap_share", "most"),
    "D_where_noregime.json": _with(DIAG_DOC, "where.1", {"time_share": 0.6, "gap_share": 0.3}),
    "D_effect.json": _with(DIAG_DOC, "candidates.0.effect", "gremlins"),
    "D_selected.json": _with(DIAG_DOC, "selected", ["friction"]),
    "D_significant.json": _with(DIAG_DOC, "candidates.0.significant", "yes"),
}

SIM = ["simulate", "--plant", "paper", "--controller", "pi", "--gains", "10,1500,0.02,0.5", "--duration", "0.05"]
ANALYZE = ["analyze", "--plant", "paper", "--controller", "pi", "--gains", "10,1500,0.0086,0.084"]
TUNE = ["tune", "--plant", "paper", "--controller", "pi", "--particles", "4", "--iterations", "2", "--no-arm",
        "--quiet"]
DEMO = ["demo", "--cycles", "5", "--payload-cycle", "2", "--particles", "4", "--iterations", "2",
        "--match-iterations", "2"]

# (id, argv, a word the one-line message must hold)
CASES = [
    ("simulate-json-proc", SIM + ["--json", "/proc/x.json"], "--json /proc/x.json"),
    ("simulate-json-dir", SIM + ["--json", "DIR"], "is a folder"),
    ("simulate-log-proc-json-ok", SIM + ["--json", "ok.json", "--log", "/proc/x.csv"], "--log /proc/x.csv"),
    ("simulate-log-json-clash", SIM + ["--json", "run.json", "--log", "run.csv"], "run.json"),
    ("simulate-log-dir", SIM + ["--log", "DIR"], "DIR"),
    ("simulate-json-no-folder", SIM + ["--json", "nope/x.json"], "does not exist"),
    ("analyze-json-proc", ANALYZE + ["--json", "/proc/x.json"], "--json /proc/x.json"),
    ("analyze-json-ok-plot-dir", ANALYZE + ["--json", "ok.json", "--plot", "DIR"], "--plot DIR"),
    ("match-json-proc", ["match", "log.csv", "--quiet", "--json", "/proc/x.json"], "--json /proc/x.json"),
    ("match-json-dir", ["match", "log.csv", "--quiet", "--json", "DIR"], "is a folder"),
    ("diagnose-json-proc", ["diagnose", "log.csv", "--json", "/proc/x.json"], "--json /proc/x.json"),
    ("diagnose-json-dir", ["diagnose", "log.csv", "--json", "DIR"], "is a folder"),
    ("diagnose-plots-proc", ["diagnose", "log.csv", "--plots", "/proc/x"], "--plots /proc/x"),
    ("diagnose-plots-file", ["diagnose", "log.csv", "--plots", "FILE"], "is a file"),
    ("diagnose-json-ok-plots-proc", ["diagnose", "log.csv", "--json", "ok.json", "--plots", "/proc/x"], "--plots"),
    ("tune-json-proc", TUNE + ["--json", "/proc/x.json"], "--json /proc/x.json"),
    ("tune-json-dir", TUNE + ["--json", "DIR"], "is a folder"),
    ("tune-plot-proc", TUNE + ["--plot", "/proc/x.png"], "--plot /proc/x.png"),
    ("tune-json-ok-plot-dir", TUNE + ["--json", "ok.json", "--plot", "DIR"], "--plot DIR"),
    ("tune-table1-plot-proc", ["tune", "--table1", "--quiet", "--json", "t1.json", "--plot", "/proc/x.png"], "--plot"),
    ("tune-batch-json-proc", ["tune", "--variants", "payload=0", "--quiet", "--json", "/proc/x.json"], "--json"),
    ("report-out-proc", ["report", "--match", "M.json", "--no-render", "--out", "/proc/rep"], "--out /proc/rep"),
    ("report-out-file", ["report", "--match", "M.json", "--no-render", "--out", "FILE"], "--out FILE"),
    ("report-out-user-dir", ["report", "--match", "M.json", "--no-render", "--out", "DIR"], "not a servotwin report"),
    ("demo-new-json-proc", DEMO + ["--out", "NEW", "--json", "/proc/x.json"], "--json /proc/x.json"),
    ("demo-earlier-json-proc", DEMO + ["--out", "EARLIER", "--json", "/proc/x.json"], "--json /proc/x.json"),
    ("demo-out-proc", DEMO + ["--out", "/proc/x"], "--out /proc/x"),
    ("demo-out-file", DEMO + ["--out", "FILE"], "--out FILE"),
] + [(f"report-{name[:-5]}", ["report", "--match" if name.startswith("M") else "--diagnose", name, "--no-render",
                              "--out", "NEW"], name) for name in BAD_INPUTS]


def _cli(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": "egl", "NUMBA_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "servotwin.cli", *argv], cwd=cwd, capture_output=True, text=True,
                          env=env, timeout=600)


def _main(argv: list[str], cwd: Path, capsys, monkeypatch) -> subprocess.CompletedProcess:
    """``servotwin.cli.main`` in this process, in ``cwd``; the result shaped like a subprocess'."""
    from servotwin.cli import main

    monkeypatch.chdir(cwd)
    capsys.readouterr()
    code = main(list(argv))
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(argv, code, out, err)


def _snapshot(root: Path) -> dict:
    """Every path under ``root``: kind, size, mtime [ns] and, for files, the bytes' hash."""
    snap = {}
    for p in sorted(root.rglob("*")):
        st = p.lstat()
        digest = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None
        snap[str(p.relative_to(root))] = (p.is_dir(), st.st_size, st.st_mtime_ns, digest)
    return snap


@pytest.fixture(scope="module")
def seed(tmp_path_factory) -> Path:
    """The folder every case starts from (copied per case, mtimes kept)."""
    root = tmp_path_factory.mktemp("outputs_seed")
    done = _cli(SIM + ["--log", "log.csv"], root)
    assert done.returncode == 0, done.stderr
    (root / "M.json").write_text(json.dumps(MATCH_DOC))
    (root / "D.json").write_text(json.dumps(DIAG_DOC))
    for name, doc in BAD_INPUTS.items():
        (root / name).write_text(json.dumps(doc))  # allow_nan (default): NaN is written as the literal NaN
    (root / "FILE").write_text("a user's file\n")
    (root / "DIR").mkdir()
    (root / "DIR" / "keep.txt").write_text("a user's folder\n")
    (root / "EARLIER").mkdir()
    (root / "EARLIER" / "servotwin-demo.sqlite").write_bytes(EARLIER_STORE)
    (root / "EARLIER" / "demo_axis4.csv").write_text("t,vel\n0,0\n")
    return root


@pytest.fixture
def case_dir(seed, tmp_path) -> Path:
    work = tmp_path / "case"
    shutil.copytree(seed, work)
    return work


SUBPROCESS_CASES = [c for c in CASES if c[0] in (
    "simulate-log-proc-json-ok", "match-json-dir", "diagnose-json-ok-plots-proc", "tune-plot-proc", "report-out-proc",
    "demo-earlier-json-proc", "report-D_rms_nan")]


def _check_refused(done: subprocess.CompletedProcess, word: str) -> None:
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert word in lines[0], lines[0]


@pytest.mark.parametrize("argv,word", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_output_or_input_exits_2_one_line_nothing_changed(case_dir, argv, word, capsys, monkeypatch):
    before = _snapshot(case_dir)
    _check_refused(_main(argv, case_dir, capsys, monkeypatch), word)
    assert _snapshot(case_dir) == before  # nothing created, removed or changed
    assert (case_dir / "EARLIER" / "servotwin-demo.sqlite").read_bytes() == EARLIER_STORE


@pytest.mark.parametrize("argv,word", [c[1:] for c in SUBPROCESS_CASES], ids=[c[0] for c in SUBPROCESS_CASES])
def test_the_same_as_a_user_runs_it(case_dir, argv, word):
    """One case per command as a subprocess (``python -m servotwin.cli``): the user's view."""
    before = _snapshot(case_dir)
    _check_refused(_cli(argv, case_dir), word)
    assert _snapshot(case_dir) == before


@pytest.mark.parametrize("argv", [["report", "--match", "M.json", "--no-render", "--out", "NEW"],
                                  ["report", "--diagnose", "D.json", "--no-render", "--out", "NEW"]],
                         ids=["match", "diagnose"])
def test_the_unbroken_inputs_make_a_report(case_dir, argv, capsys, monkeypatch):
    """Control: the documents the bad inputs were made from are reported (exit 0), so each
    bad case above fails on its one broken field."""
    done = _main(argv, case_dir, capsys, monkeypatch)
    assert done.returncode == 0, done.stderr
    assert (case_dir / "NEW" / "index.html").is_file()


def test_good_outputs_appear_together(case_dir, capsys, monkeypatch):
    """simulate --json + --log: both files, with the content of the run, and no temporary file."""
    done = _main(SIM + ["--json", "ok.json", "--log", "run.csv"], case_dir, capsys, monkeypatch)
    assert done.returncode == 0, done.stderr
    assert json.loads((case_dir / "ok.json").read_text())["plant"] == "paper"
    from twin.axislog import read_axis_log

    assert read_axis_log(case_dir / "run.csv").t.size > 10  # 0.05 s at 1e-4 s: 501 samples
    assert not [p.name for p in case_dir.iterdir() if ".tmp" in p.name]


def test_demo_names_the_next_store_and_force_replaces(tmp_path):
    """plan_outputs: an earlier demo gets a numbered successor; --force keeps the names."""
    from tuning.demo import plan_outputs

    out = tmp_path / "out"
    _, names = plan_outputs(out, None)
    assert names == {"db": "servotwin-demo.sqlite", "log": "demo_axis4"}  # new folder
    out.mkdir()
    (out / "servotwin-demo.sqlite").write_bytes(EARLIER_STORE)
    (out / "servotwin-demo-2.sqlite").write_bytes(EARLIER_STORE)
    _, names = plan_outputs(out, None)
    assert names == {"db": "servotwin-demo-3.sqlite", "log": "demo_axis4-3"}
    _, names = plan_outputs(out, None, force=True)
    assert names == {"db": "servotwin-demo.sqlite", "log": "demo_axis4"}


def test_staging_failure_removes_every_temporary_and_replaces_nothing(tmp_path):
    """A writer that fails after another output was staged: no target touched, no temp left."""
    from twin.outputs import OutputPlan

    (tmp_path / "a.json").write_text("old\n")
    plan = OutputPlan().file("--json", tmp_path / "a.json").folder("--plots", tmp_path / "plots").check()
    before = _snapshot(tmp_path)
    with pytest.raises(ZeroDivisionError):
        with plan.staging() as stage:
            stage.json("--json", {"new": 1})
            (stage.path("--plots") / "p.png").write_bytes(b"png")
            1 / 0
    assert _snapshot(tmp_path) == before


@pytest.mark.slow
def test_demo_rerun_keeps_the_earlier_store(case_dir):
    """A second demo in a folder holding an earlier one writes servotwin-demo-2.sqlite and
    leaves the earlier store's bytes alone."""
    done = _cli(DEMO + ["--out", "EARLIER", "--json", "EARLIER/demo.json"], case_dir)
    assert done.returncode in (0, 1), done.stderr  # 1: a row not confirmed at this tiny budget is honest
    assert (case_dir / "EARLIER" / "servotwin-demo.sqlite").read_bytes() == EARLIER_STORE
    assert (case_dir / "EARLIER" / "servotwin-demo-2.sqlite").is_file()
    assert (case_dir / "EARLIER" / "demo_axis4-2.csv").is_file()
    doc = json.loads((case_dir / "EARLIER" / "demo.json").read_text())
    assert doc["db_url"].endswith("EARLIER/servotwin-demo-2.sqlite")
    assert not [p.name for p in case_dir.rglob("*") if ".tmp" in p.name]


def test_a_file_inside_a_new_planned_folder_appears_with_it(tmp_path):
    """``--json NEW/x.json`` with ``--out NEW``: staged inside the folder's stage, both appear at the end."""
    from twin.outputs import OutputPlan

    plan = OutputPlan().folder("--out", tmp_path / "NEW").file("--json", tmp_path / "NEW" / "x.json").check()
    with plan.staging() as stage:
        (stage.path("--out") / "store.sqlite").write_bytes(b"db")
        stage.json("--json", {"a": float("inf")})  # inf -> null
        assert not (tmp_path / "NEW").exists()  # nothing in place before the end
    assert json.loads((tmp_path / "NEW" / "x.json").read_text()) == {"a": None}
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["NEW", "store.sqlite", "x.json"]


def test_a_stray_os_error_is_one_line_and_exit_2(monkeypatch, capsys):
    """servotwin.cli's last line of defence: an OSError no command turned into a TwinError."""
    import twin.simulate_cli
    from servotwin.cli import main

    def boom(args):
        raise PermissionError(13, "Permission denied", "/somewhere/x.json")

    monkeypatch.setattr(twin.simulate_cli, "run", boom)
    assert main(SIM) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/somewhere/x.json" in err[0] and "Permission denied" in err[0]
