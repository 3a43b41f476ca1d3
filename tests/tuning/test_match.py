"""Tests of tuning.match: closed-loop replay from 10x-off starts, paper plant, inverse way."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tuning.match import MatchResult, effective_samples, match_log
from twin.axislog import AxisLog
from twin.effects import CurrentNoise, EncoderQuantization, SpeedEstimation, simulate_with_effects
from twin.errors import LogFormatError, ParameterError
from twin.params import CascadeGains, FOPIGains, MotorParams

# An ER20C-axis-4-like drive (twin.plants.ER20C_AXIS4 class values, B raised to a
# gearbox-like 1e-3 N m s/rad) under a PI-PI cascade at 10 kHz.
TRUE = MotorParams(R=0.9, L=3.5e-3, Kt=0.58, Ke=0.58 / 1.5, J=2.4e-4, B=1e-3, i_max=16.9)
GAINS = CascadeGains(FOPIGains(10.0, 2500.0), FOPIGains(0.08, 8.0), "pi")
CTRL = {"type": "pi-pi", "dt": 1e-4, "speed": {"kp": 0.08, "ki": 8.0, "lambda": 1.0},
        "current": {"kp": 10.0, "ki": 2500.0, "lambda": 1.0}, "i_max": 16.9}
TRUTH = {"J": TRUE.J, "B": TRUE.B, "R": TRUE.R, "L": TRUE.L}


def drive_log(rng, *, duration=2.0, dt=1e-4, stride=5, levels=8, in_loop_encoder=False):
    """A 2 kHz log of the drive simulated by twin.effects (RK4, independent of the kernel).

    Speed steps to random levels in +-150 rad/s. Current noise 0.02 A is in the loop (the
    current loop sees the noisy measurement, and it is logged). The logged position is
    quantized by a 17-bit encoder and the logged vel is estimated from it (backward
    difference + 1 kHz first-order filter, ``SpeedEstimation``), as a drive's logger does.
    ``in_loop_encoder`` puts a 20-bit encoder INSIDE the speed loop instead (the speed loop
    then sees the backward-difference speed, a half-sample lag the twin's kernel lacks).
    """
    n_log = int(round(duration / (dt * stride)))
    seg = np.repeat(rng.uniform(-150.0, 150.0, levels), int(math.ceil(n_log / levels)))[:n_log]
    seg[: n_log // 16] = 0.0
    ref = np.repeat(seg, stride)
    sensors = [CurrentNoise(0.02)] + ([EncoderQuantization(2 ** 20)] if in_loop_encoder else [])
    r = simulate_with_effects(TRUE, GAINS, ref, dt, sensors, rng=rng)
    s, k = r.signals, slice(None, None, stride)
    pos = EncoderQuantization(2 ** 17).quantize(s["position_true"])
    vel = SpeedEstimation(1000.0).estimate(pos, dt) if not in_loop_encoder else s["speed"]
    cols = {"pos": pos[k], "vel": vel[k], "vel_ref": ref[k], "i_q": s["i_q"][k], "u_q": s["u_q"][k]}
    meta = {"joint_type": "revolute", "side": "motor", "controller": CTRL,
            "motor": {"kt": TRUE.Kt, "ke": TRUE.Ke, "R_nominal": 0.9, "L_nominal": 3.5e-3, "J_rotor": 1.59e-4}}
    return AxisLog.from_arrays(r.t[k], cols, meta)


@pytest.fixture(scope="module")
def log():
    return drive_log(np.random.default_rng(7))


def rel_err(res: MatchResult) -> dict:
    return {k: abs(res.params[k] / TRUTH[k] - 1.0) for k in TRUTH}


@pytest.mark.parametrize("factor", [10.0, 0.1])
def test_closed_loop_recovers_from_10x_off(log, factor):
    nominal = {k: v * factor for k, v in TRUTH.items()}
    res = match_log(log, nominal=nominal, rng=np.random.default_rng(1), particles=30, iterations=30)
    err = rel_err(res)
    # the brief's bars: R, L, J within 2 %, B within 20 % (sensor noise is what is left)
    assert err["J"] < 0.02 and err["R"] < 0.02 and err["L"] < 0.02, err
    assert err["B"] < 0.2, err
    assert res.method == "closed_loop" and res.channel == "speed"
    h = np.asarray(res.history)
    # Figure 7: monotone best cost; the global stage stops once it stalls (tuning.match.PSO_STALL_TOL:
    # < 0.1 % better over 10 iterations), after at least STALL_ITERATIONS moves
    assert 11 <= h.size <= 31 and np.all(np.diff(h) <= 0) and h[-1] < h[0]
    # held-out (last 30 %, never seen by the fit) gap at the level of the training gap
    assert res.validation["nrmse"] < 3 * res.train["nrmse"] + 1e-3
    for k in TRUTH:  # intervals bracket the estimate and are positive
        lo, hi = res.ci95[k]
        assert 0 < lo < res.params[k] < hi
    assert res.plant is not None and res.plant.motor.J == pytest.approx(res.params["J"])


def test_in_loop_speed_estimation_is_a_documented_bias():
    """The twin's kernel feeds the true speed back; a drive whose speed loop sees a
    backward-difference speed (half a sample late) is matched with J still within 1 %
    but R off by up to ~10 % (measured 1-9 % over seeds): a twin-fidelity limit that the
    docstring of tuning.match states. Bars: J 1 %, L 5 %, R 15 %, B 20 %."""
    log = drive_log(np.random.default_rng(3), in_loop_encoder=True)
    res = match_log(log, nominal={k: v * 10 for k, v in TRUTH.items()}, rng=np.random.default_rng(1),
                    particles=30, iterations=30)
    err = rel_err(res)
    assert err["J"] < 0.01 and err["L"] < 0.05 and err["R"] < 0.15 and err["B"] < 0.2, err


def test_local_least_squares_from_10x_off_is_rescued_by_the_equation_error_start(log):
    """Before issue 16 part 2, least squares alone from 10x too small a nominal started where
    the replay diverges and stayed there (worst error > 50 %). The replay now starts from the
    equation-error values (J, B from the torque balance; R, L from the voltage equation, biased
    on this decimated log but near), which do not depend on the nominal ones."""
    results = {f: match_log(log, nominal={k: v * f for k, v in TRUTH.items()}, rng=np.random.default_rng(1),
                            global_search=False) for f in (10.0, 0.1)}
    for r in results.values():
        err = rel_err(r)
        # the bars (R, L, J 2 %, B 20 %): the same as PSO + LS reaches on this log
        assert err["J"] < 0.02 and err["R"] < 0.02 and err["L"] < 0.02 and err["B"] < 0.2, err
        # J, B: whichever of torque balance / replay has the narrower interval; R, L: the replay
        # (u_q decimated, 2 kHz log of a 10 kHz loop, and no i_q_ref to rebuild the interval means)
        assert {r.methods["J"], r.methods["B"]} <= {"equation_error", "closed_loop"}
        assert r.methods["R"] == r.methods["L"] == "closed_loop"
        assert r.nominal["R"] == pytest.approx(TRUTH["R"] * (10.0 if r is results[10.0] else 0.1))
    doc = results[0.1].as_dict("x.csv")
    json.dumps(doc, allow_nan=False)
    assert set(doc["methods"]) == {"J", "B", "R", "L"} and doc["methods"]["R"] == "closed_loop"
    assert set(doc["cross_check"]) == {"J", "B", "R", "L"}


def test_paper_plant_matched_coefficients_recovered():
    """Start from the paper's identified Fcn1 = 250/(s+150), Fcn2 = 2563.72/(s+2.06);
    the log is the matched plant Fcn1 = 100/(s+97.16), Fcn2 = 2436.87/(s+1) (400 rpm step,
    1 s) plus measurement noise (0.5 rpm on speed, 0.01 A on i_q)."""
    from twin.simulate import simulate

    g = CascadeGains(FOPIGains(1.0, 150.0), FOPIGains(0.005, 0.05), "pi")
    r = simulate("paper-matched", g, duration=1.0)
    rng = np.random.default_rng(5)
    n = r.t.size
    rad = 2 * math.pi / 60
    k = r.plant.speed_scale
    cols = {"vel": r.signals["speed"] * rad + 0.5 * rad * rng.standard_normal(n),
            "vel_ref": r.signals["speed_ref"] * rad, "i_q": r.signals["i_q"] + 0.01 * rng.standard_normal(n)}
    ctl = {"type": "pi-pi", "dt": r.dt, "speed": {"kp": 0.005 * k, "ki": 0.05 * k, "lambda": 1.0},
           "current": {"kp": 1.0, "ki": 150.0, "lambda": 1.0}}
    log = AxisLog.from_arrays(r.t, cols, {"controller": ctl})
    res = match_log(log, plant="paper", rng=np.random.default_rng(3), particles=30, iterations=30)
    want = {"a_e": 97.16, "b_e": 100.0, "a_m": 1.0, "b_m": 2436.87}
    for name, v in want.items():
        # 2 %: the noise is ~0.1 % of the 400 rpm step; a_m (a 1 s pole seen through a
        # PI loop for 0.7 s) is the least determined and gets 5 %
        tol = 0.05 if name == "a_m" else 0.02
        assert res.params[name] == pytest.approx(v, rel=tol), (name, res.params)
        lo, hi = res.ci95[name]
        assert lo < res.params[name] < hi
    assert res.plant.speed_unit == "rpm" and res.plant.a_e == pytest.approx(res.params["a_e"])


def test_inverse_way_when_no_controller_and_held_out_log():
    """Without a controller the log is matched by the inverse model (full-rate log: u_q at
    the control rate, so R and L come from the voltage equation)."""
    rng = np.random.default_rng(11)
    full = drive_log(rng, stride=1, duration=1.0)
    meta = {k: v for k, v in full.meta.items() if k != "controller"}
    log = AxisLog.from_arrays(full.t, full.columns, meta)
    other = drive_log(np.random.default_rng(12), stride=1, duration=1.0)
    res = match_log(log, validate=other, rng=rng)
    assert res.method == "inverse" and res.channel == "i_q"
    err = rel_err(res)
    assert err["J"] < 0.02 and err["R"] < 0.02 and err["L"] < 0.02 and err["B"] < 0.2, err  # the brief's bars
    assert res.validation["nrmse"] < 2 * res.train["nrmse"]  # same drive: noise-level gap
    assert res.plant is not None


def test_time_split_is_reported_for_inverse_way():
    rng = np.random.default_rng(13)
    full = drive_log(rng, stride=1, duration=1.0)
    res = match_log(full, method="inverse", rng=rng, split=0.6)
    assert res.validation is not None and any("time split" in n for n in res.notes)


def test_effective_samples():
    rng = np.random.default_rng(0)
    white = rng.standard_normal(20000)
    assert effective_samples(white) == pytest.approx(20000, rel=0.1)  # white: ~N (sampling spread ~3 %)
    # AR(1) with phi = 0.9: integrated autocorrelation time (1 + phi) / (1 - phi) = 19
    ar = np.empty(200000)
    ar[0] = 0.0
    e = rng.standard_normal(ar.size)
    for i in range(1, ar.size):
        ar[i] = 0.9 * ar[i - 1] + e[i]
    assert effective_samples(ar) == pytest.approx(200000 / 19, rel=0.15)  # truncation + sampling: 15 %


def test_bad_arguments_name_the_problem(log):
    with pytest.raises(ParameterError, match="method"):
        match_log(log, method="magic", rng=np.random.default_rng(0))
    with pytest.raises(ParameterError, match="unknown parameter"):
        match_log(log, params=("J", "Q"), rng=np.random.default_rng(0))
    no_ref = AxisLog.from_arrays(log.t, {k: v for k, v in log.columns.items() if k != "vel_ref"}, log.meta)
    with pytest.raises(LogFormatError, match="vel_ref"):
        match_log(no_ref, method="closed_loop", rng=np.random.default_rng(0))
    with pytest.raises(ParameterError, match="coefficient form"):
        match_log(log, plant="paper", params=("J",), rng=np.random.default_rng(0))


# ----------------------------------------------------------------------------- real data: EMPS


def test_emps_matches_published_idim_ls(shared_data):
    """EMPS (real servo axis, prismatic): M, Fv, Fc, offset against the published IDIM-LS
    values (Janot, Gautier, Brunot 2019: M = 95.11 kg, Fv = 203.5 N s/m, Fc = 20.39 N,
    offset = -3.16 N; relative force error 4.08 % estimation / 5.98 % validation).

    Tolerances: our filter (zero-phase Butterworth at fs/20 = 50 Hz, no decimation) is not
    the authors' exact pre-processing, and their intervals are ~0.2-1 %; we allow 1 % on M
    (our own 95 % interval is +-0.25 %), 3 % on Fv and Fc, 0.2 N on the offset, and 0.5
    percentage points on the relative errors."""
    from tuning.inverse_model import coulomb_term
    from twin.importers import emps_log

    est = emps_log(shared_data / "emps" / "DATA_EMPS.mat")
    val = emps_log(shared_data / "emps" / "DATA_EMPS_PULSES.mat")
    res = match_log(est, validate=val, extra=[coulomb_term()], rng=np.random.default_rng(0))
    p = res.params
    assert res.method == "inverse" and res.channel == "effort"
    assert p["J"] == pytest.approx(95.11, rel=0.01)
    assert p["B"] == pytest.approx(203.5, rel=0.03)
    assert p["coulomb.Fc"] == pytest.approx(20.39, rel=0.03)
    assert p["offset"] == pytest.approx(-3.16, abs=0.2)
    assert res.train["nrmse"] == pytest.approx(0.0408, abs=0.005)
    assert res.validation["nrmse"] == pytest.approx(0.0598, abs=0.005)
    lo, hi = res.ci95["J"]
    assert lo < 95.11 < hi or abs(p["J"] / 95.11 - 1) < 0.005  # interval (or 0.5 %) reaches the published M
    # without Coulomb friction the held-out gap is ~3x larger (published: ~17 % vs ~6 %)
    plain = match_log(est, validate=val, rng=np.random.default_rng(0))
    assert plain.validation["nrmse"] > 2.5 * res.validation["nrmse"]


# ----------------------------------------------------------------------------- CLI


def test_cli_json_db_and_bad_log(tmp_path, log, capsys):
    from servotwin.cli import main
    from twin.axislog import write_axis_log
    from twin.store import Store

    write_axis_log(log, tmp_path / "drive.csv")
    out = tmp_path / "m.json"
    db = f"sqlite:///{tmp_path / 's.sqlite'}"
    rc = main(["match", str(tmp_path / "drive.csv"), "--json", str(out), "--db", db, "--particles", "10",
               "--iterations", "5", "--seed", "3", "--quiet"])
    text = capsys.readouterr().out
    assert rc == 0
    assert max(len(line) for line in text.splitlines()) <= 80  # the table fits 80 columns
    doc = json.loads(out.read_text())
    assert doc["format"] == "match/1" and set(doc["params"]) == {"J", "B", "R", "L"}
    assert set(doc["ci95"]) == {"J", "B", "R", "L"} and doc["method"] == "closed_loop"
    assert {"rms", "nrmse"} <= set(doc["train"]) and {"rms", "nrmse"} <= set(doc["validation"])
    assert len(doc["history"]) == 6 and doc["log"].endswith("drive.csv") and doc["wall_s"] > 0
    with Store(db) as store:
        sets = store.params_history("drive")
    assert len(sets) == 1 and sets[0]["values"]["J"] == pytest.approx(doc["params"]["J"])
    (tmp_path / "bad.csv").write_text("t,pos\n0,0\n1,1\n")
    (tmp_path / "bad.json").write_text('{"format": "axis-log/1"}')
    assert main(["match", str(tmp_path / "bad.csv")]) == 2
    assert "effort" in capsys.readouterr().err


def test_other_named_parameter_on_request(log):
    """Ke matched too (from 3x off) through the same parameter space."""
    nominal = {**{k: v * 10 for k, v in TRUTH.items()}, "Ke": 3 * TRUE.Ke}
    res = match_log(log, params=("J", "B", "R", "L", "Ke"), nominal=nominal, rng=np.random.default_rng(1),
                    particles=30, iterations=30)
    # Ke sets the dominant part of u_q (Ke w ~ 58 V at 150 rad/s): 0.5 %
    assert res.params["Ke"] == pytest.approx(TRUE.Ke, rel=0.005)
    assert rel_err(res)["J"] < 0.02 and rel_err(res)["R"] < 0.02  # the brief's bars still hold
    assert res.nominal["Ke"] == pytest.approx(3 * TRUE.Ke)


def test_json_has_null_for_unidentified_parameters():
    """An effort-only (no u_q) log: R and L cannot be identified -> null with a note."""
    rng = np.random.default_rng(21)
    full = drive_log(rng, stride=1, duration=1.0)
    cols = {k: v for k, v in full.columns.items() if k != "u_q"}
    res = match_log(AxisLog.from_arrays(full.t, cols, {k: v for k, v in full.meta.items() if k != "controller"}),
                    rng=rng)
    doc = res.as_dict()
    assert doc["params"]["R"] is None and doc["params"]["L"] is None and doc["params"]["J"] > 0
    assert any("R was not identified" in n for n in doc["notes"])
    json.dumps(doc, allow_nan=False)


def test_inverse_way_does_not_fit_R_L_from_decimated_u_q(log):
    """The 2 kHz log of a 10 kHz drive: u_q samples alias; R, L are left out with a note
    (measured bias otherwise: R +35 %, L +79 %), J still comes out (2 % bar)."""
    res = match_log(log, method="inverse", rng=np.random.default_rng(0))
    assert "R" not in res.params and "L" not in res.params
    assert any("decimated" in n for n in res.notes)
    assert res.params["J"] == pytest.approx(TRUE.J, rel=0.02)


def test_swarm_cost_is_the_residual_cost_in_one_pass(log):
    """The PSO cost (one tracking_cost_batch pass over speed, i_q, u_q) against the squared
    residuals of the least-squares stage (closed_loop_batch arrays), an independent route."""
    from tuning.match import _Model, _replay, _residuals, _swarm_cost

    base = {"R": TRUE.R, "L": TRUE.L, "Kt": TRUE.Kt, "Ke": TRUE.Ke, "J": TRUE.J, "B": TRUE.B}
    model = _Model("physical", base, tuple(TRUTH), 16.9, math.inf, "rad/s")
    rp = _replay(log, 1.0).truncated(1200)
    assert rp.i_q is not None and rp.u_q is not None           # all three channels are compared
    vals = np.array([list(TRUTH.values())]) * np.array([[1.0], [1.3], [0.8], [5.0]])
    vals[3, 2] = 1e-6                                            # R ~ 0: far off, large cost
    got = _swarm_cost(model, rp)(vals)
    r = _residuals(model, rp, vals)
    m = rp.speed.size
    ends = [0, m - 1, m, 2 * m - 1, 2 * m, 3 * m - 1]            # first / last sample of each channel
    want = np.sum(r ** 2, axis=1) - 0.5 * np.sum(r[:, ends] ** 2, axis=1)   # trapezoid: ends at half weight
    # same simulation, same normalization; sums in another order: 1e-9 relative
    np.testing.assert_allclose(got, want, rtol=1e-9)
    assert np.all(np.diff(got[:2]) > 0) and got[3] > got[0]       # the truth is the best of them


def test_log_intervals_of_an_unidentified_parameter_are_none_not_overflow():
    # A Jacobian column of ~0 (R invisible behind a fast current loop) gives a huge
    # log-standard deviation; exp() of it would overflow. The interval must be None.
    import numpy as np

    from tuning.match import _log_intervals

    jac = np.zeros((50, 2))
    jac[:, 0] = np.linspace(1.0, 2.0, 50)
    jac[:, 1] = 1e-300
    resid = np.random.default_rng(0).normal(size=50)
    ci = _log_intervals(np.array([1.0, 2.0]), jac, resid, ["J", "R"])
    assert ci["R"] is None
    lo, hi = ci["J"]
    assert lo < 1.0 < hi  # the identified parameter keeps a finite interval around its value
