"""Equation-error identification: R, L (Ke) from the voltage equation, J, B, offset from the torque balance.

Behavioral matching's first step where the channels allow (issue 16 part 2): these
equations hold whatever controller ran, so their fit does not depend on knowing (or
guessing) the drive's loop structure. The closed-loop replay (:mod:`tuning.match`) then
refines and cross-checks.

Voltage equation (``u_q``, ``i_q`` and motion logged), on the motor side::

    u_app(t) = R i_q(t) + L di_q/dt(t) + Ke w(t)

with the APPLIED voltage ``u_app``: the logged ``u_q[k]`` (before any limit, spec) clipped
to the declared ``controller.u_max`` and held over ``[t_k + d, t_k + d + h)`` (``d`` the
declared ``controller.structure.voltage_delay_s``, ``h`` = ``controller.dt``, zero-order
hold). In the filtered band (f << 1 / h) a value held over that interval is the
band-limited signal at its middle, ``t_k + d + h / 2`` (error (2 pi f h)^2 / 24 < 1e-3 below
the cut-off), so the current and position are evaluated there (cubic splines of the
filtered signals). Band-limited least squares, IDIM practice: ``u_q``, ``i_q``, ``pos`` go
through the SAME zero-phase filter (:func:`tuning.inverse_model.zero_phase`, cut-off fs / 20);
the derivatives are those of the filtered splines (consistent with the filtered signals).
``Ke`` is taken from ``motor.ke``; it is also fitted freely as a check (a note when the two
disagree beyond the interval). Decimated logs (``h`` shorter than the log's sample time)
hold single control samples of a voltage that varies within the log interval; the
aliasing biases L (measured on drivezoo's dev seeds 2027-2029, 3001-3002, 23 decimated
logs: R -9 % .. +6 %, L -13 % .. +114 %; 2 logs at the control rate: R, L within 0.5 %), so
there R, L are computed (the replay's start) but not reported (``usable``).

Torque balance (``i_q`` or ``effort`` and motion): ``Kt i_q = J a + B w + offset``, the
linear fit of :func:`tuning.inverse_model.fit_inverse` (same filter, 5-point derivatives).

Intervals (95 %): heteroskedasticity-and-autocorrelation-consistent (Newey-West) sandwich
covariance of the least-squares estimate, ``cov = (X'X)^-1 S (X'X)^-1`` with ``S`` the
Bartlett-weighted sum of the lagged cross-products of the scores ``x_t e_t`` up to
:data:`HAC_LAGS_PER_CORRELATION` filter correlation lengths (``fs / (2 f_c)`` samples).
It holds for correlated residuals and for a misspecified model (the least-squares value
is then the best linear projection, and the sandwich its honest spread) without assuming
the residual white. Two consistency terms widen it on both sides: the shift of the estimate
when the cut-off is halved (:data:`BAND_CHECK_RATIO`) and the largest shift when either half
of the log is fitted alone; a right model gives the same value in every band and on every
part, so these shifts bound the bias from below (measured coverage in docs/diagnosis.md). A parameter whose interval is wider than
:data:`NOT_IDENTIFIED_HALF_WIDTH` of its value is "not identified" (None, with a note).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy import interpolate, linalg, stats

from twin.errors import DataError, LogFormatError, ParameterError
from twin.structure import DriveStructure
from tuning.inverse_model import default_cutoff_hz, fit_inverse, log_column, zero_phase

__all__ = ["EquationErrorFit", "fit_equation_error", "combine", "interval_voltages", "mean_interval_voltage", "fit_voltage_equation", "fit_torque_balance",
           "hac_intervals", "hac_covariance", "jackknife_half_widths", "Z95", "HAC_LAGS_PER_CORRELATION", "NOT_IDENTIFIED_HALF_WIDTH"]

HAC_LAGS_PER_CORRELATION = 8.0
"""Newey-West bandwidth in filter correlation lengths ``fs / (2 f_c)`` [-] (80 samples at the
default f_c = fs / 20). The filtered residual's autocorrelation dies out within ~2 correlation
lengths when it is noise; a misspecified part (aliasing, a hidden term) follows the
trajectory for longer, hence 8 (measured coverage in docs/diagnosis.md)."""
JACKKNIFE_BLOCKS = 8
"""The interval is at least the delete-one-block jackknife's [-]: the fit repeated without each
of this many consecutive blocks of rows, variance (K - 1) / K sum (b_k - mean b)^2, Student t
with K - 1 degrees of freedom. Blocks of 1/8 of a log span many filter correlation lengths, so
the blocks are ~independent for noise, and a misfit that depends on what the drive did in one
stretch (a clamp, a limit, a speed range) moves the estimate when that stretch is left out; the
HAC sandwich, built on the residual at one estimate, sees neither (coverage: docs/diagnosis.md).
The closed-loop replay's intervals stay the sandwich alone: its jackknife would be linearized
(one Gauss-Newton step per block), which on a short window whose information sits in a few
steps (the demo's cycles) is no replicate and left J "not identified" where it is pinned."""
JACKKNIFE_MAX_LEVERAGE = 0.9
"""... where no block holds more than this share of the information in any direction [-]
(largest eigenvalue of M^-1/2 X_k^T X_k M^-1/2, M = X^T X): deleting a block that holds nearly
all of it (a step response's transient: 0.99-1.0 on a 0.3 s step log) leaves a fit that is no
replicate but nearly singular, so the jackknife does not apply and the sandwich alone sets
the interval (drivezoo's 8 s trajectories: 0.35-0.94, dev seed 3008)."""
NOT_IDENTIFIED_HALF_WIDTH = 0.5
"""A 95 % half-width above this share of the value [-] means "not identified" (the log does
not pin the parameter: reported as None with a note, never as an absurd interval)."""
BAND_CHECK_RATIO = 2.0
"""The estimate is repeated with the cut-off divided by this [-]; the shift between the two
bands widens the interval (a right model gives the same value in every band, so the shift is
a lower bound of the misspecification bias the sandwich cannot see)."""
Z95 = float(stats.norm.ppf(0.975))
"""Two-sided 95 % quantile of the normal distribution [-] (the sandwich's large-sample law)."""
AGREE_REL = {"R": 0.02, "L": 0.02, "J": 0.02, "B": 0.2}
"""Replay and equation error agree within these relative differences [-] whatever their
intervals: the accuracy issue 16 asks of matching (R, L, J 2 %, B 20 %); a smaller
difference is no sign of a wrong structure (a noise-free log has intervals of 1e-4 %)."""
PI_CONVENTIONS = (0.0, 0.5, 1.0)
"""Discretizations of the current PI's integrator tried when rebuilding interval voltages
(forward Euler, trapezoid, backward Euler; axis-log/1 does not declare it): the one with
the smallest voltage-equation residual is taken [-]."""
CLAMP_NEAR = 0.90
"""An interval whose integral part or u_q at a logged sample is within 10 % of a declared
clamp / u_max is left out of the rebuilt voltage equation [-]: the log sees one command in
N, so a command that close may have crossed the limit between samples (where the clamp or an
anti-windup acted). Measured on drivezoo dev logs: 0.98 -> 0.90 moved one log's R from
+2.8 % to 0.0 % and changed no other beyond 0.4 %."""
KE_CHECK_REL = 0.02
"""Freely fitted Ke off ``motor.ke`` by more than this share AND beyond its interval: a note [-]."""


@dataclass(frozen=True)
class EquationErrorFit:
    """Result of :func:`fit_equation_error`.

    Attributes:
        params: Every value found: ``R`` [ohm], ``L`` [H], ``Ke`` [V s/rad] (the free check
            fit), ``J`` [kg m^2 or kg], ``B`` [N m s/rad or N s/m], ``offset`` [N m or N].
        ci95: 95 % HAC interval (lo, hi) per parameter, None when not identified.
        usable: Names whose value is to be reported (identified, and not biased by design:
            R, L not on decimated logs).
        voltage: ``{"rms", "nrmse"}`` of the voltage-equation residual [V] (None without it).
        residual_u: Voltage-equation residual on the kept samples [V] (None without it).
        speed_u: Motor speed on those samples [rad/s] (None without it).
        decimated: The logged u_q is decimated (see the module docstring).
        notes: What the caller should know.
    """

    params: dict
    ci95: dict
    usable: tuple[str, ...]
    voltage: dict | None
    residual_u: np.ndarray | None
    speed_u: np.ndarray | None
    decimated: bool
    notes: tuple[str, ...]


def hac_covariance(x: np.ndarray, resid: np.ndarray, lags: int) -> np.ndarray:
    """Newey-West sandwich covariance ``(X'X)^-1 S (X'X)^-1`` of a least-squares estimate.

    Args:
        x: Design matrix (or residual Jacobian) [n samples, p parameters].
        resid: Residual at the estimate [n] (target units).
        lags: Bartlett bandwidth [samples] (>= 0).

    Returns:
        Covariance [p, p] in the parameters' units squared (inf rows / columns for
        parameters on directions the data do not see; NaN if X'X cannot be decomposed).
    """
    n, p = x.shape
    g = x * resid[:, None]
    m = min(int(lags), n - 1)
    # lagged cross-products sum_t g[t + l] g[t]^T for l = 0..m, all at once by FFT (zero-padded: linear)
    f = np.fft.rfft(g, 2 * n, axis=0)
    gam = np.fft.irfft(f[:, :, None] * np.conj(f[:, None, :]), 2 * n, axis=0)[: m + 1]
    w = 1.0 - np.arange(1, m + 1) / (lags + 1.0)
    tail = np.tensordot(w, gam[1:], axes=(0, 0))
    s = gam[0] + tail + tail.T
    try:
        ev, vec = linalg.eigh(x.T @ x)
    except (linalg.LinAlgError, ValueError):
        return np.full((p, p), np.nan)
    # directions the data do not see (eigenvalue ~0) get infinite variance, not the zero a
    # pseudo-inverse would give: a parameter with weight on them is not identified
    null = ev <= 1e-12 * max(float(ev.max()), 1e-300)
    bread = (vec * np.where(null, 0.0, 1.0 / np.where(null, 1.0, ev))) @ vec.T
    cov = bread @ s @ bread
    blind = np.sum(vec[:, null] ** 2, axis=1) > 1e-6
    cov[blind, :] = cov[:, blind] = np.inf
    return cov


def hac_intervals(x: np.ndarray, resid: np.ndarray, beta: np.ndarray, lags: int,
                  names: tuple[str, ...] | list[str]) -> dict:
    """95 % Newey-West sandwich intervals of a linear least-squares fit (module docstring).

    Args:
        x: Design matrix [n samples, p parameters].
        resid: Residual at the estimate [n] (target units).
        beta: Estimate [p].
        lags: Bartlett bandwidth [samples] (>= 0).
        names: Parameter names [p].

    Returns:
        ``{name: (lo, hi)}``; None where the parameter is not identified
        (half-width > :data:`NOT_IDENTIFIED_HALF_WIDTH` x |value|, or no finite variance).
    """
    cov = hac_covariance(x, resid, lags)
    half = np.fmax(Z95 * np.sqrt(np.clip(np.diag(cov), 0.0, None)), jackknife_half_widths(x, resid))
    out: dict = {}
    for k, v, h in zip(names, beta, half):
        ok = np.isfinite(h) and h <= NOT_IDENTIFIED_HALF_WIDTH * abs(v)
        out[k] = (float(v - h), float(v + h)) if ok else None
    return out


def jackknife_half_widths(x: np.ndarray, resid: np.ndarray, blocks: int = JACKKNIFE_BLOCKS) -> np.ndarray:
    """95 % half-widths [p] of a least-squares fit by the delete-one-block jackknife.

    The fit without block k moves by (X_k'^T X_k')^-1 X_k'^T r_k' (X_k', r_k': the rows
    outside block k; exact for a linear fit at its optimum); variance (K - 1) / K sum (d_k - mean d)^2, Student t
    with K - 1 degrees of freedom (:data:`JACKKNIFE_BLOCKS`).

    Args:
        x: Design matrix [n, p] (rows in time order).
        resid: Residual at the estimate [n].
        blocks: K consecutive blocks in time.

    Returns:
        Half-widths [p]; zeros when there are too few rows, or a block holds more than
        :data:`JACKKNIFE_MAX_LEVERAGE` of the information (the sandwich alone then sets the
        interval).
    """
    n, p = x.shape
    if n < blocks * max(4 * p, 20):
        return np.zeros(p)
    block = np.minimum(np.arange(n) * blocks // n, blocks - 1)
    xtx, xtr = x.T @ x, x.T @ resid
    try:
        w, v = linalg.eigh(xtx)
    except (linalg.LinAlgError, ValueError):
        return np.zeros(p)
    if not w.min() > 1e-12 * max(float(w.max()), 1e-300):
        return np.zeros(p)
    isq = (v / np.sqrt(w)) @ v.T  # M^-1/2
    d = []
    for k in range(blocks):
        rows = block == k
        xk = x[rows]
        mk = xk.T @ xk
        if float(linalg.eigvalsh(isq @ mk @ isq).max()) > JACKKNIFE_MAX_LEVERAGE:
            return np.zeros(p)
        d.append(linalg.solve(xtx - mk, xtr - xk.T @ resid[rows], assume_a="sym"))
    d = np.asarray(d)
    var = (blocks - 1) / blocks * np.sum((d - d.mean(axis=0)) ** 2, axis=0)
    return float(stats.t.ppf(0.975, blocks - 1)) * np.sqrt(var)


def _lags(dt: float, fc: float) -> int:
    return int(math.ceil(HAC_LAGS_PER_CORRELATION / (2.0 * fc * dt)))


def _declared(meta: dict, where: str) -> tuple[float, float, float | None]:
    """(hold h [s], voltage delay d [s], u_max [V] or None) of what the log declares."""
    ctrl = dict(meta.get("controller") or {})
    try:
        st = DriveStructure.from_meta(ctrl or None, ctrl.get("dt"))
    except ParameterError as exc:
        raise LogFormatError(f"{where}: field {exc}") from None
    h = ctrl.get("dt")
    return (None if h is None else float(h)), float(st.voltage_delay_s or 0.0), st.u_max


def interval_voltages(log, u: np.ndarray, i: np.ndarray, hold: float, dt: float) -> list | None:
    """Mean applied voltage over each log interval, rebuilt from the logged current loop (decimated logs).

    The drive's current PI (``controller.current`` kp, ki, integer order) gives, at each
    logged sample k, its integral part ``I[k] = u_q[k] - kp e[k] - ff[k]`` (``e = i_q_ref -
    i_q``, ``ff`` the declared back-EMF feed-forward ``ke`` x the logged speed), and the
    integrator's change over the interval is ``ki h`` times the sum of the errors of its
    ``N = dt / hold`` control samples, whatever the reference did in between. So the mean of
    the N applied commands is, with the PI's discretization (``c`` = 0 forward, 1/2
    trapezoid, 1 backward Euler: which error samples the integrator sums)::

        V[k] = kp dI / (N ki h) + c kp (e[k] - e[k+1]) / N + I[k] + ff[k] + (N - 1) / (2 N) (dI + dff)

    (the last term: the integral part and the feed-forward taken linear within the
    interval; the feed-forward constant, ``dff = 0``, when the declared speed loop runs no
    faster than the log: its held estimate then changes only at the log's samples). Measured on drivezoo's dev seeds (26 logs): R -3.5 .. +9.5 %, L -6.8 .. +5.3 %
    with c = 1 against L -13 .. +114 % from the decimated samples.

    Returns:
        ``[(c, V [V] per interval, ...)]`` for c in :data:`PI_CONVENTIONS`, and the mask of
        intervals a declared integrator clamp or ``u_max`` may have touched
        (``(candidates, bad)``), or None when the log lacks ``i_q_ref`` or an integer-order PI.
    """
    meta = dict(getattr(log, "meta", None) or {})
    ctrl = dict(meta.get("controller") or {})
    cur = ctrl.get("current") or {}
    iref = log_column(log, "i_q_ref")
    kp, ki = cur.get("kp"), cur.get("ki")
    if iref is None or kp is None or not ki or float(cur.get("lambda", 1.0)) != 1.0:
        return None
    kp, ki = float(kp), float(ki)
    st = DriveStructure.from_meta(ctrl, hold)
    n_ctl = dt / hold
    e = iref - i
    ff = np.zeros_like(u)
    if st.bemf_feedforward:
        speed = log_column(log, "vel")
        if speed is None:
            speed = np.gradient(log_column(log, "pos"), dt)
        ff = float((meta.get("motor") or {}).get("ke", 0.0)) * speed
    integ = u - kp * e - ff
    d_i, d_ff = np.diff(integ), np.diff(ff)
    if (st.speed_loop_dt or hold) >= 0.99 * dt:
        d_ff = np.zeros_like(d_ff)  # a speed loop no faster than the log holds ff over each interval
    base = kp * d_i / (n_ctl * ki * hold) + integ[:-1] + ff[:-1] + (n_ctl - 1) / (2 * n_ctl) * (d_i + d_ff)
    step = kp * (e[:-1] - e[1:]) / n_ctl
    bad = np.zeros(u.size, dtype=bool)
    if st.current_integrator_limit_v is not None:
        bad |= np.abs(integ) >= CLAMP_NEAR * st.current_integrator_limit_v
    if st.u_max is not None:
        bad |= np.abs(u) >= CLAMP_NEAR * st.u_max
    bad = bad | np.r_[bad[1:], False]
    cands = [(c, np.r_[base + c * step, base[-1] + c * step[-1]]) for c in PI_CONVENTIONS]
    return cands, bad


def _voltage_band(log, cutoff_hz: float | None):
    """R, L (and a free Ke) from the voltage equation in one band: :func:`_voltage_band_pi`
    without the chosen PI convention."""
    out = _voltage_band_pi(log, cutoff_hz)
    return None if out is None else out[:-1]


def mean_interval_voltage(log, c: float | None = None) -> tuple[float, np.ndarray] | None:
    """The mean applied voltage of each log interval of a decimated log (:func:`interval_voltages`).

    Args:
        log: Axis log with ``u_q``, ``i_q``, ``i_q_ref`` and ``controller.dt`` below its sample time.
        c: PI discretization (one of :data:`PI_CONVENTIONS`); None: the one whose voltage
            equation fits best (the choice :func:`fit_voltage_equation` makes at fs / 20).

    Returns:
        ``(c, V [V] per interval, held from its sample)``, or None when the log is not
        decimated, lacks ``i_q_ref`` / an integer-order PI, or the voltage equation cannot be fitted.
    """
    u, i = log_column(log, "u_q"), log_column(log, "i_q")
    if u is None or i is None:
        return None
    dt = float(np.median(np.diff(np.asarray(log.t, dtype=float))))
    hold = _declared(dict(getattr(log, "meta", None) or {}), str(getattr(log, "path", None) or "axis log"))[0]
    if hold is None or hold >= 0.99 * dt:
        return None
    rebuilt = interval_voltages(log, u, i, hold, dt)
    if rebuilt is None:
        return None
    if c is None:
        try:
            out = _voltage_band_pi(log, None)
        except (LogFormatError, DataError):
            return None
        if out is None or out[-1] is None:
            return None
        c = out[-1]
    return next((cc, v) for cc, v in rebuilt[0] if cc == c)


def _voltage_band_pi(log, cutoff_hz: float | None):
    """R, L (and a free Ke) from the voltage equation in one band (module docstring).

    Args:
        log: Axis log with ``u_q``, ``i_q`` and ``pos`` or ``vel``.
        cutoff_hz: Zero-phase filter cut-off [Hz]; default fs / 20.

    Returns:
        ``(params, ci95, voltage metrics, residual [V], speed [rad/s], decimated, notes, c)`` or
        None when the log lacks u_q or i_q (``decimated``: biased by aliasing, not rebuilt; ``c``
        the PI convention of the rebuilt interval voltages, None when not rebuilt).

    Raises:
        LogFormatError, DataError: unusable log.
    """
    where = str(getattr(log, "path", None) or "axis log")
    u, i = log_column(log, "u_q"), log_column(log, "i_q")
    if u is None or i is None:
        return None
    meta = dict(getattr(log, "meta", None) or {})
    motor = dict(meta.get("motor") or {})
    t = np.asarray(log.t, dtype=float)
    dt = float(np.median(np.diff(t)))
    fc = default_cutoff_hz(dt) if cutoff_hz is None else float(cutoff_hz)
    hold, delay, u_max = _declared(meta, where)
    hold = dt if hold is None else hold
    decimated = hold < 0.99 * dt
    ratio = float(meta.get("gear_ratio", 1.0)) if meta.get("side", "motor") == "link" else 1.0
    pos, vel = log_column(log, "pos"), log_column(log, "vel")
    if pos is None and vel is None:
        raise LogFormatError(f"{where}: the voltage equation needs motion ('pos' or 'vel')")
    notes: list[str] = []
    bad = np.zeros(u.size, dtype=bool)
    cands = [(None, np.clip(u, -u_max, u_max) if u_max is not None else u)]  # applied: u_q is before the limit
    rebuilt = interval_voltages(log, u, i, hold, dt) if decimated else None
    if rebuilt is not None:
        cands, bad = rebuilt
        hold, decimated = dt, False
    tt = t - t[0]
    if pos is not None:
        p_spl = interpolate.CubicSpline(tt, zero_phase(ratio * pos, dt, fc))
        w_of = lambda x: p_spl(x, 1)  # noqa: E731 - the filtered position's derivative
    else:
        w_of = interpolate.CubicSpline(tt, zero_phase(ratio * vel, dt, fc))
    i_spl = interpolate.CubicSpline(tt, zero_phase(i, dt, fc))
    shift = delay + 0.5 * hold
    edge = int(math.ceil(2.0 / (fc * dt))) + int(math.ceil(shift / dt)) + 1
    if t.size <= 2 * edge + 20:
        raise DataError(f"{where}: {t.size} samples are too few for the voltage equation "
                        f"(needs > {2 * edge + 20})")
    rows = np.arange(edge, t.size - edge)
    if bad.any():  # drop rows whose filter window reaches a clamped / limited interval
        near = np.convolve(bad.astype(float), np.ones(2 * edge + 1), mode="same") > 0
        rows = rows[~near[rows]]
        notes.append(f"voltage equation: {int(bad.sum())} intervals at the declared integrator clamp or u_max "
                     "left out with their filter neighbourhood")
        if rows.size < 20 * edge:
            return None
    ta = tt[rows] + shift
    ii, di, w = i_spl(ta), i_spl(ta, 1), w_of(ta)
    ke = None if motor.get("ke") is None else float(motor["ke"])
    best = None
    for c, volt in cands:
        uf = zero_phase(volt, dt, fc)[rows]
        x = np.column_stack([ii, di] if ke is not None else [ii, di, w])
        y = uf - ke * w if ke is not None else uf
        b, *_ = linalg.lstsq(x, y, lapack_driver="gelsy")
        r = y - x @ b
        if best is None or float(r @ r) < best[0]:
            best = (float(r @ r), c, uf, x, y, b, r)
    _, c, uf, x, y, b, resid = best
    if c is not None:
        notes.append(f"u_q decimated: the voltage equation uses the mean voltage of each log interval rebuilt "
                     f"from the logged current loop (PI discretization c = {c:g}, the best fitting)")
    lags = _lags(dt, fc)
    names = ("R", "L") if ke is not None else ("R", "L", "Ke")
    ci = hac_intervals(x, resid, b, lags, names)
    params = dict(zip(names, (float(v) for v in b)))
    x3 = np.column_stack([ii, di, w])  # the free-Ke check
    b3, *_ = linalg.lstsq(x3, uf, lapack_driver="gelsy")
    ci3 = hac_intervals(x3, uf - x3 @ b3, b3, lags, ("R", "L", "Ke"))
    params["Ke"], ci["Ke"] = float(b3[2]), ci3["Ke"]
    if ke is None:
        notes.append("motor.ke missing: Ke fitted in the voltage equation")
    elif abs(b3[2] / ke - 1.0) > KE_CHECK_REL and (ci3["Ke"] is None or not ci3["Ke"][0] <= ke <= ci3["Ke"][1]):
        notes.append(f"voltage equation: Ke fitted freely is {b3[2]:.4g} V s/rad, motor.ke is {ke:.4g}: "
                     "u_q carries a speed-proportional term the declared motor does not explain")
    ref = float(np.sqrt(np.mean(uf ** 2)))
    rms_ = float(np.sqrt(np.mean(resid ** 2)))
    metrics = {"rms": rms_, "nrmse": rms_ / ref if ref > 0 else None}
    return params, ci, metrics, resid, w, decimated, notes, c


def _torque_band(log, cutoff_hz: float | None):
    """J, B, offset from the torque balance (the linear fit of ``fit_inverse``) in one band, HAC intervals.

    Returns:
        ``(params, ci95)`` with J [kg m^2 or kg], B [N m s/rad or N s/m], offset [N m or N].

    Raises:
        LogFormatError, DataError: unusable log (no motion, no effort channel, no excitation).
    """
    if "u_q" in log.columns:  # the torque balance needs no voltage: skip the inverse model's electrics
        log = dataclasses.replace(log, columns={k: v for k, v in log.columns.items() if k != "u_q"})
    fit = fit_inverse(log, cutoff_hz=cutoff_hz)
    s = fit.filtered(log)
    x = np.column_stack([s.acc, s.vel, np.ones_like(s.vel)])
    beta = np.array([fit.params["J"], fit.params["B"], fit.params["offset"]])
    resid = s.tau - x @ beta
    names = ("J", "B", "offset")
    ci = hac_intervals(x, resid, beta, _lags(s.dt, s.cutoff_hz), names)
    return dict(zip(names, (float(v) for v in beta))), ci


def _widened(ci: dict, a: dict, b: dict) -> dict:
    """Intervals of band ``a`` widened on both sides by the band-consistency term |a - b|."""
    out = {}
    for k, c in ci.items():
        if c is None or k not in b:
            out[k] = c
            continue
        d = abs(a[k] - b[k])
        lo, hi = c[0] - d, c[1] + d
        out[k] = (lo, hi) if 0.5 * (hi - lo) <= NOT_IDENTIFIED_HALF_WIDTH * abs(a[k]) else None
    return out


def _band_pair(log, cutoff_hz: float | None) -> tuple[float | None, float]:
    t = np.asarray(log.t, dtype=float)
    fc = default_cutoff_hz(float(np.median(np.diff(t)))) if cutoff_hz is None else float(cutoff_hz)
    return fc, fc / BAND_CHECK_RATIO


def fit_voltage_equation(log, *, cutoff_hz: float | None = None):
    """R, L (and a free Ke) from the voltage equation (module docstring), band-checked intervals.

    Args:
        log: Axis log with ``u_q``, ``i_q`` and ``pos`` or ``vel``.
        cutoff_hz: Zero-phase filter cut-off [Hz]; default fs / 20.

    Returns:
        ``(params, ci95, voltage metrics, residual [V], speed [rad/s], decimated, notes)`` or
        None when the log lacks u_q or i_q.

    Raises:
        LogFormatError, DataError: unusable log.
    """
    fc, fc2 = _band_pair(log, cutoff_hz)
    out = _voltage_band(log, fc)
    if out is None or out[5]:  # decimated, not rebuilt: a start value only, no band check needed
        return out
    other = _voltage_band(log, fc2)
    if other is None:  # the lower band has too few rows left (clamped intervals): no check, no claim
        return (out[0], {k: None for k in out[1]}, *out[2:-1],
                out[-1] + ["voltage equation: too few unclamped rows for the band check; R, L not identified"])
    return (out[0], _widened(out[1], out[0], other[0]), *out[2:])


def fit_torque_balance(log, *, cutoff_hz: float | None = None):
    """J, B, offset from the torque balance (the linear fit of ``fit_inverse``), band-checked HAC intervals.

    Returns:
        ``(params, ci95)`` with J [kg m^2 or kg], B [N m s/rad or N s/m], offset [N m or N].

    Raises:
        LogFormatError, DataError: unusable log (no motion, no effort channel, no excitation).
    """
    fc, fc2 = _band_pair(log, cutoff_hz)
    p, ci = _torque_band(log, fc)
    return p, _widened(ci, p, _torque_band(log, fc2)[0])


def _split_checked(log, cutoff_hz: float | None, params: dict, ci: dict, notes: list[str]) -> dict:
    """Intervals widened by the split-half term: the largest shift of each estimate when it is
    fitted on either half of the log alone (a right model gives the same value on both halves;
    a bias that depends on what the drive did, e.g. clamped or saturated stretches, does not)."""
    try:
        halves = []
        for h in log.split(0.5):
            v = dict(_torque_band(h, cutoff_hz)[0])
            out = _voltage_band(h, cutoff_hz)
            if out is not None:
                v.update(out[0])
            halves.append(v)
    except (LogFormatError, DataError, ParameterError) as exc:
        notes.append(f"equation error: no split-half check ({exc})")
        return ci
    out = {}
    for k, c in ci.items():
        if c is None or not all(k in h for h in halves):
            out[k] = c
            continue
        d = max(abs(h[k] - params[k]) for h in halves)
        lo, hi = c[0] - d, c[1] + d
        out[k] = (lo, hi) if 0.5 * (hi - lo) <= NOT_IDENTIFIED_HALF_WIDTH * abs(params[k]) else None
    return out


def fit_equation_error(log, *, cutoff_hz: float | None = None) -> EquationErrorFit:
    """Everything the log's channels allow by equation error (module docstring).

    Args:
        log: Axis log (``twin.axislog.AxisLog``).
        cutoff_hz: Zero-phase filter cut-off [Hz]; default fs / 20.

    Returns:
        EquationErrorFit (empty ``params`` when the log allows neither equation).
    """
    params: dict = {}
    ci: dict = {}
    usable: list[str] = []
    notes: list[str] = []
    try:
        p, c = fit_torque_balance(log, cutoff_hz=cutoff_hz)
        params.update(p)
        ci.update(c)
        usable += [k for k in ("J", "B") if c.get(k) is not None]
    except (LogFormatError, DataError) as exc:
        notes.append(f"torque balance not usable: {exc}")
    voltage = resid = speed = None
    decimated = False
    try:
        out = fit_voltage_equation(log, cutoff_hz=cutoff_hz)
    except (LogFormatError, DataError) as exc:
        out = None
        notes.append(f"voltage equation not usable: {exc}")
    if out is not None:
        p, c, voltage, resid, speed, decimated, more = out
        params.update(p)
        ci.update(c)
        notes += more
        if decimated:
            notes.append("u_q is decimated (one control sample per log sample): the voltage equation's R, L "
                         "are biased by aliasing, so they only start the closed-loop replay")
        else:
            usable += [k for k in ("R", "L") if c.get(k) is not None]
    ci = _split_checked(log, cutoff_hz, params, ci, notes)
    usable = [k for k in usable if ci.get(k) is not None]
    for k in ("J", "B", "R", "L"):
        if k in params and ci.get(k) is None:
            notes.append(f"equation error: {k} not identified by this log (95 % interval wider than "
                         f"{NOT_IDENTIFIED_HALF_WIDTH:.0%} of the value)")
    return EquationErrorFit(params, ci, tuple(usable), voltage, resid, speed, decimated, tuple(notes))


def _width(ci, v: float) -> float:
    """Relative width of a 95 % interval [-] (inf when not identified)."""
    return math.inf if ci is None or not v else (ci[1] - ci[0]) / abs(v)


def combine(names, replay: dict, replay_ci: dict, ee: EquationErrorFit | None):
    """Which value is reported per parameter, and where the two methods disagree.

    Rule: a parameter the equation error identifies without a bias by design
    (``ee.usable``) is reported from it (its fit does not depend on the controller, and its
    interval is the honest one) unless the replay's interval is narrower (relative width):
    regressor noise (a coarse encoder differentiated twice, current noise) widens the
    band-checked equation-error interval where it biases the estimate, and the replay, which
    differentiates nothing, is then the better one (measured on the own benchmark: J -21 %,
    L -39 % by equation error on a 14-bit encoder log at 8 kHz). Every other parameter comes
    from the closed-loop replay. Where both
    ran, both values and intervals are kept (``cross_check``); they disagree when both
    intervals exist and do not overlap AND the values differ by more than :data:`AGREE_REL`.

    Args:
        names: Matched parameter names.
        replay: Closed-loop values by name (SI).
        replay_ci: Closed-loop 95 % intervals by name (None = not identified).
        ee: The equation-error fit (None when it was not possible).

    Returns:
        ``(values, ci95, methods, cross_check, disagreeing names)``.
    """
    values, ci, methods, cross, disagree = {}, {}, {}, {}, []
    for k in names:
        own = ee is not None and k in ee.usable and _width(ee.ci95.get(k), ee.params[k]) <= _width(
            replay_ci.get(k), replay[k])
        values[k] = ee.params[k] if own else replay[k]
        ci[k] = ee.ci95[k] if own else replay_ci.get(k)
        methods[k] = "equation_error" if own else "closed_loop"
        if ee is not None and k in ee.params:
            a, b = ee.ci95.get(k), replay_ci.get(k)
            cross[k] = {"equation_error": ee.params[k], "equation_error_ci95": a,
                        "closed_loop": replay[k], "closed_loop_ci95": b}
            far = abs(math.log(max(replay[k], 1e-300) / max(ee.params[k], 1e-300))) > AGREE_REL.get(k, 0.02)
            if own and far and a is not None and b is not None and (a[1] < b[0] or b[1] < a[0]):
                disagree.append(k)
    return values, ci, methods, cross, disagree
