"""Read-back matrix (issue 14): every file the project writes x every command that reads files.

Writers (one-time module fixtures, short runs): ``simulate --log`` on every plant, the
stand-in (a store run, and that run written as a log), ``import emps`` / ``import kuka``
on the real data, the demo (``demo_axis4`` + its JSON; slow). Readers: ``match``,
``diagnose``, the monitor's replay loader (``viewer.monitor.build_monitor``: builds the
recording as ``monitor --replay`` does, without serving), ``report`` (of a store run:
a log file reaches the report through the store, ``Store.import_axis_log``); and the
JSON of ``tune`` / ``match`` / ``diagnose`` / ``demo`` x ``report``.

Every cell runs the real CLI (``servotwin.cli.main``) and must exit 0, or it is listed in
:data:`EXPECTED_REFUSALS` with the reason and the words its one-line message must hold.
No cell may fail with a format error on a file the project wrote.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from servotwin.cli import main
from tests.conftest import SHARED_DATA
from twin.axislog import read_axis_log

PLANTS = ("paper", "paper-matched", "er20c-axis4", "arm")
GAINS = {"paper": "10,1500,0.00856,0.0844", "paper-matched": "10,1500,0.00856,0.0844",   # init-IOPI (docs/table1.md)
         "er20c-axis4": "7,1800,0.015,0.6", "arm": "7,1800,0.015,0.6"}                  # the stand-in's commissioning gains
LOGS = tuple(f"sim_{p}" for p in PLANTS) + ("standin", "emps", "emps_pulses", "kuka_axis1", "kuka_axis4")
READERS = ("match", "diagnose", "monitor", "report")
FAST_PSO = ["--particles", "6", "--iterations", "3"]  # the reading path is what is tested, not the fit

#: (log, reader) -> (why the log is unsuitable, words the one-line message must hold)
EXPECTED_REFUSALS = {
    # The paper's plants are transfer functions: no back-EMF constant, so a closed-loop
    # replay cannot be built from the log alone; ``--plant NAME`` (the log's notes say so)
    # gives the coefficient plant to start from (tested below).
    ("sim_paper", "match"): ("coefficient plant: no motor.ke", "motor.ke"),
    ("sim_paper-matched", "match"): ("coefficient plant: no motor.ke", "motor.ke"),
}


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_ok_or_expected(cell: tuple[str, str], code: int, err: str) -> None:
    """Exit 0, or the expected refusal: exit 2, one line naming the reason, no traceback."""
    if cell in EXPECTED_REFUSALS:
        why, words = EXPECTED_REFUSALS[cell]
        assert code == 2, f"{cell}: expected a refusal ({why}), got exit {code}"
        assert len(err.strip().splitlines()) == 1 and words in err and "Traceback" not in err, err
    else:
        assert code == 0, f"{cell}: exit {code}: {err.strip()}"


# ----------------------------------------------------------------------------- writers
@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """Every log the project writes (fast writers), as {name: stem}, plus the stand-in's store."""
    d = tmp_path_factory.mktemp("written")
    logs: dict[str, Path] = {}
    for p in PLANTS:
        assert main(["simulate", "--plant", p, "--controller", "pi", "--gains", GAINS[p], "--duration", "0.3",
                     "--log", str(d / f"sim_{p}.csv")]) == 0
        logs[f"sim_{p}"] = d / f"sim_{p}"
    url = f"sqlite:///{d / 'standin.sqlite'}"
    # one motion cycle (2.3 s: two steps and the pick-and-place move), as fast as possible
    assert main(["standin", "--db", url, "--fast", "--duration", "2.3", "--run-name", "rt"]) == 0
    from twin.store import Store

    store = Store(url)
    try:
        run_id = int(store.runs()[-1]["id"])
        logs["standin"] = store.run_to_axis_log(run_id, d / "standin", "physical")
    finally:
        store.close()
    assert main(["import", "emps", str(SHARED_DATA / "emps"), "--out", str(d / "emps")]) == 0
    logs["emps"] = d / "emps" / "DATA_EMPS"
    logs["emps_pulses"] = d / "emps" / "DATA_EMPS_PULSES"
    assert main(["import", "kuka", str(SHARED_DATA / "kuka_kr300" / "recorded_FF_A_08ms.mat"), "--out",
                 str(d / "kuka")]) == 0
    logs["kuka_axis1"] = d / "kuka" / "recorded_FF_A_08ms_axis1"
    logs["kuka_axis4"] = d / "kuka" / "recorded_FF_A_08ms_axis4"
    return {"dir": d, "logs": logs, "standin_url": url, "standin_run": run_id}


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """One demo run (~20 s): its folder, its demo/1 JSON and its axis-4 log."""
    d = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--out", str(d / "out"), "--json", str(d / "demo.json")]) == 0
    stem = d / "out" / "demo_axis4"
    assert stem.with_suffix(".csv").is_file()
    return {"json": d / "demo.json", "log": stem, "db": d / "out" / "servotwin-demo.sqlite"}


def _log(name: str, written, request) -> Path:
    return request.getfixturevalue("demo")["log"] if name == "demo" else written["logs"][name]


ALL_LOGS = [*LOGS, pytest.param("demo", marks=pytest.mark.slow)]


# ----------------------------------------------------------------------------- log -> readers
@pytest.mark.slow
@pytest.mark.parametrize("name", ALL_LOGS)
def test_match_reads(name, written, request, tmp_path, capsys):
    stem = _log(name, written, request)
    out = tmp_path / "m.json"
    code, _, err = run_cli(["match", stem.with_suffix(".csv"), *FAST_PSO, "--quiet", "--json", out], capsys)
    assert_ok_or_expected((name, "match"), code, err)
    if code == 0:
        assert json.loads(out.read_text())["format"] == "match/1"


