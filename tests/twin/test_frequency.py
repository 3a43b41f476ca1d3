"""twin.frequency against independent truths: python-control on the same discrete loop built
here from the continuous models, a closed form for a first-order plant with PI, the
closed-loop poles at the margin's own boundary, and the kernel's time response to a sine."""

from __future__ import annotations

import math
import warnings

import control as ct
import numpy as np
import pytest

from twin.fractional import ORDER, W_HIGH, W_LOW
from twin.frequency import analyze, frequency_grid
from twin.kernel import closed_loop_batch
from twin.params import CascadeGains
from twin.plants import get_plant
from twin.simulate import simulate
from twin.errors import UnstableError

DT = 1e-4
PI_GAINS = [10.0, 1500.0, 0.0086, 0.084]            # init-IOPI of docs/table1.md (kp_i, ki_i, kp_s, ki_s)
FOPI_GAINS = [9.2032, 1741.9, 0.66236, 0.011128, 0.10975, 0.5]  # opt-FOPI of `tune --table1` (seed 0), paper plant


# ----------------------------------------------------------------------------- python-control, built here
def _plant(p):
    """(P_iu, P_wu): python-control's own ZOH of the continuous 2x2 plant (not twin.kernel.zoh_matrices)."""
    a = np.array([[-p.a_e, -p.c_emf], [p.b_m, -p.a_m]])
    b = np.array([[p.b_e], [0.0]])
    sysd = ct.c2d(ct.ss(a, b, np.eye(2), np.zeros((2, 1))), DT, "zoh")
    return sysd[0, 0], sysd[1, 0]


def _fopi(kp, ki, lam):
    """kp + ki s^-lam: Tustin integrator x the Oustaloup product of s^(1-lam), each factor Tustin-discretized
    by python-control and chained in state space (zeros and poles from the published formula, here)."""
    f = ct.ss(ct.c2d(ct.tf([1.0], [1.0, 0.0]), DT, "tustin"))
    if lam != 1.0:
        mu, n = 1.0 - lam, ORDER
        wb, wh = W_LOW, min(W_HIGH, 1.0 / DT)
        k = np.arange(-n, n + 1)
        z = wb * (wh / wb) ** ((k + n + (1 - mu) / 2) / (2 * n + 1))
        p = wb * (wh / wb) ** ((k + n + (1 + mu) / 2) / (2 * n + 1))
        f = f * wh**mu
        for zk, pk in zip(z, p):
            f = ct.series(f, ct.ss(ct.c2d(ct.tf([1.0, zk], [1.0, pk]), DT, "tustin")))
    return ct.parallel(ct.ss(ct.tf([kp], [1.0], DT)), ki * f)


def _loops(plant, g: CascadeGains):
    v = g.to_vector6()
    p_iu, p_wu = _plant(plant)
    ci, cs = _fopi(*v[:3]), _fopi(*v[3:])
    return {"current": ct.series(ci, p_iu), "speed": ct.series(ct.series(ct.feedback(ci, p_iu), p_wu), cs)}


def _control_margins(sys):
    """python-control's margins from its own frequency response of ``sys`` (its 'frd' method).

    The 'poly' method is useless here: expanding a 10 kHz loop into polynomials (poles
    clustered near z = 1) gives crossovers at the wrong frequencies (it returned PM 36.8 deg
    at 638 rad/s for the PI speed loop whose crossover is at 23.7 rad/s). A crossover at the
    Nyquist frequency itself (a real L(-1) < 0, the current loop's case) is no sign change
    of a sampled phase, so the gain margin there is -20 log10 |L(-1)|, L evaluated by
    python-control, and Ms includes |1/(1 + L(-1))|.
    """
    om = frequency_grid(DT, per_decade=2500)[:-1]
    h = ct.frequency_response(sys, om).complex.ravel()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, sm, wpc, wgc, _ = ct.stability_margins((np.abs(h), np.angle(h, deg=True), om))
    l_ny = complex(sys(-1.0))
    ms = max(1.0 / sm if sm > 0 else 0.0, float(np.max(np.abs(1.0 / (1.0 + h)))), abs(1.0 / (1.0 + l_ny)))
    if not math.isfinite(gm) and l_ny.real < 0:
        gm, wpc = 1.0 / abs(l_ny), math.pi / DT
    return 20.0 * math.log10(gm), pm, wgc, wpc, ms


