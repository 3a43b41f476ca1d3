"""Frequency response and stability margins of the discrete cascade the kernel runs.

The loop is the cascade of :mod:`twin.kernel`, linear (the clamps and the anti-windup
are inactive in small-signal operation). Textbook cascade, both loops at the period dt:

* the FOPI ``C(z) = kp + ki F(z)``, F the discrete s^-lam of :mod:`twin.fractional`
  (Tustin integrator x Tustin-discretized Oustaloup sections of s^(1-lam); F is the
  integer Tustin integrator (dt/2)(z+1)/(z-1) for lam = 1), exactly the arithmetic of
  ``twin.kernel.fopi_step``;
* the plant as the kernel steps it: the exact zero-order-hold discretization
  ``x[k+1] = Phi x[k] + Gamma u[k]`` of the coupled 2x2 system (x = [i, w],
  :func:`twin.kernel.zoh_matrices`), so the sample-and-hold is in ``P(z) = (zI - Phi)^-1 Gamma``;
* no computation delay: u[k] is computed from the samples i[k], w[k] and held over
  [t_k, t_k+1) (the kernel's timing), so nothing beyond the hold's own half-sample lag.

Loops (z = exp(j w dt), w in [rad/s]):

* current loop: ``L_i = C_i P_iu``, P_iu the electrical path u -> i (on a physical plant
  it includes the back-EMF through the mechanics; the speed loop is open);
* speed loop: ``L_s = C_s G_wi``, ``G_wi = P_wu C_i / (1 + C_i P_iu)`` the closed current loop
  times the mechanical path (i_ref -> w). For the rpm plants (``paper``, ``paper-matched``)
  C_s is in A/rpm and G_wi in rpm/A: L_s is dimensionless as it must be.

A declared structure (:mod:`twin.structure`, as :mod:`twin.kernel_structure` runs it) is
modelled in state space (:class:`Timing`, :func:`_fast_step`, :func:`_lifted`): the
voltage delayed by nd samples, the back-EMF feed-forward ke x (speed estimate), the
speed loop every ks samples analysed at its own rate ks dt by lifting (the current
loop's sample to the power ks with i_ref and the estimate held), the speed estimate as
measured, difference of the trapezoid position over ks dt, or its first-order low-pass.
Encoder quantization, the integrator clamp and the inverter limit are left out (noted).
The speed loop's open loop is then C_s x (i_ref -> estimate), evaluated at
z = exp(j w ks dt); its closed loop (bandwidth) is reference -> true speed.

Quantities (:class:`LoopMargins`), on the grid ``W_MIN`` .. pi/dt (Nyquist), crossings
refined by Brent's method on the exact response:

* ``stable``: every closed-loop pole (eigenvalue of the closed loop's state-space
  matrix, current loop: plant + C_i; speed loop: the whole cascade) inside the unit
  circle, |z| < 1 - ``POLE_TOL``;
* gain margin [dB] = -20 log10 |L| at the phase crossover (Im L = 0, Re L < 0; the
  Nyquist frequency counts when L(-1) < 0), phase margin [deg] = 180 + arg L at the gain
  crossover (|L| = 1), both as python-control chooses among several crossings: the gain
  margin nearest 0 dB and the phase margin nearest 0 deg (the worst ones);
* ms = max |1/(1 + L)| (peak sensitivity), bandwidth = the lowest w where the closed loop
  |L/(1+L)| falls 3 dB below its value at ``W_MIN``; phase slope = d arg L / d log10 w at
  the gain crossover [deg/decade] (central difference over +-1e-4 decade).

Where a quantity does not exist it is None with the reason in ``notes``; an unstable
loop has every quantity None (no margins are made up) and ``stable = False``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from twin.errors import ParameterError
from twin.fractional import W_LOW, integrator_coefficients
from twin.params import CascadeGains, FOPIGains
from twin.plant_model import Plant

W_MIN = W_LOW
"""Lowest analysed frequency [rad/s]: the Oustaloup band's lower edge (1e-3 rad/s)."""
POINTS_PER_DECADE = 200
"""Grid density of the crossing search [points/decade]."""
POLE_TOL = 1e-12
"""A closed-loop pole counts as stable when |z| < 1 - POLE_TOL (eigenvalue round-off is ~1e-15 |A|)."""
SLOPE_STEP_DECADES = 1e-4
"""Half-width of the central difference of the phase slope [decades]."""


