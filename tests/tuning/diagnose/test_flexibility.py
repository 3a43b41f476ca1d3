"""Tests of the flexibility evidence (tuning.diagnose.evidence.flexibility) against closed forms and seeded benchmark logs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tuning.diagnose.evidence.band import observed_current
from tuning.diagnose.evidence.flexibility import flexibility_evidence, resonance_highpass


def test_resonance_highpass_is_the_continuous_filter_on_a_sum_of_sines():
    # y = s^2 / (s^2 + 2 zeta w0 s + w0^2) x for x a sum of sines: each sine's steady state is
    # |H(j w)| sin(w t + phi + arg H(j w)) (closed form), sines below, near and above w0
    dt, f0, zeta = 1 / 800, 120.0, 0.02
    t = np.arange(3000) * dt
    freqs = (7.0, 40.0, 110.0, 150.0)
    w0 = 2 * math.pi * f0

    def h(f):
        s = 2j * math.pi * f
        return s * s / (s * s + 2 * zeta * w0 * s + w0 * w0)

    x = sum(np.sin(2 * math.pi * f * t + f) for f in freqs)
    exact = sum(abs(h(f)) * np.sin(2 * math.pi * f * t + f + np.angle(h(f))) for f in freqs)
    y = resonance_highpass(x, dt, f0, zeta)
    # the load's history before the first sample is unknown (the form starts it in the
    # steady state of a ramp): the start-up decays as exp(-zeta w0 t); beyond 10 decay
    # times it is below e^-10 of the amplitude (4.5e-5), the rest is the FFT's rounding
    k = int(math.ceil(10 / (zeta * w0 * dt)))
    assert np.max(np.abs(y[k:-k] - exact[k:-k])) < 2e-4 * np.max(np.abs(exact))
    # a ramp (constant speed change) gives nothing: the filter's double zero at DC
    assert np.max(np.abs(resonance_highpass(3.0 + 2.0 * t, dt, f0, zeta))) < 1e-9


def _winding(T=8000, dt=2.5e-4, noise=0.02, seed=0):
    """An R-L winding with back-EMF under a held voltage: exact discretization (closed form)."""
    rng = np.random.default_rng(seed)
    R, L, ke = 0.9, 3.5e-3, 0.39
    t = np.arange(T) * dt
    u = sum(rng.uniform(1.0, 3.0) * np.sin(2 * math.pi * f * t + rng.uniform(0, 6)) for f in (2.0, 23.0, 90.0, 310.0))
    pos = 5.0 * np.sin(2 * math.pi * 0.8 * t)
    w_mean = np.append(np.diff(pos) / dt, 0.0)  # mean speed over each hold interval
    a = math.exp(-R * dt / L)
    i = np.zeros(T)
    for k in range(T - 1):
        i[k + 1] = a * i[k] + (1 - a) / R * (u[k] - ke * w_mean[k])
    return pos, i, i + noise * rng.standard_normal(T), u, dt, R, L, ke


def test_observed_current_rebuilds_the_winding_current_from_the_voltage():
    pos, i_true, i_meas, u, dt, R, L, ke = _winding(noise=0.0)
    inner = slice(50, -50)  # the fs / 10 position filter's edges (and the winding's 4 ms memory of them)
    # no correction by the measurement (f_obs = 0): the same exact discretization; the back-EMF
    # speed is the position's difference after the fs / 10 filter, which leaves the 0.8 Hz
    # position unchanged inside: measured 1.7e-5 of the peak current, bound 1e-4
    i0 = observed_current(pos, i_meas, u, dt, R, L, ke, 0.0)
    assert np.max(np.abs(i0 - i_true)[inner]) < 1e-4 * np.max(np.abs(i_true))
    # with measurement noise (0.02 A white) and a 5 Hz crossover: the estimate keeps the
    # noise only below 5 Hz, ~sqrt(2 * 5 / 4000) = 5 % of it (measured 4.3 %); bound 10 %
    pos, i_true, i_meas, u, dt, R, L, ke = _winding(noise=0.02)
    i5 = observed_current(pos, i_meas, u, dt, R, L, ke, 5.0)
    assert np.std((i5 - i_true)[inner]) < 0.1 * 0.02
    # a 10 % error in R (the winding's DC gain) is taken out below the crossover by the
    # measured current: measured 0.075 A vs 0.73 A for the winding alone; bound a factor 5
    wrong_open = np.std((observed_current(pos, i_meas, u, dt, 1.1 * R, L, ke, 0.0) - i_true)[inner])
    wrong_obs = np.std((observed_current(pos, i_meas, u, dt, 1.1 * R, L, ke, 5.0) - i_true)[inner])
    assert wrong_obs < wrong_open / 5


def _evidence(label: str, seed: int):
    from bench.gap_benchmark import make_log
    from tuning.diagnose import command_loop

    log = make_log(label, np.random.default_rng(seed), dt=2.5e-4)
    train, held = log.split(0.7)
    loop = command_loop(train)[0].rematched(train)
    cols = [{c: np.asarray(lg.columns[c], dtype=float) for c in ("pos", "i_q", "u_q")} for lg in (train, held)]
    motor = log.meta["motor"]
    return log, flexibility_evidence(cols[0], cols[1], dt=log.dt, R=loop.R, L=loop.L, ke=motor["ke"],
                                     kt=motor["kt"], b=0.0, f_split=40.0)


@pytest.mark.slow
def test_evidence_finds_the_true_load_frequency_and_nothing_on_an_effect_free_log():
    import ast

    log, e = _evidence("flexibility", 5)
    truth = ast.literal_eval(log.meta["source"].split("flexibility ", 1)[1])
    jl = truth["J_load"]
    f_true = math.sqrt(truth["stiffness"] / jl) / (2 * math.pi)
    zeta_true = truth["damping"] / (2 * math.sqrt(truth["stiffness"] * jl))
    # measured on this seed (4 kHz log, load 69.6 Hz, zeta 0.038, J_load 1.40e-4): f0 69.5 Hz
    # (0.1 %), zeta 0.043 (13 %: a peak 8 % wide, current noise), J_load 1.43e-4 (2 %).
    # Bounds: f0 2 %, zeta 30 %, J_load 10 % (a wrong peak is off by far more: the grid steps 14 %)
    assert e.f_load == pytest.approx(f_true, rel=0.02)
    assert e.zeta == pytest.approx(zeta_true, rel=0.3)
    assert e.rho * e.J == pytest.approx(jl, rel=0.1)
    assert e.rho_ci is not None and e.rho_ci[0] > 0
    # held-out output error: 29 % removed (the significance rule asks 20 %); the effect-free
    # log of the same seed: -0.3 % (benchmark none logs stay below 5 %, docs/diagnosis.md)
    assert e.reduction > 0.2
    _, e0 = _evidence("none", 5)
    assert e0.reduction < 0.05


def test_near_resonance_rms_is_the_sines_rms_within_an_octave_only():
    # a sine of amplitude A with a whole number of periods has rms A / sqrt(2) (closed form)
    # and all its power in one periodogram bin: inside the octave band around f0 it is
    # counted whole, outside not at all (up to rounding: bounds 1e-9 relative)
    from tuning.diagnose.evidence.flexibility import _near_resonance

    dt, n, f0 = 1 / 4000, 4000, 100.0
    t = np.arange(n) * dt
    inside = 0.3 * np.sin(2 * math.pi * 150.0 * t + 0.4)  # 150 Hz: within [50, 200] Hz
    outside = 2.0 * np.sin(2 * math.pi * 30.0 * t) + 1.0 * np.sin(2 * math.pi * 400.0 * t)
    assert _near_resonance(inside, dt, f0) == pytest.approx(0.3 / math.sqrt(2), rel=1e-9)
    assert _near_resonance(inside + outside, dt, f0) == pytest.approx(0.3 / math.sqrt(2), rel=1e-9)
    assert _near_resonance(outside, dt, f0) < 1e-9


@pytest.mark.slow
def test_decimated_effect_free_drivezoo_log_is_judged_on_its_evidence_band(tmp_path, drivezoo):
    """drivezoo dev seed 3008, label none: u_q logged at 1 kHz below its 8 kHz current loop. Its
    flexibility is judged on the evidence band (the winding from the rebuilt interval voltages)
    and not selected; before, the effort channel's resonance scan selected it (29 %, p 6e-27)."""
    import subprocess

    from tuning.diagnose import diagnose
    from twin.axislog import read_axis_log

    subprocess.run([str(drivezoo), str(tmp_path), "--seed", "3008", "--labels", "none", "--per-label", "1"],
                   check=True, capture_output=True)
    (csv,) = sorted(tmp_path.glob("*.csv"))
    d = diagnose(read_axis_log(csv), None, rng=np.random.default_rng(0))
    (flex,) = [c for c in d.candidates if c.effect == "flexibility"]
    assert "band_lo_hz" in flex.params, flex  # the evidence band's result, not the channel scan's
    # measured -3 % (held-out, near the fitted load frequency); an effect-free log: not significant
    assert not flex.significant and "flexibility" not in d.selected, (flex, d.selected)
