"""Tests of the gap diagnosis (tuning.diagnose, tuning.diagnose_cli) on real and simulated logs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from servotwin.cli import main as cli_main
from tuning.diagnose import FORMAT, SignificanceRule, check_suitable, diagnose, f_test, format_summary, write_report
from tests.tuning.diagnose.winding import rl_winding_log
from tuning.diagnose.candidates.delay import fit_voltage_delay  # the delay evidence, tested against a closed form
from twin.axislog import AxisLog, write_axis_log
from twin.errors import DataError, ParameterError


def _sine_log(T=6000, dt=5e-4, tau_c=0.0, noise=0.002, rng=None, kind="sine"):
    """A rigid axis J acc + B vel (+ Coulomb) driven along a known motion (closed form)."""
    rng = rng or np.random.default_rng(0)
    t = np.arange(T) * dt
    w = 2 * np.pi * 1.3
    pos = 20 * np.sin(w * t) + 5 * np.sin(3.1 * w * t)
    vel = 20 * w * np.cos(w * t) + 5 * 3.1 * w * np.cos(3.1 * w * t)
    acc = -20 * w * w * np.sin(w * t) - 5 * (3.1 * w) ** 2 * np.sin(3.1 * w * t)
    if kind == "constant":
        pos, vel, acc = 100.0 * t, np.full(T, 100.0), np.zeros(T)
    J, B, kt = 2e-4, 1e-3, 0.5
    tau = J * acc + B * vel + tau_c * np.tanh(vel / 0.2)
    i_q = tau / kt + noise * rng.standard_normal(T)
    return AxisLog.from_arrays(t, {"pos": pos, "i_q": i_q}, {"side": "motor", "motor": {"kt": kt}})


def test_f_test_matches_closed_form():
    # F = ((10 - 5) / 1) / (5 / 98) = 98; sf(98; 1, 98) from scipy's F distribution.
    from scipy import stats
    assert f_test(10.0, 5.0, 1, 100.0, 2) == pytest.approx(stats.f.sf(98.0, 1, 98), rel=1e-12)
    assert f_test(5.0, 5.0, 1, 100.0, 2) == pytest.approx(1.0)  # no reduction: p = 1 exactly


@pytest.mark.slow
def test_hidden_coulomb_is_found_and_none_stays_none():
    d = diagnose(_sine_log(tau_c=0.05), None, rng=np.random.default_rng(1),
                 candidates=("coulomb_friction", "stribeck_friction", "gravity", "delay"))
    assert d.selected[:1] == ["coulomb_friction"]
    top = next(c for c in d.candidates if c.effect == "coulomb_friction")
    # tau_c is 0.05 N m exactly in the data (symmetric or asymmetric form, whichever the F-test
    # kept); noise 0.002 A * 0.5 N m/A over ~3e3 samples and a smooth-sign width other than the
    # data's (0.2 rad/s): +-3 %
    tau = top.params.get("tau_c", 0.5 * (top.params["tau_pos"] + top.params["tau_neg"]))
    assert tau == pytest.approx(0.05, rel=0.03)
    assert d.final["reduction"] > 0.9  # the gap is the friction itself: almost all removed
    d0 = diagnose(_sine_log(tau_c=0.0), None, rng=np.random.default_rng(1),
                  candidates=("coulomb_friction", "stribeck_friction", "gravity", "delay"))
    assert d0.selected == []  # pure rigid model + white noise: nothing beyond noise


def _rl_log(delay, T=8000, dt=2.5e-4, seed=0):
    """A motor winding R i + L di/dt + Ke w = u(t - delay), u logged undelayed (closed form); a
    whole number of samples, so the applied command is exactly known."""
    n = int(round(delay / dt))
    return rl_winding_log(lambda u: np.concatenate([np.zeros(n), u[:T - n]]), T, dt, seed)[0]


def test_voltage_delay_recovers_a_known_delay_and_finds_none_without():
    log = _rl_log(1e-3)
    tr, he = log.split(0.7)
    vd = fit_voltage_delay(tr, he, 3e-3)
    # 4 samples exactly; the bounded refinement stops at 0.02 samples and the filtered, spline-
    # derived equation is exact for this noise-free RL circuit: within 0.1 sample (25 us)
    # (measured: 1.0012 ms), R and L within 1 % / 2 % (measured: 0.002 % / 0.07 %)
    assert vd.delay == pytest.approx(1e-3, abs=0.1 * 2.5e-4)
    assert vd.R == pytest.approx(0.9, rel=0.01) and vd.L == pytest.approx(3e-3, rel=0.02)
    assert vd.reduction > 0.9  # the delay is all of the voltage-equation residual (measured 99 %)
    log0 = _rl_log(0.0)
    vd0 = fit_voltage_delay(*log0.split(0.7), 3e-3)
    assert vd0.reduction < 0.05  # no delay: nothing to remove beyond the significance rule's 5 %


def test_cogging_above_the_band_is_found_on_the_measured_current():
    base = _sine_log(T=8000, noise=0.002)
    pos = base.columns["pos"]
    # 0.01 N m ripple of order 37 (kt = 0.5 N m/A); at the sine's peak speed ~260 rad/s it
    # lies at ~1.5 kHz, above every band: only the slow passages show it
    i_q = base.columns["i_q"] + 0.01 * np.sin(37 * pos + 0.4) / 0.5
    log = AxisLog.from_arrays(base.t, {"pos": pos, "i_q": i_q}, base.meta)
    d = diagnose(log, None, rng=np.random.default_rng(0), candidates=("cogging", "coulomb_friction"))
    assert d.selected == ["cogging"]
    c = d.candidates[0]
    assert c.params["periods"] == 37
    # noise 0.002 A over ~5.6e3 training samples: amplitude within 3 %, phase within 0.05 rad
    # (measured: 0.00999 N m, 0.402 rad)
    assert c.params["amplitude"] == pytest.approx(0.01, rel=0.03)
    assert c.params["phase"] == pytest.approx(0.4, abs=0.05)
    d0 = diagnose(base, None, rng=np.random.default_rng(0), candidates=("cogging",))
    assert d0.selected == []  # no ripple: the strongest "line" of white noise is not significant


def test_report_json_follows_the_spec(tmp_path):
    d = diagnose(_sine_log(tau_c=0.05), None, rng=np.random.default_rng(1),
                 candidates=("coulomb_friction", "delay"))
    out = write_report(d, tmp_path / "gap.json")
    text = out.read_text()
    rep = json.loads(text)
    assert rep["format"] == FORMAT and "NaN" not in text
    for key in ("log", "validation", "channel", "baseline", "where", "candidates", "selected", "final", "notes"):
        assert key in rep
    assert rep["channel"] == "i_q"
    assert math.isclose(sum(w["time_share"] for w in rep["where"]), 1.0, abs_tol=1e-9)  # complete split
    assert math.isclose(sum(w["gap_share"] for w in rep["where"]), 1.0, abs_tol=1e-9)
    assert rep["baseline"]["nrmse"] == pytest.approx(rep["baseline"]["rms"] / d.as_dict()["baseline"]["rms"]
                                                     * rep["baseline"]["nrmse"])
    c = rep["candidates"][0]
    assert set(("effect", "params", "rms_after", "reduction", "significant")) <= set(c)


def test_unsuitable_logs_say_what_they_lack():
    t = np.arange(3000) * 1e-3
    # (a log with no effort or no motion column at all is refused by twin.axislog already)
    with pytest.raises(DataError, match="samples"):
        check_suitable(AxisLog.from_arrays(t[:100], {"pos": t[:100], "effort": t[:100]}, {}))
    with pytest.raises(DataError, match="does not move"):
        check_suitable(AxisLog.from_arrays(t, {"pos": np.zeros_like(t), "effort": np.sin(t)}, {}))
    with pytest.raises(DataError, match="constant speed only"):
        check_suitable(_sine_log(kind="constant"))
    with pytest.raises(ParameterError, match="valid options"):
        diagnose(_sine_log(), None, rng=np.random.default_rng(0), candidates=("friction",))
    with pytest.raises(ParameterError, match="min_reduction"):
        SignificanceRule(min_reduction=2.0)


def test_cli_exit_codes(tmp_path, capsys):
    good = write_axis_log(_sine_log(tau_c=0.05), tmp_path / "good.csv")
    out = tmp_path / "rep.json"
    rc = cli_main(["diagnose", f"{good}.csv", "--json", str(out), "--effects", "coulomb_friction,delay",
                   "--plots", str(tmp_path / "plots")])
    assert rc == 0 and json.loads(out.read_text())["selected"][0] == "coulomb_friction"
    assert len(list((tmp_path / "plots").glob("*.png"))) == 4
    text = capsys.readouterr().out
    assert max(len(line) for line in text.splitlines() if not line.startswith(("report:", "plot:"))) <= 80
    t = np.arange(3000) * 1e-3
    bad = write_axis_log(AxisLog.from_arrays(t, {"pos": np.zeros_like(t), "effort": np.sin(t)}, {}), tmp_path / "bad")
    assert cli_main(["diagnose", f"{bad}.csv"]) == 2
    assert "does not move" in capsys.readouterr().err


def _edge_shares(d, val, before=0.01, after=0.04):
    """(gap share, time share) of the final held-out gap within [-10, +40] ms of a pulse edge."""
    p = val.columns["pulses_N"]  # the 5 N force pulses, switching every 0.5 s
    edges = val.t[np.flatnonzero(np.diff(p) != 0) + 1]
    near = np.zeros(d.t.size, dtype=bool)
    for te in edges:
        near |= (d.t >= te - before) & (d.t < te + after)
    r = d.residual_after
    return float(np.sum(r[near] ** 2) / np.sum(r ** 2)), float(near.mean())


@pytest.mark.slow
def test_emps_coulomb_first_halves_the_gap_and_rest_sits_at_pulse_edges(shared_data):
    from twin.importers import emps_log

    train = emps_log(shared_data / "emps" / "DATA_EMPS.mat")
    val = emps_log(shared_data / "emps" / "DATA_EMPS_PULSES.mat")
    d = diagnose(train, val, rng=np.random.default_rng(0), candidates=("coulomb_friction", "delay", "flexibility"))
    assert d.selected[0] == "coulomb_friction"  # the brief: Coulomb first
    coul = next(c for c in d.candidates if c.effect == "coulomb_friction")
    assert coul.reduction >= 0.5  # published: ~17 % -> ~6 % relative error (a 65 % reduction)
    # Published IDIM-LS Fc = 20.39 N; another filter and fit: within 5 %.
    assert coul.params["tau_c"] == pytest.approx(20.39, rel=0.05)
    # The baseline relative error is the published ~17 %: within 2 points.
    assert d.baseline["nrmse"] == pytest.approx(0.17, abs=0.02)
    assert d.final["nrmse"] < 0.07  # published validation error with Coulomb: 5.98 %
    gap, time_ = _edge_shares(d, val)
    # 10 % of the time lies within [-10, +40] ms of an edge; the remaining gap is concentrated
    # there (measured: ~2.3x its time share after Coulomb + delay, ~5x after Coulomb alone).
    assert time_ == pytest.approx(0.10, abs=0.01)
    assert gap > 2.0 * time_
    d1 = diagnose(train, val, rng=np.random.default_rng(0), candidates=("coulomb_friction",))
    gap1, _ = _edge_shares(d1, val)
    assert gap1 > 4.0 * time_  # what Coulomb alone leaves is at the pulse edges above all


@pytest.mark.slow
def test_kuka_axis2_friction_found_gravity_visible_on_training(shared_data):
    from twin.importers import kuka_logs

    a = kuka_logs(shared_data / "kuka_kr300" / "recorded_FF_A_08ms.mat")[1]
    d = diagnose(a, None, rng=np.random.default_rng(0), candidates=("coulomb_friction", "gravity"))
    assert d.selected[:1] == ["coulomb_friction"]  # friction dominates the held-out gap of axis 2
    grav = next(c for c in d.candidates if c.effect == "gravity")
    # gravity fits the training data but a single-angle m g r cos(q2 + phi) does not extrapolate
    # to the held-out poses (axis 2 also carries the q2 + q3 term): see docs. The rule judges on
    # held-out data: a negative reduction (measured -7.2 %) and no held-out evidence (p 0.43)
    assert grav.reduction < 0 and not grav.significant and grav.p_value > 0.01
    assert d.matched["baseline"]["offset"] < 0  # the mean gravity load sits in the offset


@pytest.mark.slow
def test_kuka_axis3_gravity_with_the_arm_pose_passes_held_out(shared_data):
    from twin.importers import kuka_logs

    a = kuka_logs(shared_data / "kuka_kr300" / "recorded_FF_A_08ms.mat")[2]
    d = diagnose(a, None, rng=np.random.default_rng(0), candidates=("coulomb_friction", "gravity"))
    # Coulomb first, then gravity in cos / sin of q2 + q3 (the pose form): measured 45 % and a
    # further 33 % of the held-out gap; the single-angle form of q3 alone made it worse
    assert d.selected == ["coulomb_friction", "gravity"]
    assert "amplitude_q2_q3" in d.final["params"]["gravity"]
    assert d.rounds[1]["tried"][0]["reduction"] > 0.2


def test_gap_benchmark_refuses_bad_arguments_before_generating_anything():
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]
    env = dict(os.environ, PYTHONPATH=str(root))
    for args, says in ((["--rate", "10"], "--rate within 250-100000 Hz"), (["--jobs", "0"], "--jobs must be >= 1"),
                       (["--effects", "friction"], "unknown label(s) friction"),
                       (["--drop", "pos"], "--drop: only u_q, i_q_ref")):
        r = subprocess.run([sys.executable, str(root / "bench" / "gap_benchmark.py"), *args], capture_output=True,
                           text=True, env=env, timeout=120)
        assert r.returncode == 2 and says in r.stderr and not r.stdout


@pytest.mark.slow
def test_reduced_gap_benchmark_one_log_per_effect():
    """The benchmark of bench/gap_benchmark.py, one 3 s log at 2 kHz per label (seeded)."""
    from bench.gap_benchmark import LABELS, make_log, score

    rng = np.random.default_rng(2)
    results = []
    for lab in LABELS:
        d = diagnose(make_log(lab, rng, duration=3.0, dt=5e-4), None, rng=np.random.default_rng(0))
        results.append((lab, d.selected[0] if d.selected else "none", d.final["reduction"]))
    res = score(results)
    assert res["false_alarms_none"] == 0  # the brief: no false alarm on `none`
    # Measured on this seed: 6 of 8 (since the one significance rule, issue 16 part 4: Stribeck
    # 38 % and cogging 32 % held-out, but p = 0.07 and 0.04 on their 0.9 s held-out part, above
    # 0.01 / 8; docs/diagnosis.md); the full benchmark's figures are in the docs.
    assert res["top1"] >= 6 / 8
    # the large in-band effects and delay (voltage equation)
    for lab in ("coulomb_friction", "gravity", "saturation", "delay"):
        assert res["per_effect"][lab]["top1"] == 1.0


def test_play_basis_flight_and_impact_match_constant_acceleration_reversal():
    from tuning.diagnose.evidence.play import play_basis
    # Motor at +a then -a (a torque reversal at t0 = 0.5 s): the load, pressed against the
    # + side by the first sample's acceleration, coasts at v0 from t0 while the motor
    # crosses the play: relative travel a (t - t0)^2 / 2 reaches the width after
    # tau = sqrt(2 width / a) (closed form).
    dt, a, width = 1e-4, 200.0, 0.05
    t = np.arange(10000) * dt
    acc = np.where(t < 0.5, a, -a)
    vel = np.cumsum(acc) * dt
    b = play_basis(vel, acc, dt, 0.5 * width)
    inside = np.flatnonzero(b == a)  # -acc in flight
    tau = math.sqrt(2 * width / a)
    # flight from the first decelerating sample, length tau within 2 samples (Euler sums)
    assert inside[0] == 5000
    assert abs(inside.size * dt - tau) < 2 * dt
    # at contact one impulse brings the load to the motor's speed: it returns exactly the
    # momentum the flight took out (area 0 to rounding), and the contact then holds
    assert abs(np.sum(b) * dt) < 1e-9 * a
    assert np.count_nonzero(b) == inside.size + 1
    # no reversal, no term; a start against the - side (first acceleration negative) too
    assert not np.any(play_basis(vel[:4000], acc[:4000], dt, 0.5 * width))
    assert not np.any(play_basis(-vel[:4000], -acc[:4000], dt, 0.5 * width))


@pytest.mark.slow
def test_backlash_play_width_and_load_inertia_on_a_benchmark_log():
    from bench.gap_benchmark import make_log
    # the third log of generator seed 11 (2 kHz): play 0.1186 rad, J_load 1.98e-4 kg m^2.
    # Before the play form (dead zone from each reversal + the two-mass form below the
    # split) backlash scored -27 % held-out (missed); the play form integrated at the log
    # rate finds it (measured 71-80 % held-out, width 0.98-1.04x, J_load 0.92-0.95x).
    rng = np.random.default_rng(11)
    log = [make_log("backlash", rng) for _ in range(3)][-1]
    d = diagnose(log, None, rng=np.random.default_rng(0), candidates=("backlash", "flexibility"))
    assert d.selected[:1] == ["backlash"]
    bl = next(c for c in d.candidates if c.effect == "backlash")
    assert bl.reduction >= 0.5  # well above the 20 % rule (measured 71-80 %)
    # physical parameters within 15 %: the width grid is refined to 1 % and J_load is linear,
    # the rest is encoder quantization, current noise and the impacts' sub-sample timing
    assert bl.params["width"] == pytest.approx(0.11858, rel=0.15)
    assert bl.params["J_load"] == pytest.approx(1.977e-4, rel=0.15)


def test_two_mass_split_is_three_times_the_speed_loop_bandwidth():
    from tuning.diagnose.forms import two_mass_split
    meta = {"controller": {"speed": {"kp": 0.02}}}
    J, fc = 3e-4, 200.0
    # closed form 3 kp / (2 pi J) = 31.83 Hz, inside the clamp [0.03, 0.5] f_c (exact arithmetic)
    assert two_mass_split(meta, J, fc) == pytest.approx(3 * 0.02 / (2 * math.pi * J), rel=1e-12)
    assert two_mass_split({"controller": {"speed": {"kp": 10.0}}}, J, fc) == 0.5 * fc  # clamped
    assert two_mass_split({}, J, fc) == 0.1 * fc  # no speed-loop gain in the log


@pytest.mark.slow
def test_backlash_log_is_not_taken_for_flexibility():
    from bench.gap_benchmark import make_log
    # seed 83's first backlash log (play 0.065 rad, J_load 3.1e-5 kg m^2, 8 kHz): before the two-mass form was
    # restricted, it (unrestricted) took it for a 27 Hz "flexibility"; restricted above the
    # split it removes 9 %. Backlash itself is missed here now: the play form removes 14 %
    # (even the true width only 13 %); the two-mass form below the split found it at 24 %
    # but was dropped for backlash (a 25 % false alarm on an effect-free log, docs).
    log = make_log("backlash", np.random.default_rng(83))
    d = diagnose(log, None, rng=np.random.default_rng(0), candidates=("backlash", "flexibility"))
    assert "flexibility" not in d.selected
    first = {c.effect: c for c in d.candidates}
    assert first["flexibility"].strength < 0.20  # below the 20 % rule of the dynamic forms


@pytest.mark.slow
def test_backlash_found_on_the_evidence_band_where_the_command_channel_misses_it():
    import ast

    from bench.gap_benchmark import log_rng, make_log
    # benchmark seed 1002, 5th backlash log (development seed; 4 kHz, play 0.143 rad, J_load
    # 5.4e-5 kg m^2): the command channel's play form removes -4 % held-out (missed before);
    # on the forward evidence band (tuning.diagnose.evidence.play) the play removes 27 % (rule: 20 %), width
    # 0.137 rad (0.96x), J_load 6.0e-5 (1.1x). Bounds: width 15 % (the scan's grid steps 36 %,
    # refined), J_load 40 % (its interval on this log is about +-20 %)
    log = make_log("backlash", log_rng(1002, "backlash", 4))
    truth = ast.literal_eval(log.meta["source"].split("backlash ", 1)[1])
    d = diagnose(log, None, rng=np.random.default_rng(0), candidates=("backlash", "flexibility"))
    assert d.selected[:1] == ["backlash"]
    bl = {c.effect: c for c in d.candidates}["backlash"]
    assert bl.params["command_channel_reduction"] < 0.2 <= bl.evidence
    assert bl.params["width"] == pytest.approx(truth["width"], rel=0.15)
    assert bl.params["J_load"] == pytest.approx(truth["J_load"], rel=0.4)


def _j_step_log(step_at: float, factor: float, T=8000, dt=5e-4, tau_c=0.05, noise=0.002, seed=0):
    """``_sine_log``'s rigid axis with Coulomb friction whose inertia jumps by ``factor`` at
    ``step_at`` of the log (a payload picked), closed form."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    w = 2 * np.pi * 1.3
    pos = 20 * np.sin(w * t) + 5 * np.sin(3.1 * w * t)
    vel = 20 * w * np.cos(w * t) + 5 * 3.1 * w * np.cos(3.1 * w * t)
    acc = -20 * w * w * np.sin(w * t) - 5 * (3.1 * w) ** 2 * np.sin(3.1 * w * t)
    J = np.where(t >= step_at * t[-1], factor * 2e-4, 2e-4)
    tau = J * acc + 1e-3 * vel + tau_c * np.tanh(vel / 0.2)
    i_q = tau / 0.5 + noise * rng.standard_normal(T)
    return AxisLog.from_arrays(t, {"pos": pos, "i_q": i_q}, {"side": "motor", "motor": {"kt": 0.5}})