# ----------------------------------------------------------------------------- state space
def fopi_state_space(g: FOPIGains, dt: float):
    """State-space (A, B, C, D) of the kernel's discrete FOPI, error e[n] -> output u[n].

    State (values of the previous sample): the Oustaloup sections y[m], e[n-1], v[n-1],
    I[n-1]; the update is ``twin.kernel.fopi_step`` without the clamp. For lam = 1 the
    sections are dropped (the kernel drops them too; their coefficients are exactly 0).
    For ki = 0 the integrator feeds nothing: the controller is the static gain kp (no
    states, so no unobservable pole at z = 1 counts against stability).

    Args:
        g: kp, ki, lam of the loop.
        dt: Loop period [s].
    """
    if g.ki == 0.0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[g.kp]])
    d, al, be = integrator_coefficients(g.lam, dt)
    d = float(d)
    if g.lam == 1.0:
        al, be = np.zeros(0), np.zeros(0)
    m = al.size
    s = float(np.sum(be))
    h = 0.5 * dt
    n = m + 3
    a = np.zeros((n, n))
    b = np.zeros(n)
    ie, iv, ii = m, m + 1, m + 2
    a[:m, :m] = np.diag(al)
    a[:m, ie] = be
    b[:m] = be
    b[ie] = 1.0                                  # e[n] becomes e_prev
    a[iv, :m] = al                               # v[n] = d e + sum al y + S (e + e_prev)
    a[iv, ie] = s
    b[iv] = d + s
    a[ii, :] = h * a[iv, :]                      # I[n] = I + h (v[n] + v_prev)
    a[ii, iv] += h
    a[ii, ii] = 1.0
    b[ii] = h * b[iv]
    c = g.ki * a[ii, :]                          # u = kp e + ki I[n]
    dd = g.kp + g.ki * b[ii]
    return a, b[:, None], c[None, :], np.array([[dd]])


@dataclass(frozen=True)
class Timing:
    """The linear part of a declared drive structure (:mod:`twin.structure`), as the kernel runs it.

    Attributes:
        ke: Back-EMF feed-forward gain [V/(speed unit)] (0 = none).
        est: Speed estimate: 0 measured, 1 difference, 2 filtered difference.
        a_lp: Low-pass factor of the filtered difference at the speed-loop rate [-].
        ks: Speed loop every ks current-loop samples.
        nd: Voltage delay [whole current-loop samples].
        notes: What of the structure the linear model leaves out (quantization, clamps).
    """

    ke: float = 0.0
    est: int = 0
    a_lp: float = 1.0
    ks: int = 1
    nd: int = 0
    notes: tuple[str, ...] = ()

    @classmethod
    def from_vector(cls, sv, plant: Plant, dt: float) -> "Timing":
        """From the kernel's structure vector float64[8] (``DriveStructure.vector``), as ``_unpack`` reads it."""
        from twin.structure import (S_DELAY, S_EST_COUNTS, S_EST_LOWPASS, S_EST_METHOD, S_FF_KE, S_I_INT_LIMIT,
                                    S_SPEED_DIV, S_U_MAX)

        sv = np.asarray(sv, dtype=np.float64)
        ke = plant.c_emf / plant.b_e if math.isnan(sv[S_FF_KE]) else float(sv[S_FF_KE])
        est, ks = int(sv[S_EST_METHOD]), int(sv[S_SPEED_DIV])
        a_lp = 1.0 - math.exp(-2.0 * math.pi * sv[S_EST_LOWPASS] * dt * ks) if est == 2 else 1.0
        notes = []
        if sv[S_EST_COUNTS] > 0:
            notes.append(f"encoder quantization ({sv[S_EST_COUNTS]:g} counts) is not in the linear model")
        if math.isfinite(sv[S_I_INT_LIMIT]) or math.isfinite(sv[S_U_MAX]):
            notes.append("the integrator clamp and the inverter limit are not in the linear model (small signal)")
        return cls(ke, est, a_lp, ks, int(sv[S_DELAY]), tuple(notes))

    def as_dict(self) -> dict:
        """JSON-able: speed-loop divider, voltage delay [samples], estimate, feed-forward gain, notes."""
        return {"speed_loop_divider": self.ks, "voltage_delay_samples": self.nd,
                "speed_estimate": ("measured", "difference", "filtered_difference")[self.est],
                "feedforward_ke": self.ke, "notes": list(self.notes)}

    @property
    def ff_in_current_loop(self) -> bool:
        """The feed-forward follows w every current-loop sample (measured speed, ks = 1)."""
        return self.ke != 0.0 and self.est == 0 and self.ks == 1


