"""Speed-loop stability margins of the discrete loop the kernel runs (batched over gain sets).

The BATCHED evaluator of the margin constraints of Pareto and robust tuning (thousands of
gain sets per call). ``twin.frequency.analyze`` is the full analysis of ONE gain set (both
loops, crossovers, bandwidth, phase slope, declared structures; 17-84 ms per call, too slow
as a constraint on 10,000 candidates); the two are independent computations of the same
speed-loop margins and are checked against each other (tests/tuning/test_margins.py,
within 0.05 deg / 0.05 dB on the paper plant's Table 1 rows).

The loop (textbook cascade of :mod:`twin.kernel`, clamps inactive, i.e. the small-signal
loop). The plant state x_k = [i_k, w_k] obeys x_{k+1} = Phi x_k + Gamma u_k (exact ZOH,
``twin.kernel.zoh_matrices``), so u -> i and u -> w are

    P(z) = (z I - Phi)^-1 Gamma[:, 0]       (one sample of delay included).

Each FOPI is C(z) = kp + ki F(z), F the kernel's discrete s^-lam (Oustaloup sections +
Tustin, ``twin.fractional.integrator_coefficients``; at lam = 1 exactly the Tustin
integrator dt/2 (z + 1)/(z - 1)). Broken at the speed error, the open loop is

    L(z) = C_s(z) P_w(z) C_i(z) / (1 + C_i(z) P_i(z))    (dimensionless; rpm plants keep
                                                          their unit inside kp_s, b_m)

evaluated at z = exp(j w dt) on :data:`N_GRID` log-spaced w in [W_MIN, pi/dt] [rad/s].

Definitions (what the constraints use):
- stable: spectral radius of the closed-loop state matrix (plant 2 states + each FOPI's
  13 sections, previous error, previous v, integral) < 1. Unstable loops get NaN margins
  (never made-up numbers).
- phase margin [deg]: min over gain crossovers (|L| = 1, log-log interpolation between
  grid points) of 180 + arg L (arg wrapped to (-180, 180]); +inf without a crossover.
- gain margin [dB]: min over phase crossovers (arg L = -180 mod 360, unwrapped phase
  interpolated in log w, plus z = -1 when L(-1) < 0) of |20 log10 |L|| -- the gain
  change, up OR down, that makes the loop marginal; +inf without a phase crossover.
- Ms [-]: max over the grid of |1 / (1 + L)|.

Cost: the controller responses are computed once per gain set and the plant response
once per plant row, so an [n gain sets] x [m plants] call costs O((n + m) N_GRID) section
sums plus n m eigenvalue problems of size 2 + 2 (13 + 3).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from twin.errors import ParameterError
from twin.fractional import integrator_coefficients

W_MIN = 1e-2
"""Lowest frequency of the grid [rad/s] (two decades below the lowest default speed crossover)."""
N_GRID = 400
"""Grid points from W_MIN to the Nyquist frequency pi/dt (about 60 per decade at dt = 1e-4 s)."""


class Margins(NamedTuple):
    """Speed-loop margins, arrays [n] (NaN where the loop is unstable).

    Attributes:
        pm_deg: Phase margin [deg] (+inf: no gain crossover).
        gm_db: Gain margin [dB] (+inf: no phase crossover).
        ms: Peak sensitivity max |1/(1+L)| [-].
    """

    pm_deg: np.ndarray
    gm_db: np.ndarray
    ms: np.ndarray

    @property
    def stable(self) -> np.ndarray:
        """[n] bool: the closed loop is stable."""
        return np.isfinite(self.ms)


def _fopi_state_space(kp, ki, lam, dt):
    """Batched state space (A [n,s,s], B [n,s], C [n,s], D [n]) of the kernel's FOPI e -> u.

    State x = [y_1..y_M (sections), e_prev, v_prev, I] before a sample (``twin.kernel._fopi``).
    """
    d, al, be = integrator_coefficients(lam, dt)
    n, m = al.shape
    h = 0.5 * dt
    bs = be.sum(axis=1)
    s = m + 3
    A = np.zeros((n, s, s))
    idx = np.arange(m)
    A[:, idx, idx] = al
    A[:, :m, m] = be                       # y' = al y + be (e + e_prev)
    A[:, m + 1, :m] = al                   # v = al.y + bs e_prev + (d + bs) e
    A[:, m + 1, m] = bs
    A[:, m + 2, :m] = h * al               # I' = I + h (v_prev + v)
    A[:, m + 2, m] = h * bs
    A[:, m + 2, m + 1] = h
    A[:, m + 2, m + 2] = 1.0
    B = np.zeros((n, s))
    B[:, :m] = be
    B[:, m] = 1.0
    B[:, m + 1] = d + bs
    B[:, m + 2] = h * (d + bs)
    C = ki[:, None] * A[:, m + 2, :]       # u = kp e + ki I'
    D = kp + ki * h * (d + bs)
    return A, B, C, D


def _spectral_radius(coeffs, g, dt):
    """Closed-loop spectral radius [n] of gain rows g [n, 6] on plant rows coeffs [n, 8]."""
    from twin.kernel import zoh_matrices

    n = g.shape[0]
    uniq, inv = np.unique(coeffs, axis=0, return_inverse=True)
    zoh = [zoh_matrices(c, dt) for c in uniq]
    As, Bs, Cs, Ds = _fopi_state_space(g[:, 3], g[:, 4], g[:, 5], dt)
    Ai, Bi, Ci, Di = _fopi_state_space(g[:, 0], g[:, 1], g[:, 2], dt)
    ss, si = As.shape[1], Ai.shape[1]
    N = 2 + ss + si
    M = np.zeros((n, N, N))
    for r in range(n):
        phi, gam = zoh[int(inv.ravel()[r])]
        M[r, :2, :2] = phi
        M[r, :2, 2:2 + ss] = 0.0
        # e_s = -w; i_ref = Cs xs + Ds e_s; e_i = i_ref - i; u = Ci xi + Di e_i
        gu = gam[:, 0]
        # u = Di Cs xs - Di Ds w - Di i + Ci xi
        M[r, :2, 2:2 + ss] = np.outer(gu, Di[r] * Cs[r])
        M[r, :2, 2 + ss:] = np.outer(gu, Ci[r])
        M[r, :2, 0] += gu * (-Di[r])
        M[r, :2, 1] += gu * (-Di[r] * Ds[r])
    # speed FOPI: xs' = As xs + Bs (-w)
    M[:, 2:2 + ss, 2:2 + ss] = As
    M[:, 2:2 + ss, 1] = -Bs
    # current FOPI: xi' = Ai xi + Bi (Cs xs - Ds w - i)
    M[:, 2 + ss:, 2 + ss:] = Ai
    M[:, 2 + ss:, 2:2 + ss] = Bi[:, :, None] * Cs[:, None, :]
    M[:, 2 + ss:, 1] = -Bi * Ds[:, None]
    M[:, 2 + ss:, 0] = -Bi
    return np.max(np.abs(np.linalg.eigvals(M)), axis=1)


@njit(cache=True, parallel=True, fastmath=True)
def _sections(kp, ki, d, al, be, tust, zi):
    """kp + ki tust(z) (d + sum_j be_j (1 + z^-1) / (1 - al_j z^-1)) [n, G] (compiled loop).

    Real arithmetic: (1 + q) / (1 - a q) = (1 + q) conj(1 - a q) / |1 - a q|^2 with q = z^-1
    (all section poles a are real, |a| < 1, so the denominator never vanishes on |q| = 1).
    """
    n, m = al.shape
    G = zi.size
    out = np.empty((n, G), np.complex128)
    for r in prange(n):
        for k in range(G):
            qr = zi[k].real
            qi = zi[k].imag
            sr = d[r]
            si = 0.0
            for j in range(m):
                a = al[r, j]
                b = be[r, j]
                dr = 1.0 - a * qr
                di = -a * qi
                inv = b / (dr * dr + di * di)
                sr += ((1.0 + qr) * dr + qi * di) * inv
                si += (qi * dr - (1.0 + qr) * di) * inv
            t = tust[k]
            out[r, k] = kp[r] + ki[r] * (t * complex(sr, si))
    return out


def _controller_response(kp, ki, lam, dt, zi):
    """C(z) [n, G] of FOPI rows at z^-1 = zi [G] (section sums, no polynomial expansion)."""
    d, al, be = integrator_coefficients(lam, dt)
    if np.all(np.asarray(lam) == 1.0):   # integer PI: the sections are exactly zero (d = 1, beta = 0)
        al, be = np.zeros((len(d), 0)), np.zeros((len(d), 0))
    tust = 0.5 * dt * (1.0 + zi) / (1.0 - zi)
    return _sections(np.ascontiguousarray(kp, dtype=float), np.ascontiguousarray(ki, dtype=float),
                     np.ascontiguousarray(d, dtype=float), np.ascontiguousarray(al), np.ascontiguousarray(be),
                     tust, zi)


def _plant_response(coeffs, dt, z):
    """(P_i, P_w) [m, G] of plant rows coeffs [m, 8] at z [G]."""
    from twin.kernel import zoh_matrices

    m = coeffs.shape[0]
    Pi = np.empty((m, z.size), complex)
    Pw = np.empty((m, z.size), complex)
    for r in range(m):
        phi, gam = zoh_matrices(coeffs[r], dt)
        det = (z - phi[0, 0]) * (z - phi[1, 1]) - phi[0, 1] * phi[1, 0]
        Pi[r] = ((z - phi[1, 1]) * gam[0, 0] + phi[0, 1] * gam[1, 0]) / det
        Pw[r] = (phi[1, 0] * gam[0, 0] + (z - phi[0, 0]) * gam[1, 0]) / det
    return Pi, Pw


def _crossings(x: np.ndarray):
    """Rows, left indices and fractions where x [n, G] changes sign (x_k > 0 >= x_k+1 or reverse)."""
    s = x > 0
    r, k = np.nonzero(s[:, :-1] != s[:, 1:])
    x0, x1 = x[r, k], x[r, k + 1]
    return r, k, x0 / (x0 - x1)


def margins_from_response(L: np.ndarray, w: np.ndarray) -> Margins:
    """Margins (module docstring) of open-loop responses L [n, G] on the grid w [G] [rad/s].

    The last grid point is taken to be the Nyquist frequency (z = -1). Stability is NOT
    judged here (see :func:`loop_margins`).
    """
    n = L.shape[0]
    mag_db = 20.0 * np.log10(np.abs(L))
    ph = np.degrees(np.unwrap(np.angle(L), axis=1))
    pm = np.full(n, math.inf)
    r, k, f = _crossings(mag_db)
    if r.size:
        phc = ph[r, k] + f * (ph[r, k + 1] - ph[r, k])
        val = (phc + 180.0) % 360.0
        val = np.where(val > 180.0, val - 360.0, val)
        np.minimum.at(pm, r, val)
    gm = np.full(n, math.inf)
    q = (ph + 180.0) / 360.0                      # integer where arg L = -180 mod 360
    fl = np.floor(q)
    r, k = np.nonzero(fl[:, :-1] != fl[:, 1:])
    if r.size:
        level = np.maximum(fl[r, k], fl[r, k + 1])
        f = (level - q[r, k]) / (q[r, k + 1] - q[r, k])
        mc = mag_db[r, k] + f * (mag_db[r, k + 1] - mag_db[r, k])
        np.minimum.at(gm, r, np.abs(mc))
    nyq = L[:, -1]
    neg = nyq.real < 0
    gm[neg] = np.minimum(gm[neg], np.abs(mag_db[neg, -1]))
    ms = np.max(1.0 / np.abs(1.0 + L), axis=1)
    return Margins(pm, gm, ms)


def frequency_grid(dt: float, n: int = N_GRID) -> np.ndarray:
    """Log-spaced grid [n] from W_MIN to the Nyquist frequency pi/dt [rad/s] (both included)."""
    return np.geomspace(W_MIN, math.pi / dt, n)


def open_loop_response(coeffs, gains, dt: float, w: np.ndarray) -> np.ndarray:
    """Speed-loop open loop L [n, m, G] of gain rows [n, 6] on plant rows [m, 8] at w [G] [rad/s]."""
    zi = np.exp(-1j * w * dt)
    Cs = _controller_response(gains[:, 3], gains[:, 4], gains[:, 5], dt, zi)
    Ci = _controller_response(gains[:, 0], gains[:, 1], gains[:, 2], dt, zi)
    Pi, Pw = _plant_response(coeffs, dt, 1.0 / zi)
    return Cs[:, None, :] * Pw[None] * Ci[:, None, :] / (1.0 + Ci[:, None, :] * Pi[None])


def closed_loop_stable(coeffs, gains, dt: float = 1e-4) -> np.ndarray:
    """[n] bool: spectral radius of the closed loop < 1, gain rows [n, 6] on plant rows [n, 8]."""
    return _spectral_radius(np.atleast_2d(coeffs), np.atleast_2d(gains), dt) < 1.0


def response_margins(coeffs, gains, dt: float = 1e-4) -> Margins:
    """Margins [n, m] from the frequency response only (stability NOT checked: see loop_margins)."""
    g, c = np.atleast_2d(gains), np.atleast_2d(coeffs)
    w = frequency_grid(dt)
    L = open_loop_response(c, g, dt, w).reshape(g.shape[0] * c.shape[0], w.size)
    return Margins(*(a.reshape(g.shape[0], c.shape[0]) for a in margins_from_response(L, w)))


def loop_margins(plant, controller: str, gains, *, dt: float = 1e-4, coeffs=None) -> Margins:
    """Speed-loop (phase margin [deg], gain margin [dB], Ms [-]) of a batch of gain sets.

    Args:
        plant: A ``twin.plants.Plant`` (its coefficients), or None with ``coeffs``.
        controller: ``"pi"`` (lambdas must be 1) or ``"fopi"``.
        gains: Kernel gain rows [n, 6] ``[kp_i, ki_i, lam_i, kp_s, ki_s, lam_s]`` (or [6]).
        dt: Loop period [s].
        coeffs: Plant coefficient rows [m, 8] (e.g. an inertia sweep); the result is then
            [n, m] (default: the plant's one row, result [n]).

    Returns:
        :class:`Margins` with arrays [n] (or [n, m]); NaN where the loop is unstable.
    """
    if controller not in ("pi", "fopi"):
        raise ParameterError(f"controller {controller!r} unknown; valid options: pi, fopi")
    g = np.atleast_2d(np.asarray(gains, dtype=float))
    if g.ndim != 2 or g.shape[1] != 6:
        raise ParameterError(f"gains must be rows of 6 [kp_i, ki_i, lam_i, kp_s, ki_s, lam_s], got {g.shape}")
    if controller == "pi" and not np.all(g[:, [2, 5]] == 1.0):
        raise ParameterError("controller 'pi' needs lam_i = lam_s = 1; use 'fopi'")
    single = coeffs is None
    c = np.atleast_2d(plant.coeffs() if single else np.asarray(coeffs, dtype=float))
    n, m = g.shape[0], c.shape[0]
    mg = response_margins(c, g, dt)
    bad = ~closed_loop_stable(np.tile(c, (n, 1)), np.repeat(g, m, axis=0), dt).reshape(n, m)
    out = []
    for a in mg:
        a = a.copy()
        a[bad] = math.nan
        out.append(a.reshape(n) if single else a)
    return Margins(*out)


__all__ = ["Margins", "loop_margins", "response_margins", "closed_loop_stable", "margins_from_response", "open_loop_response", "frequency_grid",
           "W_MIN", "N_GRID"]