@pytest.mark.slow
def test_plant_change_between_training_and_held_out_is_not_blamed_on_an_effect():
    cands = ("coulomb_friction", "stribeck_friction", "gravity")
    # J doubles at 60 % of the log: the last 10 % of training and all of the held-out part
    # (the last 30 %) come from the heavier plant, as in `servotwin demo` (payload at 11.1 s
    # of 18.4 s, held-out from 12.9 s)
    d = diagnose(_j_step_log(0.6, 2.0), None, rng=np.random.default_rng(1), candidates=cands)
    st = d.as_dict()["stationarity"]
    assert st["same_plant"] is False and d.selected == []
    # dated on the grid (1/40 of the filtered span, ~0.1 s): a grid time just before the true
    # 2.4 s leaves a few old-plant samples in B, so the best lies within 2 steps before it
    # (measured 2.29 s)
    assert 2.4 - 0.2 <= st["level_change"]["t_change"] <= 2.4 + 1e-9
    # the rule: rise >= 2 and an excess >= 10 % of the effort's rms (measured 4.9 and 52 %)
    assert st["level_change"]["rise"] >= 2.0 and st["level_change"]["excess"] >= 0.1
    j = st["rematched"]["J"]
    # held-out part: the new plant alone, noise 0.002 A over ~2.4e3 samples: J within 2 %
    # (measured 4.000e-4); training mixes both plants, so its interval lies below the held-out's
    assert j["held"] == pytest.approx(4e-4, rel=0.02) and j["train_ci95"][1] < j["held_ci95"][0]
    assert any(n.startswith("NOT A DIAGNOSIS") for n in d.notes)
    assert all(not c.significant and "plant changed" in c.reason for c in d.candidates)
    assert "NOT DIAGNOSED" in format_summary(d)
    # the same axis without the step: one plant, and its Coulomb friction is found
    d0 = diagnose(_j_step_log(0.6, 1.0), None, rng=np.random.default_rng(1), candidates=cands)
    assert d0.stationarity["same_plant"] is True and d0.selected[:1] == ["coulomb_friction"]