TEXTBOOK_TIMING = Timing()


def _plant_matrices(plant: Plant, dt: float):
    from twin.kernel import zoh_matrices

    phi, gam = zoh_matrices(np.asarray(plant.coeffs(), dtype=np.float64), float(dt))
    return np.asarray(phi), np.asarray(gam)[:, :1]      # input u only (load torque zero)


def _close(ag, bg, cg, ac, bc, cc, dc):
    """A of the unity negative feedback of plant (ag, bg, cg; no feedthrough) and controller."""
    return np.block([[ag - bg @ dc @ cg, bg @ cc], [-bc @ cg, ac]])


def _fast_step(plant: Plant, gains: CascadeGains, dt: float, tm: Timing):
    """One current-loop sample as x_f+ = F x_f + G [i_ref, w_fb] (i_ref, w_fb held by the speed loop).

    x_f = [i, w, C_i states, the nd delayed voltages (newest first), dtheta]; as the
    structured kernel row: u = C_i(i_ref - i) + ke w_fb, applied nd samples later through
    the ZOH plant, dtheta += dt/2 (w + w+) (the trapezoid position since the last speed-loop
    sample: what the speed estimate differences; the last state, so it can be dropped).

    Returns:
        (F, G, index): index maps "i", "w", "dtheta" to their positions in x_f.
    """
    phi, gam = _plant_matrices(plant, dt)
    ac, bc, cc, dc = fopi_state_space(gains.current, dt)
    nc, nd = ac.shape[0], tm.nd
    nf = 2 + nc + nd + 1
    ic, idl, ith = 2, 2 + nc, 2 + nc + nd
    zi, zw = nf, nf + 1                                  # input columns of [x_f, i_ref, w_fb]

    def unit(k):
        r = np.zeros(nf + 2)
        r[k] = 1.0
        return r

    e_i = unit(zi) - unit(0)
    u = np.zeros(nf + 2)
    u[ic:ic + nc] = cc[0]
    u += dc[0, 0] * e_i + tm.ke * unit(zw)
    u_app = unit(idl + nd - 1) if nd else u
    t = np.zeros((nf, nf + 2))
    t[0:2] = phi @ np.vstack([unit(0), unit(1)]) + gam @ u_app[None, :]
    t[ic:ic + nc] = np.hstack([np.zeros((nc, 2)), ac, np.zeros((nc, nf - 2 - nc + 2))]) + bc @ e_i[None, :]
    if nd:
        t[idl] = u
        for k in range(1, nd):
            t[idl + k] = unit(idl + k - 1)
    t[ith] = unit(ith) + 0.5 * dt * (unit(1) + t[1])
    return t[:, :nf], t[:, nf:], {"i": 0, "w": 1, "dtheta": ith}


def _lifted(f, g, index, tm: Timing, dt: float):
    """The speed loop's plant at its own rate: i_ref -> speed estimate w_fb over ks current-loop samples.

    X = [x_f, w_f (filtered difference only)]; at a speed-loop sample w_fb = M X (w; or
    dtheta / (ks dt); or the low-pass of that), then dtheta restarts from 0 and ks
    current-loop samples run with i_ref and w_fb held: X+ = A X + B i_ref; Cw X = w.

    Returns:
        (A, B, M, Cw).
    """
    nf, ks = f.shape[0], tm.ks
    restart = np.eye(nf)
    restart[index["dtheta"], index["dtheta"]] = 0.0
    fk = np.linalg.matrix_power(f, ks) @ restart
    acc = np.zeros_like(f)
    p = np.eye(nf)
    for _ in range(ks):
        acc += p
        p = p @ f
    sg = acc @ g                                      # held inputs over ks samples
    n = nf + (1 if tm.est == 2 else 0)
    cw = _unit(n, index["w"])
    diff = _unit(n, index["dtheta"]) / (ks * dt)
    m = cw if tm.est == 0 else diff if tm.est == 1 else (1.0 - tm.a_lp) * _unit(n, nf) + tm.a_lp * diff
    a = np.zeros((n, n))
    a[:nf, :nf] = fk
    a[:nf] += np.outer(sg[:, 1], m)                   # the feed-forward uses the held estimate
    if tm.est == 2:
        a[nf] = m                                     # w_f becomes this sample's estimate
    b = np.zeros((n, 1))
    b[:nf, 0] = sg[:, 0]
    return a, b, m[None, :], cw[None, :]


