"""Fractional-order integrator s^-lam: a discretized Oustaloup approximation and a
Grünwald–Letnikov reference.

Structure. For lam in (0, 2) we write s^-lam = s^-1 * s^mu with mu = 1 - lam in (-1, 1):
the integer integrator is kept exact (so integral action, i.e. zero steady-state error,
survives) and only s^mu is approximated. lam == 1 gives mu == 0, whose approximation is
exactly the identity, so a FOPI with lam = 1 *is* the integer PI to machine precision.

Oustaloup (order N, band [w_b, w_h]) in zero-pole-gain form::

    s^mu ~= K prod_{k=-N..N} (s + z_k) / (s + p_k),   K = w_h^mu,
    z_k = w_b (w_h/w_b)^((k + N + (1 - mu)/2) / (2N + 1)),
    p_k = w_b (w_h/w_b)^((k + N + (1 + mu)/2) / (2N + 1)).

It is never expanded into polynomials (that loses 80-100 dB at 10 kHz). Instead the
zero-pole form is split, in closed form, into its partial fractions (modal form, one
first-order section per pole)::

    s^mu ~= K + sum_k r_k / (s + p_k),   r_k = K prod_j (z_j - p_k) / prod_{j!=k} (p_j - p_k)

(for lam >= 1 the sum has no cancellation and matches the zero-pole product to ~1e-15;
for lam < 1 the direct term and the residues partly cancel below w_b, costing up to
(w_h/w_b)^mu ulps: <= 4e-9 relative as lam -> 0, far below the approximation error),
and each first-order section and the integrator are discretized by the bilinear
(Tustin) transform at the loop period dt::

    y_k[n] = alpha_k y_k[n-1] + beta_k (e[n] + e[n-1]),
        alpha_k = (1 - p_k dt/2)/(1 + p_k dt/2),  beta_k = r_k (dt/2)/(1 + p_k dt/2)
    v[n]   = K e[n] + sum_k y_k[n]                       (~ s^mu e)
    I[n]   = I[n-1] + (dt/2) (v[n] + v[n-1])             (~ s^-lam e)

The sections are independent (no serial chain), which is what lets the batched kernel
run them as one short vector loop. Every pole is real and in (0, w_h], so every section
is stable (|alpha_k| < 1) for any dt.

Band and order. Default w_b = 1e-3 rad/s, w_h = min(1e4 rad/s, 1/dt), N = 6
(13 sections over 7 decades). Why: the loops of interest cross over at 10-1000 rad/s
and the horizon is 0.5 s, whose slowest content (~1/0.5 s = 2 rad/s) sits three decades
above w_b; w_h = 1e4 rad/s is a third of the 10 kHz Nyquist frequency (pi/dt = 3.1e4
rad/s), so the Tustin warping is small where the approximation matters. Measured at
dt = 1e-4 s (tests): the phase stays within 0.5 deg of -90 lam deg and the slope within
0.1 dB/dec of -20 lam over [0.1, 100] rad/s (two decades inside the band); the unit-step
response follows (t + dt/2)^lam / Gamma(1 + lam) (the dt/2 is the Tustin half sample)
within 0.5 % for 0.03 s <= t <= 3 s and lam in [0.3, 1.8]. The error there comes from
the band edges, not the order (N = 8 changes it by < 1e-4), so more sections would only
cost time in the kernel.

Reference. :func:`gl_integral` is the Grünwald–Letnikov integral with FULL memory (no
short-memory truncation, which would remove the integral action).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.errors import ParameterError

W_LOW = 1e-3
"""Lower band edge of the Oustaloup approximation [rad/s]."""
W_HIGH = 1e4
"""Upper band edge [rad/s] (capped at 1/dt)."""
ORDER = 6
"""Oustaloup order N (2N + 1 first-order sections)."""
N_SECTIONS = 2 * ORDER + 1
GL_DIRECT_MAX = 20000
"""Longest input :func:`gl_integral` convolves directly; longer ones use FFT convolution."""


def _check_lam(lam: float, where: str = "lam") -> float:
    lam = float(lam)
    if not (0.0 < lam < 2.0):
        raise ParameterError(f"{where} = {lam!r} is outside the valid range (0, 2)")
    return lam


def band(dt: float, w_low: float = W_LOW, w_high: float = W_HIGH) -> tuple[float, float]:
    """The band [w_b, w_h] used at loop period ``dt`` [s] -> ([rad/s], [rad/s])."""
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ParameterError(f"dt = {dt!r} must be a finite positive time step [s]")
    w_h = min(float(w_high), 1.0 / dt)
    if not (0.0 < w_low < w_h):
        raise ParameterError(f"Oustaloup band [{w_low:g}, {w_h:g}] rad/s is empty; need 0 < w_low < w_high")
    return float(w_low), w_h


def oustaloup_zpk(mu, w_b: float, w_h: float, order: int = ORDER):
    """Oustaloup approximation of s^mu, mu in (-1, 1), in zero-pole-gain form.

    Args:
        mu: Order(s) of the operator [-], scalar or array of shape [n].
        w_b: Lower band edge [rad/s].
        w_h: Upper band edge [rad/s].
        order: N (2N + 1 zeros and poles).

    Returns:
        (z, p, K): corner frequencies of the zeros z[..., 2N+1] and poles p[..., 2N+1]
        [rad/s] (the factors are (s + z_k)/(s + p_k)) and gain K[...] [-].
    """
    mu = np.asarray(mu, dtype=np.float64)
    k = np.arange(-order, order + 1, dtype=np.float64)
    m = 2 * order + 1
    ratio = w_h / w_b
    z = w_b * ratio ** ((k + order + (1.0 - mu[..., None]) / 2.0) / m)
    p = w_b * ratio ** ((k + order + (1.0 + mu[..., None]) / 2.0) / m)
    return z, p, w_h ** mu


def oustaloup_modal(mu, w_b: float, w_h: float, order: int = ORDER):
    """Partial-fraction (modal) form of :func:`oustaloup_zpk`: s^mu ~= K + sum r_k/(s + p_k).

    Residues are computed from the zeros and poles by products (no polynomial
    expansion), so each is accurate to a few ulps.

    Returns:
        (K[...], r[..., 2N+1], p[..., 2N+1]) with r in [rad/s], p in [rad/s].
    """
    z, p, K = oustaloup_zpk(mu, w_b, w_h, order)
    num = np.prod(z[..., None, :] - p[..., :, None], axis=-1)          # prod_j (z_j - p_k)
    diff = p[..., None, :] - p[..., :, None]                             # p_j - p_k
    m = p.shape[-1]
    diff[..., np.arange(m), np.arange(m)] = 1.0
    r = K[..., None] * num / np.prod(diff, axis=-1)
    return K, r, p


def integrator_coefficients(lam, dt: float, *, w_low: float = W_LOW, w_high: float = W_HIGH,
                            order: int = ORDER):
    """Discrete section coefficients of s^-lam (the arrays the numba kernel consumes).

    Args:
        lam: Integration order(s) in (0, 2), scalar or array [n].
        dt: Loop period [s].
        w_low, w_high: Band (see :func:`band`) [rad/s].
        order: Oustaloup order N.

    Returns:
        (d[...], alpha[..., 2N+1], beta[..., 2N+1]): direct gain K of s^mu, Tustin pole
        factors and input gains of the sections (see module docstring). For lam == 1
        exactly: d = 1, beta = 0 (the identity).
    """
    lam = np.asarray(lam, dtype=np.float64)
    if not np.all((lam > 0.0) & (lam < 2.0)):
        bad = lam[~((lam > 0.0) & (lam < 2.0))].ravel()[0]
        raise ParameterError(f"lambda = {bad!r} is outside the valid range (0, 2)")
    w_b, w_h = band(dt, w_low, w_high)
    K, r, p = oustaloup_modal(1.0 - lam, w_b, w_h, order)
    h = 0.5 * dt
    alpha = (1.0 - p * h) / (1.0 + p * h)
    beta = r * h / (1.0 + p * h)
    return K, alpha, beta


def discrete_frequency_response(lam: float, dt: float, w, **band_kw) -> np.ndarray:
    """Frequency response of the discrete s^-lam at angular frequencies ``w`` [rad/s].

    Evaluates the section form at z = exp(j w dt) (no polynomial expansion).
    """
    d, alpha, beta = integrator_coefficients(lam, dt, **band_kw)
    zi = np.exp(-1j * np.asarray(w, dtype=np.float64) * dt)[..., None]
    smu = d + np.sum(beta * (1.0 + zi) / (1.0 - alpha * zi), axis=-1)
    return (0.5 * dt * (1.0 + zi[..., 0]) / (1.0 - zi[..., 0])) * smu


class FractionalIntegrator:
    """Per-sample discrete s^-lam (Oustaloup + Tustin, see module docstring).

    Pure Python: the slow reference for the kernel, same arithmetic.

    Args:
        lam: Integration order in (0, 2).
        dt: Loop period [s].
    """

    def __init__(self, lam: float, dt: float, **band_kw) -> None:
        self.lam = _check_lam(lam)
        self.dt = float(dt)
        d, alpha, beta = integrator_coefficients(self.lam, self.dt, **band_kw)
        self.d, self.alpha, self.beta = float(d), alpha.copy(), beta.copy()
        self.beta_sum = float(np.sum(self.beta))
        self.reset()

    def reset(self) -> None:
        """Zero all states."""
        self.y = np.zeros_like(self.alpha)
        self.e_prev = 0.0
        self.v_prev = 0.0
        self.value = 0.0

    def predict(self, e: float) -> tuple[float, float]:
        """(I[n], v[n]) for input ``e`` without changing the state."""
        v = self._v(e)
        return self.value + 0.5 * self.dt * (v + self.v_prev), v

    def _v(self, e: float) -> float:
        # sum_j y_j[n] = sum_j alpha_j y_j[n-1] + (sum_j beta_j)(e[n] + e[n-1]) (kernel's order)
        return self.d * e + (float(np.dot(self.alpha, self.y)) + self.beta_sum * (e + self.e_prev))

    def step(self, e: float, *, integrate: bool = True) -> float:
        """Advance one sample with input ``e``; return I[n] (~ (s^-lam e)(t_n)).

        Args:
            e: Input sample.
            integrate: False freezes the integrator (anti-windup); the s^mu sections
                still advance (they are a bounded filter, not an accumulator).
        """
        v = self._v(e)
        self.y = self.alpha * self.y + self.beta * (e + self.e_prev)
        if integrate:
            self.value = self.value + 0.5 * self.dt * (v + self.v_prev)
        self.e_prev, self.v_prev = e, v
        return self.value


def gl_weights(lam: float, n: int) -> np.ndarray:
    """Grünwald–Letnikov weights of the integral of order lam: coefficients of (1 - z)^-lam.

    w_0 = 1, w_j = w_{j-1} (j - 1 + lam) / j.

    Args:
        lam: Integration order [-] (> 0).
        n: Number of weights.
    """
    if not lam > 0.0:
        raise ParameterError(f"lam = {lam!r} must be > 0 for a fractional integral")
    j = np.arange(1, n, dtype=np.float64)
    return np.concatenate(([1.0], np.cumprod((j - 1.0 + lam) / j)))


def gl_integral(x, dt: float, lam: float) -> np.ndarray:
    """Grünwald–Letnikov fractional integral of order lam of samples x, full memory.

    I[n] = dt^lam sum_{j=0..n} w_j x[n-j]  (first-order accurate in dt).

    Args:
        x: Samples x[n] = x(n dt).
        dt: Sample period [s].
        lam: Integration order [-] (> 0).
    """
    x = np.asarray(x, dtype=np.float64)
    w = gl_weights(lam, x.size)
    if x.size <= GL_DIRECT_MAX:
        conv = np.convolve(w, x)[: x.size]
    else:
        from scipy.signal import fftconvolve

        conv = fftconvolve(w, x)[: x.size]
    return dt**lam * conv


class GLIntegrator:
    """Per-sample Grünwald–Letnikov integral of order lam, full memory (reference only).

    Args:
        lam: Integration order in (0, 2).
        dt: Sample period [s].
        n_max: Longest run it must support [samples].
    """

    def __init__(self, lam: float, dt: float, n_max: int) -> None:
        self.lam = _check_lam(lam)
        self.dt = float(dt)
        self.scale = self.dt**self.lam
        self.w = gl_weights(self.lam, int(n_max))
        self.reset()

    def reset(self) -> None:
        """Forget the history (state as at t = 0)."""
        self.hist = np.zeros(self.w.size)
        self.n = 0
        self.value = 0.0

    def predict(self, e: float) -> float:
        """The output for input ``e`` now, without storing it in the history."""
        n = self.n
        past = float(np.dot(self.w[1 : n + 1], self.hist[n - 1 :: -1][:n])) if n else 0.0
        return self.scale * (e + past)

    def step(self, e: float, *, integrate: bool = True) -> float:
        """Advance one sample; ``integrate=False`` records a zero input (frozen accumulation)."""
        x = e if integrate else 0.0
        self.value = self.predict(x)
        self.hist[self.n] = x
        self.n += 1
        return self.value


__all__ = [
    "W_LOW", "W_HIGH", "ORDER", "N_SECTIONS", "band", "oustaloup_zpk", "oustaloup_modal",
    "integrator_coefficients", "discrete_frequency_response", "FractionalIntegrator",
    "gl_weights", "gl_integral", "GLIntegrator",
]