@pytest.mark.parametrize("kind, gains", [("pi", PI_GAINS), ("fopi", FOPI_GAINS)])
def test_margins_agree_with_python_control_on_the_paper_plant(kind, gains):
    plant = get_plant("paper")
    g = CascadeGains.from_list(gains, kind)
    ours = analyze(plant, g, DT)
    theirs = _loops(plant, g)
    for name, m in (("speed", ours.speed), ("current", ours.current)):
        gm, pm, wgc, wpc, ms = _control_margins(theirs[name])
        assert m.stable
        # the tolerances: 0.2 dB and 0.5 deg (both methods evaluate the same discrete loop;
        # they agree to ~1e-9 when run, the slack is for the interpolation of python-control's frd).
        assert m.gain_margin_db == pytest.approx(gm, abs=0.2), name
        assert m.phase_margin_deg == pytest.approx(pm, abs=0.5), name
        # crossovers and Ms: 0.1 % (a 2500-per-decade grid resolves a crossover to ~1e-6 relative).
        assert m.gain_crossover_rad_s == pytest.approx(wgc, rel=1e-3), name
        assert m.phase_crossover_rad_s == pytest.approx(wpc, rel=1e-3), name
        assert m.ms == pytest.approx(ms, rel=1e-3), name


def test_first_order_plant_with_pi_matches_the_closed_form():
    """The paper's current loop, Fcn1 = b/(s + a) with ZOH, under a Tustin PI whose zero cancels the
    discrete pole exactly (ki = kp (2/T) tanh(aT/2)): L(z) = K/(z - 1), K = (kp + ki T/2) b (1 - e^-aT)/a.
    Then on z = e^jθ: |L| = K/(2 sin θ/2), arg L = -90° - θ/2, so θ_gc = 2 asin(K/2), PM = 90° - θ_gc/2,
    GM = 20 log10(2/K) at θ = π, Ms = 2/(2 - K), bandwidth where 2 - 2cosθ = K²/(1 - K), and the
    phase slope is -(θ_gc/2) ln(10) rad/decade."""
    plant = get_plant("paper")
    a, b, kp = plant.a_e, plant.b_e, 10.0
    ki = kp * (2.0 / DT) * math.tanh(a * DT / 2.0)
    big_k = (kp + ki * DT / 2.0) * b * (1.0 - math.exp(-a * DT)) / a
    th = 2.0 * math.asin(big_k / 2.0)
    m = analyze(plant, CascadeGains.from_list([kp, ki, 0.0086, 0.084], "pi"), DT).current
    assert m.stable
    # root finding to xtol 1e-13 in log w: the closed form holds to ~1e-9 (round-off of a cancelled pole)
    assert m.gain_crossover_rad_s == pytest.approx(th / DT, rel=1e-7)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(th / 2.0), abs=1e-6)
    assert m.phase_crossover_rad_s == pytest.approx(math.pi / DT, rel=1e-12)
    assert m.gain_margin_db == pytest.approx(20.0 * math.log10(2.0 / big_k), abs=1e-8)
    assert m.ms == pytest.approx(2.0 / (2.0 - big_k), rel=1e-8)
    th_bw = math.acos(1.0 - big_k**2 / (1.0 - big_k) / 2.0)
    assert m.bandwidth_rad_s == pytest.approx(th_bw / DT, rel=1e-6)
    # central difference over 1e-4 decade of a smooth phase: error ~ (1e-4 ln10)^2 relative
    assert m.phase_slope_deg_per_decade == pytest.approx(-math.degrees(th / 2.0) * math.log(10.0), rel=1e-5)


def test_gain_margin_is_the_distance_to_the_closed_loop_stability_boundary():
    """Scaling both speed gains by k scales L_s by k: the closed-loop poles must cross |z| = 1 at
    k = 10^(GM/20), within 1 % on either side (an independent check through the eigenvalues)."""
    plant = get_plant("paper")
    base = [10.0, 1500.0, 5.0, 50.0]
    m = analyze(plant, CascadeGains.from_list(base, "pi"), DT).speed
    assert m.stable and m.gain_margin_db is not None
    k = 10.0 ** (m.gain_margin_db / 20.0)
    for f, stable in ((0.99, True), (1.01, False)):
        g = CascadeGains.from_list([10.0, 1500.0, base[2] * k * f, base[3] * k * f], "pi")
        assert analyze(plant, g, DT).speed.stable is stable, f