def _unit(n, k):
    r = np.zeros(n)
    r[k] = 1.0
    return r


# ----------------------------------------------------------------------------- responses
def _ss_response(a, b, c, d, dt, w):
    """c (zI - a)^-1 b + d at z = exp(j w dt) (SISO; ``d`` a 1x1 array or 0)."""
    z = np.exp(1j * np.asarray(w, dtype=np.float64) * dt)
    n = a.shape[0]
    dd = complex(np.asarray(d).reshape(-1)[0]) if np.size(d) else 0.0
    if n == 0:
        return np.full(z.shape, dd)
    m = z[:, None, None] * np.eye(n)[None] - a[None]
    x = np.linalg.solve(m, np.broadcast_to(b, (z.size, n, 1)).astype(complex))
    return (c @ x)[:, 0, 0] + dd


def _plant_response(phi, gam, dt, w):
    """(P_iu, P_wu)(exp(j w dt)) of the ZOH plant: (zI - Phi)^-1 Gamma, closed form of a 2x2."""
    z = np.exp(1j * np.asarray(w, dtype=np.float64) * dt)
    a11, a12, a21, a22 = z - phi[0, 0], -phi[0, 1], -phi[1, 0], z - phi[1, 1]
    det = a11 * a22 - a12 * a21
    g0, g1 = gam[0, 0], gam[1, 0]
    return (a22 * g0 - a12 * g1) / det, (-a21 * g0 + a11 * g1) / det


class Loops:
    """The frequency responses of both loops of one plant / gain set (callables of w [rad/s]).

    Args:
        plant, gains: What is analysed.
        dt: Current-loop period [s].
        timing: The declared structure's linear part (default: the textbook cascade).

    Attributes:
        dt_speed: Speed-loop period ks dt [s].
    """

    def __init__(self, plant: Plant, gains: CascadeGains, dt: float, timing: Timing = TEXTBOOK_TIMING) -> None:
        self.plant, self.gains, self.dt, self.timing = plant, gains, float(dt), timing
        self.dt_speed = self.dt * timing.ks
        self._phi, self._gam = _plant_matrices(plant, dt)
        self._ci = fopi_state_space(gains.current, dt)
        self._cs = fopi_state_space(gains.speed, self.dt_speed)
        self._f, self._g, self._idx = _fast_step(plant, gains, dt, timing)
        self._a, self._b, self._m, self._cw = _lifted(self._f, self._g, self._idx, timing, dt)

    def current_open(self, w) -> np.ndarray:
        """L_i = C_i z^-nd P_iu [-] (V/A x A/V); with a per-sample feed-forward ke w: / (1 - ke z^-nd P_wu)."""
        w = np.atleast_1d(np.asarray(w, dtype=np.float64))
        p_iu, p_wu = _plant_response(self._phi, self._gam, self.dt, w)
        delay = np.exp(-1j * w * self.dt * self.timing.nd)
        li = _ss_response(*self._ci, self.dt, w) * delay * p_iu
        if self.timing.ff_in_current_loop:
            li = li / (1.0 - self.timing.ke * delay * p_wu)
        return li

    def inner(self, w) -> np.ndarray:
        """i_ref -> speed estimate at the speed-loop rate, current loop closed [speed unit/A]."""
        return _ss_response(self._a, self._b, self._m, 0.0, self.dt_speed, w)

    def speed_open(self, w) -> np.ndarray:
        """L_s = C_s x inner [-] (A/speed unit x speed unit/A), at the speed-loop rate."""
        w = np.atleast_1d(np.asarray(w, dtype=np.float64))
        return _ss_response(*self._cs, self.dt_speed, w) * self.inner(w)

    def speed_closed(self, w) -> np.ndarray:
        """Reference -> true speed w at the speed-loop samples (= L_s/(1+L_s) for a measured speed)."""
        w = np.atleast_1d(np.asarray(w, dtype=np.float64))
        cs = _ss_response(*self._cs, self.dt_speed, w)
        g_w = _ss_response(self._a, self._b, self._cw, 0.0, self.dt_speed, w)
        return cs * g_w / (1.0 + self.speed_open(w))

    def current_closed(self, w) -> np.ndarray:
        """i_ref -> i with the speed loop open: L_i/(1+L_i)."""
        li = self.current_open(w)
        return li / (1.0 + li)

    def closed_loop_matrices(self):
        """(A_current, A_cascade): state matrices of the closed current loop (current-loop rate) and of
        the closed cascade (speed-loop rate); their eigenvalues are the closed-loop poles."""
        k = self._idx["dtheta"]                       # the position increment feeds nothing back here
        a_cur = self._f[:k, :k].copy()
        if self.timing.ff_in_current_loop:
            a_cur[:, self._idx["w"]] += self._g[:k, 1]
        as_, bs, cs, ds = self._cs
        return a_cur, _close(self._a, self._b, self._m, as_, bs, cs, ds)


