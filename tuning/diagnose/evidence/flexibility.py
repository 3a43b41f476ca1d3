"""Flexibility (gear compliance) evidence for the gap diagnosis.

A gear compliance makes the drive a two-mass system: the load ``J_load = rho J`` beyond
a spring-damper (load frequency ``w0 = sqrt(k / J_load)``, damping ratio
``zeta = c / (2 sqrt(k J_load))``). Seen from the motor it is LINEAR in the motion:

* inverse form (effort from motion): the torque it adds to the rigid model is
  ``J_load (H(s) - 1) a_m = -J_load s^2 / (s^2 + 2 zeta w0 s + w0^2) a_m``
  (:func:`resonance_highpass`, applied exactly in the frequency domain);
* forward form (motion from torque, B on the motor):
  ``s (J s + B) theta_m = M(s) tau``,
  ``M(s) = (s^2 + 2 zeta w0 s + w0^2) / ((1 - rho) s^2 + 2 zeta w0 s + w0^2)``:
  1 below the anti-resonance w0, J / J_m above it, a notch at w0 and a peak at the
  motor-side resonance w0 / sqrt(1 - rho).

Why the evidence is forward (output error) and on its own channel (measured,
docs/diagnosis.md): a resonance of 40-250 Hz lies above the gap's band on the command
channel (half the current loop's bandwidth) or at its edge, where the flexible load
changes the rigid model's effort by ~(f / f0)^2 only. In a wider band the current's
measurement noise and the encoder's acceleration noise hide it; the forward evidence band
(``tuning.diagnose.evidence.band``: the true current rebuilt from u_q predicting the band-passed
motor position) does not.

:func:`flexibility_evidence` fits 1 / J (linear) and (f0, zeta, rho) (grid, then a bounded
local refinement) on the training part's band and scores the rigid and the two-mass
prediction on the held-out part with the training parameters, around the fitted resonance
(one octave either side: :func:`_near_resonance`). Bands: low edge half the
lowest load frequency searched (two candidates), upper edge fs / 10 or fs / 5; the band
whose two-mass plant removes the largest share of the TRAINING output error is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import optimize, stats

from tuning.diagnose.evidence.band import MIN_PERIODS, OBS_FRACTION, EvidenceBand, observed_current

EVIDENCE_BANDS = (1 / 10, 1 / 5)  # upper edges of the evidence band [fraction of the sample rate]
ZETAS = (0.01, 0.02, 0.04, 0.08, 0.15)  # grid of damping ratios [-] (gear compliances: lightly damped)
RHOS = (0.1, 0.2, 0.3, 0.45, 0.6, 0.75)  # grid of J_load / J [-]
N_FREQ = 20  # load frequencies on the grid (geometric)
ZETA_BOUNDS = (0.005, 0.3)
RHO_BOUNDS = (0.02, 0.9)
J_RATIO = (0.4, 2.5)  # the two-mass fit's total inertia must agree with the inverse model's J within this
# (a true compliance fitted 2.05x on a 60-800 Hz band at 8 kHz; backlash logs' fits: negative or < 0.4x)
RESONANCE_OCTAVES = 1.0  # the held-out score's band: this many octaves either side of the fitted load frequency


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.einsum("i,i->", a, b))  # einsum: no BLAS threads (two BLAS dots took ~20 ms under load here)


def resonance_highpass(x: np.ndarray, dt: float, f0: float, zeta: float) -> np.ndarray:
    """``s^2 / (s^2 + 2 zeta w0 s + w0^2)`` applied to a sampled, band-limited signal.

    Exact on the frequency grid (FFT), not a discretization: the response of the
    continuous filter at the samples. The ends are continued linearly (the filter's double
    zero at DC gives 0 for a ramp) over 8 decay times 1 / (zeta w0) to keep the circular
    wrap-around out, so the load starts in the steady state of the first samples' ramp.

    Args:
        x: Signal [T] (any unit). dt: Sample time [s]. f0: Load frequency [Hz]. zeta: Damping ratio [-].
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    w = 2.0 * math.pi * f0
    pad = int(min(max(8.0 / (zeta * w * dt), 64), 20 * n))
    k = max(1, min(8, n // 2))
    left = x[0] + (x[k] - x[0]) / k * np.arange(-pad, 0)
    right = x[-1] + (x[-1] - x[-1 - k]) / k * np.arange(1, pad + 1)
    z = np.concatenate([left, x, right])
    z = z - np.linspace(z[0], z[-1], z.size)  # a ramp the filter removes anyway: no jump at the wrap
    N = 1 << int(math.ceil(math.log2(z.size)))
    s = 2j * math.pi * np.fft.rfftfreq(N, dt)
    y = np.fft.irfft(np.fft.rfft(z, N) * (s * s / (s * s + 2 * zeta * w * s + w * w)), N)
    return y[pad:pad + n]


@dataclass(frozen=True)
class FlexEvidence:
    """The two-mass plant fitted in the evidence band (forward, output error).

    Attributes:
        f_load: Load frequency sqrt(k / J_load) [Hz]. zeta: Damping ratio [-].
        rho: J_load / J [-]; rho_ci: its 95 % interval (None if not computable).
        J: Total inertia the band sees [kg m^2]; J_rigid: the rigid model's in the band.
        band: (f_lo, f_hi) [Hz].
        rss_rigid, rss_flex: Training residual sums of squares [rad^2, weighted].
        n_eff: Effective independent training samples (N * 2 (f_hi - f_lo) / fs).
        rms_rigid, rms_flex: Held-out rms of the output error [rad, weighted], within
            ``RESONANCE_OCTAVES`` of ``f_load`` (the score, :attr:`reduction`).
        rms_rigid_band, rms_flex_band: The same over the whole evidence band.
        scanned: Grid points tried (Bonferroni factor).
    """

    f_load: float
    zeta: float
    rho: float
    rho_ci: tuple | None
    J: float
    J_rigid: float
    band: tuple
    rss_rigid: float
    rss_flex: float
    n_eff: float
    rms_rigid: float
    rms_flex: float
    rms_rigid_band: float
    rms_flex_band: float
    scanned: int
    resid_held: tuple = ()  # held-out output errors within RESONANCE_OCTAVES of f_load, rigid / two-mass (the rule's)

    @property
    def reduction(self) -> float:
        """Held-out reduction of the output error by the two-mass plant around its resonance [-]."""
        return 1.0 - self.rms_flex / self.rms_rigid if self.rms_rigid > 0 else 0.0

    @property
    def band_reduction(self) -> float:
        """Held-out reduction of the output error over the whole evidence band [-]."""
        return 1.0 - self.rms_flex_band / self.rms_rigid_band if self.rms_rigid_band > 0 else 0.0


def flexibility_evidence(train: dict, held: dict, *, dt: float, R: float, L: float, ke: float, kt: float,
                         b: float, f_split, band=EVIDENCE_BANDS) -> FlexEvidence | None:
    """Fit the two-mass plant on the training part's evidence band, score it on the held-out part.

    Args:
        train, held: Columns ``pos`` [rad], ``i_q`` [A], ``u_q`` [V] at the log rate.
        dt: Sample time [s]. R [ohm], L [H], ke [V s/rad], kt [N m/A]: the drive.
        b: B / J of the rigid model [1/s].
        f_split: Lowest load frequency searched [Hz] (below it: a play, not a compliance);
            the band starts at half of it (or at ``MIN_PERIODS`` / the shorter part's
            duration). Several values: each gives a band, the one whose two-mass plant
            removes the largest share of its TRAINING output error is kept (the grid count,
            the Bonferroni factor, is multiplied by their number).
        band: Upper edge of the band [fraction of the sample rate]; several: each with
            each f_split, the best on training as above (a resonance near fs / 10 needs fs / 5,
            a lower one gains by the narrower band's lower noise).

    Returns:
        FlexEvidence, or None if no band is usable: f_split at or above its upper edge, or
        the parts too short for a low edge below f_split (``MIN_PERIODS``).
    """
    splits = sorted({float(f) for f in np.atleast_1d(f_split)})
    bands = sorted({float(x) for x in np.atleast_1d(band)})
    found = [e for e in (_evidence_on_band(train, held, dt, R, L, ke, kt, b, f, x) for f in splits for x in bands)
             if e is not None]
    if not found:
        return None
    best = min(found, key=lambda e: e.rss_flex / e.rss_rigid if e.rss_rigid > 0 else 1.0)
    return replace(best, scanned=best.scanned * len(splits) * len(bands))


def _evidence_on_band(train, held, dt, R, L, ke, kt, b, f_split, band) -> FlexEvidence | None:
    f_hi = band / dt
    # the band's low edge: half the split, but the shorter part must span MIN_PERIODS of it
    f_lo = max(0.5 * f_split, MIN_PERIODS / (dt * min(np.asarray(c["pos"]).size for c in (train, held))))
    if not (0 < f_split < f_hi and f_lo < f_split):
        return None
    parts = []
    for cols in (train, held):
        tau = kt * observed_current(cols["pos"], cols["i_q"], cols["u_q"], dt, R, L, ke, OBS_FRACTION * f_lo)
        parts.append(EvidenceBand(np.asarray(cols["pos"], dtype=float), tau, dt, f_lo, f_hi, b))
    tr, he = parts
    y = tr.y

    def solve(q):
        qq = _dot(q, q)
        c = _dot(q, y) / qq if qq > 0 else 0.0
        return c, y - c * q

    q0 = tr.q(0.0, 0.0, 0.0)
    c0, r0 = solve(q0)
    rss0 = _dot(r0, r0)
    best = None
    grid = np.geomspace(f_split, f_hi, N_FREQ)
    for f0 in grid:
        for z in ZETAS:
            for rho in RHOS:
                c, r = solve(tr.q(f0, z, rho))
                rss = _dot(r, r)
                if best is None or rss < best[0]:
                    best = (rss, f0, z, rho)
    lo = np.array([math.log(f_split), math.log(ZETA_BOUNDS[0]), RHO_BOUNDS[0]])
    hi = np.array([math.log(f_hi), math.log(ZETA_BOUNDS[1]), RHO_BOUNDS[1]])

    def resid(v):
        return solve(tr.q(math.exp(v[0]), math.exp(v[1]), v[2]))[1]

    v0 = np.clip(np.array([math.log(best[1]), math.log(best[2]), best[3]]), lo, hi)
    try:
        v = optimize.least_squares(resid, v0, bounds=(lo, hi), method="trf", max_nfev=60).x
    except (ValueError, np.linalg.LinAlgError):
        v = v0
    f0, z, rho = math.exp(v[0]), math.exp(v[1]), float(v[2])
    q1 = tr.q(f0, z, rho)
    c1, r1 = solve(q1)
    rss1 = _dot(r1, r1)
    if rss1 > best[0]:  # the refinement must not lose the grid's optimum
        f0, z, rho = best[1], best[2], best[3]
        q1 = tr.q(f0, z, rho)
        c1, r1 = solve(q1)
        rss1 = best[0]
    n_eff = y.size * min(1.0, 2.0 * (f_hi - f_lo) * tr.dt)
    rho_ci = _rho_interval(tr, y, c1, f0, z, rho, rss1, n_eff)
    r0, r1 = he.y - c0 * he.q(0.0, 0.0, 0.0), he.y - c1 * he.q(f0, z, rho)
    near0, near1 = _near_resonance(r0, he.dt, f0), _near_resonance(r1, he.dt, f0)
    return FlexEvidence(f0, z, rho, rho_ci, 1.0 / c1 if c1 != 0 else math.inf, 1.0 / c0 if c0 != 0 else math.inf,
                        (f_lo, f_hi), rss0, rss1, n_eff, near0, near1, math.sqrt(np.mean(r0 ** 2)),
                        math.sqrt(np.mean(r1 ** 2)), grid.size * len(ZETAS) * len(RHOS),
                        (near_resonance_part(r0, he.dt, f0), near_resonance_part(r1, he.dt, f0)))


def _near_resonance(r: np.ndarray, dt: float, f0: float) -> float:
    """Rms [same unit as r] of the part of ``r`` within ``RESONANCE_OCTAVES`` of f0 [Hz] (periodogram).

    The two-mass plant differs from the rigid one only around its anti-resonance and
    resonance; below, it is the rigid plant, whose misfit of other effects (friction, the
    trajectory's low band) dominates a whole-band score and dilutes it: on 25 benchmark
    compliances the whole band gave 2-83 % (8 below 10 %), one octave either side 2-90 %
    (3 below 10 %); on 91 other logs that pass the physical checks <= 8 % and <= 4 %.
    """
    f = np.fft.rfftfreq(r.size, dt)
    p = np.abs(np.fft.rfft(r)) ** 2
    k = 2.0 ** RESONANCE_OCTAVES
    m = (f > f0 / k) & (f < f0 * k)
    return math.sqrt(2.0 * float(p[m].sum())) / r.size


def near_resonance_part(r: np.ndarray, dt: float, f0: float) -> np.ndarray:
    """The part of ``r`` within ``RESONANCE_OCTAVES`` of f0 [Hz] (its DFT masked; same unit
    as r): the series whose rms :func:`_near_resonance` gives, for the significance rule."""
    f = np.fft.rfftfreq(r.size, dt)
    k = 2.0 ** RESONANCE_OCTAVES
    x = np.fft.rfft(r)
    x[~((f > f0 / k) & (f < f0 * k))] = 0.0
    return np.fft.irfft(x, r.size)


def _rho_interval(tr: EvidenceBand, y, c, f0, z, rho, rss, n_eff):
    """95 % interval of rho from the Jacobian of the output error in (1/J, f0, zeta, rho),
    the covariance inflated by N / N_eff (band-limited residuals are correlated)."""
    x = np.array([c, f0, z, rho])
    step = np.array([1e-4 * abs(c) + 1e-300, 1e-4 * f0, 1e-4 * z, 1e-4])

    def model(p):
        return p[0] * tr.q(p[1], p[2], p[3])

    base = model(x)
    jac = np.empty((y.size, 4))
    for j in range(4):
        p = x.copy()
        p[j] += step[j]
        jac[:, j] = (model(p) - base) / step[j]
    dof = n_eff - 4
    if dof <= 1:
        return None
    try:
        cov = np.linalg.inv(jac.T @ jac) * (rss / (y.size - 4)) * (y.size / n_eff)
    except np.linalg.LinAlgError:
        return None
    sd = math.sqrt(cov[3, 3]) if cov[3, 3] > 0 else math.nan
    if not math.isfinite(sd):
        return None
    t = float(stats.t.ppf(0.975, dof))
    return (rho - t * sd, rho + t * sd)
