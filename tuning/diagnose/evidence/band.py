"""The forward evidence band: a drive's true current rebuilt from its voltage, and the
band-passed motor position it predicts (output error).

Used where the command channel hides an effect of the load beyond the gear: the gear
compliance (``tuning.diagnose.evidence.flexibility``) and the play (``tuning.diagnose.evidence.play``). Why this channel
(docs/diagnosis.md):

1. the current MEASUREMENT noise: the drive's loop follows the measured current, so the
   true current (the torque) differs from both the measured one and the reference replay
   by the noise the loop reacts to. :func:`observed_current` rebuilds the true current from
   the logged voltage (the R-L equation, zero-order hold, exact discretization) and takes
   only its low-frequency part (below ``f_obs``) from the measured current;
2. encoder quantization in the ACCELERATION regressor (errors in variables): an inverse
   form fitted in a wide band prefers an inertia that falls with frequency on every
   effect-free log. Predicting the (band-passed) position from the torque
   (:class:`EvidenceBand`) puts that noise in the output, where least squares is unbiased.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy import signal

OBS_FRACTION = 0.1  # crossover of the rebuilt current to the measured one [fraction of the band's low edge]
MIN_PERIODS = 9  # each part spans >= 9 periods of the band's low edge (4.5 are its transients, dropped)


@njit(cache=True)
def _winding_current(u, w, i0, dt, R, L, Ke):
    """i[k+1] = a i[k] + b (u[k] - Ke w[k]): the R-L winding under a held voltage (exact)."""
    n = u.size
    out = np.empty(n)
    a = math.exp(-R * dt / L)
    b = (1.0 - a) / R
    i = i0
    for k in range(n):
        out[k] = i
        i = a * i + b * (u[k] - Ke * w[k])
    return out


def observed_current(pos: np.ndarray, i_q: np.ndarray, u_q: np.ndarray, dt: float, R: float, L: float,
                     ke: float, f_obs: float) -> np.ndarray:
    """The motor's true current [A]: from its voltage, from the measurement below ``f_obs``.

    A complementary pair: the R-L winding driven by the logged voltage (zero-order hold,
    exact discretization; no measurement noise, but R and Ke errors at low frequency)
    plus the measured current's difference to it, low-passed at ``f_obs`` (zero phase).

    Args:
        pos: Motor position [rad] (back-EMF speed: its difference over each sample,
            filtered at fs / 10 against encoder quantization; the first and last ~20
            samples carry the filter's edge).
        i_q: Measured current [A]. u_q: Commanded (= applied) voltage [V], held over each sample.
        dt: Sample time [s]. R [ohm], L [H], ke [V s/rad]: the winding.
        f_obs: Crossover [Hz] (0: the winding's current alone).
    """
    pf = signal.sosfiltfilt(signal.butter(4, 0.2, output="sos"), np.asarray(pos, dtype=float))
    w = np.empty_like(pf)
    w[:-1] = np.diff(pf) / dt  # mean speed over [t_k, t_k+1): what the held voltage works against
    w[-1] = w[-2]
    i_q = np.asarray(i_q, dtype=float)
    i_u = _winding_current(np.ascontiguousarray(u_q, dtype=float), w, float(i_q[0]), float(dt), float(R),
                           float(L), float(ke))
    if f_obs <= 0:
        return i_u
    return i_u + signal.sosfiltfilt(signal.butter(2, 2.0 * f_obs * dt, output="sos"), i_q - i_u)


class EvidenceBand:
    """One part (training or held-out) in the evidence band, ready for fast predictions.

    Position and torque are band-passed [f_lo, f_hi] (zero phase, both the same), decimated
    to 4 f_hi; the output-error weighting 1 / (s + a)^2 (a = 2 pi f_lo) turns the motion
    side into s (s + b) / (s + a)^2 theta (b = B / J: the viscous term) and the torque side
    into M(s) tau / (s + a)^2: both stable and causal, applied by FFT on zero-padded
    signals; the first 3 / a seconds (their start-up) are dropped.
    """

    def __init__(self, pos, tau, dt, f_lo, f_hi, b):
        self._hp = signal.butter(4, 2 * f_lo * dt, "highpass", output="sos")
        self._lp = signal.butter(4, min(2 * f_hi * dt, 0.95), output="sos")
        self._m = max(1, int(math.floor(1.0 / (4.0 * f_hi * dt) + 1e-3)))
        self._edge = int(math.ceil(2.0 / (f_lo * dt)))  # the band-pass's transients
        x = self._band(np.vstack([pos, tau]))
        self.dt = dt * self._m
        n = x.shape[1]
        self._a = a = 2 * math.pi * f_lo
        self.n, self.N = n, 1 << int(math.ceil(math.log2(n + 8.0 / (a * self.dt) + 16)))
        self.s = 2j * math.pi * np.fft.rfftfreq(self.N, self.dt)
        self.keep = slice(min(int(math.ceil(3.0 / (a * self.dt))), n // 2), n)
        self.tau_f = np.fft.rfft(x[1], self.N) / (self.s + a) ** 2
        y = np.fft.irfft(self.s * (self.s + b) / (self.s + a) ** 2 * np.fft.rfft(x[0], self.N), self.N)
        self.y = y[:n][self.keep]

    def _band(self, x: np.ndarray) -> np.ndarray:
        """Band-pass (zero phase), transients dropped, decimated: rows of x at the log rate."""
        x = signal.sosfiltfilt(self._lp, signal.sosfiltfilt(self._hp, x, axis=-1), axis=-1)
        return x[..., self._edge:x.shape[-1] - self._edge:self._m]

    def rigid_response(self, torque: np.ndarray) -> np.ndarray:
        """The rigid plant's predicted output per unit 1 / J for another torque [N m] at the log
        rate (same band, decimation and weighting as ``q(0, 0, 0)`` for the part's own torque)."""
        t = np.fft.rfft(self._band(np.asarray(torque, dtype=float)), self.N) / (self.s + self._a) ** 2
        return np.fft.irfft(t, self.N)[:self.n][self.keep]

    def q(self, f0: float, zeta: float, rho: float) -> np.ndarray:
        """Predicted output per unit 1 / J (rho = 0: the rigid model)."""
        if rho == 0.0:
            return np.fft.irfft(self.tau_f, self.N)[:self.n][self.keep]
        w = 2 * math.pi * f0
        s = self.s
        m = (s * s + 2 * zeta * w * s + w * w) / ((1 - rho) * s * s + 2 * zeta * w * s + w * w)
        return np.fft.irfft(m * self.tau_f, self.N)[:self.n][self.keep]
