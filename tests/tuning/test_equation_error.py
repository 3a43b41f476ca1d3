"""Tests of tuning.equation_error (voltage equation with the declared delay and limit, HAC
intervals) and of the structure check of tuning.match (issue 16 part 2)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tuning.equation_error import (NOT_IDENTIFIED_HALF_WIDTH, combine, fit_equation_error, fit_voltage_equation,
                                   PI_CONVENTIONS, hac_covariance, hac_intervals, jackknife_half_widths,
                                   mean_interval_voltage)
from tuning.match import match_log
from twin.axislog import AxisLog, read_axis_log
from twin.params import CascadeGains
from twin.simulate import simulate
from twin.structure import DriveStructure

R, L, KE, KT, J, B = 0.8, 4e-3, 0.5, 0.5, 3e-4, 2e-4


def rl_log(*, delay_samples: int = 0, u_max: float | None = None, declare: bool = True, dt: float = 1e-4,
           seconds: float = 2.0, seed: int = 0) -> AxisLog:
    """An R-L winding and a rigid rotor driven by a known voltage, simulated exactly (closed form).

    The voltage command u_q (a random multisine, logged) is applied ``delay_samples`` later,
    clipped to ``u_max``, held over each sample (zero-order hold); the current and the speed
    follow the exact discretization of L di/dt = u - R i - Ke w, J dw/dt = Kt i - B w (the
    mechanics integrated with the exact current each sub-step, 20 sub-steps per sample).
    """
    rng = np.random.default_rng(seed)
    n = int(round(seconds / dt))
    t = np.arange(n) * dt
    f = rng.uniform(2.0, 60.0, 6)
    u = sum(rng.uniform(5, 15) * np.sin(2 * np.pi * fk * t + rng.uniform(0, 6)) for fk in f)
    u_app = np.r_[np.zeros(delay_samples), u[: n - delay_samples]]
    if u_max is not None:
        u_app = np.clip(u_app, -u_max, u_max)
    sub = 20
    h = dt / sub
    a = math.exp(-R * h / L)
    i = np.zeros(n)
    w = np.zeros(n)
    pos = np.zeros(n)
    ik = wk = pk = 0.0
    for k in range(n):
        i[k], w[k], pos[k] = ik, wk, pk
        for _ in range(sub):  # current exact over h with w frozen; mechanics by midpoint
            i_new = a * ik + (1 - a) / R * (u_app[k] - KE * wk)
            acc = (KT * 0.5 * (ik + i_new) - B * wk) / J
            pk += h * (wk + 0.5 * h * acc)
            wk += h * acc
            ik = i_new
    ctrl = {"type": "pi-pi", "dt": dt, "speed": {"kp": 0.1, "ki": 1.0}, "current": {"kp": 10.0, "ki": 1000.0}}
    if declare:
        if delay_samples:
            ctrl["structure"] = {"voltage_delay_s": delay_samples * dt}
        if u_max is not None:
            ctrl["u_max"] = u_max
    meta = {"motor": {"kt": KT, "ke": KE}, "controller": ctrl}
    return AxisLog.from_arrays(t, {"pos": pos, "i_q": i, "u_q": u}, meta)


@pytest.mark.parametrize("delay, u_max", [(0, None), (2, None), (1, 25.0)])
def test_voltage_equation_recovers_R_L_with_declared_delay_and_limit(delay, u_max):
    log = rl_log(delay_samples=delay, u_max=u_max)
    params, ci, *_ = fit_voltage_equation(log)
    # exact simulation, noise-free: what is left is the filter band's mid-hold approximation,
    # (2 pi f h)^2 / 24 < 1e-3 below the cut-off: 0.5 % is a wide margin
    assert abs(params["R"] / R - 1) < 5e-3 and abs(params["L"] / L - 1) < 5e-3, params
    assert abs(params["Ke"] / KE - 1) < 5e-3  # the free Ke check agrees with motor.ke
    assert ci["R"] is not None and ci["L"] is not None


def test_undeclared_delay_and_limit_bias_the_voltage_equation():
    # the same logs without the declaration: the fit must be visibly worse (the test can fail)
    p_delay = fit_voltage_equation(rl_log(delay_samples=2, declare=False))[0]
    p_clip = fit_voltage_equation(rl_log(u_max=12.0, declare=False))[0]
    assert abs(p_delay["L"] / L - 1) > 0.02          # 2 samples = 0.2 ms against L/R = 5 ms
    assert abs(p_clip["R"] / R - 1) > 0.02 or abs(p_clip["L"] / L - 1) > 0.02


def test_hac_covariance_equals_the_explicit_newey_west_sum():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(400, 3))
    e = np.convolve(rng.normal(size=409), np.ones(10) / 10, mode="valid")  # correlated residual
    g = x * e[:, None]
    m = 12
    s = g.T @ g
    for lag in range(1, m + 1):
        c = g[lag:].T @ g[:-lag]
        s += (1 - lag / (m + 1)) * (c + c.T)
    bread = np.linalg.inv(x.T @ x)
    # an independent O(n m) loop against the FFT form: rounding only
    assert np.allclose(hac_covariance(x, e, m), bread @ s @ bread, rtol=1e-10, atol=1e-18)


def test_hac_intervals_cover_under_correlated_noise():
    """Monte Carlo: y = 1 + 2 x + AR(1) noise (phi 0.9), x itself correlated. Nominal 95 %;
    200 draws give a binomial sd of 1.5 %, so [88 %, 99 %] is > 4 sd from a 95 % truth on the low side."""
    rng = np.random.default_rng(11)
    hits = 0
    n, reps = 2000, 200
    for _ in range(reps):
        xs = np.zeros(n)
        e = np.zeros(n)
        for k in range(1, n):
            xs[k] = 0.9 * xs[k - 1] + rng.normal()
            e[k] = 0.9 * e[k - 1] + rng.normal()
        x = np.column_stack([np.ones(n), xs])
        beta, *_ = np.linalg.lstsq(x, 1.0 + 2.0 * xs + e, rcond=None)
        ci = hac_intervals(x, 1.0 + 2.0 * xs + e - x @ beta, beta, 80, ("a", "b"))
        hits += ci["b"] is not None and ci["b"][0] <= 2.0 <= ci["b"][1]
    assert 0.88 <= hits / reps <= 0.99, hits


def test_block_jackknife_equals_refits_and_covers_at_its_level():
    """The delete-one-block shift formula against explicit refits without each block (exact for
    a linear fit), and the jackknife-t interval's coverage: y = 1 + 2 x + AR(1) noise, 200
    draws, nominal 95 % (binomial sd 1.5 %: [88 %, 99 %] as above)."""
    from scipy import stats
    rng = np.random.default_rng(5)
    n, reps, hits = 4000, 200, 0
    for r in range(reps):
        xs = np.cumsum(rng.normal(size=n)) / 30.0 + rng.normal(size=n)
        e = np.zeros(n)
        for k in range(1, n):
            e[k] = 0.9 * e[k - 1] + rng.normal()
        x = np.column_stack([np.ones(n), xs])
        y = 1.0 + 2.0 * xs + e
        beta = np.linalg.lstsq(x, y, rcond=None)[0]
        half = jackknife_half_widths(x, y - x @ beta)
        if r == 0:  # the formula is the refit, to rounding
            edges = np.linspace(0, n, 9).astype(int)
            est = np.array([np.linalg.lstsq(np.delete(x, np.s_[edges[k]:edges[k + 1]], 0),
                                            np.delete(y, np.s_[edges[k]:edges[k + 1]]), rcond=None)[0]
                            for k in range(8)])
            explicit = stats.t.ppf(0.975, 7) * np.sqrt(7 / 8 * np.sum((est - est.mean(0)) ** 2, 0))
            assert half == pytest.approx(explicit, rel=1e-8)
        hits += abs(beta[1] - 2.0) <= half[1]
    assert 0.88 <= hits / reps <= 0.99, hits
    # information held by one block (a transient): no jackknife (the sandwich alone)
    x = np.column_stack([np.ones(n), np.where(np.arange(n) < n // 10, rng.normal(size=n), 0.0)])
    assert np.all(jackknife_half_widths(x, rng.normal(size=n)) == 0.0)


def test_unidentified_parameter_is_none_not_an_absurd_interval():
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.normal(size=500), 1e-9 * rng.normal(size=500)])
    y = x[:, 0] + rng.normal(size=500)
    beta, *_ = np.linalg.lstsq(x, y, rcond=None)
    ci = hac_intervals(x, y - x @ beta, beta, 5, ("a", "b"))
    assert ci["a"] is not None and ci["b"] is None   # b's half-width is ~1e9 x its value
    assert NOT_IDENTIFIED_HALF_WIDTH == 0.5


def test_combine_reports_equation_error_where_usable_and_flags_disagreement():
    ee = fit_equation_error(rl_log())
    assert set(ee.usable) >= {"R", "L"} and not ee.decimated
    replay = {"R": ee.params["R"] * 1.3, "L": ee.params["L"] * 1.001}
    tight = {k: (0.999 * v, 1.001 * v) for k, v in replay.items()}
    values, ci, methods, cross, disagree = combine(("R", "L"), replay, tight, ee)
    assert methods == {"R": "equation_error", "L": "equation_error"} and values["R"] == ee.params["R"]
    assert disagree == ["R"]          # L differs by 0.1 %: below the 2 % accuracy bar, no alarm
    assert cross["R"]["closed_loop"] == replay["R"]


FF = DriveStructure(bemf_feedforward=True)


@pytest.mark.slow
def test_structure_check_names_an_undeclared_back_emf_feedforward(tmp_path):
    """An own-simulator log (twin kernel, at the control rate) of a drive with a back-EMF
    feed-forward: declared, the replay and the equation error agree (no structure note) and
    R, L, J are within 2 %; with the block removed the check names the feed-forward."""
    from twin.axis4 import ER20C_AXIS4 as truth

    g = CascadeGains.from_list([10.0, 2000.0, 0.05, 1.0], "pi")
    resp = simulate("er20c-axis4", g, step_rpm=400.0, duration=0.3, dt=1e-4, structure=FF)
    log = read_axis_log(resp.to_axis_log(tmp_path / "ff").with_suffix(".csv"))
    kw = dict(method="closed_loop", params=("J", "B", "R", "L"), rng=np.random.default_rng(0), particles=20,
              iterations=20)
    declared = match_log(log, **kw)
    assert not [n for n in declared.notes if n.startswith("structure check")], declared.notes
    for k in ("R", "L", "J"):
        assert abs(declared.params[k] / getattr(truth, k) - 1) < 0.02, (k, declared.params[k])  # the bar
    plain = dataclasses.replace(log, meta={**log.meta, "controller": {
        k: v for k, v in log.meta["controller"].items() if k != "structure"}})
    removed = match_log(plain, **kw)
    named = " ".join(n for n in removed.notes if n.startswith("structure check"))
    assert "back-EMF feed-forward" in named and "controller.structure" in named, removed.notes



def decimated_pi_log(n_ctl: int = 8, h: float = 1e-4, seconds: float = 2.0, seed: int = 1):
    """A current PI (``I += ki h e`` then ``u = kp e + I``, drivezoo's convention) on a locked
    R-L winding, run at ``h`` and logged every ``n_ctl`` control samples (the command of the
    log sample's control step): the log and the true mean voltage of each log interval [V]."""
    rng = np.random.default_rng(seed)
    kp, ki = 12.0, 3000.0
    m = int(round(seconds / h))
    t = np.arange(m) * h
    iref = sum(rng.uniform(0.5, 2.0) * np.sin(2 * np.pi * f * t + rng.uniform(0, 6)) for f in rng.uniform(2, 60, 6))
    a = math.exp(-R * h / L)
    i, integ = 0.0, 0.0
    cur, volt = np.empty(m), np.empty(m)
    for j in range(m):
        cur[j] = i
        e = iref[j] - i
        integ += ki * h * e
        volt[j] = kp * e + integ
        i = a * i + (1 - a) / R * volt[j]
    k = np.arange(0, m, n_ctl)
    ctrl = {"type": "pi-pi", "dt": h, "speed": {"kp": 0.1, "ki": 1.0}, "current": {"kp": kp, "ki": ki}}
    log = AxisLog.from_arrays(t[k], {"pos": np.zeros(k.size), "i_q": cur[k], "i_q_ref": iref[k], "u_q": volt[k]},
                              {"motor": {"kt": KT, "ke": KE}, "controller": ctrl})
    return log, volt[: k.size * n_ctl].reshape(k.size, n_ctl).mean(axis=1)


def test_mean_interval_voltage_rebuilds_the_applied_mean_of_a_decimated_log():
    log, truth = decimated_pi_log()
    c, v = mean_interval_voltage(log)
    assert c in PI_CONVENTIONS and c == 1.0  # the simulated PI sums the current error: backward Euler
    inner = slice(1, -1)  # the last interval has no next sample (its step term is the previous one's)
    err_rebuilt = np.sqrt(np.mean((v - truth)[inner] ** 2))
    err_logged = np.sqrt(np.mean((log.columns["u_q"] - truth)[inner] ** 2))
    # the only approximation is the integral part taken linear within an interval: for a
    # reference below 60 Hz at 1.25 kHz logging its error is second order, far below the
    # decimated sample's (one control sample of eight): measured 0.005 V against 0.18 V; the
    # bound, a twentieth, fails for the wrong conventions (c = 0: 0.043 V, c = 1/2: 0.024 V)
    assert err_rebuilt < 0.05 * err_logged, (err_rebuilt, err_logged)
    rl = rl_log()  # not decimated (controller.dt = the log's sample time): nothing to rebuild
    assert mean_interval_voltage(rl) is None
