"""The kernel's declared structure against an independent pure-Python loop, and closed forms."""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from twin.kernel import closed_loop_batch, itae_batch, tracking_cost_batch
from twin.plants import get_plant
from twin.structure import TEXTBOOK, DriveStructure

DT = 1e-4
GAINS = [10.0, 2000.0, 1.0, 0.05, 1.0, 1.0]      # kp_i [V/A], ki_i, lam_i, kp_s [A s/rad], ki_s, lam_s
COEFFS = get_plant("er20c-axis4").coeffs()


def _pi(e, kp, ki, lim, ilim, st, h):
    """Integer-order PI sample: trapezoid integral, integrator clamp, conditional integration."""
    i_old = st[0]
    i_c = i_old + 0.5 * h * (e + st[1])
    if ki > 0 and math.isfinite(ilim):
        i_c = min(max(i_c, -ilim / ki), ilim / ki)
    u = kp * e + ki * i_c
    if (u > lim and i_c > i_old) or (u < -lim and i_c < i_old):
        u = kp * e + ki * i_old
    else:
        st[0] = i_c
    st[1] = e
    return min(max(u, -lim), lim)


def reference(c, g, ref, dt, s: DriveStructure, ke=None):
    """Slow per-sample loop of the structure as axis-log.md states it (speed, i_q, u_q)."""
    a_e, b_e, c_emf, a_m, b_m, g_l, i_max, u_lim = c
    m = np.zeros((3, 3))
    m[0, :] = [-a_e, -c_emf, b_e]
    m[1, :] = [b_m, -a_m, 0.0]
    e = expm(m * dt)
    ke = c_emf / b_e if ke is None else ke
    ks = 1 if s.speed_loop_dt is None else round(s.speed_loop_dt / dt)
    nd = int(math.floor((s.voltage_delay_s or 0.0) / dt + 0.5 + 1e-9))
    q = 2 * math.pi / s.encoder_counts if s.encoder_counts else 0.0
    ilim = s.current_integrator_limit_v or math.inf
    inv = s.u_max or math.inf
    x = np.zeros(2)
    theta = th_prev = w_f = i_ref = w_est = 0.0
    st_s, st_i = [0.0, 0.0], [0.0, 0.0]
    hist = [0.0] * nd
    out = np.zeros((3, ref.size))
    for k in range(ref.size):
        i, w = x
        if k % ks == 0:       # the speed loop: estimate at its own rate, everything held in between
            if s.speed_method in (None, "measured"):
                w_est = w
            else:
                th = math.floor(theta / q) * q if q else theta
                d = (th - th_prev) / (ks * dt) if k else 0.0
                th_prev = th
                w_f = d if s.speed_method == "difference" else \
                    w_f + (1 - math.exp(-2 * math.pi * s.lowpass_hz * ks * dt)) * (d - w_f)
                w_est = w_f
            i_ref = _pi(ref[k] - w_est, g[3], g[4], i_max, math.inf, st_s, ks * dt)
        u = _pi(i_ref - i, g[0], g[1], u_lim, ilim, st_i, dt)
        if s.bemf_feedforward:
            u += ke * w_est
        out[:, k] = w, i, u
        hist.append(u)
        u_app = min(max(hist.pop(0), -inv), inv)
        x = e[:2, :2] @ x + e[:2, 2] * u_app
        theta += 0.5 * dt * (w + x[1])
    return out


CASES = {
    "textbook": DriveStructure(),
    "bemf_feedforward": DriveStructure(bemf_feedforward=True),
    "difference": DriveStructure(speed_method="difference", encoder_counts=4096),
    "difference_slow_loop": DriveStructure(speed_method="difference", encoder_counts=4096, speed_loop_dt=3 * DT),
    "filtered_difference": DriveStructure(speed_method="filtered_difference", encoder_counts=131072,
                                          lowpass_hz=800.0),
    "speed_loop_dt": DriveStructure(speed_loop_dt=4 * DT),
    "voltage_delay": DriveStructure(voltage_delay_s=2.4e-4),      # 2.4 samples -> 2
    "integrator_clamp": DriveStructure(current_integrator_limit_v=20.0),
    "u_max": DriveStructure(u_max=20.0),
    "all": DriveStructure(bemf_feedforward=True, speed_method="filtered_difference", encoder_counts=131072,
                          lowpass_hz=800.0, speed_loop_dt=2 * DT, voltage_delay_s=1e-4,
                          current_integrator_limit_v=80.0, u_max=150.0),
}