@pytest.mark.parametrize("gains, unstable_loops", [
    ([10.0, 1500.0, 0.0086, 30.0], {"speed"}),                  # speed integral far too high
    ([1000.0, 1500.0, 0.0086, 0.084], {"speed", "current"}),    # current kp: K ~ 25 > 2
])
def test_unstable_gain_sets_are_reported_unstable_with_no_margins(gains, unstable_loops):
    plant = get_plant("paper")
    g = CascadeGains.from_list(gains, "pi")
    a = analyze(plant, g, DT)
    with pytest.raises(UnstableError):      # the kernel agrees: the step diverges
        simulate(plant, g, dt=DT)
    d = a.as_dict()
    for name in ("speed", "current"):
        loop = d[f"{name}_loop"]
        assert loop["stable"] is (name not in unstable_loops)
        if name in unstable_loops:
            assert loop["spectral_radius"] > 1.0
            for q in ("gain_margin_db", "phase_margin_deg", "gain_crossover_rad_s", "phase_crossover_rad_s",
                      "ms", "bandwidth_rad_s", "phase_slope_deg_per_decade"):
                assert loop[q] is None, q
            assert any("unstable" in n for n in loop["notes"])


@pytest.mark.parametrize("kind, gains", [("pi", PI_GAINS), ("fopi", FOPI_GAINS)])
def test_closed_speed_loop_matches_the_kernel_sine_response(kind, gains):
    """The kernel's speed response to a 10 rpm sine reference (2 s, fitted over the last 1 s with a
    sine, a cosine, an offset and a drift) against T_s = L_s/(1 + L_s) at the same frequency.

    Tolerance 1e-4 relative and 0.01 deg: the slowest decaying closed-loop mode (PI: |z| = 0.99879,
    tau = 83 ms) leaves e^(-1 s/83 ms) ~ 6e-6 of the transient in the fitted second; the slow,
    nearly cancelled Oustaloup modes of the FOPI are absorbed by offset and drift. The measured
    agreement is ~4e-7 / 1e-4 deg. A model one sample off (a computation delay the kernel does not
    have) would be 1.1 deg off at 200 rad/s in L_s.
    """
    plant = get_plant("paper")
    g = CascadeGains.from_list(gains, kind)
    loops = analyze(plant, g, DT).loops
    n = int(round(2.0 / DT))
    t = np.arange(n) * DT
    for w0 in (5.0, 30.0, 200.0):
        y = closed_loop_batch(plant.coeffs(), g.to_vector6(), 10.0 * np.sin(w0 * t), DT).speed[0]
        k0 = n // 2
        tt = t[k0:]
        x = np.column_stack([np.sin(w0 * tt), np.cos(w0 * tt), np.ones_like(tt), tt - tt.mean()])
        c = np.linalg.lstsq(x, y[k0:], rcond=None)[0]
        measured = (c[0] + 1j * c[1]) / 10.0
        ls = loops.speed_open(np.array([w0]))[0]
        ratio = measured / (ls / (1.0 + ls))
        assert abs(ratio) == pytest.approx(1.0, abs=1e-4), w0
        assert abs(np.angle(ratio, deg=True)) < 0.01, w0


def test_physical_plant_keeps_the_back_emf_coupling_and_units():
    """er20c-axis4 (SI, back-EMF): both open loops equal python-control's on the coupled 2x2 ZOH plant."""
    plant = get_plant("er20c-axis4")
    g = CascadeGains.from_list([10.0, 1500.0, 0.5, 5.0], "pi")
    ours = analyze(plant, g, DT)
    theirs = _loops(plant, g)         # P_iu, P_wu: columns of the coupled 2x2 ZOH (w free in P_iu)
    w = np.array([1.0, 30.0, 500.0, 3000.0])
    for name, fn in (("current", ours.loops.current_open), ("speed", ours.loops.speed_open)):
        ref = ct.frequency_response(theirs[name], w).complex.ravel()
        # same discrete system, two evaluations: agreement to round-off (1e-9 relative, generous)
        np.testing.assert_allclose(fn(w), ref, rtol=1e-9)


STRUCTURES = {   # the declared drive structures of twin.structure the linear model carries
    "slow-speed-loop": {"speed_loop_dt": 4e-4},
    "delay-feedforward-slow": {"bemf_feedforward": True, "speed_loop_dt": 4e-4, "voltage_delay_s": 2e-4},
    "filtered-difference": {"bemf_feedforward": True, "speed_loop_dt": 2e-4, "voltage_delay_s": 1e-4,
                            "speed_estimate": {"method": "filtered_difference", "lowpass_hz": 500.0}},
    "difference": {"speed_loop_dt": 4e-4, "speed_estimate": {"method": "difference"}},
}


