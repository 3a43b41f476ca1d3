"""Inverse-model identification: effort predicted from measured motion.

Behavioral matching, way (b): used when the controller that ran while a log was recorded
is unknown, so the log cannot be replayed in closed loop. The drive's equations are
inverted: from the measured motion the effort that must have produced it is predicted
and compared with the measured effort.

Mechanics (the effort channel):
    tau = J acc + B vel + offset + sum_k extra_k(theta_k; pos, vel, acc)
with ``tau = Kt i_q`` [N m] when the log has ``i_q`` (motion taken on the motor side,
``pos_motor = gear_ratio * pos_link`` for link-side logs), or ``tau = effort`` [N m or N]
when the log has an ``effort`` column (motion on the log's own side; for a prismatic axis
J is the mass [kg] and B the viscous coefficient [N s/m]).

Electrics (when ``u_q`` and ``i_q`` are logged):
    u_q = R i_q + L di_q/dt + Ke w_motor
with Ke from ``motor.ke`` (or fitted on request). ``u_q[k]`` is the command held over
[t_k, t_k + h) (zero-order hold, how a digital drive applies it; h = ``controller.dt``,
else the log's sample time), so the equation is used integrated over that interval:
``u_q[k] = R mean(i) + L (i(t_k+h) - i(t_k)) / h + Ke (pos(t_k+h) - pos(t_k)) / h``, the
filtered current and position continued between samples by cubic splines. When the log is
decimated (h < sample time), the logged u_q samples are single control periods of a
signal that varies within the log interval (aliasing; measured: R +35 %, L +79 % on a
2 kHz log of a 10 kHz drive), so R and L are then NOT fitted (a note says why): log u_q
at the control rate (or its interval mean, and pass u_hold = the sample time) for the
inverse way, or use the closed-loop replay (which samples the twin the same way).

Derivatives and filtering: every signal (position, current, effort, voltage) goes
through the SAME zero-phase filter, a 4th-order Butterworth applied forward and backward
(``scipy.signal.filtfilt``; 8th-order magnitude, no phase lag), with cut-off
``f_c = fs / 20`` by default (fs = sample rate). Velocity and acceleration are then
5-point central differences of the filtered position (relative gain error
(w dt)^4 / 30 < 1e-4 below f_c at fs / 20). Because the filter and the difference
operators are linear and time-invariant they commute, so the linear equations above hold
exactly between the filtered signals (the usual IDIM practice: no filter bias); the
filter only removes noise (encoder quantization, current noise) above f_c, where fs / 20
keeps ten samples per cut-off period. ``2 * fs / f_c`` samples are dropped at both ends
(filter transients). Logged velocity is used only when the log has no position (it is
then integrated by the same operators: vel filtered, acc its derivative).

Estimation: J, B, the offset, and the parameters of any extra term declared linear are
found by linear least squares (exact). Nonlinear extra terms (``TorqueTerm.linear`` is
False) are found by variable projection: a global PSO stage (``tuning.pso``) over their
bounds, each particle's cost being the residual left after the exact linear solve, then a
local ``scipy.optimize.least_squares`` refinement of all parameters jointly. Nonlinear
parameters are searched in log10 where their bounds are positive and span >= 100x
(``tuning.space.ParamSpace``). A term whose ``linear`` is None is checked numerically on
the log (f(0) = 0, additivity, homogeneity) and solved by least squares when linear.
Extra terms are evaluated on the FILTERED motion (not filtered afterwards): exact for
terms linear in the motion, an approximation for nonlinear ones (e.g. sign(v) near
reversals), as in IDIM practice.

Confidence intervals (95 %): ``theta +- t_{0.975, dof} * sqrt(diag(s^2 (Jac^T Jac)^-1))``
with ``s^2`` = residual sum of squares / (N - p). The residuals of signals filtered at
f_c are correlated over about ``fs / (2 f_c)`` samples, so the covariance is inflated by
``N / N_eff`` with ``N_eff = N * 2 f_c / fs`` effective independent samples (and
``dof = N_eff - p``). Without this, intervals would be ~sqrt(10) times too narrow.

Extensibility (the gap diagnosis): an extra term is anything :func:`as_torque_term`
accepts: a :class:`TorqueTerm` or an object with ``name``, ``param_names``, bounds and a
vectorized ``torque(params[n, k], pos[T], vel[T], acc[T]) -> [n, T]`` [N m or N].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Sequence

import numpy as np
from scipy import interpolate, linalg, optimize, signal, stats

from twin.errors import DataError, LogFormatError, ParameterError
from twin.metrics import rms

__all__ = ["TorqueTerm", "InverseFit", "fit_inverse", "as_torque_term", "filtered_motion",
           "FilteredLog", "default_cutoff_hz", "coulomb_term", "param_intervals", "zero_phase", "derivative",
           "log_column"]

TorqueFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class TorqueTerm:
    """One extra torque (force) term of the inverse model.

    Args:
        name: Term name (e.g. ``coulomb_friction``); prefixes its parameter names.
        param_names: Names of its k parameters.
        lo: Lower bounds of the parameters (same units as the parameters).
        hi: Upper bounds.
        torque: Vectorized ``torque(params[n, k], pos[T], vel[T], acc[T]) -> [n, T]``
            [N m or N], motion in [rad, rad/s, rad/s^2] or [m, m/s, m/s^2].
        linear: True if the torque is linear in the parameters (it is then solved by
            least squares with J and B instead of by PSO); None = detect numerically
            on the log being fitted.
        units: Units of the parameters (for reports), optional.
        needs_dt: Pass ``dt=`` [s] to ``torque`` (dynamic effects that integrate).
    """

    name: str
    param_names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    torque: TorqueFn
    linear: bool | None = False
    units: tuple[str, ...] = ()
    needs_dt: bool = False

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.param_names)
        lo = tuple(float(v) for v in self.lo)
        hi = tuple(float(v) for v in self.hi)
        object.__setattr__(self, "param_names", names)
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "units", tuple(self.units))
        if not names:
            raise ParameterError(f"TorqueTerm {self.name!r} has no parameters; give param_names")
        if not (len(lo) == len(hi) == len(names)):
            raise ParameterError(f"TorqueTerm {self.name!r}: {len(names)} names but {len(lo)} lower and "
                                 f"{len(hi)} upper bounds; give one bound pair per parameter")
        for n, a, b in zip(names, lo, hi):
            if not (math.isfinite(a) and math.isfinite(b) and a < b):
                raise ParameterError(f"TorqueTerm {self.name!r}.{n}: bounds [{a:g}, {b:g}] must be finite "
                                     "with lower < upper")
        if not callable(self.torque):
            raise ParameterError(f"TorqueTerm {self.name!r}.torque must be callable")

    @property
    def k(self) -> int:
        """Number of parameters of this term."""
        return len(self.param_names)

    def qualified_names(self) -> list[str]:
        """Parameter names prefixed by the term name (``coulomb_friction.tau_c``)."""
        return [f"{self.name}.{n}" for n in self.param_names]

    def evaluate(self, params: np.ndarray, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray,
                 dt: float | None = None) -> np.ndarray:
        """Torque for a batch of parameter rows, checked to be [n, T]."""
        p = np.atleast_2d(np.asarray(params, dtype=float))
        out = self.torque(p, pos, vel, acc, dt=dt) if self.needs_dt else self.torque(p, pos, vel, acc)
        out = np.asarray(out, dtype=float)
        if out.shape != (p.shape[0], pos.shape[0]):
            raise ParameterError(f"TorqueTerm {self.name!r}.torque returned shape {out.shape}; "
                                 f"expected {(p.shape[0], pos.shape[0])} (n parameter rows x T samples)")
        return out


def _effect_term(effect: Any) -> TorqueTerm:
    """A ``twin.effects`` effect instance as a term: free parameters fitted, frozen pinned."""
    from twin import effects as fx

    if effect.name not in fx.ALGEBRAIC_EFFECTS + fx.DYNAMIC_EFFECTS:
        raise ParameterError(f"effect {effect.name!r} acts on signals, not as a torque; only "
                             f"{', '.join(fx.ALGEBRAIC_EFFECTS + fx.DYNAMIC_EFFECTS)} can be extra terms")
    full = effect.to_vector()
    free = ~effect.frozen()
    lo, hi = effect.bounds()
    names = tuple(n for n, f in zip(effect.param_names(), free) if f)
    units = effect.units()
    kw = {"gravity_table": effect.tau_grid} if isinstance(effect, fx.TableGravity) else {}

    def torque(p, pos, vel, acc, dt=None):
        rows = np.tile(full, (p.shape[0], 1))
        rows[:, free] = p
        return fx.effect_torque(effect.name, rows, pos, vel, acc, dt=dt, **kw)

    return TorqueTerm(effect.name, names, tuple(lo[free]), tuple(hi[free]), torque, None,
                      tuple(units[n] for n in names), needs_dt=effect.name in fx.DYNAMIC_EFFECTS)


def as_torque_term(obj: Any) -> TorqueTerm:
    """Adapt an extra term to :class:`TorqueTerm`.

    Accepts a TorqueTerm; an effect instance of ``twin.effects`` (its free parameters are
    fitted within ``bounds()``, frozen ones kept at the instance's values); or any object
    exposing ``name``, ``param_names``, bounds as ``lo``/``hi`` or ``bounds`` ((lo, hi)
    pairs or a (lo[], hi[]) pair), a vectorized ``torque`` callable and optionally
    ``linear`` and ``units``.
    """
    if isinstance(obj, TorqueTerm):
        return obj
    if hasattr(obj, "PARAMS") and hasattr(obj, "frozen") and hasattr(obj, "to_vector"):
        return _effect_term(obj)
    name = getattr(obj, "name", None)
    names = getattr(obj, "param_names", None)
    names = names() if callable(names) else names
    torque = getattr(obj, "torque", None)
    if name is None or names is None or torque is None:
        raise ParameterError(f"extra term {obj!r} is not usable: it needs name, param_names, bounds and a "
                             "vectorized torque(params[n,k], pos, vel, acc) -> [n,T]")
    lo, hi = getattr(obj, "lo", None), getattr(obj, "hi", None)
    if lo is None or hi is None:
        bounds = getattr(obj, "bounds", None)
        bounds = bounds() if callable(bounds) else bounds
        if bounds is None:
            raise ParameterError(f"extra term {name!r} has no bounds (lo/hi or bounds)")
        b = np.asarray(bounds, dtype=float)
        if b.shape == (len(names), 2):
            lo, hi = b[:, 0], b[:, 1]
        elif b.shape == (2, len(names)):
            lo, hi = b[0], b[1]
        else:
            raise ParameterError(f"extra term {name!r}: bounds of shape {b.shape} do not match "
                                 f"{len(names)} parameters")
    return TorqueTerm(str(name), tuple(names), tuple(np.ravel(lo)), tuple(np.ravel(hi)), torque,
                      getattr(obj, "linear", None), tuple(getattr(obj, "units", ()) or ()))


def coulomb_term() -> TorqueTerm:
    """Symmetric Coulomb friction ``Fc sign(v)`` as a linear inverse-model term [N m or N]."""
    return TorqueTerm("coulomb", ("Fc",), (0.0,), (1e4,), lambda p, pos, vel, acc: p[:, :1] * np.sign(vel)[None, :],
                      linear=True, units=("N m or N",))


def _is_linear(term: TorqueTerm, s: "FilteredLog", rng_seed: int = 0) -> bool:
    """Numerical check that a term's torque is linear in its parameters on this log.

    f(0) = 0, f(a x) = a f(x) and f(x + y) = f(x) + f(y) at points inside the bounds
    (relative tolerance 1e-9). Any failure (or error) means nonlinear.
    """
    g = np.random.default_rng(rng_seed)
    lo, hi = np.array(term.lo), np.array(term.hi)
    if np.any(lo > 0) or np.any(hi < 0):
        return False  # 0 outside the bounds: cannot be a homogeneous linear term there
    x = lo / 2 + g.random(term.k) * (hi - lo) / 2
    y = lo / 2 + g.random(term.k) * (hi - lo) / 2
    try:
        with np.errstate(all="ignore"):
            f = term.evaluate(np.vstack([np.zeros(term.k), x, y, x + y, 0.5 * x]), s.pos, s.vel, s.acc, s.dt)
    except Exception:  # noqa: BLE001 - any failure just means "treat as nonlinear"
        return False
    if not np.all(np.isfinite(f)):
        return False
    scale = np.max(np.abs(f)) + 1e-300
    tol = 1e-9 * scale
    return bool(np.max(np.abs(f[0])) <= tol and np.max(np.abs(f[3] - f[1] - f[2])) <= tol
                and np.max(np.abs(2 * f[4] - f[1])) <= tol)


# --------------------------------------------------------------------------- signals


def default_cutoff_hz(dt: float) -> float:
    """The default zero-phase filter cut-off, fs / 20 [Hz] for sample time ``dt`` [s]."""
    return 1.0 / (20.0 * dt)


def _zero_phase(x: np.ndarray, dt: float, cutoff_hz: float) -> np.ndarray:
    wn = 2.0 * cutoff_hz * dt  # fraction of Nyquist
    if not 0.0 < wn < 1.0:
        raise ParameterError(f"filter cut-off {cutoff_hz:g} Hz must lie in (0, {0.5 / dt:g}) Hz "
                             "(below the Nyquist frequency of the log)")
    sos = signal.butter(4, wn, output="sos")
    # odd extension over ten cut-off periods: start-up transients stay below 1e-10
    pad = min(x.size - 1, 10 * int(math.ceil(1.0 / (cutoff_hz * dt))))
    return signal.sosfiltfilt(sos, x, padlen=pad)


def _derivative(x: np.ndarray, dt: float) -> np.ndarray:
    """5-point central difference (3-point, then one-sided, at the two ends) [unit/s]."""
    d = np.empty_like(x)
    d[2:-2] = (x[:-4] - 8.0 * x[1:-3] + 8.0 * x[3:-1] - x[4:]) / (12.0 * dt)
    d[1] = (x[2] - x[0]) / (2 * dt)
    d[-2] = (x[-1] - x[-3]) / (2 * dt)
    d[0] = (x[1] - x[0]) / dt
    d[-1] = (x[-1] - x[-2]) / dt
    return d


def zero_phase(x: np.ndarray, dt: float, cutoff_hz: float) -> np.ndarray:
    """The module's zero-phase filter (4th-order Butterworth forward and backward) of ``x``
    sampled every ``dt`` [s] at ``cutoff_hz`` [Hz] (the one filter every signal goes through)."""
    return _zero_phase(x, dt, cutoff_hz)


def derivative(x: np.ndarray, dt: float) -> np.ndarray:
    """The module's 5-point central difference of ``x`` sampled every ``dt`` [s] [unit/s]."""
    return _derivative(x, dt)


def log_column(log, name: str) -> np.ndarray | None:
    """Column ``name`` of a log as float, short gaps (<= 5 %) interpolated; None if absent or empty.

    Raises:
        DataError: More than 5 % of the column is missing.
    """
    return _column(log, name)


def _column(log, name: str) -> np.ndarray | None:
    cols = log.columns
    if name not in cols:
        return None
    x = np.asarray(cols[name], dtype=float)
    bad = ~np.isfinite(x)
    if bad.all():
        return None
    if bad.any():
        if bad.mean() > 0.05:
            raise DataError(f"{_where(log)}: column {name!r} misses {bad.sum()} of {x.size} samples (> 5 %); "
                            "the inverse model needs a nearly complete series")
        idx = np.arange(x.size)
        x = x.copy()
        x[bad] = np.interp(idx[bad], idx[~bad], x[~bad])  # short gaps: linear interpolation
    return x


def _where(log) -> str:
    return str(getattr(log, "path", None) or "axis log")


def _meta(log) -> dict:
    return dict(getattr(log, "meta", None) or {})


@dataclass(frozen=True)
class FilteredLog:
    """A log's signals, zero-phase filtered, on the side the parameters refer to.

    Attributes:
        t: Sample times of the kept (interior) samples [s].
        pos, vel, acc: Filtered motion [rad, rad/s, rad/s^2] or [m, m/s, m/s^2].
        tau: Filtered effort in torque units [N m] (or force [N]).
        channel: Name of the effort channel (``i_q`` or ``effort``).
        channel_scale: Channel value per torque unit (1/Kt for i_q, 1 for effort).
        i_q, di_q, u_q, w_motor: Filtered electrics (None without u_q / i_q).
        cutoff_hz: Filter cut-off used [Hz].
        dt: Sample time [s].
        joint_type: ``revolute`` or ``prismatic``.
    """

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    tau: np.ndarray
    channel: str
    channel_scale: float
    i_q: np.ndarray | None
    di_q: np.ndarray | None
    u_q: np.ndarray | None
    w_motor: np.ndarray | None
    cutoff_hz: float
    dt: float
    joint_type: str
    keep: slice

    @property
    def measured(self) -> np.ndarray:
        """Filtered measured effort channel (A for i_q, N m / N for effort)."""
        return self.tau * self.channel_scale


def _hold_time(meta: dict, dt: float, u_hold: float | None) -> float:
    if u_hold is not None:
        h = float(u_hold)
    else:
        h = float((meta.get("controller") or {}).get("dt") or dt)
    if not (math.isfinite(h) and 0.0 <= h <= dt * 1.0001):
        raise ParameterError(f"u_hold = {h:g} s must lie in [0, log sample time {dt:g} s]")
    return h


def filtered_motion(log, cutoff_hz: float | None = None, u_hold: float | None = None) -> FilteredLog:
    """Filter a log and derive velocity / acceleration (see the module docstring).

    Args:
        log: An axis log (``twin.axislog.AxisLog``: ``t``, ``columns``, ``meta``).
        cutoff_hz: Zero-phase filter cut-off [Hz]; default fs / 20.
        u_hold: How long each u_q sample is held [s]; default the log's
            ``controller.dt``, else its sample time.

    Raises:
        LogFormatError: A needed column or metadata field is missing.
        DataError: The log is too short or too irregular for the filter.
    """
    t = np.asarray(log.t, dtype=float)
    meta = _meta(log)
    where = _where(log)
    if t.size < 50:
        raise DataError(f"{where}: {t.size} samples; the inverse model needs at least 50")
    steps = np.diff(t)
    dt = float(np.median(steps))
    if not dt > 0 or np.max(np.abs(steps - dt)) > 0.5 * dt:
        raise DataError(f"{where}: sampling is not near-uniform (median dt {dt:g} s, worst step "
                        f"{steps[np.argmax(np.abs(steps - dt))]:g} s); resample the log to a uniform grid first")
    fc = default_cutoff_hz(dt) if cutoff_hz is None else float(cutoff_hz)
    edge = int(math.ceil(2.0 / (fc * dt)))
    if t.size <= 2 * edge + 20:
        raise DataError(f"{where}: {t.size} samples are too few for a {fc:g} Hz filter "
                        f"(needs > {2 * edge + 20}: {edge} filter-transient samples are dropped at each end)")
    keep = slice(edge, t.size - edge)
    joint_type = str(meta.get("joint_type", "revolute"))
    side = str(meta.get("side", "motor"))
    motor = dict(meta.get("motor") or {})

    pos, vel, i_q, effort, u_q = (_column(log, c) for c in ("pos", "vel", "i_q", "effort", "u_q"))
    if pos is None and vel is None:
        raise LogFormatError(f"{where}: no motion column; the inverse model needs 'pos' or 'vel'")
    if i_q is not None:
        channel = "i_q"
        if "kt" not in motor:
            raise LogFormatError(f"{where}: column 'i_q' needs metadata field motor.kt [N m/A] to turn current "
                                 "into torque; add it to the log's JSON")
        kt = float(motor["kt"])
        tau_raw = kt * i_q
        scale = 1.0 / kt
        ratio = 1.0
        if side == "link":  # current drives the motor: work on the motor side
            if "gear_ratio" not in meta:
                raise LogFormatError(f"{where}: side 'link' with 'i_q' needs metadata field gear_ratio "
                                     "(motor = ratio x link)")
            ratio = float(meta["gear_ratio"])
    elif effort is not None:
        channel, tau_raw, scale, ratio = "effort", effort, 1.0, 1.0
    else:
        raise LogFormatError(f"{where}: no effort column; the inverse model needs 'i_q' or 'effort'")

    if pos is not None:
        pos_f = _zero_phase(ratio * pos, dt, fc)
        vel_f = _derivative(pos_f, dt)
    else:
        vel_f = _zero_phase(ratio * vel, dt, fc)
        pos_f = np.concatenate([[0.0], np.cumsum(0.5 * (vel_f[1:] + vel_f[:-1]) * dt)])
    acc_f = _derivative(vel_f, dt)
    tau_f = _zero_phase(tau_raw, dt, fc)

    i_f = di_f = u_f = w_m = None
    if u_q is not None and i_q is not None:
        # u_q[k] is the command held over [t_k, t_k + h) (zero-order hold, h = the
        # controller period): integrated over that interval the voltage equation reads
        # u_q[k] = R mean(i) + L (i(t_k + h) - i(t_k)) / h + Ke (pos(t_k + h) - pos(t_k)) / h,
        # with the filtered current and position continued between samples by cubic splines.
        hold = _hold_time(meta, dt, u_hold)
        tt = t - t[0]
        i_spl = interpolate.CubicSpline(tt, _zero_phase(i_q, dt, fc))
        p_spl = interpolate.CubicSpline(tt, pos_f)
        if hold > 0:
            i_int = i_spl.antiderivative()
            i_f = (i_int(tt + hold) - i_int(tt)) / hold
            di_f = (i_spl(tt + hold) - i_spl(tt)) / hold
            w_m = (p_spl(tt + hold) - p_spl(tt)) / hold  # motor side whenever i_q is the channel
        else:
            i_f, di_f, w_m = i_spl(tt), i_spl(tt, 1), p_spl(tt, 1)
        u_f = _zero_phase(u_q, dt, fc)
    k = keep
    return FilteredLog(t[k], pos_f[k], vel_f[k], acc_f[k], tau_f[k], channel, scale,
                       None if i_f is None else i_f[k], None if di_f is None else di_f[k],
                       None if u_f is None else u_f[k], None if w_m is None else w_m[k],
                       fc, dt, joint_type, keep)


# --------------------------------------------------------------------------- fitting


def _metrics(resid: np.ndarray, measured: np.ndarray) -> dict:
    rms_ = rms(resid)
    ref = rms(measured)
    return {"rms": rms_, "nrmse": rms_ / ref if ref > 0 else None}


def param_intervals(jac: np.ndarray, resid: np.ndarray, x: np.ndarray, n_eff_ratio: float,
               names: Sequence[str]) -> dict[str, tuple[float, float] | None]:
    """95 % intervals of least-squares parameters, inflated for correlated residuals (module docstring).

    Args:
        jac: Residual Jacobian [n samples, p parameters].
        resid: Residual at the optimum [n] (channel units).
        x: Parameter values at the optimum [p].
        n_eff_ratio: Effective / actual number of samples (the filter's correlation) [-].
        names: Parameter names [p].

    Returns:
        ``{name: (lo, hi)}``, None where the interval cannot be computed.
    """
    n, p = jac.shape
    n_eff = max(n * n_eff_ratio, p + 1.0)
    dof = n_eff - p
    s2 = float(resid @ resid) / max(n - p, 1)
    tq = float(stats.t.ppf(0.975, dof))
    try:
        cov = linalg.pinvh(jac.T @ jac) * s2 * (n / n_eff)
        half = tq * np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except (linalg.LinAlgError, ValueError):
        half = np.full(p, np.nan)
    out: dict[str, tuple[float, float] | None] = {}
    for name, v, h in zip(names, x, half):
        out[name] = (float(v - h), float(v + h)) if np.isfinite(h) else None
    return out


def _check_excitation(a: np.ndarray, names: Sequence[str], where: str) -> None:
    norms = np.linalg.norm(a, axis=0)
    for name, nrm in zip(names, norms):
        if not nrm > 0:
            raise DataError(f"{where}: regressor {name!r} is identically zero; the log does not excite it "
                            "(e.g. constant speed gives no acceleration to identify J)")
    s = np.linalg.svd(a / norms, compute_uv=False)
    if s[-1] < 1e-9 * s[0]:
        raise DataError(f"{where}: regressors {', '.join(names)} are (nearly) collinear (condition "
                        f"{s[0] / s[-1]:.3g}); the log does not excite them independently")


@dataclass(frozen=True)
class _Model:
    """What predict() needs: the terms, their split and the filter."""

    terms: tuple[TorqueTerm, ...]
    fit_offset: bool
    cutoff_hz: float
    lin_names: tuple[str, ...]
    nl_names: tuple[str, ...]

    def linear_design(self, s: FilteredLog) -> np.ndarray:
        cols = [s.acc, s.vel]
        if self.fit_offset:
            cols.append(np.ones_like(s.vel))
        for term in self.terms:
            if term.linear:
                cols.extend(term.evaluate(np.eye(term.k), s.pos, s.vel, s.acc, s.dt))
        return np.column_stack(cols)

    def nonlinear_torque(self, s: FilteredLog, theta: np.ndarray) -> np.ndarray:
        """Sum of the nonlinear terms' torque, theta [n, k_total] -> [n, T]."""
        theta = np.atleast_2d(theta)
        total = np.zeros((theta.shape[0], s.vel.size))
        j = 0
        for term in self.terms:
            if not term.linear:
                total += term.evaluate(theta[:, j:j + term.k], s.pos, s.vel, s.acc, s.dt)
                j += term.k
        return total


@dataclass(frozen=True)
class InverseFit:
    """Result of :func:`fit_inverse`.

    Attributes:
        params: Identified values by name: ``J`` [kg m^2 or kg], ``B`` [N m s/rad or
            N s/m], ``offset`` [N m or N], extra terms as ``term.param``, and ``R`` [ohm],
            ``L`` [H] (``Ke`` [V s/rad] if fitted) when the log has u_q.
        ci95: 95 % confidence interval (lo, hi) per parameter (None if not computable).
        t: Times of the training samples used [s].
        residual: Measured minus predicted effort channel on those samples (A or N m / N).
        rms: RMS of the residual (channel units).
        nrmse: rms / rms of the measured (filtered) channel [-].
        channel: ``i_q`` or ``effort``.
        voltage: ``{"rms", "nrmse"}`` of the voltage equation [V] (None without u_q).
        history: Best PSO cost per iteration (empty without nonlinear terms).
        notes: Anything the caller should know (e.g. why R, L are absent).
    """

    params: dict[str, float]
    ci95: dict[str, tuple[float, float] | None]
    t: np.ndarray
    residual: np.ndarray
    rms: float
    nrmse: float | None
    channel: str
    voltage: dict | None = None
    history: tuple[float, ...] = ()
    notes: tuple[str, ...] = ()
    model: _Model = field(default=None, repr=False)

    def filtered(self, log) -> FilteredLog:
        """The log filtered the way this fit was (same cut-off in Hz)."""
        return filtered_motion(log, self.model.cutoff_hz)

    def predict_filtered(self, s: FilteredLog) -> np.ndarray:
        """Predicted effort channel on the kept samples of a filtered log."""
        m = self.model
        beta = np.array([self.params[n] for n in m.lin_names])
        tau = m.linear_design(s) @ beta
        if m.nl_names:
            theta = np.array([self.params[n] for n in m.nl_names])
            tau = tau + m.nonlinear_torque(s, theta)[0]
        return tau * s.channel_scale

    def predict(self, log) -> np.ndarray:
        """Predicted effort channel for a (held-out) log, on all its samples [A or N m / N].

        The first/last filter-transient samples (see the module docstring) are NaN.
        """
        s = self.filtered(log)
        out = np.full(np.asarray(log.t).size, np.nan)
        out[s.keep] = self.predict_filtered(s)
        return out

    def score(self, log) -> dict:
        """Gap of this fit on a (held-out) log: ``{"rms", "nrmse"}`` on the effort channel."""
        s = self.filtered(log)
        return _metrics(s.measured - self.predict_filtered(s), s.measured)


def _fit_nonlinear(model: _Model, s: FilteredLog, a: np.ndarray, bounds: tuple[Sequence[float], Sequence[float]], *,
                   rng: np.random.Generator, particles: int, iterations: int, callback, notes: list[str]):
    """The nonlinear terms by PSO on the cost with the linear part projected out, then all jointly.

    Returns:
        (x: linear then nonlinear parameter values, jac: residual Jacobian, resid: residual
        torque, history: the PSO's best cost per iteration).
    """
    from tuning.pso import pso  # lazy: only the nonlinear path needs the optimizer
    from tuning.space import Param, ParamSpace

    y = s.tau
    q, _ = linalg.qr(a, mode="economic")
    lo, hi = np.array(bounds[0]), np.array(bounds[1])
    # search in log10 where a bound pair spans two decades or more (and is positive)
    space = ParamSpace(Param(n, a_, b_, log=bool(a_ > 0 and b_ / a_ >= 100.0))
                       for n, a_, b_ in zip(model.nl_names, lo, hi))
    lo_s = np.array([p.to_search(p.lo) for p in space.params], dtype=float)
    hi_s = np.array([p.to_search(p.hi) for p in space.params], dtype=float)

    def projected_cost(theta: np.ndarray) -> np.ndarray:
        r = y[None, :] - model.nonlinear_torque(s, theta)
        c = np.einsum("nt,nt->n", r, r) - np.sum((r @ q) ** 2, axis=1)
        return np.where(np.isfinite(c), c, np.inf)

    res = pso(lambda xs: projected_cost(space.physical_matrix(xs)), lo_s, hi_s, particles=particles,
              iterations=iterations, rng=rng, callback=callback)
    theta0 = np.clip(space.physical_matrix(np.asarray(res.x, dtype=float)[None, :])[0], lo, hi)
    history = tuple(float(v) for v in getattr(res, "history", ()))
    r0 = y - model.nonlinear_torque(s, theta0)[0]
    beta0, *_ = linalg.lstsq(a, r0, lapack_driver="gelsy")
    p_lin = len(model.lin_names)

    def residual(v: np.ndarray) -> np.ndarray:
        return y - a @ v[:p_lin] - model.nonlinear_torque(s, v[p_lin:])[0]

    span = np.maximum(np.abs(beta0), 1e-12)
    lsq = optimize.least_squares(
        residual, np.concatenate([beta0, theta0]),
        bounds=(np.concatenate([np.full(p_lin, -np.inf), lo]), np.concatenate([np.full(p_lin, np.inf), hi])),
        x_scale=np.concatenate([span, hi - lo]), method="trf")
    if lsq.cost * 2 > float(projected_cost(theta0[None, :])[0]) * (1 + 1e-9):
        notes.append("local refinement did not improve on the PSO optimum")
    return lsq.x, -lsq.jac, lsq.fun, history


def _fit_voltage(log, s: FilteredLog, *, u_hold: float | None, fit_ke: bool, n_eff_ratio: float, where: str,
                 params: dict, ci95: dict, notes: list[str]) -> dict | None:
    """R, L (Ke) from the voltage equation, added to ``params`` / ``ci95``; its ``{"rms", "nrmse"}`` [V] or None."""
    decimated = s.u_q is not None and u_hold is None and _hold_time(_meta(log), s.dt, None) < 0.99 * s.dt
    if decimated:
        notes.append("u_q is decimated (each sample held for one controller period, shorter than a log "
                     "sample): the voltage equation would be biased by aliasing, so R and L are not fitted; "
                     "use the closed-loop replay, or pass u_hold if u_q is the mean over each sample")
    elif s.u_q is not None:
        meta = _meta(log)
        motor = dict(meta.get("motor") or {})
        cols, vnames, target = [s.i_q, s.di_q], ["R", "L"], s.u_q.copy()
        if fit_ke or "ke" not in motor:
            cols.append(s.w_motor)
            vnames.append("Ke")
            if not fit_ke:
                notes.append("motor.ke missing: Ke fitted in the voltage equation")
        else:
            target = target - float(motor["ke"]) * s.w_motor
        av = np.column_stack(cols)
        _check_excitation(av, vnames, where)
        bv, *_ = linalg.lstsq(av, target, lapack_driver="gelsy")
        rv = target - av @ bv
        params.update({n: float(v) for n, v in zip(vnames, bv)})
        ci95.update(param_intervals(av, rv, bv, n_eff_ratio, vnames))
        return _metrics(rv, s.u_q)
    else:
        notes.append("no u_q (or no i_q) column: R and L are not identifiable by the inverse model")
    return None


def fit_inverse(log, *, extra: Sequence[Any] = (), rng: np.random.Generator | None = None,
                cutoff_hz: float | None = None, u_hold: float | None = None, fit_offset: bool = True,
                fit_ke: bool = False,
                particles: int = 40, iterations: int = 50, callback=None) -> InverseFit:
    """Identify J, B (offset, extra terms) and R, L of a log by the inverse model.

    Args:
        log: Axis log (``t``, ``columns``, ``meta``) with motion (pos or vel) and effort
            (i_q or effort).
        extra: Extra torque terms (anything :func:`as_torque_term` accepts), fitted jointly.
        rng: Seeded generator for the PSO stage (required if a term is nonlinear).
        cutoff_hz: Zero-phase filter cut-off [Hz]; default fs / 20.
        u_hold: Hold time of each u_q sample [s]; default ``controller.dt`` or the sample time.
        fit_offset: Fit a constant torque offset [N m or N].
        fit_ke: Fit Ke in the voltage equation instead of using ``motor.ke``.
        particles: PSO particles for the nonlinear terms.
        iterations: PSO iterations.
        callback: Passed to ``tuning.pso.pso`` (progress).

    Returns:
        InverseFit.

    Raises:
        LogFormatError, DataError, ParameterError: unusable log or terms.
    """
    where = _where(log)
    s = filtered_motion(log, cutoff_hz, u_hold)
    terms = tuple(as_torque_term(e) for e in extra)
    terms = tuple(t if t.linear is not None else replace(t, linear=_is_linear(t, s)) for t in terms)
    lin_names = ["J", "B"] + (["offset"] if fit_offset else [])
    nl_names: list[str] = []
    nl_lo: list[float] = []
    nl_hi: list[float] = []
    for term in terms:
        if term.linear:
            lin_names += term.qualified_names()
        else:
            nl_names += term.qualified_names()
            nl_lo += term.lo
            nl_hi += term.hi
    if len(set(lin_names + nl_names)) != len(lin_names) + len(nl_names):
        raise ParameterError(f"extra terms give duplicate parameter names: {lin_names + nl_names}; "
                             "each term needs a distinct name")
    model = _Model(terms, fit_offset, s.cutoff_hz, tuple(lin_names), tuple(nl_names))
    a = model.linear_design(s)
    _check_excitation(a, lin_names, where)
    y = s.tau
    n_eff_ratio = min(1.0, 2.0 * s.cutoff_hz * s.dt)
    notes: list[str] = []
    history: tuple[float, ...] = ()

    if not nl_names:
        beta, *_ = linalg.lstsq(a, y, lapack_driver="gelsy")
        names, x, jac = lin_names, beta, a
        resid_tau = y - a @ beta
    else:
        if rng is None:
            raise ParameterError("fit_inverse: nonlinear extra terms need rng (a seeded numpy Generator) "
                                 "for the PSO stage")
        x, jac, resid_tau, history = _fit_nonlinear(model, s, a, (nl_lo, nl_hi), rng=rng, particles=particles,
                                                    iterations=iterations, callback=callback, notes=notes)
        names = lin_names + nl_names

    params = {n: float(v) for n, v in zip(names, x)}
    ci95 = param_intervals(np.asarray(jac), resid_tau, x, n_eff_ratio, names)
    resid = resid_tau * s.channel_scale
    m = _metrics(resid, s.measured)

    voltage = _fit_voltage(log, s, u_hold=u_hold, fit_ke=fit_ke, n_eff_ratio=n_eff_ratio, where=where,
                           params=params, ci95=ci95, notes=notes)
    return InverseFit(params, ci95, s.t, resid, m["rms"], m["nrmse"], s.channel, voltage, history,
                      tuple(notes), model)