LOOPS = ("speed", "current")


# ----------------------------------------------------------------------------- margins
@dataclass
class LoopMargins:
    """Stability and margins of one loop (None where a quantity does not exist; see ``notes``).

    Attributes:
        stable: Every closed-loop pole strictly inside the unit circle.
        spectral_radius: Largest closed-loop pole modulus |z| [-].
        gain_margin_db: Gain margin [dB] (worst phase crossover).
        phase_margin_deg: Phase margin [deg] (worst gain crossover).
        gain_crossover_rad_s: Where |L| = 1 [rad/s].
        phase_crossover_rad_s: Where arg L = -180 deg [rad/s].
        ms: Peak sensitivity max |1/(1+L)| [-].
        bandwidth_rad_s: -3 dB frequency of the closed loop [rad/s].
        phase_slope_deg_per_decade: d arg L / d log10 w at the gain crossover [deg/decade].
        dt: Loop period [s]; nyquist_rad_s = pi/dt.
        notes: Why a quantity is None, and other remarks.
    """

    stable: bool
    spectral_radius: float
    gain_margin_db: float | None = None
    phase_margin_deg: float | None = None
    gain_crossover_rad_s: float | None = None
    phase_crossover_rad_s: float | None = None
    ms: float | None = None
    bandwidth_rad_s: float | None = None
    phase_slope_deg_per_decade: float | None = None
    dt: float = 0.0
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        """JSON-able dict (the loop block of ``analysis/1``)."""
        return {"stable": self.stable, "gain_margin_db": self.gain_margin_db,
                "phase_margin_deg": self.phase_margin_deg, "gain_crossover_rad_s": self.gain_crossover_rad_s,
                "phase_crossover_rad_s": self.phase_crossover_rad_s, "ms": self.ms,
                "bandwidth_rad_s": self.bandwidth_rad_s,
                "phase_slope_deg_per_decade": self.phase_slope_deg_per_decade,
                "spectral_radius": self.spectral_radius, "dt": self.dt, "nyquist_rad_s": math.pi / self.dt,
                "notes": list(self.notes)}


def frequency_grid(dt: float, w_min: float = W_MIN, per_decade: int = POINTS_PER_DECADE) -> np.ndarray:
    """Log grid from ``w_min`` to the Nyquist frequency pi/dt (both included) [rad/s]."""
    w_ny = math.pi / dt
    n = max(2, int(math.ceil(per_decade * math.log10(w_ny / w_min))) + 1)
    return np.logspace(math.log10(w_min), math.log10(w_ny), n)


def _brent(f, a: float, b: float) -> float:
    from scipy.optimize import brentq

    x = brentq(lambda v: float(np.real(np.ravel(f(np.array([math.exp(v)])))[0])), math.log(a), math.log(b),
               xtol=1e-13, rtol=1e-14)
    return math.exp(float(x))


def _crossings(open_loop, w: np.ndarray, lw: np.ndarray):
    """(gain crossovers, phase crossovers) [rad/s] of L on grid w with values lw."""
    mag = np.log(np.abs(lw))
    gc = [_brent(lambda x: np.log(np.abs(open_loop(x)[0])), w[k], w[k + 1])
          for k in np.nonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))[0]]
    im = lw.imag[:-1]                         # Im L(z = -1) is 0 up to round-off: the Nyquist point apart
    pc = []
    for k in np.nonzero((np.sign(im[:-1]) != np.sign(im[1:])) & (im[:-1] != 0.0))[0]:
        x = _brent(lambda v: open_loop(v)[0].imag, w[k], w[k + 1])
        if open_loop(x)[0].real < 0.0:
            pc.append(x)
    if lw[-1].real < 0.0:
        pc.append(float(w[-1]))               # L(z = -1) is real: a crossover at the Nyquist frequency
    return gc, pc


