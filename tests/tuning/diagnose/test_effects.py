"""Tests of the effect forms as real drives have them (issue 16 part 3): an applied-voltage
limit on the voltage equation, a current limit on the speed loop's output, Stribeck told
from Coulomb by its speed dependence (and one friction law when both are kept), the
flexibility search range and its edges."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from tuning.diagnose.candidates.flexibility import FlexibilityCandidate, resonance_form
from tuning.diagnose.candidates.friction import friction_choice, speed_excess, with_effect
from tuning.diagnose.candidates.saturation import fit_current_limit, fit_voltage_limit
from tuning.diagnose.forms import Context
from twin.axislog import AxisLog
from tuning.diagnose.result import CandidateResult
from tests.tuning.diagnose.winding import rl_winding_log


def _clipped_rl_log(u_lim, T=8000, dt=2.5e-4, seed=0, noise=0.0):
    """R-L winding driven by clip(u_q, +-u_lim) (closed form); u_q is logged BEFORE the limit (axis-log spec)."""
    return rl_winding_log(lambda u: np.clip(u, -u_lim, u_lim), T, dt, seed, noise)


def test_voltage_limit_is_found_on_the_voltage_equation_and_none_without():
    u_lim = 2.5
    log, u = _clipped_rl_log(u_lim)
    assert 0.05 < np.mean(np.abs(u) > u_lim) < 0.3  # the limit is active on a share of the samples
    vl = fit_voltage_limit(*log.split(0.7))
    # noise-free R-L circuit: the refinement (xatol 0.1 % of the grid point) and the filtered,
    # spline-derived di/dt leave the limit within 2 % (a misplaced limit leaves a residual on
    # every clipped sample, so the training rss is sharp in it)
    assert vl.u_max == pytest.approx(u_lim, rel=0.02)
    assert vl.reduction > 0.5  # the clipping is most of the unclipped equation's residual
    assert vl.clipped == pytest.approx(np.mean(np.abs(u[:5600]) > u_lim), abs=0.02)
    log0, _ = _clipped_rl_log(math.inf)
    vl0 = fit_voltage_limit(*log0.split(0.7))
    # no limit: clipping at any grid point worsens the equation (held-out reduction <= 0,
    # within the refinement's rounding); the rule asks >= 20 %
    assert vl0.reduction < 0.05


def test_speed_excess_sees_a_gain_at_low_speed_only():
    rng = np.random.default_rng(3)
    vel = 100 * np.sin(np.linspace(0, 40 * np.pi, 20000))
    noise = 0.01 * rng.standard_normal(vel.size)
    excess = 0.05 * np.exp(-(np.abs(vel) / 8.0) ** 2) * np.sign(vel)  # what Coulomb alone leaves
    # Stribeck fitted: the excess removed (gain at low speed only); a fit of noise: a uniform
    # small gain (the residual scaled by 0.99 everywhere)
    z1 = speed_excess(excess + noise, noise, vel, 100.0)
    z0 = speed_excess(noise, 0.99 * noise, vel, 100.0)
    # excess 0.05 against noise 0.01 on ~2000 low-speed samples: the gain ~0.05^2 / 2 per
    # sample, > 10 standard errors; a uniform gain: the bins' means differ by their noise only,
    # |z| < 4 with probability 1 - 6e-5
    assert z1 > 10
    assert abs(z0) < 4
    # fewer effective samples (n_ratio) widen the standard error by 1 / sqrt(n_ratio) exactly
    assert speed_excess(excess + noise, noise, vel, 100.0, 0.25) == pytest.approx(0.5 * z1, rel=1e-12)


def _winner(effect, red, **params):
    return (CandidateResult(effect, params, 1.0, red, True), object(), effect)


def test_friction_choice_takes_stribeck_only_when_its_excess_is_supported():
    coul, strib = _winner("coulomb_friction", 0.6), _winner("stribeck_friction", 0.7, excess_supported=0.0)
    assert friction_choice([strib, coul])[2] == "coulomb_friction"  # larger reduction, no excess: Coulomb
    strib_ok = _winner("stribeck_friction", 0.5, excess_supported=1.0)
    assert friction_choice([coul, strib_ok])[2] == "stribeck_friction"  # its excess supported: Stribeck
    other = _winner("gravity", 0.9)
    assert friction_choice([other, coul, strib])[2] == "gravity"  # not a friction form first: unchanged
    assert friction_choice([strib])[2] == "stribeck_friction"  # the only friction form significant


def test_flexibility_is_searched_from_the_speed_loop_bandwidth_capped_at_20_hz():
    from tuning.diagnose.rules import RESONANCE_LOWEST_HZ, SPLIT_RANGE, speed_loop_split
    fc = 400.0  # an 8 kHz log's band edge: the clamp SPLIT_RANGE x fc is 12-200 Hz
    assert speed_loop_split(15.0, fc) == 15.0  # below the cap: the bandwidth itself
    assert speed_loop_split(57.0, fc) == RESONANCE_LOWEST_HZ  # above it: 20 Hz stays searched
    assert speed_loop_split(math.nan, fc) == RESONANCE_LOWEST_HZ  # no speed-loop gain logged
    assert speed_loop_split(5.0, fc) == SPLIT_RANGE[0] * fc  # the band's own lower clamp
    assert speed_loop_split(15.0, 20.0) == SPLIT_RANGE[1] * 20.0  # and its upper one


def _reference_log(i_lim, i_max=10.0, hold=4, T=20000, dt=2.5e-4, seed=0, quantum=None):
    """A speed loop's output as logged: a continuous random reference, held ``hold`` samples (a
    speed loop slower than the log), clipped at +-i_lim (inf: none), ``i_max`` declared."""
    rng = np.random.default_rng(seed)
    n = T // hold + 1
    x = np.convolve(rng.standard_normal(n + 50), np.ones(50) / np.sqrt(50), "valid")[:n] * 3.0
    ref = np.repeat(x, hold)[:T]
    if quantum:
        ref = np.round(ref / quantum) * quantum
    ref = np.clip(ref, -i_lim, i_lim)
    t = dt * np.arange(T)
    cols = {"pos": np.cumsum(ref) * dt, "vel": ref, "i_q": ref, "i_q_ref": ref}
    meta = {"joint_type": "revolute", "side": "motor", "controller": {"type": "pi-pi", "dt": dt, "i_max": i_max}}
    return AxisLog.from_arrays(t, cols, meta)


def test_a_current_limit_below_the_declared_one_shows_as_a_plateau_of_i_q_ref():
    # the reference (std ~3 A) clipped at 4 A: ~18 % of the samples at the limit, exactly
    cl = fit_current_limit(*_reference_log(4.0).split(0.7))
    assert cl.i_lim == pytest.approx(4.0, rel=1e-12)  # the plateau's value is the limit itself
    assert cl.reasons() == []
    assert 0.05 < cl.clipped < 0.4 and cl.held_clipped > 0.0 and cl.held_beyond == 0.0
    # no limit: the largest value occurs once per hold (4 samples, like any other value)
    free = fit_current_limit(*_reference_log(math.inf).split(0.7))
    assert free.dominance == pytest.approx(1.0) and free.reasons() != []
    # the declared i_max reached: part of the twin, not an effect
    assert any("declared i_max" in r for r in fit_current_limit(*_reference_log(4.0, i_max=4.0).split(0.7)).reasons())
    # a quantized reference (0.5 A steps, the largest level reached often) is no clip: the
    # plateau must dominate every other level by PLATEAU_DOMINANCE (10x); here ~2x
    q = fit_current_limit(*_reference_log(math.inf, quantum=0.5).split(0.7))
    assert q.dominance < 10 and q.reasons() != []
    # a held-out part beyond the training's peak refutes the limit
    tr, he = _reference_log(4.0).split(0.7)
    ref = np.array(he.columns["i_q_ref"])
    ref[10] = 4.5
    he = AxisLog.from_arrays(he.t, {**he.columns, "i_q_ref": ref}, he.meta)
    assert fit_current_limit(tr, he).held_beyond > 0 and fit_current_limit(tr, he).reasons() != []


def test_coulomb_and_stribeck_kept_together_are_one_stribeck_law():
    assert with_effect([], "coulomb_friction") == (["coulomb_friction"], "")
    names, note = with_effect(["coulomb_friction", "gravity"], "stribeck_friction")
    assert names == ["stribeck_friction", "gravity"] and "stribeck_friction" in note
    assert with_effect(["stribeck_friction"], "coulomb_friction")[0] == ["stribeck_friction"]
    assert with_effect(["coulomb_friction"], "gravity") == (["coulomb_friction", "gravity"], "")


def test_a_resonance_fitted_at_the_scans_edge_is_no_resonance():
    ctx = Context(dt=1e-3, dt_log=1e-3, fc=50.0, channel="i_q", v_scale=1.0, pos_lo=0.0, pos_hi=1.0, J=1e-3,
                  effort_scale=1.0, to_link=1.0, joint_type="revolute")
    cand = FlexibilityCandidate()
    edges = {"zeta_top": 0.15, "zeta_bottom": 0.01, "f_top": 75.0}  # as resonance_scan records its grid

    def at(f, z):
        form = resonance_form(ctx, f, z, 120)
        return replace(form, scan_value={**form.scan_value, **edges})
    assert cand.scan_reasons(at(40.0, 0.04)) == []  # inside the grid: a resolved resonance
    assert "broad trend" in cand.scan_reasons(at(40.0, 0.15))[0]
    assert "a line" in cand.scan_reasons(at(40.0, 0.01))[0]
    assert "beyond the band" in cand.scan_reasons(at(75.0, 0.04))[0]
