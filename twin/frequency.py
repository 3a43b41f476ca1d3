"""Frequency response and stability margins of the discrete cascade the kernel runs.

The loop is the textbook cascade of :mod:`twin.kernel`, linear (the clamps and the
anti-windup are inactive in small-signal operation), both loops at the period dt:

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
from twin.fractional import integrator_coefficients
from twin.params import CascadeGains, FOPIGains
from twin.plant_model import Plant

W_MIN = 1e-3
"""Lowest analysed frequency [rad/s] (the Oustaloup band's lower edge, twin.fractional.W_LOW)."""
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

    Args:
        g: kp, ki, lam of the loop.
        dt: Loop period [s].
    """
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


def _plant_matrices(plant: Plant, dt: float):
    from twin.kernel import zoh_matrices

    phi, gam = zoh_matrices(np.asarray(plant.coeffs(), dtype=np.float64), float(dt))
    return np.asarray(phi), np.asarray(gam)[:, :1]      # input u only (load torque zero)


def _close(ag, bg, cg, ac, bc, cc, dc):
    """A of the unity negative feedback of plant (ag, bg, cg; no feedthrough) and controller."""
    return np.block([[ag - bg @ dc @ cg, bg @ cc], [-bc @ cg, ac]])


def closed_loop_matrices(plant: Plant, gains: CascadeGains, dt: float):
    """State matrices of the closed current loop and of the closed cascade (for their poles).

    Returns:
        (A_current, A_cascade): current loop = plant (i, w) + C_i with i_ref as input;
        cascade = plant + C_i + C_s with the speed reference as input.
    """
    phi, gam = _plant_matrices(plant, dt)
    ai, bi, ci, di = fopi_state_space(gains.current, dt)
    a_cur = _close(phi, gam, np.array([[1.0, 0.0]]), ai, bi, ci, di)
    # inner closed loop, input i_ref, output w: x = [i, w, x_ci]
    n_in = a_cur.shape[0]
    b_in = np.concatenate([gam @ di, bi])            # i_ref enters like the error
    c_w = np.zeros((1, n_in))
    c_w[0, 1] = 1.0
    as_, bs, cs, ds = fopi_state_space(gains.speed, dt)
    a_cas = _close(a_cur, b_in, c_w, as_, bs, cs, ds)
    return a_cur, a_cas


# ----------------------------------------------------------------------------- responses
def _fopi_response(g: FOPIGains, dt: float, w: np.ndarray) -> np.ndarray:
    """C(exp(j w dt)) of the kernel's FOPI (section form, never expanded)."""
    a, b, c, d = fopi_state_space(g, dt)
    return _ss_response(a, b, c, d, dt, w)


def _ss_response(a, b, c, d, dt, w):
    z = np.exp(1j * np.asarray(w, dtype=np.float64) * dt)
    n = a.shape[0]
    if n == 0:
        return np.full(z.shape, complex(d[0, 0]))
    m = z[:, None, None] * np.eye(n)[None] - a[None]
    x = np.linalg.solve(m, np.broadcast_to(b, (z.size, n, 1)).astype(complex))
    return (c @ x)[:, 0, 0] + d[0, 0]


def _plant_response(phi, gam, dt, w):
    """(P_iu, P_wu)(exp(j w dt)) of the ZOH plant: (zI - Phi)^-1 Gamma, closed form of a 2x2."""
    z = np.exp(1j * np.asarray(w, dtype=np.float64) * dt)
    a11, a12, a21, a22 = z - phi[0, 0], -phi[0, 1], -phi[1, 0], z - phi[1, 1]
    det = a11 * a22 - a12 * a21
    g0, g1 = gam[0, 0], gam[1, 0]
    return (a22 * g0 - a12 * g1) / det, (-a21 * g0 + a11 * g1) / det


@dataclass(frozen=True)
class Loops:
    """The frequency responses of both loops of one plant / gain set (callables of w [rad/s]).

    Attributes:
        plant, gains, dt: What was analysed; dt the loop period [s].
    """

    plant: Plant
    gains: CascadeGains
    dt: float

    def __post_init__(self) -> None:
        phi, gam = _plant_matrices(self.plant, self.dt)
        object.__setattr__(self, "_phi", phi)
        object.__setattr__(self, "_gam", gam)

    def current_open(self, w) -> np.ndarray:
        """L_i = C_i P_iu [-] (V/A x A/V)."""
        p_iu, _ = _plant_response(self._phi, self._gam, self.dt, np.atleast_1d(w))
        return _fopi_response(self.gains.current, self.dt, np.atleast_1d(w)) * p_iu

    def inner(self, w) -> np.ndarray:
        """G_wi = w / i_ref with the current loop closed [speed unit/A]."""
        w = np.atleast_1d(w)
        p_iu, p_wu = _plant_response(self._phi, self._gam, self.dt, w)
        ci = _fopi_response(self.gains.current, self.dt, w)
        return p_wu * ci / (1.0 + ci * p_iu)

    def speed_open(self, w) -> np.ndarray:
        """L_s = C_s G_wi [-] (A/speed unit x speed unit/A)."""
        w = np.atleast_1d(w)
        return _fopi_response(self.gains.speed, self.dt, w) * self.inner(w)

    def open_loop(self, loop: str):
        """The open-loop callable of ``loop`` ("speed" or "current")."""
        if loop not in LOOPS:
            raise ParameterError(f"loop {loop!r} unknown; valid options: {', '.join(LOOPS)}")
        return self.speed_open if loop == "speed" else self.current_open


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

    x = brentq(lambda v: float(np.real(f(np.array([math.exp(v)])))), math.log(a), math.log(b), xtol=1e-13, rtol=1e-14)
    return math.exp(float(x))


def _crossings(open_loop, w: np.ndarray, lw: np.ndarray):
    """(gain crossovers, phase crossovers) [rad/s] of L on grid w with values lw."""
    mag = np.log(np.abs(lw))
    gc = [_brent(lambda x: np.log(np.abs(open_loop(x)[0])), w[k], w[k + 1])
          for k in np.nonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))[0]]
    im = lw.imag
    pc = []
    for k in np.nonzero((np.sign(im[:-1]) != np.sign(im[1:])) & (im[:-1] != 0.0))[0]:
        x = _brent(lambda v: open_loop(v)[0].imag, w[k], w[k + 1])
        if open_loop(x)[0].real < 0.0:
            pc.append(x)
    if lw[-1].real < 0.0 and (not pc or pc[-1] < w[-2]):
        pc.append(float(w[-1]))               # L(z = -1) is real: a crossover at the Nyquist frequency
    return gc, pc