def margins(open_loop, a_closed: np.ndarray, dt: float, *, closed=None, w_min: float = W_MIN,
            open_loop_unstable: str | None = None) -> LoopMargins:
    """Margins of one loop from its open-loop response and its closed-loop state matrix.

    Args:
        open_loop: Callable w [rad/s] (array) -> L(exp(j w dt)) (complex array).
        a_closed: Closed-loop state matrix (its eigenvalues are the closed-loop poles).
        dt: Loop period [s].
        w_min: Lowest analysed frequency [rad/s].
        closed: Callable w -> the closed loop's response for the bandwidth (default L/(1+L)).
        open_loop_unstable: Why the open loop has unstable poles (then no margins), or None.
    """
    rho = float(np.max(np.abs(np.linalg.eigvals(a_closed))))
    res = LoopMargins(stable=bool(rho < 1.0 - POLE_TOL), spectral_radius=rho, dt=float(dt))
    if not res.stable:
        res.notes.append(f"closed loop unstable: a closed-loop pole at |z| = {rho:.6g} >= 1; "
                         "no margins (they are defined for a stable loop only)")
        return res
    if open_loop_unstable:
        res.notes.append(open_loop_unstable)
        return res
    w = frequency_grid(dt, w_min)
    lw = open_loop(w)
    if not np.all(np.isfinite(lw)):
        res.notes.append("the open loop has a pole on the unit circle inside the grid; margins not computed")
        return res
    gc, pc = _crossings(open_loop, w, lw)
    if pc:
        gms = [-20.0 * math.log10(abs(open_loop(x)[0])) for x in pc]
        k = int(np.argmin(np.abs(gms)))
        res.gain_margin_db, res.phase_crossover_rad_s = gms[k], pc[k]
    else:
        res.notes.append(f"no phase crossover between {w_min:g} rad/s and the Nyquist frequency "
                         f"{math.pi / dt:.6g} rad/s: gain margin infinite (null)")
    if gc:
        pms = [float(np.remainder(np.angle(open_loop(x)[0], deg=True), 360.0) - 180.0) for x in gc]
        k = int(np.argmin(np.abs(pms)))
        res.phase_margin_deg, res.gain_crossover_rad_s = pms[k], gc[k]
        x, h = gc[k], 10.0 ** SLOPE_STEP_DECADES
        ratio = open_loop(np.array([x * h]))[0] / open_loop(np.array([x / h]))[0]
        res.phase_slope_deg_per_decade = float(np.angle(ratio, deg=True) / (2.0 * SLOPE_STEP_DECADES))
    else:
        res.notes.append("no gain crossover (|L| never crosses 1 in the analysed band): "
                         "phase margin, gain crossover and phase slope null")
    s = np.abs(1.0 / (1.0 + lw))
    res.ms = _peak(lambda x: abs(1.0 / (1.0 + open_loop(np.array([x]))[0])), w, s)
    if closed is None:
        def closed(x):
            lx = open_loop(x)
            return lx / (1.0 + lx)
    t = np.abs(closed(w))
    level = t[0] / math.sqrt(2.0)
    below = np.nonzero(t < level)[0]
    if below.size and below[0] > 0:
        k = int(below[0])
        res.bandwidth_rad_s = _brent(lambda x: np.abs(closed(x)) - level, w[k - 1], w[k])
        back = np.nonzero(t[k:] >= level)[0]
        if back.size:
            res.notes.append(f"the closed loop dips below -3 dB at {res.bandwidth_rad_s:.4g} rad/s and comes back "
                             f"above it at {w[k + back[0]]:.4g} rad/s (bandwidth = the first -3 dB crossing)")
    else:
        res.notes.append(f"the closed loop never falls 3 dB below its gain at {w_min:g} rad/s "
                         f"({t[0]:.3g}) up to the Nyquist frequency: bandwidth null")
    return res