def test_held_out_replay_continues_from_the_training_part():
    from bench.gap_benchmark import make_log
    from tuning.diagnose import command_loop

    log = make_log("saturation", np.random.default_rng(5), duration=1.0, dt=5e-4)
    tr, he = log.split(0.7)
    loop, _ = command_loop(log)
    u_max = 0.7 * float(np.max(np.abs(log.columns["u_q"])))
    full_i, full_u = loop.replay(log, u_max, 2e-4)
    i, u = loop.replay(he, u_max, 2e-4, warmup=tr)
    # the same recursion over the same samples: identical to the whole log's replay (exact)
    np.testing.assert_array_equal(i, full_i[tr.t.size:])
    np.testing.assert_array_equal(u, full_u[tr.t.size:])


@pytest.mark.slow
def test_voltage_limit_found_on_a_log_at_the_limit_most_of_the_time():
    from bench.gap_benchmark import LABELS, make_log
    # development seed 83, first saturation log: u_max 25.04 V, at the limit 46 % of training
    # and 89 % of the held-out part (64 rad/s, Ke w = 24.7 V). Before: a cold replay of the
    # held-out part (integrator at 0 while clamped) and a 5 %-step grid (24.70 V) gave -115 %.
    log = make_log("saturation", np.random.default_rng([83, LABELS.index("saturation"), 0]))
    d = diagnose(log, None, rng=np.random.default_rng(0), candidates=("saturation", "delay", "coulomb_friction"))
    assert d.selected[:1] == ["saturation"]
    c = d.candidates[0]
    # refined to within 0.1 % of the true limit (measured 25.034 V) and almost all of the gap
    assert c.params["u_max"] == pytest.approx(25.04, rel=1e-3) and c.reduction > 0.9


