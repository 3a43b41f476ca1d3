"""tuning.margins (stand-in for the issue-17 analysis): speed-loop margins against python-control."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from tuning.margins import loop_margins, open_loop_response
from twin.errors import ParameterError
from twin.fractional import discrete_frequency_response
from twin.kernel import step_cost_batch, zoh_matrices
from twin.plants import get_plant

DT = 1e-4
# init-IOPI (docs/table1.md) and a FOPI of the Table-1 front, kernel rows [kp_i, ki_i, lam_i, kp_s, ki_s, lam_s]
PI = np.array([10.0, 1500.0, 1.0, 8.56e-3, 8.44e-2, 1.0])
FOPI = np.array([6.71, 1733.6, 0.818, 1.28e-2, 5.71e-2, 0.5005])
# a faster PI whose speed loop has a real gain crossover near 300 rad/s (smaller margins)
FAST = np.array([10.0, 1500.0, 1.0, 0.1, 5.0, 1.0])


def _ct_margins(plant, g):
    """Independent: python-control's FRD margins of C_s P_w C_i / (1 + C_i P_i) on an 8,000-point grid.

    The plant comes from python-control's own discrete state space of the kernel's ZOH
    matrices; each controller from ``twin.fractional.discrete_frequency_response`` (its own
    section evaluation, not tuning.margins').
    """
    phi, gam = zoh_matrices(plant.coeffs(), DT)
    P = ct.ss(phi, gam[:, :1], np.eye(2), np.zeros((2, 1)), DT)
    w = np.geomspace(1e-2, math.pi / DT * (1 - 1e-9), 8000)
    z = np.exp(1j * w * DT)
    Pz = P(z)
    Ci = g[0] + g[1] * discrete_frequency_response(g[2], DT, w)
    Cs = g[3] + g[4] * discrete_frequency_response(g[5], DT, w)
    L = Cs * Pz[1, 0] * Ci / (1 + Ci * Pz[0, 0])
    gm, pm, sm, *_ = ct.stability_margins(ct.frd(L, w), returnall=False)
    return pm, 20 * math.log10(gm) if math.isfinite(gm) else math.inf, 1.0 / sm


@pytest.mark.parametrize("plant_name", ["paper", "er20c-axis4"])
@pytest.mark.parametrize("g", [PI, FOPI, FAST], ids=["init-pi", "fopi", "fast-pi"])
def test_margins_agree_with_python_control(plant_name, g):
    plant = get_plant(plant_name)
    if plant_name == "er20c-axis4":   # SI plant: per-rad/s speed gains (paper gains x rpm per rad/s)
        g = g.copy()
        g[3:5] *= 60 / (2 * math.pi) / 50
    pm, gm, ms = loop_margins(plant, "pi" if g[2] == g[5] == 1 else "fopi", g)
    want_pm, want_gm, want_ms = _ct_margins(plant, g)
    # issue 17 asks 0.2 dB / 0.5 deg; measured <= 0.005 on these six cases. 0.05 deg / 0.05 dB
    # bounds the linear interpolation between our 400 log-spaced points (~60 per decade)
    assert pm[0] == pytest.approx(want_pm, abs=0.05)
    if math.isfinite(want_gm):
        assert gm[0] == pytest.approx(want_gm, abs=0.05)
    else:
        assert gm[0] == math.inf
    # Ms: max over our 400 points vs 8,000: a peak between grid points is missed by < 0.5 %
    assert ms[0] == pytest.approx(want_ms, rel=0.005)


def test_open_loop_equals_python_control_pi_interconnection():
    """The PI loop as a python-control LTI interconnection (Tustin PI transfer functions)."""
    plant = get_plant("paper")
    phi, gam = zoh_matrices(plant.coeffs(), DT)
    P = ct.ss(phi, gam[:, :1], np.eye(2), np.zeros((2, 1)), DT)

    def pi_tf(kp, ki):
        return ct.tf([kp + ki * DT / 2, -kp + ki * DT / 2], [1, -1], DT)
    Ci, Cs = ct.tf2ss(pi_tf(FAST[0], FAST[1])), ct.tf2ss(pi_tf(FAST[3], FAST[4]))
    inner = ct.feedback(ct.series(Ci, P), ct.ss([], [], [], np.array([[1.0, 0.0]]), DT))
    L = ct.series(Cs, inner[1, 0])
    w = np.geomspace(0.1, 3e4, 50)
    got = open_loop_response(plant.coeffs()[None], FAST[None], DT, w)[0, 0]
    want = L(np.exp(1j * w * DT))
    # same rational function evaluated two ways: agreement to rounding (1e-9 relative)
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # closed-loop poles: python-control's feedback vs the stand-in's stability verdict
    cl = ct.feedback(L, 1)
    assert np.max(np.abs(cl.poles())) < 1.0 and loop_margins(plant, "pi", FAST).stable[0]


def test_unstable_loop_reported_as_such_and_matches_the_kernel():
    plant = get_plant("paper")
    g = np.tile(FAST, (40, 1))
    g[:, 3] *= np.geomspace(0.1, 300.0, 40)      # kp_s up to 30 A/rpm: the loop goes unstable
    m = loop_margins(plant, "pi", g)
    sc = step_cost_batch(plant.coeffs(), g, np.full(2001, 400.0), DT)
    assert m.stable.any() and (~m.stable).any()
    # the small-signal verdict equals the simulation's on this linear plant (no limits):
    # an unstable loop diverges within 0.2 s, a stable one does not
    np.testing.assert_array_equal(~m.stable, sc.diverged)
    assert np.all(np.isnan(m.pm_deg[~m.stable])) and np.all(np.isnan(m.gm_db[~m.stable]))
    assert np.all(np.isfinite(m.ms[m.stable]))


def test_batch_over_plants_equals_one_by_one():
    plant = get_plant("paper")
    c = np.tile(plant.coeffs(), (3, 1))
    c[:, 3:6] /= np.array([0.5, 1.0, 2.0])[:, None]
    g = np.vstack([PI, FOPI])
    m = loop_margins(plant, "fopi", g, coeffs=c)
    assert m.pm_deg.shape == (2, 3)
    for j in range(3):
        one = loop_margins(None, "fopi", g, coeffs=c[j:j + 1])
        np.testing.assert_array_equal(m.pm_deg[:, j], one.pm_deg[:, 0])  # same arithmetic


def test_bad_input():
    plant = get_plant("paper")
    with pytest.raises(ParameterError, match="lam_i = lam_s = 1"):
        loop_margins(plant, "pi", FOPI)
    with pytest.raises(ParameterError, match="rows of 6"):
        loop_margins(plant, "fopi", [1.0, 2.0])
    with pytest.raises(ParameterError, match="valid options"):
        loop_margins(plant, "pid", PI)


def test_batched_margins_agree_with_the_full_frequency_analysis():
    """tuning.margins (batched constraint evaluator) against twin.frequency.analyze (the full
    analysis, itself checked against python-control): two independent computations of the
    same discrete speed loop."""
    from twin.frequency import analyze
    from twin.params import CascadeGains
    from twin.plants import get_plant
    plant = get_plant("paper")
    rows = {"pi": [10.0, 1500.0, 1.0, 0.0086, 0.084, 1.0],
            "fopi": [9.2032, 1741.9, 0.66236, 0.011128, 0.10975, 0.5]}
    for kind, g in rows.items():
        mg = loop_margins(plant, kind, g)
        full = analyze(plant, CascadeGains.from_list(g if kind == "fopi" else [g[0], g[1], g[3], g[4]], kind)).speed
        assert full.stable and bool(mg.stable[0])
        # both evaluate L(exp(j w dt)) exactly; they differ only in how a crossing between grid
        # points is located (log-log interpolation here, refinement there): measured 0.001 deg /
        # 0.001 dB / 2e-5 relative in Ms on these rows; 0.05 leaves 50x room for other gains
        assert mg.pm_deg[0] == pytest.approx(full.phase_margin_deg, abs=0.05)
        assert mg.gm_db[0] == pytest.approx(full.gain_margin_db, abs=0.05)
        assert mg.ms[0] == pytest.approx(full.ms, rel=1e-3)  # measured 2e-5
