"""Big logs (tuning.windows): the window rule, and match / diagnose on windowed logs.

The logs are the benchmark's (``bench/bench_biglog.py``): an ER20C-axis-4-like drive
simulated by twin.effects (RK4, independent of the twin's kernel) on a production-cell
program of 10 s blocks (idle, cruising, stepping). The rule is by size, so the fast
tests lower ``max_rows``; the slow test runs the real 1.2 M-row log through the CLI.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from servotwin.cli import main
from tuning.diagnose import diagnose, format_summary
from tuning.match import match_log
from tuning.windows import WindowRule, choose_windows
from twin.axislog import AxisLog, write_axis_log
from twin.errors import ParameterError

_spec = importlib.util.spec_from_file_location(
    "bench_biglog", Path(__file__).resolve().parents[2] / "bench" / "bench_biglog.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)
SMALL_RULE = WindowRule(max_rows=20_000, train_rows=20_000)  # windows a 60 s log at 2 kHz (120 k rows)


def _profile_log(pieces, dt=1e-3):
    """A log whose speed follows ``pieces`` = [(kind, seconds)]: idle, cruise or steps."""
    rng = np.random.default_rng(0)
    vel = []
    for kind, secs in pieces:
        n = int(round(secs / dt))
        if kind == "idle":
            vel.append(np.zeros(n))
        elif kind == "cruise":
            vel.append(np.full(n, 10.0))
        else:  # a new level every 0.25 s, smoothed over 20 ms (a finite acceleration)
            v = np.repeat(rng.uniform(-20, 20, n // 250 + 1), 250)[:n]
            vel.append(np.convolve(v, np.ones(20) / 20, mode="same"))
    v = np.concatenate(vel)
    t = np.arange(v.size) * dt
    pos = np.cumsum(v) * dt
    return AxisLog.from_arrays(t, {"pos": pos, "i_q": 0.1 * v}, {"motor": {"kt": 0.5}})


def test_the_window_lies_on_the_excited_stretch_of_each_part_with_its_lead_in():
    # training part 0 .. 42 s: the only steps at 20 .. 30 s; held-out 42 .. 60 s: steps at 50 .. 56 s
    log = _profile_log([("idle", 10), ("cruise", 10), ("steps", 10), ("idle", 12),
                        ("cruise", 8), ("steps", 6), ("idle", 4)])
    rule = WindowRule(max_rows=10_000, train_rows=5_000, lead_s=1.0)
    w = choose_windows(log, None, rule, holdout=0.3)
    assert w is not None
    # the window is the steps stretch (5 s of 10 s of steps; candidates every 1/20 window)
    assert 20.0 <= w.train.t0 and w.train.t1 <= 30.0, w.train
    assert w.train.rows == 5_000 and w.train.lead == 1_000 and w.train.lead_start >= 0
    # held-out: its own part only (lead-in included), the same share as the split (5000 * 0.3 / 0.7)
    assert w.held.lead_start >= 42_000 and 50.0 <= w.held.t0 and w.held.t1 <= 56.0, w.held
    assert w.held.rows == round(5_000 * 0.3 / 0.7)
    assert "60 s at 1000 Hz" in w.message and "held-out" in w.message
    doc = w.as_dict()
    json.dumps(doc, allow_nan=False)
    assert doc["train"]["start"] == w.train.start and doc["held"]["rows"] == w.held.rows


def test_logs_at_or_below_the_limit_are_not_windowed():
    log = _profile_log([("steps", 12)])
    assert choose_windows(log, None, WindowRule(max_rows=12_000, train_rows=5_000), holdout=0.3) is None
    assert choose_windows(log, None, None, holdout=0.3) is None
    assert choose_windows(log, None, WindowRule(max_rows=11_999, train_rows=5_000), holdout=0.3) is not None
    assert WindowRule().max_rows == 200_000 and not WindowRule().applies(200_000)


def test_the_size_is_that_of_the_whole_log_or_of_either_separate_log():
    log = _profile_log([("steps", 12)])  # 12,000 samples
    rule = WindowRule(max_rows=10_000, train_rows=2_000)
    train, held = log.rows(0, 8_000), log.rows(8_000, 12_000)
    w = choose_windows(train, held, rule, holdout=1 / 3)  # two parts of one 12,000-sample log
    assert w is not None and w.n_rows == 12_000 and w.held.rows == 1_000 and w.held_log_rows is None
    assert choose_windows(train, held, rule, holdout=None) is None  # separate logs, each <= 10,000
    w = choose_windows(log, train, rule, holdout=None)  # a separate 8,000-sample validation log
    assert w is not None and w.held_log_rows == 8_000 and "the validation log 8,000" in w.message
    assert w.held.rows == 1_000  # half the training window


@pytest.mark.parametrize("kw", [{"train_rows": 0}, {"max_rows": 10, "train_rows": 20}, {"lead_s": -1.0},
                                {"lead_s": float("nan")}])
def test_bad_rules_are_refused(kw):
    with pytest.raises(ParameterError):
        WindowRule(**kw)


@pytest.fixture(scope="module")
def log60():
    return bench.make_big_log(60.0)


def test_match_on_windows_recovers_the_drive_and_says_which(log60):
    res = match_log(log60, rng=np.random.default_rng(0), window_rule=SMALL_RULE)
    err = {k: abs(res.params[k] / v - 1) for k, v in bench.TRUTH.items()}
    # the bars of tests/tuning/test_match.py: J, R, L within 2 %, B within 20 %
    assert err["J"] < 0.02 and err["R"] < 0.02 and err["L"] < 0.02 and err["B"] < 0.2, err
    assert res.window is not None and res.window["train"]["rows"] == 20_000
    assert res.window["train"]["t1"] < 42.0 <= res.window["held"]["t0"]  # held-out after the 70 % split
    assert res.notes[0].startswith("log has 120,000 rows (60 s at 2000 Hz); fitted on")
    assert res.validation["nrmse"] < 3 * res.train["nrmse"] + 1e-3  # held-out at the training level
    assert res.as_dict()["window"] == res.window
    small = match_log(log60.rows(0, 20_000), rng=np.random.default_rng(0), particles=10, iterations=5)
    assert small.window is None and small.as_dict()["window"] is None


def test_diagnose_on_windows_matches_the_drive_and_says_which(log60):
    d = diagnose(log60, rng=np.random.default_rng(0), window_rule=SMALL_RULE, candidates=("coulomb_friction",))
    # J from the inverse model within 2 % of the truth (filtered effort of an effect-free drive)
    assert d.matched["baseline"]["J"] == pytest.approx(bench.TRUE.J, rel=0.02)
    assert d.selected == []  # no friction in the generator
    doc = d.as_dict()
    assert doc["window"]["train"]["rows"] == 20_000 and doc["window"]["held"]["t0"] >= 42.0
    assert doc["notes"][0].startswith("log has 120,000 rows")
    text = format_summary(d)
    assert "windowed: log has 120,000 rows" in text and max(map(len, text.splitlines())) <= 80


@pytest.mark.slow
def test_ten_minute_log_through_the_cli(tmp_path, capsys):
    """The issue's case: 600 s at 2 kHz (1.2 M rows), default rule, real CLI; no timing asserted."""
    log = bench.make_big_log(600.0)
    write_axis_log(log, tmp_path / "big.csv")
    del log
    assert main(["match", str(tmp_path / "big.csv"), "--json", str(tmp_path / "m.json"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "log has 1,200,000 rows (600 s at 2000 Hz)" in " ".join(out.split())
    m = json.loads((tmp_path / "m.json").read_text())
    err = {k: abs(m["params"][k] / v - 1) for k, v in bench.TRUTH.items()}
    assert err["J"] < 0.02 and err["R"] < 0.02 and err["L"] < 0.02 and err["B"] < 0.2, err  # as test_match
    assert m["window"]["train"]["rows"] == 120_000 and m["window"]["held"]["t0"] >= 420.0
    assert main(["diagnose", str(tmp_path / "big.csv"), "--json", str(tmp_path / "d.json")]) == 0
    d = json.loads((tmp_path / "d.json").read_text())
    assert d["window"]["rows"] == 1_200_000 and d["notes"][0].startswith("log has 1,200,000 rows")
    assert d["window"]["train"]["rows"] == 40_000 and d["window"]["held"]["t0"] >= 420.0
    assert d["matched"]["baseline"]["J"] == pytest.approx(bench.TRUE.J, rel=0.02)  # as the fast test


def test_separate_validation_log_and_the_inverse_way_are_windowed_too(log60):
    rule = WindowRule(max_rows=50_000, train_rows=20_000)
    first, second = log60.rows(0, 60_000), log60.rows(60_000, 120_000)  # 30 s each
    res = match_log(first, validate=second, rng=np.random.default_rng(0), window_rule=rule)
    assert res.window["validation_log_rows"] == 60_000 and res.window["held"]["rows"] == 10_000
    assert res.window["held"]["t0"] >= 30.0 and "validation log" in res.notes[0]
    err = {k: abs(res.params[k] / v - 1) for k, v in bench.TRUTH.items()}
    assert err["J"] < 0.02 and err["R"] < 0.02 and err["L"] < 0.02 and err["B"] < 0.2, err  # as test_match
    inv = match_log(log60, method="inverse", rng=np.random.default_rng(0), window_rule=SMALL_RULE)
    assert inv.window is not None and inv.method == "inverse"
    # the inverse model on the filtered effort of an effect-free drive: J within 2 %
    assert inv.params["J"] == pytest.approx(bench.TRUE.J, rel=0.02)
    d = diagnose(first, second, rng=np.random.default_rng(0), window_rule=rule, candidates=("coulomb_friction",))
    assert d.window["validation_log_rows"] == 60_000 and d.window["held"]["t0"] >= 30.0
    assert d.matched["baseline"]["J"] == pytest.approx(bench.TRUE.J, rel=0.02)  # as above


def _read_both(path, monkeypatch):
    """(piecewise, whole-file) reads of one file: pieces of 997 bytes, then the whole-file path."""
    from twin import axislog

    out = []
    for min_bytes, piece in ((0, 997), (1 << 62, axislog.PIECE_BYTES)):
        monkeypatch.setattr(axislog, "PIECEWISE_MIN_BYTES", min_bytes)
        monkeypatch.setattr(axislog, "PIECE_BYTES", piece)
        try:
            out.append(axislog.read_axis_log(path))
        except axislog.LogFormatError as exc:
            out.append(str(exc))
    return out


def test_piecewise_reading_is_bit_identical_and_words_errors_as_the_whole_file_path(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    n = 5_000
    t = np.arange(n) * 5e-4
    cols = {"pos": np.cumsum(rng.standard_normal(n)) * 1e-3, "i_q": rng.standard_normal(n) * 1e-7,
            "vel": rng.standard_normal(n) * 1e3}
    cols["vel"][[7, 4_000]] = np.nan  # missing samples: empty fields
    write_axis_log(t, tmp_path / "a.csv", {"motor": {"kt": 0.5}}, columns=cols)
    text = (tmp_path / "a.csv").read_text()
    # > 19 digits (the exact fallback of the fast parser) in a later piece, trailing blank lines
    (tmp_path / "a.csv").write_text(text.replace("\n2.0,", "\n2.00000000000000000000000001,", 1) + "\n\n")
    from twin import axislog

    monkeypatch.setattr(axislog, "PIECE_BYTES", 997)
    assert axislog._read_piecewise(tmp_path / "a.csv", {}, "a.csv", tmp_path / "a") is not None  # not a fallback
    piece, whole = _read_both(tmp_path / "a.csv", monkeypatch)
    assert len(piece) == n and piece.missing == whole.missing == {"pos": 0, "i_q": 0, "vel": 2}
    for name in ("pos", "i_q", "vel"):  # bit for bit (NaN where missing)
        assert piece.columns[name].tobytes() == whole.columns[name].tobytes()
    assert piece.t.tobytes() == whole.t.tobytes() and piece.warnings == whole.warnings
    lines = text.splitlines()
    for bad in ("nan", "1e999", "x"):  # errors in a later piece: the whole-file path's message
        lines2 = list(lines)
        lines2[3_000] = lines2[3_000].rsplit(",", 1)[0] + f",{bad}"
        (tmp_path / "b.csv").write_text("\n".join(lines2) + "\n")
        (tmp_path / "b.json").write_text((tmp_path / "a.json").read_text())
        piece, whole = _read_both(tmp_path / "b.csv", monkeypatch)
        assert isinstance(piece, str) and piece == whole and "line 3001" in piece
    (tmp_path / "c.csv").write_text("\r\n".join(lines) + "\r\n")  # CRLF and a bound: whole-file path
    (tmp_path / "c.json").write_text((tmp_path / "a.json").read_text())
    piece, whole = _read_both(tmp_path / "c.csv", monkeypatch)
    assert piece.columns["pos"].tobytes() == whole.columns["pos"].tobytes()
