"""Behavioral matching: the twin's drive parameters (J, B, R, L, ...) from a recorded log.

Two ways, chosen by ``method``:

(a) ``closed_loop`` (the paper's way, when the log's JSON has a ``controller``): the
    twin's cascaded loop (``twin.kernel``) is replayed on the log's own speed reference
    ``vel_ref`` with the logged gains, from rest, and its outputs are compared with the
    measured ones. Cost (the paper's equation 5 per channel, normalized so that speed,
    current and voltage weigh the same)::

        J(theta) = sum over c in (w, i_q, u_q) of sum_k (c_real - c_twin)^2 / sum_k c_real^2

    (the i_q / u_q terms when the log has them; k runs over the logged samples; u_q is
    what pins R and L when the current loop is fast). The PSO stage evaluates it for a
    whole swarm in one pass, ``twin.kernel.tracking_cost_batch`` over the three channels
    with weights 1 / (energy h) (no stored responses; its trapezoid rule halves the two
    end samples, a relative change of ~1 / samples); the least-squares stage takes the
    residual vectors from ``twin.kernel.closed_loop_batch``. The measured speed is the central
    difference of the logged position when there is one (logged speeds are often lagging
    estimates), else the logged ``vel``. Stage 1: the improved PSO (``tuning.pso.pso``)
    in log10 coordinates over bounds ``[nominal / span, nominal * span]`` (``span`` = 100
    by default, so a nominal off by 10x either way sits well inside), on the first
    ``global_window_s`` of the training data. Stage 2: ``scipy.optimize.least_squares``
    (trust region) on the residual vector of the same cost over all the training data,
    in log coordinates, with a batched finite-difference Jacobian (one kernel call for
    all columns).

    The replay runs the drive structure the log declares (``controller.structure`` and
    ``controller.u_max``, :mod:`twin.structure`): speed estimate, speed-loop rate,
    back-EMF feed-forward, voltage delay, integrator clamp, inverter limit. Without a
    declaration it is the textbook cascade, fed the TRUE speed; a drive whose speed loop
    sees an undeclared lagging estimate is matched with J within ~0.3 % but R off by 1-9 %
    and B by up to ~50 % (a 1 kHz estimate filter, measured).
(b) ``inverse`` (no controller, or on request): :func:`tuning.inverse_model.fit_inverse`
    (effort predicted from measured motion; R, L from the voltage equation).

``auto`` picks (a) when the log has a controller and ``vel_ref``, else (b).

Nominal values: ``motor.R_nominal``, ``motor.L_nominal``, ``motor.J_rotor`` (J),
``motor.B_nominal`` (B), ``motor.kt``, ``motor.ke`` of the log, overridden by a starting
``plant`` and then by ``nominal=``; a B or J still missing is taken from the inverse model
on the same log (when it has i_q and motion). The ``paper`` plants (transfer functions
Fcn1 = b_e / (s + a_e), Fcn2 = b_m / (s + a_m), speed in rpm) are matched in their own
coefficients ``a_e, b_e, a_m, b_m``.

Equation error first (issue 16 part 2, :mod:`tuning.equation_error`): before the replay,
R, L (Ke as a check) are fitted from the voltage equation and J, B, offset from the torque
balance where the log's channels allow; the replay starts from those values (they replace
the nominal ones as the centre of the search bounds and the start of the least squares).

Which value is reported (``MatchResult.methods``): a parameter the equation error
identifies without a bias by design (``EquationErrorFit.usable``: J, B whenever i_q or
effort and motion are logged; R, L when u_q is logged at the control rate, not decimated)
is reported from it, every other from the replay; where both ran, ``cross_check`` keeps
both. **Structure check**: when both intervals exist, do not overlap and the values differ
by more than the accuracy asked of matching, a note says so and names the likely undeclared
structure (``_structure_check``: a back-EMF feed-forward, one more sample of voltage delay,
each replayed and refitted; the one that halves the replay's cost is named).

Confidence intervals (95 %) of the replay: HAC (Newey-West) sandwich covariance of the
final least-squares step in log coordinates, ``(Jac'Jac)^-1 S (Jac'Jac)^-1`` with ``S`` the
Bartlett-weighted lagged score products up to :data:`REPLAY_HAC_TAUS` integrated
autocorrelation times of the residual (:func:`effective_samples`); ``theta * exp(+- z sd)``
(positive and asymmetric). Wider than ``NOT_IDENTIFIED_HALF_WIDTH`` of the value (or a
direction the data do not see): None, "not identified".

Held-out validation: ``validate=`` a second log (replayed with the matched parameters),
or else a time split: the fit sees the first ``split`` fraction of the samples; the gap is
reported on the rest (closed loop: the whole log is replayed from rest and scored on the
last part only, so nothing of it entered the fit; inverse: the last part is filtered and
predicted on its own).

Big logs (more than ``tuning.windows.MAX_ROWS`` samples): fitted on the most informative
window of the training part and scored on that of the held-out part, each replayed over
its lead-in first (``tuning.windows``; ``MatchResult.window`` and the first note say which).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from scipy import linalg, optimize

from twin.errors import DataError, LogFormatError, ParameterError
from twin.kernel import closed_loop_batch, tracking_cost_batch
from twin.metrics import rms
from twin.params import CascadeGains, FOPIGains, MotorParams
from twin.plants import Plant, get_plant
from twin.structure import S_DELAY, S_EST_COUNTS, S_FF_KE, TEXTBOOK, DriveStructure
from tuning.equation_error import (NOT_IDENTIFIED_HALF_WIDTH, Z95, EquationErrorFit, combine, fit_equation_error,
                                   hac_covariance)
from tuning.inverse_model import fit_inverse
from tuning.match_result import COEFF_PARAMS, UNITS, MatchResult, save_result
from tuning.pso import pso
from tuning.space import Param, ParamSpace
from tuning.windows import MATCH_RULE, WindowRule, choose_windows, informative_window

__all__ = ["MatchResult", "match_log", "save_result", "METHODS", "PHYSICAL_PARAMS", "COEFF_PARAMS", "effective_samples", "prepare_replay",
           "ReplayInput"]

METHODS = ("auto", "closed_loop", "inverse")
PHYSICAL_PARAMS = ("J", "B", "R", "L", "Kt", "Ke")
REPLAY_HAC_TAUS = 4.0
"""Bandwidth of the replay's HAC covariance in integrated autocorrelation times of its
residual [-] (``tuning.match.effective_samples``): a replay's residual drifts with the
trajectory, so the sandwich must reach several correlation times (coverage: docs/diagnosis.md)."""
PSO_STALL_TOL = 1e-3
"""The global stage stops when its best cost improved by less than this fraction over the
last ``tuning.pso.STALL_ITERATIONS`` iterations [-]: it only finds the basin, the least
squares after it find the optimum (bench/bench_match.py: figures with and without)."""
STRUCTURE_GAIN = 0.5
"""Structure check: a candidate structure is named when the replay refitted with it leaves
at most this share of the replay's cost [-] (it halves the gap, far beyond noise)."""