@pytest.mark.slow
def test_delay_found_where_inductance_is_barely_excited():
    from bench.gap_benchmark import LABELS, make_log
    # development seed 7, first delay log: 0.385 + 0.198 ms, training at near-constant speed,
    # so L at the fitted delay is -0.1 mH with an interval [-0.9, 0.7] mH (not physical only
    # if the interval lies below 0); before, "L <= 0: non-physical" dropped the 73 % delay
    log = make_log("delay", np.random.default_rng([7, LABELS.index("delay"), 0]))
    d = diagnose(log, None, rng=np.random.default_rng(0), candidates=("delay", "coulomb_friction", "saturation"))
    assert d.selected[:1] == ["delay"]
    c = d.candidates[0]
    # the voltage equation's grid + bounded refinement (0.02 sample): within 0.1 sample of
    # the true 0.583 ms at 4 kHz (measured 0.584 ms)
    assert c.params["delay"] == pytest.approx(0.583e-3, abs=0.1 * 2.5e-4)


@pytest.mark.slow
def test_flexibility_above_the_gap_band_is_found_on_its_evidence_band():
    import ast

    from bench.gap_benchmark import make_log
    # a 2 kHz benchmark log whose load resonance (106.3 Hz, zeta 0.095, J_load 4.2e-5) lies
    # above the gap's band (~100 Hz): before the forward evidence band nothing was significant there (flexibility
    # -0 % held-out: the integrated two-mass form); measured now: flexibility first, 44 %
    # of the held-out output error removed on its band (19-200 Hz), f0 106.4 Hz
    log = make_log("flexibility", np.random.default_rng(114))
    d = diagnose(log, None, rng=np.random.default_rng(0))
    assert d.selected[:1] == ["flexibility"]
    fl = next(c for c in d.candidates if c.effect == "flexibility")
    truth = ast.literal_eval(log.meta["source"].split("flexibility ", 1)[1])
    f_true = math.sqrt(truth["stiffness"] / truth["J_load"]) / (2 * math.pi)
    # f0 within 3 % (measured 0.1 %: the peak is the evidence), J_load within 20 % (measured
    # 9 %: rho and J share the band's gain)
    assert fl.params["f_load_hz"] == pytest.approx(f_true, rel=0.03)
    assert fl.params["J_load"] == pytest.approx(truth["J_load"], rel=0.2)
    assert fl.evidence >= 0.2 and fl.p_value < 1e-3 and fl.ci_ok