def margins(open_loop, a_closed: np.ndarray, dt: float, *, w_min: float = W_MIN,
            open_loop_unstable: str | None = None) -> LoopMargins:
    """Margins of one loop from its open-loop response and its closed-loop state matrix.

    Args:
        open_loop: Callable w [rad/s] (array) -> L(exp(j w dt)) (complex array).
        a_closed: Closed-loop state matrix (its eigenvalues are the closed-loop poles).
        dt: Loop period [s].
        w_min: Lowest analysed frequency [rad/s].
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
    t = np.abs(lw / (1.0 + lw))
    level = t[0] / math.sqrt(2.0)
    below = np.nonzero(t < level)[0]
    if below.size and below[0] > 0:
        k = int(below[0])
        res.bandwidth_rad_s = _brent(lambda x: abs(open_loop(x)[0] / (1.0 + open_loop(x)[0])) - level,
                                     w[k - 1], w[k])
        back = np.nonzero(t[k:] >= level)[0]
        if back.size:
            res.notes.append(f"the closed loop dips below -3 dB at {res.bandwidth_rad_s:.4g} rad/s and comes back "
                             f"above it at {w[k + back[0]]:.4g} rad/s (bandwidth = the first -3 dB crossing)")
    else:
        res.notes.append("the closed loop stays within 3 dB of its low-frequency gain up to the "
                         "Nyquist frequency: bandwidth null")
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
                "speed_unit": p.speed_unit, "dt": self.loops.dt,
                "speed_loop": self.speed.as_dict(), "current_loop": self.current.as_dict()}


def analyze(plant: Plant, gains: CascadeGains, dt: float = 1e-4) -> CascadeAnalysis:
    """Frequency analysis of the kernel's textbook cascade (module docstring).

    Args:
        plant: A coefficient-form plant (:func:`twin.plants.get_plant`).
        gains: Cascade gains (speed-loop gains per plant speed unit).
        dt: Period of both loops [s].

    Raises:
        ParameterError: not a Plant / CascadeGains, or dt not a finite positive step.
    """
    if not isinstance(plant, Plant):
        raise ParameterError(f"plant must be a twin.plants.Plant, got {type(plant).__name__}")
    if not isinstance(gains, CascadeGains):
        raise ParameterError(f"gains must be a twin.params.CascadeGains, got {type(gains).__name__}")
    if not (isinstance(dt, (int, float)) and 0.0 < dt <= 0.01):
        raise ParameterError(f"dt = {dt!r} s is outside (0, 0.01]; use e.g. 1e-4 (10 kHz)")
    loops = Loops(plant, gains, float(dt))
    a_cur, a_cas = closed_loop_matrices(plant, gains, dt)
    cur = margins(loops.current_open, a_cur, dt)
    spd = margins(loops.speed_open, a_cas, dt, open_loop_unstable=None if cur.stable else (
        "the current loop is unstable, so the speed loop's open loop has unstable poles: no margins "
        "(classical margins assume a stable open loop)"))
    return CascadeAnalysis(loops, spd, cur)


__all__ = ["W_MIN", "POINTS_PER_DECADE", "LOOPS", "Loops", "LoopMargins", "CascadeAnalysis", "analyze",
           "margins", "frequency_grid", "fopi_state_space", "closed_loop_matrices"]