@pytest.mark.parametrize("name", list(CASES))
def test_each_element_equals_the_python_reference(name):
    s = CASES[name]
    ref = np.r_[np.zeros(20), np.full(1480, 150.0)]          # 150 rad/s step: both limits get hit
    slow = reference(COEFFS, GAINS, ref, DT, s)
    fast = closed_loop_batch(COEFFS, GAINS, ref, DT, structure=s.vector(DT))
    assert not fast.diverged[0]
    for row, y in zip(slow, (fast.speed[0], fast.i_q[0], fast.u_q[0])):
        scale = np.max(np.abs(row)) + 1e-12
        # same operations in another order (numba fastmath, 2x2 vs 3x3 expm): 1e-9 of the range;
        # quantized speed estimates could flip one count on a 1e-15 difference, they did not here.
        assert np.max(np.abs(y - row)) <= 1e-9 * scale, name


def test_structure_changes_the_answer_and_textbook_vector_is_the_default():
    ref = np.full(800, 100.0)
    base = closed_loop_batch(COEFFS, GAINS, ref, DT)
    same = closed_loop_batch(COEFFS, GAINS, ref, DT, structure=TEXTBOOK)
    assert np.array_equal(base.speed, same.speed)              # bit for bit
    for name in ("bemf_feedforward", "difference", "speed_loop_dt", "voltage_delay", "u_max"):
        o = closed_loop_batch(COEFFS, GAINS, ref, DT, structure=CASES[name].vector(DT))
        assert np.max(np.abs(o.speed - base.speed)) > 1e-6, name


def test_u_q_is_logged_before_the_inverter_limit():
    ref = np.full(500, 150.0)
    o = closed_loop_batch(COEFFS, GAINS, ref, DT, structure=DriveStructure(u_max=20.0).vector(DT))
    assert np.max(np.abs(o.u_q)) > 20.0 + 1.0                   # the command exceeds what is applied


def test_bemf_feedforward_with_ideal_ke_removes_the_speed_dependence_of_the_current_loop():
    # Closed form: di/dt = -a_e i + b_e (u_pi + ke w) - c_emf w = -a_e i + b_e u_pi when ke = c_emf/b_e,
    # so the current loop answers as on a plant without back-EMF (c_emf = 0). The kernel holds
    # ke w_k over a sample while w moves: the match is O(dt) close, not exact.
    ref = np.full(1500, 100.0)
    no_emf = COEFFS.copy()
    no_emf[2] = 0.0
    ideal = closed_loop_batch(no_emf, GAINS, ref, DT).i_q[0]
    ff = closed_loop_batch(COEFFS, GAINS, ref, DT, structure=DriveStructure(bemf_feedforward=True).vector(DT)).i_q[0]
    plain = closed_loop_batch(COEFFS, GAINS, ref, DT).i_q[0]
    err_ff = np.max(np.abs(ff - ideal))
    err_plain = np.max(np.abs(plain - ideal))
    assert err_ff < 0.05 * np.max(np.abs(ideal))               # within 5 % of the peak current (O(dt))
    assert err_ff < 0.1 * err_plain                             # and 10x closer than without it


def test_costs_see_the_structure():
    ref = np.full(600, 80.0)
    sv = CASES["all"].vector(DT)
    o = closed_loop_batch(COEFFS, GAINS, ref, DT, structure=sv)
    assert tracking_cost_batch(COEFFS, GAINS, ref, DT, o.speed[0], 1, structure=sv)[0] == 0.0
    assert itae_batch(COEFFS, GAINS, ref, DT, structure=sv)[0] != itae_batch(COEFFS, GAINS, ref, DT)[0]
