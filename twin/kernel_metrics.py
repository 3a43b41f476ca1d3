"""What both compiled rows of :mod:`twin.kernel` compute beside the loop itself: the recorded
outputs, the costs (ITAE, tracking cost) and the step metrics, sample by sample.

:func:`twin.kernel` 's textbook row and :func:`twin.kernel_structure.row_structured` call these
(inlined by numba, so the compiled code is the one the rows had when each wrote them out):
:func:`step_state` before the loop, :func:`account` at every sample, :func:`diverged_fill`
when a row diverges, :func:`finish` after the loop. Modes: 0 records every stride-th sample
into out_*; 1 is the ITAE; 2 the weighted tracking cost of (speed, i_q, u_q) against
target[3, Tr] with weights wts[3]; 3 the ITAE plus the step metrics (step = [target, band,
tail_start], in the direction of the step: z = sgn w against r = |target|).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

FASTMATH = {"reassoc", "contract"}
"""LLVM may reorder sums and fuse multiply-adds (results move by ~1e-14 relative); NaN/inf
semantics are kept, so the divergence test still sees non-finite values."""
N_STEP_STATS = 5   # peak, peak_time, tail_err, settle_time, rise_time
# the step-metric state: largest z, its sample, previous z, 10 % / 90 % crossing times [s], last
# sample outside the band, its distance outside, settling time [s], largest tail error
M_ZMAX, M_KPEAK, M_ZPREV, M_T10, M_T90, M_KOUT, M_DOUT, M_SETTLE, M_TAIL = range(9)


@njit(cache=True, inline="always")
def step_state():
    """The step-metric state before the first sample (slots M_*)."""
    m = np.zeros(9)
    m[M_ZMAX] = -math.inf
    m[M_T10] = -1.0
    m[M_T90] = -1.0
    m[M_KOUT] = -1.0
    return m


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _step_sample(m, k, z, r_abs, band_abs, tail_start, dt):
    """Update the step metrics with sample k's z = sgn w [speed unit]."""
    if z > m[M_ZMAX]:
        m[M_ZMAX] = z
        m[M_KPEAK] = k
    z_prev = m[M_ZPREV]
    if m[M_T10] < 0.0 and z >= 0.1 * r_abs:
        m[M_T10] = 0.0 if k == 0 else ((k - 1) + (0.1 * r_abs - z_prev) / (z - z_prev)) * dt
    if m[M_T90] < 0.0 and z >= 0.9 * r_abs:
        m[M_T90] = 0.0 if k == 0 else ((k - 1) + (0.9 * r_abs - z_prev) / (z - z_prev)) * dt
    dev = abs(z - r_abs) - band_abs
    if dev > 0.0:
        m[M_KOUT] = k
        m[M_DOUT] = dev
    elif m[M_KOUT] == k - 1 and k > 0:
        d_out = m[M_DOUT]
        m[M_SETTLE] = ((k - 1) + d_out / (d_out - dev)) * dt
    if k >= tail_start:
        m[M_TAIL] = max(m[M_TAIL], abs(z - r_abs))
    m[M_ZPREV] = z


@njit(cache=True, inline="always", fastmath=FASTMATH)
def account(mode, k, T, dt, stride, e_s, w, i, u, i_ref, r, n_rows, target, wts, step, m,
            out_w, out_i, out_u, out_ir):
    """Sample k's share: returns (cost increment, next output row r).

    e_s speed error, w speed, i current, u voltage (as logged), i_ref current reference;
    r the output row of the stride-th samples (of n_rows).
    """
    if mode == 1 or mode == 3:
        wk = dt if k < T - 1 else 0.5 * dt
        inc = wk * (k * dt) * abs(e_s)
        if mode == 3:
            sgn = 1.0 if step[0] >= 0.0 else -1.0
            _step_sample(m, k, sgn * w, abs(step[0]), step[1] * abs(step[0]), int(step[2]), dt)
        return inc, r
    if k % stride != 0:
        return 0.0, r
    inc = 0.0
    if mode == 0:
        out_w[r] = w
        out_i[r] = i
        out_u[r] = u
        out_ir[r] = i_ref
    else:
        dw = target[0, r] - w
        di = target[1, r] - i
        du = target[2, r] - u
        h = stride * dt
        wk = h if (r > 0 and r < n_rows - 1) else 0.5 * h
        inc = wk * (wts[0] * dw * dw + wts[1] * di * di + wts[2] * du * du)
    return inc, r + 1


@njit(cache=True, inline="always")
def diverged_fill(mode, r, n_rows, out_w, out_i, out_u, out_ir, stats):
    """A diverged row: its remaining outputs hold the last recorded values, its step metrics inf."""
    if mode == 0:
        for q in range(r, n_rows):
            out_w[q] = out_w[r - 1] if r > 0 else 0.0
            out_i[q] = out_i[r - 1] if r > 0 else 0.0
            out_u[q] = out_u[r - 1] if r > 0 else 0.0
            out_ir[q] = out_ir[r - 1] if r > 0 else 0.0
    elif mode == 3:
        for q in range(N_STEP_STATS):
            stats[q] = math.inf


@njit(cache=True, inline="always", fastmath=FASTMATH)
def finish(mode, T, n_rows, cost, m, step, dt, stats):
    """After the last sample: the step metrics into stats (mode 3); returns the row's cost."""
    if n_rows == 1 and mode == 2:
        cost = 0.0
    if mode == 3:
        r_abs = abs(step[0])
        stats[0] = m[M_ZMAX] / r_abs
        stats[1] = m[M_KPEAK] * dt
        stats[2] = m[M_TAIL] / r_abs
        stats[3] = math.inf if m[M_KOUT] == T - 1 else m[M_SETTLE]
        stats[4] = math.inf if m[M_T90] < 0.0 else max(0.0, m[M_T90] - m[M_T10])
    return cost


__all__ = ["FASTMATH", "N_STEP_STATS", "step_state", "account", "diverged_fill", "finish"]
