"""``servotwin demo``: the whole framework end to end (reduced budgets), its JSON and table;
the physical side (stand-in process helpers, axis-4 axis-log/1 output)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from servotwin.cli import main
from twin import demo as physical
from twin.axislog import read_axis_log
from twin.errors import ParameterError
from twin.metrics import step_metrics
from twin.store import Store


def _args(**kw):
    from tuning import demo

    p = argparse.ArgumentParser()
    demo.add_arguments(p)
    argv = []
    for k, v in kw.items():
        flag = "--" + k.replace("_", "-")
        argv += [flag] if v is True else [flag, str(v)]
    return p.parse_args(argv)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """One reduced demo: 5 cycles, payload picked in cycle 2, small PSO budgets."""
    from tuning import demo

    out = tmp_path_factory.mktemp("demo")
    js = out / "demo.json"
    args = _args(out=out, json=js, cycles=5, payload_cycle=2, particles=10, iterations=8, match_iterations=8)
    code = demo.run(args)
    return code, out, json.loads(js.read_text())


@pytest.mark.slow
def test_demo_json_has_the_three_rows_from_the_stand_in_data(demo_run):
    code, _, doc = demo_run
    assert code == 0
    assert doc["format"] == "demo/1"
    rows = doc["table"]["rows"]
    assert [r["name"] for r in rows] == ["init-IOPI", "opt-IOPI", "opt-FOPI"]
    assert rows[0]["available"] and rows[1]["available"]
    assert [r["kind"] for r in rows] == ["pi", "pi", "fopi"]
    prog = doc["program"]
    for r in (r for r in rows if r["available"]):
        st = r["step"]
        assert len(st["t"]) == len(st["vel"]) == len(st["vel_twin"]) == round(prog["hold_s"] * 1000)
        # the table IS the stand-in's data: its metrics recomputed from the stored step arrays
        # with twin.metrics give the same numbers (same samples, same definitions: exact)
        m = step_metrics(np.array(st["t"]), np.array(st["vel"]), st["target"], 0.02)
        assert r["overshoot_pct"] == pytest.approx(m.overshoot_pct, abs=1e-12)
        assert r["settling_time_s"] == pytest.approx(m.settling_time_s, abs=1e-12)
        assert r["peak_time_s"] == pytest.approx(m.peak_time_s, abs=1e-12)
        assert r["peak_time_meaningful"] == (m.overshoot_pct >= 2.0)  # the 2 % band (tuning.demo docstring)
    assert rows[0]["cycle"] == 0 < rows[1]["cycle"] <= doc["payload"]["cycle"]
    # opt-IOPI was confirmed on the machine, so its measured ITAE is lower than init-IOPI's
    assert rows[1]["verdict"] == "verified_on_physical" and rows[1]["itae"] < rows[0]["itae"]
    fopi = rows[2]
    if fopi["available"]:  # confirmed on the machine: better than the opt-IOPI it replaced
        assert fopi["verdict"] == "verified_on_physical"
        assert rows[1]["cycle"] < fopi["cycle"] <= doc["payload"]["cycle"] and fopi["itae"] < rows[1]["itae"]
    else:  # refused by the twin (not sent) or by the machine (rolled back): said so, with the twin's figures
        assert fopi["verdict"] in ("rejected_on_twin", "rolled_back") and fopi["note"]
        assert fopi["twin"]["lambda_s"] is not None


@pytest.mark.slow
def test_demo_compares_iopi_and_fopi_in_the_same_region_with_the_same_budget(demo_run):
    _, _, doc = demo_run
    pay = doc["payload"]["cycle"]
    pi, fopi = (next(t for t in doc["tuning"] if t["kind"] == k and t["cycle"] <= pay) for k in ("pi", "fopi"))
    assert pi["cycle"] < fopi["cycle"]
    sp, sf = ({p["name"]: p for p in t["scope"]["params"]} for t in (pi, fopi))
    # the same trust region (around the initial gains, not around opt-IOPI): identical bounds
    for name in ("kp_s", "ki_s"):
        assert (sp[name]["lo"], sp[name]["hi"]) == (sf[name]["lo"], sf[name]["hi"])
    init = doc["table"]["rows"][0]["gains"]
    assert sf["kp_s"]["lo"] == pytest.approx(init["kp_s"] / 3.0, rel=1e-12)  # LoopConfig.trust_factor = 3
    assert not sf["lam_s"]["frozen"] and (sf["lam_s"]["lo"], sf["lam_s"]["hi"]) == (0.5, 1.5)
    assert sf["kp_i"]["frozen"] and sf["lam_i"]["frozen"]  # the current loop keeps its gains and lambda 1
    assert len(pi["history"]) == len(fopi["history"])  # same PSO budget (iterations; particles are the config's)
    # FOPI is seeded with the opt-IOPI gains, so on the twin it is no worse (the PSO keeps its seed)
    assert fopi["pi_seed"]["gains"] == pi["gains"]
    assert fopi["itae"] <= pi["itae"] * (1 + 1e-12)  # same kernel, same gains at worst: equal up to rounding
    # after the comparison, a re-tune uses the kind that runs (the comparison's winner)
    later = [t for t in doc["tuning"] if t["cycle"] > pay]
    ran = {c["cycle"]: c["gains"]["kind"] for c in doc["cycles"]}
    assert later and all(t["kind"] == ran[t["cycle"]] for t in later)


@pytest.mark.slow
def test_demo_rematches_after_the_payload_and_keeps_a_timeline(demo_run):
    _, _, doc = demo_run
    before, after = doc["matched"]["before_payload"], doc["matched"]["after_payload"]
    assert before is not None and after is not None
    # 20 kg off the roll axis raise axis 4's inertia by ~1.8x (MuJoCo, see tests/tuning/test_loop.py)
    assert after["params"]["J"] > 1.3 * before["params"]["J"]
    # before the payload the window pins J: an honest (HAC) interval around the value; after it
    # the 20 kg payload's gravity torque is a misfit the replay's residual carries for a whole
    # segment, so its HAC interval may exceed +-50 % ("not identified", None) -- never an
    # interval that excludes its own value
    lo, hi = before["ci95"]["J"]
    assert lo < before["params"]["J"] < hi
    for m in (before, after):
        if m["ci95"]["J"] is not None:
            lo, hi = m["ci95"]["J"]
            # v exp(+-z s) with z s <= log(1 + 0.5) (tuning.match): hi / lo <= 1.5^2 (1e-9: rounding)
            assert lo < m["params"]["J"] < hi and hi / lo <= 1.5 ** 2 * (1 + 1e-9)
        assert len(m["history"]) == 8 + 1  # PSO: initial swarm + one entry per iteration
    assert all(len(t["history"]) == 8 + 1 for t in doc["tuning"])
    kinds = [e["kind"] for e in doc["timeline"]]
    want = ["standin_started", "gap_alarm", "matched", "tuned", "verified_on_twin", "update_sent", "update_applied",
            "verified_on_physical", "payload_changed", "gap_alarm", "matched", "standin_stopped"]
    pos = 0
    for k in want:  # in this order (other events in between)
        pos = kinds.index(k, pos) + 1
    with Store(doc["db_url"]) as st:
        assert any(r["id"] == doc["run_id"] for r in st.runs())
        assert st.sample_count(doc["run_id"], "twin") > 0  # the lockstep twin's samples are stored too


@pytest.mark.slow
def test_demo_writes_the_axis4_log_and_prints_the_table(demo_run, capsys):
    from tuning.demo import report_lines

    _, out, doc = demo_run
    log = read_axis_log(out / "demo_axis4.csv")
    assert log.meta["format"] == "axis-log/1" and log.meta["axis"] == 4 and log.meta["side"] == "motor"
    assert {"vel", "vel_ref", "i_q", "u_q", "pos", "q4"} <= set(log.columns)
    assert log.t.size == round(5 * doc["program"]["cycle_s"] * 1000) and log.warnings == []
    lines = report_lines(doc)
    table = lines[:6]
    assert table[0].startswith("Table 1") and all(len(s) <= 80 for s in table)
    assert [s.split()[0] for s in table[3:6]] == ["init-IOPI", "opt-IOPI", "opt-FOPI"]
    for r, line in zip(doc["table"]["rows"], table[3:6]):  # peak time '-' below the 2 % band
        if r["available"]:
            assert (line.split()[2] == "-") == (not r["peak_time_meaningful"])
        else:
            assert r["note"] in " ".join(lines).replace("\n  ", " ")  # the note printed in full
    assert any(s.startswith("  before") for s in lines) and any(s.startswith("  after") for s in lines)
    doc2 = json.loads(json.dumps(doc))
    doc2["table"]["rows"][2] = {"name": "opt-FOPI", "available": False, "note": "rolled back", "kind": "fopi"}
    assert "n/a" in next(s for s in report_lines(doc2) if s.startswith("opt-FOPI"))


@pytest.mark.slow
def test_demo_diagnoses_the_stationary_stretch_and_the_whole_log_is_a_plant_change(demo_run):
    from tuning.diagnose import diagnose

    _, out, doc = demo_run
    dg, t_pay = doc["diagnosis"], doc["payload"]["t_change_s"]
    assert dg["format"] == "gap-diagnosis/1" and dg["stretch_s"][1] < t_pay  # only before the payload
    assert dg["stationarity"]["same_plant"] is True  # one plant: a diagnosis, not a plant change
    # the whole log: the payload change lies between the training and the held-out part; the
    # stationarity check reports it (dated before the held-out part) instead of an effect
    whole = diagnose(read_axis_log(out / "demo_axis4.csv"), None, rng=np.random.default_rng(0))
    st = whole.stationarity
    assert st["same_plant"] is False and whole.selected == []
    # dated within 2 grid steps (1/40 of the log) of the change
    step = doc["program"]["cycle_s"] * 5 / 40
    assert abs(st["level_change"]["t_change"] - t_pay) <= 2 * step


def test_the_physical_run_is_written_as_the_axis4_log(tmp_path):
    # the physical side alone: the stand-in in-process for one cycle, then its axis-4 log
    from twin.standin import Program, Standin, StandinConfig

    prog = Program()
    with Store(f"sqlite:///{tmp_path / physical.DB_NAME}") as store:
        stats = Standin(store, StandinConfig(duration_s=prog.cycle_s, payload_kg=0.0, program=prog),
                        run_name="demo-physical").run()
        t, cols = store.read_samples(stats.run_id)
        m = t < prog.hold_s - 1e-9
        sm = step_metrics(t[m] - t[m][0], cols["vel"][m], prog.step_rad_s)
        assert np.isfinite(sm.overshoot_pct) and stats.cycles == 1
        stem = physical.write_physical_log(store, stats.run_id, tmp_path)
    assert stem == tmp_path / physical.LOG_STEM
    log = read_axis_log(tmp_path / "demo_axis4.csv")
    assert log.meta["format"] == "axis-log/1" and "vel_ref" in log.columns


def test_standin_command_line_is_what_the_cli_parses():
    from servotwin import cli
    from twin import standin_cli

    cmd = physical.standin_command("sqlite:///x.sqlite", "r", duration_s=4.6, payload_change_at_s=3.0,
                                   sync_timeout_s=5.0)
    assert cmd[1:4] == ["-m", "servotwin.cli", "standin"] and cli.COMMANDS["standin"][0] == "twin.standin_cli"
    p = argparse.ArgumentParser()
    standin_cli.add_arguments(p)
    a = p.parse_args(cmd[4:])
    assert (a.db, a.run_name, a.duration, a.payload_change_at, a.sync_timeout, a.realtime) == \
        ("sqlite:///x.sqlite", "r", 4.6, 3.0, 5.0, False)


def test_bad_arguments_are_refused_with_a_clear_message(tmp_path, capsys):
    from tuning import demo

    with pytest.raises(ParameterError, match="--payload-cycle = 4 must leave 3 cycles"):
        demo.run(_args(out=tmp_path, cycles=5, payload_cycle=4))
    with pytest.raises(ParameterError, match="--cycles = 2"):
        demo.run(_args(out=tmp_path, cycles=2))
    assert main(["demo", "--out", str(tmp_path), "--cycles", "0"]) == 2
    assert "--cycles = 0" in capsys.readouterr().err


def test_an_unconfirmed_fopi_row_says_which_side_refused_it():
    from tuning.demo import _not_confirmed

    tuned = {"cycle": 1, "itae": 0.5, "itae_running": 0.6, "region": "r", "metrics": {},
             "gains": {"kp_s": 1.0, "ki_s": 1.0, "lambda_i": 1.0, "lambda_s": 0.9}, "pi_seed": {"itae": 0.55}}
    ev = [{"kind": "rejected", "payload": {"cycle": 1, "kind": "fopi", "reason": "predicted gain too small"}},
          {"kind": "rolled_back", "payload": {"cycle": 2, "kind": "fopi", "reason": "measured ITAE rose"}}]
    rej = _not_confirmed("fopi", ev, 3, tuned)
    assert rej["verdict"] == "rejected_on_twin" and "predicted gain too small" in rej["note"]
    assert "lambda_s = 0.9000" in rej["note"] and rej["twin"]["itae_pi_seed"] == 0.55
    back = _not_confirmed("fopi", ev[1:], 3, tuned)
    assert back["verdict"] == "rolled_back" and "measured ITAE rose" in back["note"]
    # a decision after the payload change is not this row's: undecided, no verdict
    assert "verdict" not in _not_confirmed("fopi", ev, 0, tuned)
    assert "verdict" not in _not_confirmed("pi", ev, 3, None)