def _peak(f, w, vals) -> float:
    """Maximum of f on the grid, refined by a bounded scalar search around the best sample."""
    from scipy.optimize import minimize_scalar

    k = int(np.argmax(vals))
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, w.size - 1)]
    if hi <= lo:
        return float(vals[k])
    r = minimize_scalar(lambda x: -f(math.exp(x)), bounds=(math.log(lo), math.log(hi)), method="bounded",
                        options={"xatol": 1e-12})
    return float(max(vals[k], -r.fun))


# ----------------------------------------------------------------------------- entry point
@dataclass(frozen=True)
class CascadeAnalysis:
    """Both loops of one plant / gain set: the responses and their margins."""

    loops: Loops
    speed: LoopMargins
    current: LoopMargins

    def as_dict(self) -> dict:
        """The ``analysis/1`` JSON (format, plant, controller, gains, speed_loop, current_loop)."""
        p, g = self.loops.plant, self.loops.gains
        return {"format": "analysis/1", "plant": p.name, "controller": g.kind, "gains": g.as_dict(),
                "speed_unit": p.speed_unit, "dt": self.loops.dt, "timing": self.loops.timing.as_dict(),
                "speed_loop": self.speed.as_dict(), "current_loop": self.current.as_dict()}


def analyze(plant: Plant, gains: CascadeGains, dt: float = 1e-4, *, structure=None) -> CascadeAnalysis:
    """Frequency analysis of the cascade the kernel runs (module docstring).

    Args:
        plant: A coefficient-form plant (:func:`twin.plants.get_plant`).
        gains: Cascade gains (speed-loop gains per plant speed unit).
        dt: Current-loop period [s] (and the speed loop's, unless the structure slows it).
        structure: A :class:`twin.structure.DriveStructure` (checked against dt, as
            :func:`twin.simulate.simulate` does), or None: the textbook cascade.

    Raises:
        ParameterError: not a Plant / CascadeGains, dt not a finite positive step, or a
            non-textbook structure on a plant whose speed is not in rad/s.
    """
    import dataclasses

    from twin.structure import DriveStructure

    if not isinstance(plant, Plant):
        raise ParameterError(f"plant must be a twin.plants.Plant, got {type(plant).__name__}")
    if not isinstance(gains, CascadeGains):
        raise ParameterError(f"gains must be a twin.params.CascadeGains, got {type(gains).__name__}")
    if not (isinstance(dt, (int, float)) and 0.0 < dt <= 0.01):
        raise ParameterError(f"dt = {dt!r} s is outside (0, 0.01]; use e.g. 1e-4 (10 kHz)")
    timing = TEXTBOOK_TIMING
    if structure is not None:
        if not isinstance(structure, DriveStructure):
            raise ParameterError(f"structure must be a twin.structure.DriveStructure, got {type(structure).__name__}")
        structure = dataclasses.replace(structure, dt=float(dt))       # checks speed_loop_dt, lowpass_hz
        if not structure.is_textbook and plant.speed_unit != "rad/s":
            raise ParameterError(f"a drive structure needs a plant with speed in rad/s; {plant.name!r} runs in "
                                 f"{plant.speed_unit}")
        sv = structure.vector(dt, ke=plant.motor.Ke if plant.motor is not None else None)
        timing = Timing.from_vector(sv, plant, float(dt))
    loops = Loops(plant, gains, float(dt), timing)
    a_cur, a_cas = loops.closed_loop_matrices()
    cur = margins(loops.current_open, a_cur, dt)
    spd = margins(loops.speed_open, a_cas, loops.dt_speed, closed=loops.speed_closed,
                  open_loop_unstable=None if cur.stable else (
                      "the current loop is unstable, so the speed loop's open loop has unstable poles: no margins "
                      "(classical margins assume a stable open loop)"))
    for n in timing.notes:
        spd.notes.append(n)
    if timing.ke != 0.0 and not timing.ff_in_current_loop:
        cur.notes.append("the back-EMF feed-forward uses the speed loop's held estimate: in the current-loop "
                         "analysis it is an outside signal (it is inside the speed loop's)")
    return CascadeAnalysis(loops, spd, cur)


__all__ = ["W_MIN", "POINTS_PER_DECADE", "LOOPS", "Loops", "Timing", "LoopMargins", "CascadeAnalysis", "analyze",
           "margins", "frequency_grid", "fopi_state_space"]