def test_stribeck_kept_by_its_training_f_test_when_held_out_does_not_cover_the_speeds():
    from bench.gap_benchmark import make_log
    # the 6th log of `gap_benchmark.py --seed 47 --per-effect 3` (a development seed), from the
    # generator's recorded state: Stribeck friction tau_s 0.152 N m, v_s 14.3 rad/s, exponential;
    # its held-out part stands still half the time. Both friction forms are significant;
    # Stribeck fits training 3.3x better (rss), Coulomb extrapolates to the standstill better
    # (54 % vs 46 % held-out): ranked by held-out reduction it was reported as Coulomb. The
    # excess over Coulomb (friction.stribeck_excess) is judged by the training F-test here
    # (p ~ 1e-178): the held-out part does not cover the speed bins
    rng = np.random.default_rng()
    rng.bit_generator.state = {"bit_generator": "PCG64", "state": {
        "state": 327819339816821460289551725575615295142, "inc": 335126774553957544239705392126533740537},
        "has_uint32": 0, "uinteger": 1432131079}
    log = make_log("stribeck_friction", rng)
    d = diagnose(log, None, rng=np.random.default_rng(0), candidates=("coulomb_friction", "stribeck_friction"))
    first = {c.effect: c for c in d.candidates}
    assert first["coulomb_friction"].significant and first["stribeck_friction"].significant
    assert first["coulomb_friction"].reduction > first["stribeck_friction"].reduction  # held-out favours Coulomb
    assert d.selected[:1] == ["stribeck_friction"]


