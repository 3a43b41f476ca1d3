"""Backlash as a load in a play: its torque basis, and its evidence on the forward band.

A load ``J_load`` sits in a play of width ``b`` behind the motor (no friction of its own)
with a stiff, plastic contact. In contact it moves with the motor; the contact opens when
the motor accelerates away from the load, the load then coasts while the motor crosses
the play, and where it reaches the other side one impulse brings it to the motor's speed.
A rigid model (J = J_motor + J_load) is then off by ``J_load (acc_load - acc)``
(:func:`play_basis`): the motor equation is

    J acc + B v = tau - J_load b(v, acc).

:func:`play_evidence` judges that form where the command channel's band is too narrow for
the impacts (fs / 20 at 2 kHz, or half the current loop's bandwidth: there the TRUE shaft
torque removed < 20 % of the gap on 4 of 12 development logs): on the evidence band of
``tuning.diagnose.evidence.band`` (the current rebuilt from u_q, the band-passed motor POSITION
predicted from it, output error, fs / 10). The basis b is computed from the measured
motion, so its encoder noise is integrated twice on the way to the position, not
amplified as an acceleration regressor in a wide band would be.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy import optimize, signal, stats

from tuning.diagnose.evidence.band import MIN_PERIODS, OBS_FRACTION, EvidenceBand, observed_current

PLAY_EVIDENCE_BAND = 1 / 10  # upper edge of the play's evidence band, and its motion's [fraction of the sample rate]
HELD_WINDOWS = 8  # the held-out score: the median of the reductions in this many equal windows


@njit(cache=True)
def play_basis(vel, acc, dt, half):
    """Torque per unit load inertia that a play of half-width ``half`` [rad] adds to a rigid model.

    In contact the load moves with the motor; the contact opens when the motor accelerates
    away from it (contact on the + side and acc < 0, or on the - side and acc > 0), and the
    load then coasts at the speed it had while the motor moves through the play (relative
    position d = theta_m - theta_l integrated from the speeds); where d reaches the other
    side, one impulse J_load (v - v_load) brings the load to the motor's speed and the
    contact closes there. A rigid model carries J_load acc throughout, so the extra torque
    is J_load (acc_load - acc): -acc in flight, plus the impulse / dt at the impact sample.
    The load starts against the side the first sample's acceleration presses it to (a load
    at rest settles where the torque pushes it).

    Args:
        vel: Motor speed [rad/s]. acc: Motor acceleration [rad/s^2]. dt: Sample time [s].
        half: Half the play [rad].

    Returns:
        b [rad/s^2] with extra torque = J_load b.
    """
    n = vel.size
    out = np.zeros(n)
    contact = 1 if acc[0] >= 0.0 else -1
    d = contact * half
    w_l = vel[0]
    for i in range(n):
        if contact != 0:
            if contact * acc[i] >= 0.0:
                w_l = vel[i]
                continue
            contact = 0  # the motor turns away from the load: it coasts at the speed it had
        out[i] = -acc[i]
        d += (vel[i] - w_l) * dt
        if d > half or d < -half:
            out[i] += (vel[i] - w_l) / dt
            contact = 1 if d > half else -1
            d = contact * half
            w_l = vel[i]
    return out


@dataclass(frozen=True)
class PlayEvidence:
    """The play fitted on the forward evidence band (output error).

    Attributes:
        width: Play [rad] (the scan's best by training rss, refined).
        J_load: Load inertia in the play [kg m^2]; J_load_ci: its 95 % interval (None if
            not computable). J: Total inertia the band sees [kg m^2].
        band: (f_lo, f_hi) [Hz].
        rss_rigid, rss_play: Training residual sums of squares [rad^2, weighted].
        n_eff: Effective independent training samples.
        rms_rigid, rms_play: Held-out rms of the output error [rad, weighted].
        window_reductions: Held-out reduction in each of ``HELD_WINDOWS`` equal windows [-].
        scanned: Widths tried (Bonferroni factor).
    """

    width: float
    J_load: float
    J_load_ci: tuple | None
    J: float
    band: tuple
    rss_rigid: float
    rss_play: float
    n_eff: float
    rms_rigid: float
    rms_play: float
    window_reductions: tuple
    scanned: int
    resid_held: tuple = ()  # held-out output errors, rigid / with the play (the significance rule's)

    @property
    def reduction(self) -> float:
        """Held-out reduction of the output error by the play, the median over the windows [-].

        The load's place in the play is a state: where the model loses it (a load that
        bounced off a wall and drifted across the play, which the plastic contact does not
        follow) its prediction is wrong until the next impact puts it back, and one such
        stretch can outweigh the whole held-out rms. The median window says whether the
        play predicts the held-out motion better most of the time (30 development backlash
        logs: the right width and J_load, yet a worse held-out rms on 6; their median
        window 14-62 %; other labels' physical fits: <= 10 %, docs/diagnosis.md).
        """
        return float(np.median(self.window_reductions)) if self.window_reductions else 0.0

    @property
    def rms_reduction(self) -> float:
        """Held-out reduction of the output error's rms over the whole held-out part [-]."""
        return 1.0 - self.rms_play / self.rms_rigid if self.rms_rigid > 0 else 0.0


def _motion(pos: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Speed and acceleration of the motor position zero-phase filtered at PLAY_EVIDENCE_BAND fs."""
    p = signal.sosfiltfilt(signal.butter(4, 2.0 * PLAY_EVIDENCE_BAND, output="sos"), pos)
    v = np.gradient(p, dt)
    return v, np.gradient(v, dt)


def play_evidence(train: dict, held: dict, *, dt: float, R: float, L: float, ke: float, kt: float, b: float,
                  f_split: float, widths: np.ndarray, joined: bool) -> PlayEvidence | None:
    """Fit the play on the training part's forward band, score it on the held-out part.

    Args:
        train, held: Columns ``pos`` [rad], ``i_q`` [A], ``u_q`` [V] at the log rate.
        dt: Sample time [s]. R [ohm], L [H], ke [V s/rad], kt [N m/A]: the drive.
        b: B / J of the rigid model [1/s].
        f_split: The band's low edge is half of it [Hz] (or ``MIN_PERIODS`` / the shorter
            part's duration), as for the flexibility evidence.
        widths: Plays scanned [rad] (geometric); the best by training rss is refined between
            its neighbours.
        joined: The held-out part follows the training part in time (the load enters it
            where training left it); else each part starts settled.

    Returns:
        PlayEvidence, or None when the parts are too short for the band.
    """
    f_hi = PLAY_EVIDENCE_BAND / dt
    n_min = min(np.asarray(c["pos"]).size for c in (train, held))
    f_lo = max(0.5 * f_split, MIN_PERIODS / (dt * n_min))
    if not f_lo < 0.5 * f_hi:
        return None
    pos = [np.asarray(c["pos"], dtype=float) for c in (train, held)]
    bands = []
    for cols, p in zip((train, held), pos):
        tau = kt * observed_current(p, cols["i_q"], cols["u_q"], dt, R, L, ke, OBS_FRACTION * f_lo)
        bands.append(EvidenceBand(p, tau, dt, f_lo, f_hi, b))
    tr, he = bands
    q_tr, q_he = tr.q(0.0, 0.0, 0.0), he.q(0.0, 0.0, 0.0)
    c0 = float(q_tr @ tr.y) / float(q_tr @ q_tr)
    rss0 = float(np.sum((tr.y - c0 * q_tr) ** 2))
    rms0 = math.sqrt(float(np.mean((he.y - c0 * q_he) ** 2)))
    if joined:
        v, a = _motion(np.concatenate(pos), dt)
        motion = ((v[:pos[0].size], a[:pos[0].size]), (v[pos[0].size:], a[pos[0].size:]))
    else:
        motion = tuple(_motion(p, dt) for p in pos)
    tried = {}

    def fit(width: float):
        if width in tried:
            return tried[width]
        if joined:
            basis = play_basis(np.concatenate([motion[0][0], motion[1][0]]),
                               np.concatenate([motion[0][1], motion[1][1]]), dt, 0.5 * width)
            parts = (basis[:pos[0].size], basis[pos[0].size:])
        else:
            parts = tuple(play_basis(v_, a_, dt, 0.5 * width) for v_, a_ in motion)
        g_tr, g_he = (band.rigid_response(x) for band, x in zip(bands, parts))
        X = np.column_stack([q_tr, -g_tr])
        coef, _ = optimize.nnls(X, tr.y)  # 1 / J >= 0 and J_load / J >= 0
        rss = float(np.sum((tr.y - X @ coef) ** 2))
        tried[width] = (rss, coef, X, g_he)
        return tried[width]

    widths = np.asarray(widths, dtype=float)
    k = int(np.argmin([fit(float(w))[0] for w in widths]))
    lo, hi = math.log(widths[max(k - 1, 0)]), math.log(widths[min(k + 1, widths.size - 1)])
    optimize.minimize_scalar(lambda x: fit(math.exp(x))[0], bounds=(lo, hi), method="bounded",
                             options={"xatol": 0.01, "maxiter": 8})
    width = min(tried, key=lambda w: tried[w][0])
    rss1, coef, X, g_he = tried[width]
    r0, r1 = he.y - c0 * q_he, he.y - coef[0] * q_he + coef[1] * g_he
    rms1 = math.sqrt(float(np.mean(r1 ** 2)))
    m = r0.size // HELD_WINDOWS
    windows = tuple(1.0 - math.sqrt(float(np.mean(r1[j * m:(j + 1) * m] ** 2) / np.mean(r0[j * m:(j + 1) * m] ** 2)))
                    for j in range(HELD_WINDOWS) if m > 0 and np.any(r0[j * m:(j + 1) * m]))
    n_eff = tr.y.size * min(1.0, 2.0 * (f_hi - f_lo) * tr.dt)
    ci = None
    if coef[0] > 0 and n_eff > 3:
        try:
            cov = np.linalg.inv(X.T @ X) * (rss1 / (tr.y.size - 2)) * (tr.y.size / n_eff)
            half = float(stats.t.ppf(0.975, n_eff - 2)) * math.sqrt(max(cov[1, 1], 0.0))
            ci = ((coef[1] - half) / coef[0], (coef[1] + half) / coef[0])  # of J_load = (J_load / J) J
        except np.linalg.LinAlgError:
            pass
    J = 1.0 / coef[0] if coef[0] > 0 else math.inf
    return PlayEvidence(float(width), float(coef[1] * J) if coef[0] > 0 else math.inf, ci, J, (f_lo, f_hi),
                        rss0, rss1, n_eff, rms0, rms1, windows, len(tried), (r0, r1))
