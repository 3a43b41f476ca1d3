"""Tests of tuning.inverse_model: known-parameter synthetic logs, CIs, held-out predict."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.linalg import expm

from tuning.inverse_model import TorqueTerm, as_torque_term, fit_inverse, filtered_motion
from twin.errors import DataError, LogFormatError, ParameterError

TRUE = dict(R=0.9, L=3.5e-3, Kt=0.5, Ke=0.5, J=2.0e-3, B=2.0e-3)


def make_log(t, columns, meta, path="synthetic"):
    """An AxisLog if twin.axislog has landed, else a stand-in with the same fields."""
    try:
        from twin.axislog import AxisLog
    except ImportError:  # pragma: no cover - without twin.axislog
        return SimpleNamespace(t=t, columns=columns, meta=meta, path=path)
    return AxisLog(t=t, columns=columns, meta=meta, path=path)


def motor_log(rng, *, dt=5e-4, duration=4.0, coulomb=0.0, offset=0.0, cogging=(0.0, 1.0, 0.0),
              counts=2 ** 14, i_noise=0.02, sub=10, **over):
    """A drive log from the exact-discretized q-axis motor (independent of the twin's kernel).

    Open loop, voltage = multi-sine (0.3 .. 150 Hz) held over each sample (ZOH); Coulomb
    friction (tanh, 0.05 rad/s scale), a constant offset torque and cogging
    ``(amplitude [N m], periods per rev, phase [rad])`` as extra loads.
    Sensors: current + Gaussian noise [A], encoder quantized to ``counts`` per rev, speed
    estimated from the quantized position (backward difference + 1 ms first-order filter).
    """
    p = dict(TRUE, **over)
    R, L, Kt, Ke, J, B = (p[k] for k in ("R", "L", "Kt", "Ke", "J", "B"))
    n = int(round(duration / dt))
    t = np.arange(n) * dt
    freqs = np.concatenate([[0.3, 0.7, 1.3], rng.uniform(2.0, 150.0, 12)])
    amps = np.concatenate([[30.0, 20.0, 10.0], rng.uniform(0.5, 3.0, 12)])
    phases = rng.uniform(0, 2 * np.pi, freqs.size)
    u = (amps[None, :] * np.sin(2 * np.pi * freqs[None, :] * t[:, None] + phases)).sum(axis=1)
    h = dt / sub
    a = np.array([[-R / L, -Ke / L, 0.0], [Kt / J, -B / J, 0.0], [0.0, 1.0, 0.0]])
    bu = np.array([1.0 / L, 0.0, 0.0])
    bt = np.array([0.0, -1.0 / J, 0.0])  # load torque input
    m = np.zeros((5, 5))
    m[:3, :3], m[:3, 3], m[:3, 4] = a * h, bu * h, bt * h
    e = expm(m)
    ad, bud, btd = e[:3, :3], e[:3, 3], e[:3, 4]
    x = np.zeros(3)
    i_true, pos_true = np.empty(n), np.empty(n)
    for k in range(n):
        i_true[k], pos_true[k] = x[0], x[2]
        for _ in range(sub):
            load = (coulomb * math.tanh(x[1] / 0.05) + offset
                    + cogging[0] * math.sin(cogging[1] * x[2] + cogging[2]))
            x = ad @ x + bud * u[k] + btd * load
    step = 2 * np.pi / counts
    pos = np.round(pos_true / step) * step
    raw = np.concatenate([[0.0], np.diff(pos) / dt])
    alpha = dt / (1e-3 + dt)
    vel = np.empty(n)
    acc_v = 0.0
    for k in range(n):
        acc_v += alpha * (raw[k] - acc_v)
        vel[k] = acc_v
    cols = {"pos": pos, "vel": vel, "i_q": i_true + i_noise * rng.standard_normal(n), "u_q": u}
    meta = {"format": "axis-log/1", "joint_type": "revolute", "side": "motor",
            "motor": {"kt": Kt, "ke": Ke}}
    return make_log(t, cols, meta)


def cogging_term():
    """Cogging with unknown amplitude, period count and phase (multimodal in the count)."""
    def torque(p, pos, vel, acc):
        return p[:, :1] * np.sin(p[:, 1:2] * pos[None, :] + p[:, 2:3])
    return TorqueTerm("cog", ("amp", "periods", "phase"), (0.0, 1.0, -np.pi), (0.5, 12.0, np.pi), torque)


def test_recovers_J_B_R_L_from_noisy_log(rng):
    fit = fit_inverse(motor_log(rng), rng=rng)
    p = fit.params
    # the brief's accuracy bars: R, L, J within 2 %, B within 20 %
    for name in ("R", "L", "J"):
        assert p[name] == pytest.approx(TRUE[name], rel=0.02), name
    assert p["B"] == pytest.approx(TRUE["B"], rel=0.2)
    # intervals are tight at this noise (their coverage is tested below): < 2 % half-width
    for name in ("R", "L", "J"):
        lo, hi = fit.ci95[name]
        assert lo < p[name] < hi and (hi - lo) / 2 < 0.02 * TRUE[name], (name, lo, hi)
    # residual is the current noise left after filtering: well below 10 % of the channel
    assert fit.nrmse < 0.1


def test_ci_covers_truth_when_noise_dominates():
    """95 % intervals (with the correlated-residual correction) cover the truth ~95 % of runs.

    Heavy current noise (0.3 A) makes the noise, not the small discretization bias
    (~0.1 %, seen noise-free), dominate; over 10 seeds at least 7 must cover each parameter
    (P(binomial(10, 0.95) <= 6) ~ 1e-3: fails only if the intervals are badly too narrow).
    """
    hits = {n: 0 for n in ("J", "B", "R", "L")}
    for seed in range(10):
        g = np.random.default_rng(seed)
        fit = fit_inverse(motor_log(g, duration=2.0, i_noise=0.3), rng=g)
        for n in hits:
            lo, hi = fit.ci95[n]
            hits[n] += lo <= TRUE[n] <= hi
    assert all(h >= 7 for h in hits.values()), hits


def test_nonlinear_term_by_pso_and_held_out_predict(rng):
    """Cogging with unknown period count and phase: the PSO stage finds the right basin.

    Data: 0.05 N m, 3 periods per rev, phase 0.7 rad, plus a 0.02 N m offset. The cost is
    multimodal in the period count (a wrong count leaves the ripple unexplained), so a
    local method from an arbitrary start would stop in a wrong basin. Bars: 5 % on the
    amplitude and 1 % on the count (the filter takes < 1.1 % amplitude at the highest
    ripple frequency, ~60 Hz vs f_c = 100 Hz), 0.05 rad on the phase."""
    cog = (0.05, 3.0, 0.7)
    log = motor_log(rng, offset=0.02, cogging=cog)
    fit = fit_inverse(log, extra=[cogging_term()], rng=rng, particles=30, iterations=30)
    assert fit.params["cog.periods"] == pytest.approx(3.0, rel=0.01)
    assert fit.params["cog.amp"] == pytest.approx(0.05, rel=0.05)
    assert fit.params["cog.phase"] == pytest.approx(0.7, abs=0.05)
    assert fit.params["offset"] == pytest.approx(0.02, abs=0.003)  # 15 % of the offset
    assert fit.params["J"] == pytest.approx(TRUE["J"], rel=0.02)  # the brief's 2 % bar
    assert len(fit.history) == 31  # initial swarm + 30 iterations
    # held-out: a second log from the same drive, other excitation
    other = motor_log(np.random.default_rng(99), offset=0.02, cogging=cog, duration=2.0)
    score = fit.score(other)
    assert score["nrmse"] < 2 * fit.nrmse  # generalizes: held-out gap at the training noise level
    pred = fit.predict(other)
    assert pred.shape == other.t.shape and np.isnan(pred[0]) and np.isfinite(pred[len(pred) // 2])
    # without the term, the held-out gap is clearly larger
    plain = fit_inverse(log, rng=rng)
    assert plain.score(other)["rms"] > 1.5 * score["rms"]


def test_twin_effects_coulomb_is_detected_linear_and_fitted(rng):
    """A twin.effects object is accepted directly; with v_eps frozen it is linear (LS, no PSO)."""
    fx = pytest.importorskip("twin.effects")
    log = motor_log(rng, coulomb=0.15)
    eff = fx.CoulombFriction(0.1, 0.1, v_eps=0.05)
    fit = fit_inverse(log, extra=[eff], rng=rng)
    assert fit.history == ()  # linear: solved by least squares, no PSO stage
    # the generator's friction is symmetric 0.15 N m with the same tanh scale: 3 %
    assert fit.params["coulomb_friction.tau_pos"] == pytest.approx(0.15, rel=0.03)
    assert fit.params["coulomb_friction.tau_neg"] == pytest.approx(0.15, rel=0.03)


def test_errors_name_the_problem(rng):
    log = motor_log(rng, duration=1.0)
    no_kt = make_log(log.t, dict(log.columns), {"format": "axis-log/1", "motor": {}})
    with pytest.raises(LogFormatError, match="motor.kt"):
        fit_inverse(no_kt, rng=rng)
    no_effort = make_log(log.t, {"pos": log.columns["pos"]}, dict(log.meta))
    with pytest.raises(LogFormatError, match="effort"):
        fit_inverse(no_effort, rng=rng)
    still = make_log(log.t, {"pos": np.zeros_like(log.t), "i_q": log.columns["i_q"]}, dict(log.meta))
    with pytest.raises(DataError, match="excite"):
        fit_inverse(still, rng=rng)
    with pytest.raises(ParameterError, match="rng"):
        fit_inverse(log, extra=[cogging_term()], rng=None)
    with pytest.raises(ParameterError, match="bounds"):
        TorqueTerm("x", ("a",), (1.0,), (0.0,), lambda p, *a: p)


def test_filter_is_zero_phase_and_derivatives_exact_for_sines():
    """A 5 Hz sine at 2 kHz: filtered velocity/acceleration equal the analytic ones.

    Gain of the 8th-order (filtfilt) Butterworth at 5 Hz with f_c = 100 Hz: 1 - 1e-10;
    5-point derivative error (w dt)^4 / 30 ~ 8e-10; what is left are the filter's end
    transients, decayed to < 1e-5 relative after the 2 / f_c dropped at each end: 1e-4."""
    dt, w = 5e-4, 2 * np.pi * 5.0
    t = np.arange(8000) * dt
    log = make_log(t, {"pos": np.sin(w * t), "effort": np.cos(w * t)},
                   {"format": "axis-log/1", "side": "link"})
    s = filtered_motion(log)
    assert s.cutoff_hz == pytest.approx(100.0)
    np.testing.assert_allclose(s.vel, w * np.cos(w * s.t), atol=1e-4 * w)
    np.testing.assert_allclose(s.acc, -w * w * np.sin(w * s.t), atol=1e-4 * w * w)
    np.testing.assert_allclose(s.tau, np.cos(w * s.t), atol=1e-4)


def test_generic_term_objects_are_adapted():
    """Any object with name, param_names, bounds and torque is accepted (bounds as pairs)."""
    class Viscous2:  # quadratic drag: tau = c2 * v |v|
        name = "drag"
        param_names = ("c2",)
        bounds = [(0.0, 1.0)]

        @staticmethod
        def torque(p, pos, vel, acc):
            return p[:, :1] * (vel * np.abs(vel))[None, :]

    term = as_torque_term(Viscous2())
    assert term.lo == (0.0,) and term.hi == (1.0,) and term.linear is None
    with pytest.raises(ParameterError, match="not usable"):
        as_torque_term(object())


def test_velocity_only_log_and_auto_linear_term():
    """Effort = M acc + Fv vel + c2 v|v| + offset from an analytic motion, logged as vel only:
    the fit is exact up to the 5-point derivative and filter end effects (1e-4 relative)."""
    dt = 1e-3
    t = np.arange(20000) * dt
    w1, w2 = 2 * np.pi * 0.5, 2 * np.pi * 1.7
    vel = 0.3 * np.sin(w1 * t) + 0.1 * np.sin(w2 * t)
    acc = 0.3 * w1 * np.cos(w1 * t) + 0.1 * w2 * np.cos(w2 * t)
    effort = 95.0 * acc + 200.0 * vel + 50.0 * vel * np.abs(vel) - 3.0
    log = make_log(t, {"vel": vel, "effort": effort}, {"format": "axis-log/1", "joint_type": "prismatic"})

    class Drag:
        name, param_names, lo, hi = "drag", ("c2",), (0.0,), (500.0,)

        @staticmethod
        def torque(p, pos, vel, acc):
            return p[:, :1] * (vel * np.abs(vel))[None, :]

    fit = fit_inverse(log, extra=[Drag()], rng=np.random.default_rng(0))
    assert fit.history == ()  # detected linear: no PSO
    # v|v| is not band-limited (kink at v = 0) and the filter smooths the effort only:
    # 1e-3 relative on M, Fv and c2, 0.02 N on the offset
    assert fit.params["J"] == pytest.approx(95.0, rel=1e-3)
    assert fit.params["B"] == pytest.approx(200.0, rel=1e-3)
    assert fit.params["drag.c2"] == pytest.approx(50.0, rel=1e-3)
    assert fit.params["offset"] == pytest.approx(-3.0, abs=0.02)
    assert fit.channel == "effort" and fit.voltage is None
    assert any("R and L" in n for n in fit.notes)


def test_link_side_current_log_is_moved_to_the_motor_side(rng):
    """A link-side log with i_q: motion x gear_ratio, so J and B are motor-side values."""
    log = motor_log(rng, duration=2.0)
    ratio = 80.0
    meta = dict(log.meta, side="link", gear_ratio=ratio)
    cols = dict(log.columns, pos=log.columns["pos"] / ratio, vel=log.columns["vel"] / ratio)
    fit = fit_inverse(make_log(log.t, cols, meta), rng=rng)
    assert fit.params["J"] == pytest.approx(TRUE["J"], rel=0.02)  # the brief's 2 % bar
    assert fit.params["R"] == pytest.approx(TRUE["R"], rel=0.02)
    with pytest.raises(LogFormatError, match="gear_ratio"):
        fit_inverse(make_log(log.t, cols, dict(log.meta, side="link")), rng=rng)