# ----------------------------------------------------------------------------- helpers


def effective_samples(resid: np.ndarray) -> float:
    """Effective number of independent samples of a correlated residual series.

    ``N / tau`` with ``tau = 1 + 2 sum_k rho_k`` summed while the autocorrelation ``rho``
    stays positive (initial positive sequence); ``tau >= 1``.
    """
    r = np.asarray(resid, dtype=float) - np.mean(resid)
    n = r.size
    if n < 4 or not np.any(r):
        return float(n)
    f = np.fft.rfft(r, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    rho = ac / ac[0]
    neg = np.flatnonzero(rho[1:] <= 0)
    stop = (neg[0] + 1) if neg.size else n
    tau = 1.0 + 2.0 * float(np.sum(rho[1:stop]))
    return float(n / max(tau, 1.0))


def _metrics(err: np.ndarray, ref: np.ndarray) -> dict:
    r = rms(ref)
    return {"rms": rms(err), "nrmse": rms(err) / r if r > 0 else None}


def _interp_missing(x: np.ndarray, name: str, where: str) -> np.ndarray:
    bad = ~np.isfinite(x)
    if not bad.any():
        return x
    if bad.mean() > 0.05:
        raise DataError(f"{where}: column {name!r} misses {bad.sum()} of {x.size} samples (> 5 %); "
                        "closed-loop replay needs a nearly complete series")
    idx = np.arange(x.size)
    y = x.copy()
    y[bad] = np.interp(idx[bad], idx[~bad], x[~bad])
    return y


def _where(log) -> str:
    return str(getattr(log, "path", None) or "axis log")


def _gains(ctrl: Mapping, speed_scale: float, where: str) -> np.ndarray:
    """Kernel gain row from the log's controller (SI) in the plant's speed unit."""
    try:
        sp, cu = ctrl["speed"], ctrl["current"]
        g = CascadeGains(FOPIGains(cu["kp"], cu["ki"], cu.get("lambda", 1.0)),
                         FOPIGains(sp["kp"] / speed_scale, sp["ki"] / speed_scale, sp.get("lambda", 1.0)),
                         "fopi")
    except (KeyError, TypeError) as exc:
        raise LogFormatError(f"{where}: controller needs speed.kp, speed.ki, current.kp, current.ki "
                             f"(and optional lambda); missing {exc}") from None
    return np.asarray(g.to_vector6(), dtype=float)


# ----------------------------------------------------------------------------- model space


@dataclass(frozen=True)
class _Model:
    """Maps matched-parameter rows to kernel coefficient rows.

    ``kind`` is ``physical`` (MotorParams names) or ``coeff`` (kernel coefficients).
    """

    kind: str
    base: dict[str, float]
    names: tuple[str, ...]
    i_max: float
    u_max: float
    speed_unit: str

    def coeffs(self, values: np.ndarray) -> np.ndarray:
        v = np.atleast_2d(values)
        n = v.shape[0]
        col = {k: np.full(n, float(x)) for k, x in self.base.items()}
        for j, name in enumerate(self.names):
            col[name] = v[:, j]
        out = np.empty((n, 8))
        if self.kind == "physical":
            R, L, Kt, Ke, J, B = (col[k] for k in ("R", "L", "Kt", "Ke", "J", "B"))
            out[:, 0], out[:, 1], out[:, 2] = R / L, 1.0 / L, Ke / L
            out[:, 3], out[:, 4], out[:, 5] = B / J, Kt / J, 1.0 / J
        else:
            for j, k in enumerate(COEFF_PARAMS):
                out[:, j] = col[k]
        out[:, 6], out[:, 7] = self.i_max, self.u_max
        return out

    def plant(self, values: Mapping[str, float], name: str) -> Plant:
        full = {**self.base, **values}
        if self.kind == "physical":
            m = MotorParams(R=full["R"], L=full["L"], Kt=full["Kt"], Ke=full["Ke"], J=full["J"], B=full["B"],
                            i_max=self.i_max, u_max=self.u_max)
            return Plant.from_motor(m, name=name)
        return Plant(name=name, a_e=full["a_e"], b_e=full["b_e"], c_emf=full["c_emf"], a_m=full["a_m"],
                     b_m=full["b_m"], g_load=full["g_load"], i_max=self.i_max, u_max=self.u_max,
                     speed_unit=self.speed_unit)


def _nominal_physical(log, plant: Plant | None, nominal: Mapping[str, float]) -> tuple[dict, list[str]]:
    meta = dict(getattr(log, "meta", {}) or {})
    motor = dict(meta.get("motor") or {})
    out: dict[str, float] = {}
    for key, name in (("R_nominal", "R"), ("L_nominal", "L"), ("J_rotor", "J"), ("B_nominal", "B"),
                      ("kt", "Kt"), ("ke", "Ke")):
        if motor.get(key) is not None:
            out[name] = float(motor[key])
    if plant is not None and plant.motor is not None:
        m = plant.motor
        for name in PHYSICAL_PARAMS:
            out.setdefault(name, float(getattr(m, name)))
    out.update({k: float(v) for k, v in nominal.items()})
    notes = []
    missing = [k for k in ("J", "B") if k not in out]
    if missing:
        try:
            fit = fit_inverse(log, rng=np.random.default_rng(0))
        except (LogFormatError, DataError) as exc:
            raise ParameterError(f"no nominal {', '.join(missing)}: the log's metadata lacks them and the "
                                 f"inverse model cannot estimate them ({exc}); pass nominal=") from None
        for k in missing:
            out[k] = abs(fit.params[k]) or 1e-6
        notes.append(f"nominal {', '.join(missing)} from the inverse model of the same log")
    return out, notes


# ----------------------------------------------------------------------------- closed loop


@dataclass(frozen=True)
class _Replay:
    """One log prepared for replay: kernel reference, targets, stride."""

    ref: np.ndarray            # [T] kernel-rate reference (plant speed unit)
    dt: float                  # kernel period [s]
    stride: int
    speed: np.ndarray          # [Tr] measured speed (plant speed unit)
    i_q: np.ndarray | None     # [Tr] measured current [A]
    u_q: np.ndarray | None     # [Tr] logged voltage command [V]
    gains: np.ndarray          # [6]
    scale: float               # plant speed unit per rad/s
    skip: int = 0              # first rows replayed but not scored (a window's lead-in)
    structure: np.ndarray = field(default_factory=lambda: TEXTBOOK)  # the log's declared drive structure (twin.structure vector)

    def truncated(self, n_rows: int) -> "_Replay":
        cut = (lambda x: None if x is None else x[:n_rows])
        return _Replay(self.ref[: n_rows * self.stride], self.dt, self.stride, self.speed[:n_rows],
                       cut(self.i_q), cut(self.u_q), self.gains, self.scale, self.skip, self.structure)


def _replay(log, speed_scale: float) -> _Replay:
    where = _where(log)
    meta = dict(getattr(log, "meta", {}) or {})
    ctrl = meta.get("controller")
    if not ctrl:
        raise LogFormatError(f"{where}: closed-loop replay needs the 'controller' metadata "
                             "(type, dt, speed/current gains); use method='inverse' otherwise")
    cols = log.columns
    if "vel_ref" not in cols:
        raise LogFormatError(f"{where}: closed-loop replay needs the speed reference column 'vel_ref'")
    t = np.asarray(log.t, dtype=float)
    dt_log = float(np.median(np.diff(t)))
    dt_c = float(ctrl.get("dt", dt_log))
    stride = int(round(dt_log / dt_c))
    if stride < 1 or abs(stride * dt_c - dt_log) > 0.01 * dt_log:
        raise DataError(f"{where}: log sample time {dt_log:g} s is not a whole multiple of the controller "
                        f"period {dt_c:g} s; closed-loop replay needs it")
    ratio = 1.0
    if meta.get("side", "motor") == "link":
        if meta.get("gear_ratio") is None:
            raise LogFormatError(f"{where}: side 'link' needs gear_ratio for replay (the drive runs on the motor)")
        ratio = float(meta["gear_ratio"])
    k = ratio * speed_scale
    ref = _loop_reference(_interp_missing(np.asarray(cols["vel_ref"], float), "vel_ref", where) * k, stride)
    if "pos" in cols:  # zero-phase central difference: logged speeds are often lagging estimates
        speed = np.gradient(_interp_missing(np.asarray(cols["pos"], float), "pos", where), dt_log) * k
    elif "vel" in cols:
        speed = _interp_missing(np.asarray(cols["vel"], float), "vel", where) * k
    else:
        raise LogFormatError(f"{where}: closed-loop replay needs a measured 'vel' or 'pos' column")
    i_q, u_q = (_interp_missing(np.asarray(cols[c], float), c, where) if c in cols else None
                for c in ("i_q", "u_q"))
    return _Replay(ref, dt_c, stride, speed, i_q, u_q, _gains(ctrl, speed_scale, where), speed_scale,
                   structure=_structure_vector(meta, dt_c, speed_scale, where))


def _loop_reference(vel_ref: np.ndarray, stride: int) -> np.ndarray:
    """The reference at the loop rate [plant speed unit] from the logged one (``stride`` loop samples a row).

    Between logged rows r and r + 1 the reference is held (a step: an isolated change, or
    no change) or, where it moves over consecutive rows (a profile: row r changes and so
    does row r - 1 or r + 1), interpolated linearly: such a profile changed between the
    logged samples at the drive's own rate. Holding a moving profile biases the matched R
    and L (measured on drivezoo: the current loop chases a staircase the drive never saw).
    """
    held = np.repeat(vel_ref, stride)
    if stride == 1 or vel_ref.size < 3:
        return held
    d = np.diff(vel_ref)
    moving = d != 0.0
    both = moving & (np.r_[False, moving[:-1]] | np.r_[moving[1:], False])
    if not both.any():
        return held
    row = np.repeat(np.arange(vel_ref.size), stride)
    frac = np.tile(np.arange(stride) / stride, vel_ref.size)
    step = np.r_[np.where(both, d, 0.0), 0.0]
    return held + frac * step[row]


def _structure_vector(meta: dict, dt: float, speed_scale: float, where: str) -> np.ndarray:
    """The kernel structure vector of what the log declares (``controller.structure``, ``u_max``),
    without the encoder's quantization (see the comment in the body).

    The feed-forward uses the log's ``motor.ke`` [V s/rad] (the drive's setting) when given,
    else the replayed plant's own ke.
    """
    try:
        s = DriveStructure.from_meta(meta.get("controller"), dt)
    except ParameterError as exc:
        raise LogFormatError(f"{where}: field {exc}") from None
    ke = (meta.get("motor") or {}).get("ke")
    sv = s.vector(dt, ke=None if ke is None else float(ke))
    # The encoder's quantization is NOT replayed: its error is a function of the absolute
    # position, and the twin's position leaves the drive's by more than a count within
    # moments, so replayed quantization is an independent noise inside the twin's loop
    # (measured on drivezoo: R -35 % / -70 %, L +46 % / +39 % with it; +2 % / -2 %,
    # -10 % / +17 % without it). The estimator's dynamics (difference, low-pass, rate) stay.
    sv[S_EST_COUNTS] = 0.0
    if speed_scale != 1.0 and not np.array_equal(sv, TEXTBOOK):
        raise ParameterError(f"{where}: a declared controller.structure needs a plant with speed in rad/s "
                             "(the paper plants run in rpm); match with the physical parameters")
    return sv


def _channels(rp: _Replay) -> list[tuple[str, np.ndarray, float]]:
    """(name, measured series, normalizing energy) of every channel the replay compares
    (energy over the scored rows, after ``skip``)."""
    out = []
    for name, series in (("speed", rp.speed), ("i_q", rp.i_q), ("u_q", rp.u_q)):
        if series is not None:
            out.append((name, series, float(np.sum(series[rp.skip:] ** 2)) or 1.0))
    return out


def _residuals(model: _Model, rp: _Replay, values: np.ndarray) -> np.ndarray:
    """Normalized residual vectors [n, m] of each parameter row (speed, i_q, u_q in turn).

    One batched kernel call (``twin.kernel.closed_loop_batch``) gives all channels;
    ``sum(r**2)`` of a row is the cost of the module docstring (equation 5 per channel,
    normalized). Diverged rows get residuals of 1e3 (far worse than any fit).
    """
    out = closed_loop_batch(model.coeffs(values), rp.gains, rp.ref, rp.dt, stride=rp.stride,
                            structure=rp.structure)
    sims = {"speed": out.speed, "i_q": out.i_q, "u_q": out.u_q}
    k = rp.skip
    r = np.concatenate([(sims[name][:, k:] - target[None, k:]) / math.sqrt(norm)
                        for name, target, norm in _channels(rp)], axis=1)
    r[out.diverged] = 1e3
    return r


def _swarm_cost(model: _Model, rp: _Replay) -> Callable[[np.ndarray], np.ndarray]:
    """Vectorized cost rows [n, d] -> [n] (the normalized cost of :func:`_residuals`, +inf if diverged).

    One ``tracking_cost_batch`` pass over all channels: weight 1 / (energy h) turns its
    trapezoid integral [unit^2 s] into the sum over samples of :func:`_residuals` (end
    samples at half weight; a window's lead-in rows are included: the global stage only
    looks for the basin).
    """
    chans = _channels(rp)
    names = tuple(name for name, _, _ in chans)
    target = np.vstack([series for _, series, _ in chans])
    weights = np.array([1.0 / (norm * rp.dt * rp.stride) for _, _, norm in chans])

    def cost(values: np.ndarray) -> np.ndarray:
        return tracking_cost_batch(model.coeffs(values), rp.gains, rp.ref, rp.dt, target, rp.stride,
                                   channels=names, weights=weights, structure=rp.structure)

    return cost


def _closed_loop(train: _Replay, window: _Replay, model: _Model, space: ParamSpace, *, particles, iterations,
                 rng, callback, global_search: bool) -> tuple[np.ndarray, np.ndarray, tuple[float, ...], list[str]]:
    """PSO on ``window`` (if ``global_search``) + least squares on ``train``.

    Returns (values, jac_in_log, history, notes).
    """
    notes: list[str] = []
    if global_search:
        cost = _swarm_cost(model, window)
        # the swarm holds the start point (the equation-error values where the log allows them):
        # it only has to find a better basin, and stops once it stalls (``PSO_STALL_TOL``)
        res = pso(lambda xs: cost(space.physical_matrix(xs)), space.lo, space.hi, particles=particles,
                  iterations=iterations, rng=rng, callback=callback, x0=space.to_vector(), tol=PSO_STALL_TOL)
        history = tuple(float(v) for v in res.history)
        z0 = np.log(space.physical_matrix(np.asarray(res.x)[None, :])[0])
    else:  # purely local: least squares from the nominal values (the baseline the PSO beats)
        history = ()
        z0 = np.log(np.array([p.value for p in space.params]))
        notes.append("global stage skipped: least squares from the start values only")
    lo = np.log(space.physical_matrix(space.lo[None, :])[0])
    hi = np.log(space.physical_matrix(space.hi[None, :])[0])
    h = 1e-6
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def both(z):
        key = z.tobytes()
        if key not in cache:
            rows = np.vstack([z, z + h * np.eye(z.size)])
            r = _residuals(model, train, np.exp(rows))
            cache.clear()
            cache[key] = (r[0], ((r[1:] - r[0]) / h).T)
        return cache[key]

    lsq = optimize.least_squares(lambda z: both(z)[0], np.clip(z0, lo, hi), jac=lambda z: both(z)[1],
                                 bounds=(lo, hi), method="trf", x_scale=1.0, max_nfev=100)
    if not lsq.success:
        notes.append(f"local refinement: {lsq.message}")
    return np.exp(lsq.x), lsq.jac, history, notes


def _log_intervals(values: np.ndarray, jac: np.ndarray, resid: np.ndarray, names: Sequence[str]) -> dict:
    """95 % intervals of the replay's parameters in log coordinates: HAC sandwich (module docstring)."""
    n, p = jac.shape
    tau = n / max(effective_samples(resid), 1.0)
    lags = int(min(n // 4, math.ceil(REPLAY_HAC_TAUS * tau)))
    try:
        w, vec = linalg.eigh(jac.T @ jac)
    except (linalg.LinAlgError, ValueError):
        return {k: None for k in names}
    # Directions the data do not see (eigenvalue ~0) must not get zero variance, as a
    # pseudo-inverse would give: a parameter with weight on them is unidentified (inf sd).
    null = w <= 1e-12 * max(float(w.max()), 1e-300)
    cov = hac_covariance(jac, resid, lags)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    sd = np.where(np.sum(vec[:, null] ** 2, axis=1) > 1e-6, np.inf, sd)
    # a half-width beyond NOT_IDENTIFIED_HALF_WIDTH of the value (on the wide side) means
    # the log does not pin the parameter: None (written as null, "not identified")
    wide = math.log1p(NOT_IDENTIFIED_HALF_WIDTH)
    return {k: (float(v * math.exp(-Z95 * s)), float(v * math.exp(Z95 * s))) if np.isfinite(s) and Z95 * s <= wide
            else None for k, v, s in zip(names, values, sd)}


prepare_replay = _replay
"""Public: ``prepare_replay(log, speed_scale) -> ReplayInput`` — a log with a ``controller``
section prepared for the kernel (reference at the loop rate, measured targets, gains, stride);
the one definition the matcher, the monitor and the twin loop share."""
ReplayInput = _Replay


def _replay_error(model: _Model, rp: _Replay, values: np.ndarray, rows: slice) -> dict:
    """Speed-channel gap [rad/s] of a replay with ``values`` on the given output rows."""
    out = closed_loop_batch(model.coeffs(values), rp.gains, rp.ref, rp.dt, stride=rp.stride,
                            structure=rp.structure)
    if out.diverged[0]:
        return {"rms": math.inf, "nrmse": math.inf}
    meas = rp.speed[rows] / rp.scale
    return _metrics(out.speed[0, rows] / rp.scale - meas, meas)


# ----------------------------------------------------------------------------- public


def match_log(log, *, validate=None, params: Sequence[str] | None = None, method: str = "auto",
              plant: Plant | str | None = None, nominal: Mapping[str, float] | None = None,
              span: float = 100.0, particles: int = 40, iterations: int = 50,
              rng: np.random.Generator, callback=None, split: float = 0.7, extra: Sequence[Any] = (),
              global_search: bool = True, global_window_s: float | None = 1.0, store=None,
              run_id: Any = None, window_rule: WindowRule | None = MATCH_RULE) -> MatchResult:
    """Match the twin's drive parameters to a recorded axis log.

    Args:
        log: The training log (``twin.axislog.AxisLog``).
        validate: A held-out log, or None for a time split (``split``).
        params: Names to match; default ``("J", "B", "R", "L")`` (physical plants) or
            ``("a_e", "b_e", "a_m", "b_m")`` (the paper's coefficient plants). Any of
            :data:`PHYSICAL_PARAMS` (e.g. Kt, Ke) may be requested for closed-loop replay.
        method: ``auto``, ``closed_loop`` or ``inverse`` (module docstring).
        plant: Starting plant (a Plant or name, e.g. ``"paper"``); its values are the
            nominal ones unless the log or ``nominal`` give them.
        nominal: Starting values overriding the log's datasheet values.
        span: Search bounds ``[nominal / span, nominal * span]`` (> 1).
        particles: PSO swarm size.
        iterations: PSO iterations (the paper: 50).
        rng: Seeded generator.
        callback: ``callback(iteration, best_cost)`` during the PSO.
        split: Training fraction of a time split, in (0, 1).
        extra: Extra torque terms for the inverse way (see ``tuning.inverse_model``).
        global_search: False skips the PSO stage of the closed-loop way (least squares
            from the nominal values only: the local baseline).
        global_window_s: The closed-loop PSO stage replays only the first this many
            seconds of the training part [s] (None = all of it); the least-squares stage
            always uses all of it. The global stage only has to find the basin, and a
            few seconds of steps hold every time constant of the drive, so its cost stops
            growing with the log's length.
        store: Optional ``twin.store.Store`` to save the result as a parameter set.
        run_id: Run the parameter set belongs to (with ``store``).
        window_rule: Big logs (more than ``max_rows`` samples, the log or ``validate``)
            are fitted and scored on their most informative windows (``tuning.windows``;
            the result's ``window`` and first note say which); None uses every sample.

    Returns:
        MatchResult.

    Raises:
        LogFormatError, DataError, ParameterError: unusable log or arguments.
    """
    t0 = time.perf_counter()
    where = _where(log)
    if method not in METHODS:
        raise ParameterError(f"method = {method!r}; valid options: {', '.join(METHODS)}")
    if not (math.isfinite(span) and span > 1.0):
        raise ParameterError(f"span = {span!r} must be a number > 1 (bounds nominal/span .. nominal*span)")
    if not 0.0 < split < 1.0:
        raise ParameterError(f"split = {split!r} must lie in (0, 1)")
    meta = dict(getattr(log, "meta", {}) or {})
    if isinstance(plant, str):
        plant = get_plant(plant)
    nominal = dict(nominal or {})
    if method == "auto":
        method = "closed_loop" if meta.get("controller") and "vel_ref" in log.columns else "inverse"
    windows = choose_windows(log, validate, window_rule, None if validate is not None else 1.0 - split)
    if method == "inverse":
        result = _match_inverse(log, validate, params, split, extra, rng, callback, particles, iterations, windows)
    else:
        result = _match_closed_loop(log, validate, params, plant, nominal, span, particles, iterations, rng,
                                    callback, split, where, global_search, global_window_s, windows)
    if windows is not None:
        result = MatchResult(**{**result.__dict__, "window": windows.as_dict(),
                                "notes": (windows.message, *result.notes)})
    result = MatchResult(**{**result.__dict__, "wall_s": time.perf_counter() - t0})
    if store is not None:
        save_result(store, run_id, result, where)
    return result


def _equation_error(train_log, names: Sequence[str], notes: list[str]) -> EquationErrorFit | None:
    """The equation-error fit of the training part (None when its channels allow neither equation)."""
    try:
        ee = fit_equation_error(train_log)
    except (LogFormatError, DataError, ParameterError) as exc:
        notes.append(f"equation error not possible: {exc}")
        return None
    notes += [n for n in ee.notes if not n.startswith(("torque balance not usable", "voltage equation not usable"))
              or any(k in names for k in ("J", "B", "R", "L"))]
    return ee if ee.params else None


def _structure_check(model: _Model, train: _Replay, space: ParamSpace, values: np.ndarray,
                     disagree: Sequence[str], cross: Mapping[str, dict], meta: Mapping) -> list[str]:
    """Notes naming the likely undeclared structure when the replay and the equation error disagree.

    Each candidate the log does not declare (a back-EMF feed-forward; one more sample of
    voltage delay) is replayed, its parameters refitted by least squares from the
    equation-error start; one that leaves <= :data:`STRUCTURE_GAIN` of the replay's cost is named.
    """
    def fmt(k):
        c = cross[k]
        return (f"{k}: replay {c['closed_loop']:.4g} vs equation error {c['equation_error']:.4g}")

    out = [f"structure check: the closed-loop replay and the equation-error fit disagree beyond their 95 % "
           f"intervals ({'; '.join(fmt(k) for k in disagree)}): the replayed loop is not the drive's"]
    base_cost = float(np.sum(_residuals(model, train, values[None, :])[0] ** 2))
    start = ParamSpace(replace(p, value=float(np.clip(cross.get(p.name, {}).get("equation_error") or v, p.lo, p.hi)))
                       for p, v in zip(space.params, values))
    ke = (meta.get("motor") or {}).get("ke")
    cands = []
    if train.structure[S_FF_KE] == 0.0:
        sv = train.structure.copy()
        sv[S_FF_KE] = math.nan if ke is None else float(ke)
        cands.append((sv, "u_q carries a term proportional to speed: is a back-EMF feed-forward running? "
                          "declare it in controller.structure (bemf_feedforward, ../shared/spec/axis-log.md)"))
    sv = train.structure.copy()
    sv[S_DELAY] += 1.0
    cands.append((sv, "the applied voltage lags u_q by more than is declared: declare "
                      "controller.structure.voltage_delay_s (../shared/spec/axis-log.md)"))
    best = None
    for sv, msg in cands:
        rp = replace(train, structure=sv)
        v, _, _, _ = _closed_loop(rp, rp, model, start, particles=1, iterations=1, rng=None, callback=None,
                                  global_search=False)
        cost = float(np.sum(_residuals(model, rp, v[None, :])[0] ** 2))
        if cost <= STRUCTURE_GAIN * base_cost and (best is None or cost < best[0]):
            best = (cost, msg)
    if best is not None:
        out.append(f"structure check: {best[1]} (replayed with it, the cost falls to {best[0] / base_cost:.0%})")
    else:
        out.append("structure check: no single undeclared structure tried (back-EMF feed-forward, one more sample "
                   "of voltage delay) explains it; check controller.structure against the drive's configuration "
                   "(speed estimate, speed-loop rate, integrator clamp, u_max; ../shared/spec/axis-log.md)")
    return out


def _match_closed_loop(log, validate, params, plant, nominal, span, particles, iterations, rng, callback,
                       split, where, global_search, global_window_s, windows=None) -> MatchResult:
    notes: list[str] = []
    coeff_plant = plant is not None and plant.motor is None
    meta = dict(getattr(log, "meta", {}) or {})
    ctrl = dict(meta.get("controller") or {})
    i_max = float(ctrl.get("i_max", plant.i_max if plant is not None else math.inf))
    u_max = float(plant.u_max) if plant is not None else math.inf
    ee = None
    if coeff_plant:
        names = tuple(params or ("a_e", "b_e", "a_m", "b_m"))
        bad = [n for n in names if n not in COEFF_PARAMS]
        if bad:
            raise ParameterError(f"plant {plant.name!r} is in coefficient form: matchable parameters are "
                                 f"{', '.join(COEFF_PARAMS)}, not {', '.join(bad)}")
        base = {k: float(getattr(plant, k)) for k in COEFF_PARAMS}
        base.update({k: float(v) for k, v in nominal.items()})
        model = _Model("coeff", base, names, i_max, u_max, plant.speed_unit)
        given = dict(base)
    else:
        names = tuple(params or ("J", "B", "R", "L"))
        bad = [n for n in names if n not in PHYSICAL_PARAMS]
        if bad:
            raise ParameterError(f"unknown parameter(s) {', '.join(bad)}; valid: {', '.join(PHYSICAL_PARAMS)}")
        # nominal values from the training part only (nothing of the held-out part leaks in)
        train_log = log if validate is not None else log.split(split)[0]
        if windows is not None:
            train_log = log.rows(windows.train.start, windows.train.stop)
        base, more = _nominal_physical(train_log, plant, nominal)
        notes += more
        given = dict(base)
        ee = _equation_error(train_log, names, notes)
        if ee is not None:  # the replay starts from the equation-error values (issue 16 part 2)
            base.update({k: ee.params[k] for k in names if math.isfinite(ee.params.get(k, math.nan))
                         and ee.params[k] > 0})
        lacking = [k for k in PHYSICAL_PARAMS if k not in base]
        if lacking:
            raise LogFormatError(f"{where}: closed-loop replay needs {', '.join('motor.' + k.lower() if k in ('Kt', 'Ke') else k for k in lacking)}"
                                 "; add them to the log's JSON (motor.*) or pass nominal=")
        model = _Model("physical", base, names, i_max, u_max, "rad/s")
    for k in names:
        if not model.base.get(k, 0) > 0:
            raise ParameterError(f"nominal {k} = {model.base.get(k)!r} must be > 0 for log-scaled bounds")
    scale = 60.0 / (2 * math.pi) if model.speed_unit == "rpm" else 1.0
    space = ParamSpace(Param(k, model.base[k] / span, model.base[k] * span, log=True, value=model.base[k])
                       for k in names)
    if windows is None:
        full = _replay(log, scale)
        if np.mean(np.abs(full.speed[:5])) > 0.05 * (np.max(np.abs(full.speed)) or 1.0):
            notes.append("the log does not start at rest; the replay starts from zero state")
        n_rows = full.speed.size
        if validate is None:
            n_train = int(round(split * n_rows))
            if n_train < 20 or n_rows - n_train < 20:
                raise DataError(f"{where}: {n_rows} samples are too few for a {split:.0%} time split")
            train = full.truncated(n_train)
        else:
            train = full
    else:  # each window replayed over its lead-in first, scored after it
        w, wh = windows.train, windows.held
        train = replace(_replay(log.rows(w.lead_start, w.stop), scale), skip=w.lead)
        held_log = log if validate is None else validate
        held = replace(_replay(held_log.rows(wh.lead_start, wh.stop), scale), skip=wh.lead)
    window = train
    if global_window_s is not None:
        rows = int(round(global_window_s / (train.dt * train.stride)))
        if windows is not None and 20 <= rows < windows.train.rows:
            # a long window may open with a standstill: the global stage gets its most
            # informative stretch (same rule, within the training window and its lead-in)
            wg = informative_window(log, windows.train.lead_start, windows.train.stop, rows,
                                    windows.train.lead / windows.rate_hz)
            window = replace(_replay(log.rows(wg.lead_start, wg.stop), scale), skip=wg.lead)
        elif 20 <= rows < train.speed.size:
            window = train.truncated(rows)
    if global_search and ee is not None and all(k in ee.usable for k in names):
        global_search = False  # the equation error pins every parameter: the replay only refines
        notes.append("every parameter identified by equation error: the replay refines from there "
                     "(least squares, no global stage)")
    values, jac, history, more = _closed_loop(train, window, model, space, particles=particles,
                                              iterations=iterations, rng=rng, callback=callback,
                                              global_search=global_search)
    notes += more
    resid = _residuals(model, train, values[None, :])[0]
    ci = _log_intervals(values, jac, resid, names)
    cl = dict(zip(names, (float(v) for v in values)))
    matched, ci, methods, cross, disagree = combine(names, cl, ci, ee)
    if disagree:
        notes += _structure_check(model, train, space, values, disagree, cross, meta)
    values = np.array([matched[k] for k in names])
    train_m = _replay_error(model, train, values[None, :], slice(train.skip, None))
    if windows is not None:
        val_m = _replay_error(model, held, values[None, :], slice(held.skip, None))
        notes.append("held-out: " + ("the held-out window of the time split" if validate is None
                                     else "the window of the validation log") + ", replayed over its lead-in first")
    elif validate is None:
        val_m = _replay_error(model, full, values[None, :], slice(train.speed.size, None))
        notes.append(f"held-out: time split, fit on the first {split:.0%} of the samples, "
                     "gap on the rest (replayed from rest over the whole log)")
    else:
        val_m = _replay_error(model, _replay(validate, scale), values[None, :], slice(None))
    return MatchResult(matched, ci, train_m, val_m, history, 0.0, "closed_loop",
                       model.plant(matched, name="matched"), "speed",
                       {k: given[k] for k in names}, tuple(notes), methods=methods, cross_check=cross)


def _match_inverse(log, validate, params, split, extra, rng, callback, particles, iterations,
                   windows=None) -> MatchResult:
    notes: list[str] = []
    if windows is not None:
        train_log = log.rows(windows.train.start, windows.train.stop)
        val_log = (log if validate is None else validate).rows(windows.held.start, windows.held.stop)
        notes.append("held-out: the held-out window (see the first note)")
    elif validate is None:
        train_log, val_log = log.split(split)
        notes.append(f"held-out: time split, fit on the first {split:.0%} of the samples, gap on the rest")
    else:
        train_log, val_log = log, validate
    fit = fit_inverse(train_log, extra=extra, rng=rng, particles=particles, iterations=iterations,
                      callback=callback)
    notes += list(fit.notes)
    wanted = tuple(params or ("J", "B", "R", "L"))
    unknown = [k for k in wanted if k not in PHYSICAL_PARAMS + ("offset",)]
    if unknown:
        raise ParameterError(f"unknown parameter(s) {', '.join(unknown)}; valid: {', '.join(PHYSICAL_PARAMS)}")
    for k in wanted:
        if k not in fit.params:
            notes.append(f"{k} is not identifiable by the inverse model from this log")
    matched = {k: v for k, v in fit.params.items() if k in wanted or "." in k or k == "offset"}
    ci = {k: fit.ci95.get(k) for k in matched}
    try:
        val = fit.score(val_log)
    except (DataError, LogFormatError) as exc:
        val = None
        notes.append(f"no held-out gap: {exc}")
    plant = None
    meta = dict(getattr(log, "meta", {}) or {})
    motor = dict(meta.get("motor") or {})
    if fit.channel == "i_q" and meta.get("joint_type", "revolute") == "revolute":
        try:
            m = MotorParams(R=fit.params.get("R", motor.get("R_nominal")),
                            L=fit.params.get("L", motor.get("L_nominal")), Kt=motor["kt"],
                            Ke=fit.params.get("Ke", motor.get("ke")), J=fit.params["J"],
                            B=max(fit.params["B"], 0.0),
                            i_max=float((meta.get("controller") or {}).get("i_max", math.inf)))
            plant = Plant.from_motor(m, name="matched")
        except (KeyError, TypeError, ParameterError) as exc:
            notes.append(f"no matched plant: {exc}")
    return MatchResult(matched, ci, {"rms": fit.rms, "nrmse": fit.nrmse}, val, fit.history, 0.0, "inverse",
                       plant, fit.channel, {}, tuple(notes))