def _structure(block):
    from twin.structure import DriveStructure

    return DriveStructure.from_meta({"structure": block}, DT)


@pytest.mark.parametrize("name", list(STRUCTURES))
def test_declared_structure_matches_the_structured_kernel_sine_response(name):
    """The structured kernel row (twin.kernel_structure) against the lifted model: the speed at the
    speed-loop samples, for a sine reference, equals reference x speed_closed(w0) (true speed, through
    the estimate, delay and feed-forward). Same fit and tolerance as the textbook test above
    (1e-4, 0.01 deg; measured ~1e-7 / 1e-6 deg); one voltage-delay sample more or less would move L
    by 8.6 deg at 1500 rad/s."""
    plant = get_plant("er20c-axis4")
    g = CascadeGains.from_list([10.0, 1500.0, 0.5, 5.0], "pi")
    st = _structure(STRUCTURES[name])
    a = analyze(plant, g, DT, structure=st)
    assert a.speed.stable and a.current.stable
    ks = a.loops.timing.ks
    n = int(round(1.5 / DT))
    t = np.arange(n) * DT
    sv = st.vector(DT, ke=plant.motor.Ke)
    for w0 in (30.0, 300.0, 1500.0):
        y = closed_loop_batch(plant.coeffs(), g.to_vector6(), np.sin(w0 * t), DT, structure=sv).speed[0]
        idx = np.arange(0, n, ks)
        idx = idx[idx >= n // 2]
        tt = t[idx]
        x = np.column_stack([np.sin(w0 * tt), np.cos(w0 * tt), np.ones_like(tt), tt - tt.mean()])
        c = np.linalg.lstsq(x, y[idx], rcond=None)[0]
        ratio = (c[0] + 1j * c[1]) / a.loops.speed_closed(np.array([w0]))[0]
        assert abs(ratio) == pytest.approx(1.0, abs=1e-4), w0
        assert abs(np.angle(ratio, deg=True)) < 0.01, w0


def test_structure_changes_the_margins_the_expected_way():
    """A voltage delay of nd samples lowers the current loop's phase margin by nd w_c dt (exactly: the
    delay is z^-nd, |z^-nd| = 1, so the crossover stays), and a slower speed loop has its Nyquist
    frequency at pi/(ks dt)."""
    plant = get_plant("er20c-axis4")
    g = CascadeGains.from_list([10.0, 1500.0, 0.5, 5.0], "pi")
    base = analyze(plant, g, DT).current
    late = analyze(plant, g, DT, structure=_structure({"voltage_delay_s": 2e-4})).current
    # the crossover is the same frequency (1e-9: root finding), the phase 2 w_c dt lower (1e-6 deg)
    assert late.gain_crossover_rad_s == pytest.approx(base.gain_crossover_rad_s, rel=1e-9)
    assert late.phase_margin_deg == pytest.approx(
        base.phase_margin_deg - math.degrees(2 * base.gain_crossover_rad_s * DT), abs=1e-6)
    slow = analyze(plant, g, DT, structure=_structure({"speed_loop_dt": 4e-4})).as_dict()["speed_loop"]
    assert slow["dt"] == pytest.approx(4e-4) and slow["nyquist_rad_s"] == pytest.approx(math.pi / 4e-4)


def test_proportional_only_loops_are_stable_with_the_closed_form_gain_margin():
    """ki = 0: the FOPI is the static gain kp (its idle integrator is no closed-loop pole at z = 1).
    The paper's current loop under P control is L = K/(z - p), p = e^-aT, K = kp b (1 - p)/a: the
    phase crossover is at pi/dt with GM = 20 log10((1 + p)/K) (round-off only: 1e-9 dB)."""
    plant = get_plant("paper")
    g = CascadeGains.from_list([10.0, 0.0, 0.01, 0.0], "pi")
    a = analyze(plant, g, DT)
    assert a.speed.stable and a.current.stable
    simulate(plant, g, dt=DT)                       # the kernel agrees: no divergence (it would raise)
    p = math.exp(-plant.a_e * DT)
    k = 10.0 * plant.b_e * (1.0 - p) / plant.a_e
    assert a.current.phase_crossover_rad_s == pytest.approx(math.pi / DT, rel=1e-12)
    assert a.current.gain_margin_db == pytest.approx(20.0 * math.log10((1.0 + p) / k), abs=1e-9)