@pytest.mark.parametrize("plant", ["paper", "paper-matched"])
def test_match_reads_coefficient_plant_logs_with_their_plant(plant, written, tmp_path, capsys):
    """The documented way for the refused cells above: --plant names the coefficient plant."""
    stem = written["logs"][f"sim_{plant}"]
    assert f"--plant {plant}" in read_axis_log(stem).meta["notes"]
    code, _, err = run_cli(["match", stem.with_suffix(".csv"), "--plant", plant, *FAST_PSO, "--quiet"], capsys)
    assert code == 0, err


@pytest.mark.slow
@pytest.mark.parametrize("name", ALL_LOGS)
def test_diagnose_reads(name, written, request, tmp_path, capsys):
    stem = _log(name, written, request)
    out = tmp_path / "d.json"
    code, _, err = run_cli(["diagnose", stem.with_suffix(".csv"), "--json", out], capsys)
    assert_ok_or_expected((name, "diagnose"), code, err)
    if code == 0:
        assert json.loads(out.read_text())["format"] == "gap-diagnosis/1"


@pytest.mark.parametrize("name", ALL_LOGS)
def test_monitor_replay_reads(name, written, request):
    """``monitor --replay LOG``'s loader (build_monitor builds the recording; nothing is served)."""
    from viewer.monitor import COLUMN_INDEX, JOINT_ANGLES, MonitorConfig, build_monitor

    stem = _log(name, written, request)
    log = read_axis_log(stem)
    monitor = build_monitor(MonitorConfig(port=0), replay=str(stem.with_suffix(".csv")))
    rows = monitor.recording.rows
    assert rows.shape[0] == log.t.size and np.all(np.isfinite(rows[:, COLUMN_INDEX["vel"]]))
    q = rows[:, JOINT_ANGLES]
    if log.meta.get("joint_type") == "revolute":           # an arm joint: the pose is known at every sample
        assert np.all(np.isfinite(q))
    if name == "sim_arm":                                   # the arm's own six joint angles, as written
        np.testing.assert_array_equal(q[:, 0], log.columns["q1"])


@pytest.mark.parametrize("name", ALL_LOGS)
def test_report_reads_via_the_store(name, written, request, tmp_path, capsys):
    """A log reaches ``report`` as a stored run (Store.import_axis_log, as the stand-in's runs do)."""
    from twin.store import Store

    url = f"sqlite:///{tmp_path / 's.sqlite'}"
    store = Store(url)
    try:
        run_id = store.import_axis_log(read_axis_log(_log(name, written, request)), name=name)
    finally:
        store.close()
    code, out, err = run_cli(["report", run_id, "--db", url, "--out", tmp_path / "rep", "--no-render"], capsys)
    assert_ok_or_expected((name, "report"), code, err)
    assert (tmp_path / "rep" / "index.html").is_file()
    # the renders (skipped here: no GL needed for the matrix) pose the arm from these angles
    from viewer.render import joint_angles_from_columns

    log = read_axis_log(_log(name, written, request))
    q = joint_angles_from_columns(log.columns, log.meta, log.t.size, home=np.zeros(6))
    if log.meta.get("joint_type") == "revolute":
        assert q is not None and np.all(np.isfinite(q))
    else:
        assert q is None                                    # a prismatic axis (EMPS): the arm stays at home


# ----------------------------------------------------------------------------- store runs -> readers
@pytest.mark.parametrize("source", ["standin", pytest.param("demo", marks=pytest.mark.slow)])
def test_store_runs_read_in_report_and_monitor(source, written, request, tmp_path, capsys):
    """``report RUN_ID --db`` and ``monitor --replay RUN_ID --db`` on the runs the stand-in / demo stored."""
    from twin.store import Store
    from viewer.monitor import JOINT_ANGLES, MonitorConfig, build_monitor

    if source == "demo":
        url = f"sqlite:///{request.getfixturevalue('demo')['db']}"
        store = Store(url)
        run_id = int(store.runs()[0]["id"])
        store.close()
    else:
        url, run_id = written["standin_url"], written["standin_run"]
    code, _, err = run_cli(["report", run_id, "--db", url, "--out", tmp_path / "rep", "--no-render"], capsys)
    assert code == 0, err
    monitor = build_monitor(MonitorConfig(port=0), replay=str(run_id), db=url)
    assert np.all(np.isfinite(monitor.recording.rows[:, JOINT_ANGLES]))
    monitor.store.close()


# ----------------------------------------------------------------------------- JSON -> report
@pytest.fixture(scope="module")
def results(written, tmp_path_factory):
    """JSON results of tune, match and diagnose (short runs) on the project's own logs."""
    d = tmp_path_factory.mktemp("results")
    sim = written["logs"]["sim_er20c-axis4"].with_suffix(".csv")
    assert main(["tune", "--plant", "er20c-axis4", "--controller", "pi", "--particles", "6", "--iterations", "3",
                 "--no-arm", "--json", str(d / "tune.json")]) == 0
    assert main(["match", str(sim), *FAST_PSO, "--quiet", "--json", str(d / "match.json")]) == 0
    assert main(["diagnose", str(sim), "--json", str(d / "diagnose.json")]) == 0
    return {k: d / f"{k}.json" for k in ("tune", "match", "diagnose")}


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["tune", "match", "diagnose", pytest.param("demo", marks=pytest.mark.slow)])
def test_report_reads_result_json(kind, results, request, tmp_path, capsys):
    path = request.getfixturevalue("demo")["json"] if kind == "demo" else results[kind]
    code, _, err = run_cli(["report", f"--{kind}", path, "--out", tmp_path / "rep", "--no-render"], capsys)
    assert code == 0, err
    assert (tmp_path / "rep" / "index.html").is_file()
