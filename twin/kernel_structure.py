"""The compiled row of :mod:`twin.kernel` with a declared drive structure (:mod:`twin.structure`).

The textbook cascade keeps its own compiled row in :mod:`twin.kernel` (bit for bit the
answers it always gave); a row whose structure vector differs from
:data:`twin.structure.TEXTBOOK` runs :func:`row_structured`, which implements what the
twin.kernel module docstring says (speed estimate, slower speed loop, integrator clamp,
back-EMF feed-forward, voltage delay, inverter limit).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from twin.structure import N_STRUCT

from twin.kernel_metrics import FASTMATH, account, diverged_fill, finish, step_state

I_BOUND_FACTOR = 1e3     # as twin.kernel (a row diverges beyond 1e3 i_max ...)
I_BOUND_UNLIMITED = 1e9  # ... or 1e9 A without a current limit


@njit(cache=True, inline="always", fastmath=FASTMATH)
def fopi_clamped(e, kp, ki, lim, ilim, d, al, be, y, st):
    """One FOPI sample (as ``twin.kernel.fopi_step``) with the integrator clamped to |ki I| <= ilim.

    Args: e error, kp / ki gains, lim output clamp [output unit], ilim integrator clamp
    [output unit] (inf = none), d / al / be / y the fractional sections, st = [I, e_prev,
    v_prev, step/2]. Returns the clamped output [output unit].
    """
    pre = 0.0
    bs = 0.0
    for j in range(al.shape[0]):
        pre += al[j] * y[j]
        bs += be[j]
    ep = e + st[1]
    acc = pre + bs * ep
    for j in range(al.shape[0]):
        y[j] = al[j] * y[j] + be[j] * ep
    v = d * e + acc
    i_old = st[0]
    i_c = i_old + st[3] * (v + st[2])
    if ki > 0.0:
        i_top = ilim / ki
        if i_c > i_top:
            i_c = i_top
        elif i_c < -i_top:
            i_c = -i_top
    u = kp * e + ki * i_c
    if (u > lim and i_c > i_old) or (u < -lim and i_c < i_old):
        u = kp * e + ki * i_old
    else:
        st[0] = i_c
    if u > lim:
        u = lim
    elif u < -lim:
        u = -lim
    st[1] = e
    st[2] = v
    return u


@njit(cache=True, inline="always")
def _unpack(sv, c, dt):
    """The structure vector's slots as loop constants (ke NaN -> the plant's c_emf / b_e)."""
    ff_ke = c[2] / c[1] if math.isnan(sv[0]) else sv[0]
    est = int(sv[1])
    q_enc = 2.0 * math.pi / sv[2] if sv[2] > 0.0 else 0.0
    a_lp = 1.0 - math.exp(-2.0 * math.pi * sv[3] * dt * sv[4]) if est == 2 else 1.0   # at the speed-loop rate
    return ff_ke, est, q_enc, a_lp, int(sv[4]), int(sv[5]), sv[6], sv[7]


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _estimate(est, ss, q_enc, a_lp, dt, k):
    """Speed estimate from the position ss[0] (quantized to q_enc [rad]; 0 = none) over dt [s] [rad/s]."""
    th_q = math.floor(ss[0] / q_enc) * q_enc if q_enc > 0.0 else ss[0]
    diff = (th_q - ss[1]) / dt if k > 0 else 0.0
    ss[1] = th_q
    if est == 1:
        ss[2] = diff
    else:
        ss[2] += a_lp * (diff - ss[2])
    return ss[2]


@njit(cache=True, inline="always", fastmath=FASTMATH)
def applied_voltage(u, nd, ubuf, k, u_inv):
    """The voltage applied at sample k: u delayed by nd samples (ring buffer), clipped to +-u_inv."""
    u_app = u
    if nd > 0:
        j = k % nd
        u_app = ubuf[j]
        ubuf[j] = u
    return min(max(u_app, -u_inv), u_inv)


@njit(cache=True, fastmath=FASTMATH)
def row_structured(c, g, phi, gam, d_i, al_i, be_i, d_s, al_s, be_s, ref, load, dt, stride, mode,
         target, wts, step, w_bound, out_w, out_i, out_u, out_ir, stats, sv):
    """Simulate one row of the kernel with a declared structure; returns (cost, diverged).

    Arguments as ``twin.kernel._row`` (see the twin.kernel module docstring for the structure).

    mode 0 records every stride-th sample into out_*; 1 is the ITAE; 2 the weighted
    tracking cost of (speed, i_q, u_q) against target[3, Tr] with weights wts[3];
    3 the ITAE plus the step metrics into stats (step = [target, band, tail_start]).
    sv is the structure vector (:mod:`twin.structure` slots S_*).
    """
    T = ref.shape[0]
    kp_i, ki_i, kp_s, ki_s = g[0], g[1], g[3], g[4]
    i_lim, u_lim = c[6], c[7]
    i_bound = I_BOUND_FACTOR * i_lim if math.isfinite(i_lim) else I_BOUND_UNLIMITED
    y_i = np.zeros(al_i.shape[0])
    y_s = np.zeros(al_s.shape[0])
    st_i = np.array([0.0, 0.0, 0.0, 0.5 * dt])
    # the declared structure (twin.structure slots; TEXTBOOK = the plain cascade)
    ff_ke, est, q_enc, a_lp, ks, nd, ilim, u_inv = _unpack(sv, c, dt)
    ubuf = np.zeros(max(nd, 1))
    w_fb = 0.0
    ss = np.zeros(3)                        # theta, quantized theta of the previous sample, w_f
    i_ref = 0.0
    st_s = np.array([0.0, 0.0, 0.0, 0.5 * (dt * ks)])
    p00, p01, p10, p11 = phi[0, 0], phi[0, 1], phi[1, 0], phi[1, 1]
    g00, g01, g10, g11 = gam[0, 0], gam[0, 1], gam[1, 0], gam[1, 1]
    n_rows = (T + stride - 1) // stride
    m = step_state()
    i = 0.0
    w = 0.0
    cost = 0.0
    r = 0
    for k in range(T):
        e_s = ref[k] - w
        if k % ks == 0:                     # the speed loop: estimate, error, output; all held until its next sample
            w_fb = w if est == 0 else _estimate(est, ss, q_enc, a_lp, dt * ks, k)
            i_ref = fopi_clamped(ref[k] - w_fb, kp_s, ki_s, i_lim, math.inf, d_s, al_s, be_s, y_s, st_s)
        u = fopi_clamped(i_ref - i, kp_i, ki_i, u_lim, ilim, d_i, al_i, be_i, y_i, st_i)
        if ff_ke != 0.0:
            u += ff_ke * w_fb
        u_app = applied_voltage(u, nd, ubuf, k, u_inv)
        inc, r = account(mode, k, T, dt, stride, e_s, w, i, u, i_ref, r, n_rows, target, wts, step, m,
                         out_w, out_i, out_u, out_ir)
        cost += inc
        tk = load[k]
        i_new = p00 * i + p01 * w + g00 * u_app + g01 * tk
        w_new = p10 * i + p11 * w + g10 * u_app + g11 * tk
        if est != 0:
            ss[0] += 0.5 * dt * (w + w_new)
        if not (abs(w_new) <= w_bound and abs(i_new) <= i_bound):
            diverged_fill(mode, r, n_rows, out_w, out_i, out_u, out_ir, stats)
            return math.inf, True
        i = i_new
        w = w_new
    cost = finish(mode, T, n_rows, cost, m, step, dt, stats)
    return cost, False


__all__ = ["fopi_clamped", "applied_voltage", "row_structured", "N_STRUCT"]