@pytest.mark.slow
def test_play_at_the_scans_lower_edge_is_no_backlash():
    from bench.gap_benchmark import make_log
    # an effect-free 8 kHz benchmark log (development seed [7, 1, 4]): the play form's best
    # width was the scan's smallest, 0.005 rad (1 % of the 0.5 rad bound), and removed 24 %
    # held-out: a correction at every reversal, not a play; it was reported as backlash.
    # Benchmark plays are 0.014-0.24 rad; found widths on 9 backlash logs 0.019-0.19 rad.
    log = make_log("none", np.random.default_rng([7, 1, 4]))
    d = diagnose(log, None, rng=np.random.default_rng(0), candidates=("backlash", "coulomb_friction"))
    assert d.selected == []
    bl = next(c for c in d.candidates if c.effect == "backlash")
    assert not bl.significant and "lower edge" in bl.reason


def test_band_is_raised_for_a_short_part_or_the_log_is_refused_with_what_to_do():
    from tuning.diagnose.signals import band_for_parts, decimation_fits

    # a 4 s log at 1 kHz, band narrowed to fs / 80 = 12.5 Hz: its 1.2 s held-out part needs
    # 2 * ceil(2 / (12.5 * 1e-3)) + 50 * 20 = 1320 samples (decimate_log's rule, exact)
    assert not decimation_fits(1200, 1e-3, 12.5) and decimation_fits(1321, 1e-3, 12.5)
    notes = []
    f = band_for_parts(12.5, 50.0, 1200, 1e-3, notes)
    # the smallest step of 5 % that fits: 12.5 * 1.05^k, k = 2 (13.78 Hz: 2 * 146 + 50 * 18 = 1192)
    assert f == pytest.approx(12.5 * 1.05 ** 2, rel=1e-12) and decimation_fits(1200, 1e-3, f)
    assert "band raised from 12.5" in notes[0]
    assert band_for_parts(12.5, 50.0, 4000, 1e-3, []) == 12.5  # long enough: unchanged
    with pytest.raises(DataError, match="too short for the gap's 12.5 Hz band.*longer log.*--holdout"):
        band_for_parts(12.5, 14.0, 600, 1e-3, [])


def test_no_delay_is_claimed_on_a_replayed_current_loop_without_u_q():
    # benchmark seed 9302, first effect-free log, u_q dropped (a drive that logs i_q_ref but
    # not its voltage): the current loop is replayed with the datasheet R, L (+-10 % off),
    # and a shift of that replay removed 20.4 % of the gap: reported as "delay" before.
    # Without u_q the delay is not identifiable there (effect-free 8.5-20 %, real delays 7-19 %)
    from bench.gap_benchmark import log_rng, make_log

    log = make_log("none", log_rng(9302, "none", 0))
    log = AxisLog.from_arrays(log.t, {c: v for c, v in log.columns.items() if c != "u_q"}, log.meta)
    d = diagnose(log, None, rng=np.random.default_rng(0), candidates=("delay", "coulomb_friction"))
    assert d.channel == "i_q_ref" and d.selected == []
    c = next(c for c in d.candidates if c.effect == "delay")
    assert not c.significant and "without u_q" in c.reason
