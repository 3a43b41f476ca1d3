"""The batched, compiled closed-loop kernel: the hot path of matching and tuning.

One call simulates n parameter sets (one per PSO particle) of the cascaded loop::

    ref --> (+) -- speed FOPI --[clamp +-i_max]--> i_ref --> (+) -- current FOPI
             ^-w                                              ^-i     --[clamp +-u_max]--> u
    plant:  di/dt = -a_e i + b_e u - c_emf w,   dw/dt = -a_m w + b_m i - g_load T_load

Timing (both loops at the kernel rate 1/dt). Sample k is time t_k = k dt; the state
(i, w) starts at zero. At each k the drive reads w_k and i_k, computes i_ref_k and u_k
(FOPI = kp e + ki s^-lam e, the discrete operator of :mod:`twin.fractional`, with output
clamp and conditional-integration anti-windup: the integrator is frozen on a sample
where the unclamped output exceeds the limit and the integrator increment pushes it
further out), and u_k and T_load_k are held over [t_k, t_k+1). The plant is linear, so
its update is the EXACT zero-order-hold discretization of the coupled 2x2 system,
[i, w]_{k+1} = Phi [i, w]_k + Gamma [u_k, T_k], with Phi and Gamma from the matrix
exponential of the augmented 4x4 system (scaling and squaring + Taylor, per row, once
per call).

Outputs at sample k: ``speed[k] = w_k``, ``i_q[k] = i_k``, ``u_q[k] = u_k`` (the voltage
applied from t_k on; :func:`closed_loop_record` adds ``i_q_ref[k] = i_ref_k``); with ``stride`` s, row r holds sample k = r s, Tr = ceil(T / s).

Declared structure (``structure=``, :mod:`twin.structure`; default the textbook cascade,
bit for bit the loop above): the speed loop sees a speed ESTIMATE instead of w
sampled at the speed loop's rate (``measured`` = w; ``difference`` = backward difference
over one speed-loop period ks dt of the position theta (trapezoid of w, theta_0 = 0)
quantized down to whole encoder counts 2 pi / counts [rad] (speed unit rad/s);
``filtered_difference`` = the same through the first-order low-pass
w_f += (1 - exp(-2 pi f_c ks dt)) (diff - w_f)); the speed loop runs at k = 0, ks, 2ks, ...
(speed_loop_dt = ks dt; its FOPI discretized at ks dt) and holds its estimate, reference
sample and i_ref in between; the current loop's integrator is clamped to |ki I| <= limit [V]; the
back-EMF feed-forward adds ke x (speed estimate) to the PI output (ke NaN = the plant's
c_emf / b_e); that sum is ``u_q`` (logged BEFORE delay and inverter limit); the applied
voltage is u_q delayed by nd whole samples (zero for k < nd; a fractional delay
voltage_delay_s / dt is rounded to the nearest sample by
:meth:`twin.structure.DriveStructure.vector`, halves up; the kernel has no sub-sample
delay) then clipped to +-u_max of the structure (the inverter). The coefficient slot
u_max (c[7]) stays the current PI's own output clamp.

Divergence: a row whose |w| exceeds ``1e3 (max|ref| + 1) + 10 g_load max|T| T dt`` (its
speed unit), whose |i| exceeds 1e3 i_max (1e9 A without a limit), or that becomes
non-finite stops early and is flagged; its remaining outputs hold the last recorded
values and its costs are +inf. Nothing NaN leaves the kernel.

Costs computed in the same pass, without [n, T] arrays: :func:`itae_batch` (ITAE),
:func:`step_cost_batch` (ITAE + the step metrics of :mod:`twin.metrics` + tail error: the
whole tuning cost), :func:`tracking_cost_batch` (weighted squared error of speed, i_q,
u_q against measured series: the matching cost).

``coeffs`` rows are the :meth:`twin.plants.Plant.coeffs` layout, ``gains`` rows are
``[kp_i, ki_i, lam_i, kp_s, ki_s, lam_s]`` (:meth:`twin.params.CascadeGains.to_vector6`).
Either may be a single row, broadcast against the other's n rows.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange

from twin.errors import ParameterError
from twin.fractional import integrator_coefficients
from twin.kernel_metrics import FASTMATH, N_STEP_STATS, account, diverged_fill, finish, step_state
from twin.kernel_structure import I_BOUND_FACTOR, I_BOUND_UNLIMITED, row_structured
from twin.structure import (N_STRUCT, S_DELAY, S_EST_COUNTS, S_EST_LOWPASS, S_EST_METHOD, S_FF_KE,
                            S_I_INT_LIMIT, S_SPEED_DIV, S_U_MAX, TEXTBOOK)

N_COEFFS = 8
N_GAINS = 6
SPEED_BOUND_FACTOR = 1e3


_MODE_RECORD, _MODE_ITAE, _MODE_TRACK, _MODE_STEP = 0, 1, 2, 3
CHANNELS = ("speed", "i_q", "u_q")
TAIL_FRACTION = 0.2
"""Default tail of :func:`step_cost_batch`: the last 20 % of the samples."""


class BatchOutput(NamedTuple):
    """Batched closed-loop responses (row r = sample r*stride).

    Attributes:
        speed: w [n, Tr] in the plant's speed unit ([rad/s] or [rpm]).
        i_q: q-axis current [n, Tr] [A].
        u_q: q-axis voltage command [n, Tr] [V].
        diverged: [n] bool, True where the row hit the divergence bound.
    """

    speed: np.ndarray
    i_q: np.ndarray
    u_q: np.ndarray
    diverged: np.ndarray


class StepCost(NamedTuple):
    """One-pass step-response cost and metrics of each row (:func:`step_cost_batch`).

    Definitions are those of :func:`twin.metrics.step_metrics` on the samples w_k,
    t_k = k dt (y compared in the direction of ``target``); diverged rows hold +inf
    everywhere.

    Attributes:
        itae: ITAE of ref - w (as :func:`itae_batch`) [speed unit * s^2].
        peak: max_k(w_k sign(target)) / |target| [-] (overshoot = 100 max(0, peak - 1) %).
        peak_time: Time of the first largest sample [s].
        tail_err: max |target - w_k| / |target| over k >= tail_start [-].
        settle_time: Interpolated entry into the band after the last sample outside it
            [s] (0 if never outside, inf if the last sample is outside).
        rise_time: 10-90 % rise time (first crossings, interpolated) [s] (inf if 90 % is
            never reached).
        diverged: [n] bool, True where the row hit the divergence bound.
    """

    itae: np.ndarray
    peak: np.ndarray
    peak_time: np.ndarray
    tail_err: np.ndarray
    settle_time: np.ndarray
    rise_time: np.ndarray
    diverged: np.ndarray

    @property
    def overshoot_pct(self) -> np.ndarray:
        """Overshoot [%] as :class:`twin.metrics.StepMetrics` (>= 0; inf where diverged)."""
        return np.maximum(0.0, 100.0 * (self.peak - 1.0))


# ----------------------------------------------------------------------------- numerics
@njit(cache=True)
def _expm_small(m):
    """exp(m) for a small, moderately scaled square matrix (scaling and squaring + Taylor 18)."""
    n = m.shape[0]
    norm = 0.0
    for r in range(n):
        s = 0.0
        for c in range(n):
            s += abs(m[r, c])
        norm = max(norm, s)
    sq = 0
    if norm > 0.125:
        sq = int(math.ceil(math.log2(norm / 0.125)))
    a = m / (2.0**sq)
    result = np.eye(n)
    term = np.eye(n)
    for k in range(1, 19):
        term = (term @ a) / k
        result = result + term
    for _ in range(sq):
        result = result @ result
    return result


@njit(cache=True)
def zoh_matrices(c, dt):
    """Exact ZOH (Phi[2,2], Gamma[2,2]) of the plant row ``c`` (inputs u, T_load) at ``dt`` [s]."""
    m = np.zeros((4, 4))
    m[0, 0] = -c[0] * dt
    m[0, 1] = -c[2] * dt
    m[1, 0] = c[4] * dt
    m[1, 1] = -c[3] * dt
    m[0, 2] = c[1] * dt
    m[1, 3] = -c[5] * dt
    e = _expm_small(m)
    return e[0:2, 0:2].copy(), e[0:2, 2:4].copy()


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _fopi(e, kp, ki, lim, d, al, be, y, st):
    """One FOPI sample; st = [I, e_prev, v_prev, dt/2]. Returns the clamped output.

    Also used by ``twin.effects`` (keep the signature).
    """
    # sum_j y_j[n] = sum_j alpha_j y_j[n-1] + (sum_j beta_j) (e[n] + e[n-1]): the first sum does not
    # depend on this sample's error, so only one multiply-add sits on the loop's critical path.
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
    u = kp * e + ki * i_c
    if (u > lim and i_c > i_old) or (u < -lim and i_c < i_old):
        u = kp * e + ki * i_old           # conditional integration: freeze I
    else:
        st[0] = i_c
    if u > lim:
        u = lim
    elif u < -lim:
        u = -lim
    st[1] = e
    st[2] = v
    return u


@njit(cache=True, fastmath=FASTMATH)
def _row(c, g, phi, gam, d_i, al_i, be_i, d_s, al_s, be_s, ref, load, dt, stride, mode,
         target, wts, step, w_bound, out_w, out_i, out_u, out_ir, stats):
    """Simulate one row; returns (cost, diverged).

    mode 0 records every stride-th sample into out_*; 1 is the ITAE; 2 the weighted
    tracking cost of (speed, i_q, u_q) against target[3, Tr] with weights wts[3];
    3 the ITAE plus the step metrics into stats (step = [target, band, tail_start]).
    """
    T = ref.shape[0]
    kp_i, ki_i, kp_s, ki_s = g[0], g[1], g[3], g[4]
    i_lim, u_lim = c[6], c[7]
    i_bound = I_BOUND_FACTOR * i_lim if math.isfinite(i_lim) else I_BOUND_UNLIMITED
    y_i = np.zeros(al_i.shape[0])
    y_s = np.zeros(al_s.shape[0])
    st_i = np.array([0.0, 0.0, 0.0, 0.5 * dt])
    st_s = np.array([0.0, 0.0, 0.0, 0.5 * dt])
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
        i_ref = _fopi(e_s, kp_s, ki_s, i_lim, d_s, al_s, be_s, y_s, st_s)
        u = _fopi(i_ref - i, kp_i, ki_i, u_lim, d_i, al_i, be_i, y_i, st_i)
        inc, r = account(mode, k, T, dt, stride, e_s, w, i, u, i_ref, r, n_rows, target, wts, step, m,
                         out_w, out_i, out_u, out_ir)
        cost += inc
        tk = load[k]
        i_new = p00 * i + p01 * w + g00 * u + g01 * tk
        w_new = p10 * i + p11 * w + g10 * u + g11 * tk
        if not (abs(w_new) <= w_bound and abs(i_new) <= i_bound):
            diverged_fill(mode, r, n_rows, out_w, out_i, out_u, out_ir, stats)
            return math.inf, True
        i = i_new
        w = w_new
    cost = finish(mode, T, n_rows, cost, m, step, dt, stats)
    return cost, False


@njit(cache=True, parallel=True, fastmath=FASTMATH)
def _batch(coeffs, gains, d_i, al_i, be_i, d_s, al_s, be_s, ref, load, dt, stride, mode,
           target, wts, step, w_bound, out_w, out_i, out_u, out_ir, stats, cost, diverged):
    n = gains.shape[0]
    nc = coeffs.shape[0]
    for p in prange(n):
        c = coeffs[p % nc]
        phi, gam = zoh_matrices(c, dt)
        rec = 1 if mode == 0 else 0
        srow = 1 if mode == 3 else 0
        cst, div = _row(c, gains[p], phi, gam, d_i[p], al_i[p], be_i[p], d_s[p], al_s[p],
                        be_s[p], ref, load, dt, stride, mode, target, wts, step, w_bound,
                        out_w[p * rec], out_i[p * rec], out_u[p * rec], out_ir[p * rec],
                        stats[p * srow])
        cost[p] = cst
        diverged[p] = div


@njit(cache=True, parallel=True, fastmath=FASTMATH)
def _batch_s(coeffs, gains, d_i, al_i, be_i, d_s, al_s, be_s, ref, load, dt, stride, mode,
             target, wts, step, w_bound, out_w, out_i, out_u, out_ir, stats, cost, diverged, sv):
    """:func:`_batch` with a declared structure vector ``sv`` (``row_structured``)."""
    n = gains.shape[0]
    nc = coeffs.shape[0]
    for p in prange(n):
        c = coeffs[p % nc]
        phi, gam = zoh_matrices(c, dt)
        rec = 1 if mode == 0 else 0
        srow = 1 if mode == 3 else 0
        cst, div = row_structured(c, gains[p], phi, gam, d_i[p], al_i[p], be_i[p], d_s[p], al_s[p],
                                  be_s[p], ref, load, dt, stride, mode, target, wts, step, w_bound,
                                  out_w[p * rec], out_i[p * rec], out_u[p * rec], out_ir[p * rec],
                                  stats[p * srow], sv)
        cost[p] = cst
        diverged[p] = div


# ----------------------------------------------------------------------------- checks
def _as_rows(x, width: int, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != width or a.shape[0] < 1:
        raise ParameterError(f"{what} must have shape [n, {width}] (or [{width}]), got {np.shape(x)}")
    return np.ascontiguousarray(a)


def _validate(coeffs, gains, ref, dt, load):
    c = _as_rows(coeffs, N_COEFFS, "coeffs")
    g = _as_rows(gains, N_GAINS, "gains")
    if c.shape[0] != g.shape[0] and 1 not in (c.shape[0], g.shape[0]):
        raise ParameterError(f"coeffs has {c.shape[0]} rows and gains {g.shape[0]}; "
                             "they must match or one must be a single row")
    if not np.all(np.isfinite(c[:, :6])):
        raise ParameterError("coeffs [a_e, b_e, c_emf, a_m, b_m, g_load] must be finite")
    if np.any(c[:, [0, 1, 4]] <= 0.0) or np.any(c[:, [2, 3, 5]] < 0.0):
        raise ParameterError("coeffs need a_e, b_e, b_m > 0 and c_emf, a_m, g_load >= 0")
    if np.any(np.isnan(c[:, 6:])) or np.any(c[:, 6:] <= 0.0):
        raise ParameterError("coeffs limits i_max, u_max must be > 0 (inf = no limit)")
    if not np.all(np.isfinite(g)):
        raise ParameterError("gains must be finite numbers [kp_i, ki_i, lam_i, kp_s, ki_s, lam_s]")
    if np.any(g[:, [0, 1, 3, 4]] < 0.0):
        raise ParameterError("gains kp_i, ki_i, kp_s, ki_s must be >= 0")
    lam = g[:, [2, 5]]
    if np.any((lam <= 0.0) | (lam >= 2.0)):
        raise ParameterError("gains lam_i, lam_s must be in the open range (0, 2)")
    r = np.ascontiguousarray(np.asarray(ref, dtype=np.float64))
    if r.ndim != 1 or r.size < 1 or not np.all(np.isfinite(r)):
        raise ParameterError(f"ref must be a 1-D finite array with >= 1 sample, got shape {np.shape(ref)}")
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise ParameterError(f"dt = {dt!r} must be a number [s]") from None
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ParameterError(f"dt = {dt!r} must be a finite positive time step [s]")
    if load is None:
        ld = np.zeros(r.size)
    else:
        ld = np.ascontiguousarray(np.asarray(load, dtype=np.float64))
        if ld.shape != r.shape or not np.all(np.isfinite(ld)):
            raise ParameterError(f"load must be finite with the shape of ref {r.shape}, got {np.shape(load)}")
    n = max(c.shape[0], g.shape[0])
    if g.shape[0] == 1 and n > 1:
        g = np.ascontiguousarray(np.repeat(g, n, axis=0))
    return c, g, r, dt, ld, n


def _stride(stride) -> int:
    if int(stride) != stride or int(stride) < 1:
        raise ParameterError(f"stride = {stride!r} must be a whole number >= 1")
    return int(stride)


def _structure(structure) -> np.ndarray:
    if structure is None:
        return TEXTBOOK
    sv = np.asarray(structure, dtype=np.float64)
    if sv.shape != (N_STRUCT,):
        raise ParameterError(f"structure must be a float64[{N_STRUCT}] vector (twin.structure "
                             f"DriveStructure.vector), got shape {sv.shape}")
    ok = (sv[S_FF_KE] >= 0.0 or math.isnan(sv[S_FF_KE])) and sv[S_EST_METHOD] in (0.0, 1.0, 2.0) \
        and sv[S_EST_COUNTS] >= 0.0 and sv[S_SPEED_DIV] >= 1.0 and sv[S_DELAY] >= 0.0 \
        and sv[S_SPEED_DIV] == int(sv[S_SPEED_DIV]) and sv[S_DELAY] == int(sv[S_DELAY]) \
        and sv[S_I_INT_LIMIT] > 0.0 and sv[S_U_MAX] > 0.0 \
        and (sv[S_EST_METHOD] != 2.0 or sv[S_EST_LOWPASS] > 0.0)
    if not ok:
        raise ParameterError(f"structure vector {sv.tolist()} is out of range: ke >= 0 or NaN, method 0/1/2, "
                             "counts >= 0, speed divisor and delay whole numbers >= 1 / >= 0, limits > 0, "
                             "lowpass > 0 for method 2")
    return np.ascontiguousarray(sv)


def _run(coeffs, gains, ref, dt, load, stride, mode, target=None, wts=None, step=None, structure=None):
    c, g, r, dt, ld, n = _validate(coeffs, gains, ref, dt, load)
    sv = _structure(structure)
    d_i, al_i, be_i = integrator_coefficients(g[:, 2], dt)
    d_s, al_s, be_s = integrator_coefficients(g[:, 5], dt * sv[S_SPEED_DIV])
    # rows with lam == 1 need no sections at all: their coefficients are exactly 0.
    if np.all(g[:, 2] == 1.0):
        al_i, be_i = np.zeros((n, 0)), np.zeros((n, 0))
    if np.all(g[:, 5] == 1.0):
        al_s, be_s = np.zeros((n, 0)), np.zeros((n, 0))
    w_bound = SPEED_BOUND_FACTOR * (float(np.max(np.abs(r))) + 1.0) \
        + 10.0 * float(np.max(c[:, 5])) * float(np.max(np.abs(ld))) * r.size * dt
    tr = (r.size + stride - 1) // stride
    if mode == _MODE_RECORD:
        out = [np.zeros((n, tr)) for _ in range(4)]
    else:
        out = [np.zeros((1, 1)) for _ in range(4)]
    stats = np.zeros((n if mode == _MODE_STEP else 1, N_STEP_STATS))
    tgt = np.zeros((3, 1)) if target is None else target
    w3 = np.zeros(3) if wts is None else wts
    st = np.zeros(3) if step is None else step
    cost = np.zeros(n)
    div = np.zeros(n, dtype=np.bool_)
    args = (c, g, d_i, np.ascontiguousarray(al_i), np.ascontiguousarray(be_i), d_s,
            np.ascontiguousarray(al_s), np.ascontiguousarray(be_s), r, ld, dt, stride, mode,
            tgt, w3, st, w_bound, out[0], out[1], out[2], out[3], stats, cost, div)
    if np.array_equal(sv, TEXTBOOK):
        _batch(*args)                     # the textbook cascade: its own compiled row
    else:
        _batch_s(*args, sv)
    return out, cost, div, stats


# ----------------------------------------------------------------------------- public
def closed_loop_batch(coeffs, gains, ref, dt, *, load=None, stride=1, structure=None) -> BatchOutput:
    """Simulate n cascaded-loop parameter sets on one reference.

    Args:
        coeffs: Plant rows [n, 8] (or [8], broadcast), see :class:`twin.plants.Plant`.
        gains: Controller rows [n, 6] (or [6], broadcast) [kp_i, ki_i, lam_i, kp_s, ki_s, lam_s]
            (current loop [V/A], speed loop [A/(speed unit)]).
        ref: Speed reference [T] in the plant's speed unit, sample k at t = k dt.
        dt: Loop period [s].
        load: Load torque [T] [N m] (equivalent amperes for the paper plants), or None.
        stride: Keep every stride-th sample.
        structure: The drive's structure vector float64[8]
            (:meth:`twin.structure.DriveStructure.vector`), or None: the textbook cascade.

    Returns:
        BatchOutput with arrays [n, ceil(T/stride)] and diverged [n].

    Raises:
        ParameterError: bad shapes, non-finite values, gains out of range.
    """
    return closed_loop_record(coeffs, gains, ref, dt, load=load, stride=stride, structure=structure)[0]


def closed_loop_record(coeffs, gains, ref, dt, *, load=None, stride=1, structure=None):
    """:func:`closed_loop_batch` plus the speed-loop output.

    Returns:
        (BatchOutput, i_q_ref [n, Tr] [A]): the current reference i_ref_k at each kept sample.
    """
    s = _stride(stride)
    out, _, div, _ = _run(coeffs, gains, ref, dt, load, s, _MODE_RECORD, structure=structure)
    return BatchOutput(out[0], out[1], out[2], div), out[3]


def itae_batch(coeffs, gains, ref, dt, *, load=None, structure=None) -> np.ndarray:
    """ITAE = integral t |ref - w| dt of each row (trapezoid on t_k = k dt), no big arrays.

    Units: [speed unit * s^2]. +inf where the row diverged. Arguments as
    :func:`closed_loop_batch`.
    """
    _, cost, _, _ = _run(coeffs, gains, ref, dt, load, 1, _MODE_ITAE, structure=structure)
    return cost


def step_cost_batch(coeffs, gains, ref, dt, *, load=None, band=0.02, tail_start=None,
                    target=None, structure=None) -> StepCost:
    """ITAE and step metrics of each row in one pass (no [n, T] arrays), see :class:`StepCost`.

    Args:
        band: Settling band as a fraction of |target| (as :func:`twin.metrics.step_metrics`), in (0, 1).
        tail_start: First sample index k of the tail check (default: the last
            ``TAIL_FRACTION`` of the samples, int(0.8 T)), in [0, T - 1].
        target: Final value of the step, non-zero, in the plant's speed unit (default ref[-1]).
        (others as :func:`closed_loop_batch`)

    Returns:
        StepCost of arrays [n].

    Raises:
        ParameterError: as :func:`closed_loop_batch`, or bad band / tail_start / target.
    """
    if np.ndim(ref) != 1 or np.size(ref) < 1:
        raise ParameterError(f"ref must be a 1-D finite array with >= 1 sample, got shape {np.shape(ref)}")
    T = int(np.size(ref))
    tgt = float(np.asarray(ref, dtype=np.float64)[-1]) if target is None else target
    try:
        tgt, band = float(tgt), float(band)
    except (TypeError, ValueError):
        raise ParameterError(f"step target = {target!r} and band = {band!r} must be numbers") from None
    if tgt == 0.0 or not math.isfinite(tgt):
        raise ParameterError(f"step target = {tgt!r} must be finite and non-zero (the step's final speed)")
    if not 0.0 < band < 1.0:
        raise ParameterError(f"band = {band!r} must be in (0, 1) (a fraction of |target|, e.g. 0.02)")
    k_tail = int((1.0 - TAIL_FRACTION) * T) if tail_start is None else tail_start
    if isinstance(k_tail, bool) or int(k_tail) != k_tail or not 0 <= int(k_tail) <= T - 1:
        raise ParameterError(f"tail_start = {tail_start!r} must be a sample index in [0, {T - 1}]")
    step = np.array([tgt, band, float(int(k_tail))])
    _, cost, div, st = _run(coeffs, gains, ref, dt, load, 1, _MODE_STEP, step=step, structure=structure)
    return StepCost(cost, st[:, 0].copy(), st[:, 1].copy(), st[:, 2].copy(), st[:, 3].copy(),
                    st[:, 4].copy(), div)


def tracking_cost_batch(coeffs, gains, ref, dt, target, stride, *, channel="speed",
                        load=None, channels=None, weights=None, structure=None) -> np.ndarray:
    """Integral of (target - y)^2 dt against a measured series (the paper's matching cost).

    One channel (``channel``), or a weighted sum over several (``channels``):
    ``sum_c weights[c] * integral (target[c] - y_c)^2 dt``, in one pass (no [n, T] arrays).

    Args:
        target: Measured series [Tr = ceil(T/stride)] (with ``channels``: [C, Tr], one row
            per channel), sample r at t = r stride dt, in the channel's unit (plant speed
            unit, [A] or [V]); must be finite.
        stride: Steps between target samples.
        channel: ``"speed"``, ``"i_q"`` or ``"u_q"`` (the voltage command u_k applied
            from t_k on, as :attr:`BatchOutput.u_q`); ignored when ``channels`` is given.
        channels: Several of :data:`CHANNELS` (each at most once), or None.
        weights: [C] finite weights >= 0, one per channel (of ``channel`` or ``channels``),
            default all 1.
        (others as :func:`closed_loop_batch`)

    Returns:
        float64[n]: trapezoid integral [unit^2 s] (weighted: [weight unit^2 s]); +inf where the row diverged.
    """
    names = (channel,) if channels is None else tuple(channels)
    bad = [c for c in names if c not in CHANNELS]
    if bad or not names or len(set(names)) != len(names):
        raise ParameterError(f"channel(s) {names!r}: each must be one of {', '.join(CHANNELS)}, "
                             "at least one, none twice")
    s = _stride(stride)
    if np.ndim(ref) != 1:
        raise ParameterError(f"ref must be a 1-D finite array with >= 1 sample, got shape {np.shape(ref)}")
    tr = (np.shape(ref)[0] + s - 1) // s
    t = np.asarray(target, dtype=np.float64)
    want = (tr,) if channels is None else (len(names), tr)
    if t.shape != want:
        raise ParameterError(f"target must have ceil(T/stride) = {tr} samples per channel (shape {want}), "
                             f"got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ParameterError("target has non-finite samples; drop or interpolate missing samples first")
    wv = np.ones(len(names)) if weights is None else np.atleast_1d(np.asarray(weights, dtype=np.float64))
    if wv.shape != (len(names),) or not np.all(np.isfinite(wv)) or np.any(wv < 0.0):
        raise ParameterError(f"weights must be {len(names)} finite numbers >= 0 (one per channel), got {weights!r}")
    tgt3 = np.zeros((3, tr))
    w3 = np.zeros(3)
    for name, row, wt in zip(names, t.reshape(len(names), tr), wv):
        j = CHANNELS.index(name)
        tgt3[j], w3[j] = row, wt
    _, cost, _, _ = _run(coeffs, gains, ref, dt, load, s, _MODE_TRACK, tgt3, w3, structure=structure)
    return cost


fopi_step = _fopi
"""Public name of the numba FOPI sample update (same discretization as the kernel);
used by twin.effects, twin.arm, twin.pmsm_dq and twin.standin inside their own loops."""


def n_threads() -> int:
    """Number of threads the parallel kernel uses."""
    return numba.get_num_threads()


__all__ = ["BatchOutput", "StepCost", "fopi_step", "closed_loop_batch", "closed_loop_record", "itae_batch",
           "step_cost_batch", "tracking_cost_batch", "zoh_matrices", "CHANNELS", "TAIL_FRACTION"]
