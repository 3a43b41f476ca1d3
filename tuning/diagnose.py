"""Sim-to-real gap diagnosis: where the gap lies, which unmodelled effect causes it, how far
it shrinks once that effect is added -- always measured on held-out data.

Pipeline (``diagnose``):

1. **Match** the nominal twin (J, B, offset) to the training part by the inverse model
   (:func:`tuning.inverse_model.fit_inverse`: effort predicted from measured motion).
2. **Where**: the held-out gap ``r = measured - twin`` on the effort channel (``i_q`` or
   ``effort``; ``i_q_ref`` through the log's own current loop when the log describes
   it, see :func:`command_loop`), both zero-phase filtered at the inverse model's
   cut-off (the gap is the
   part of the effort the model should explain; what lies above the cut-off is sensor
   noise and ripple no rigid model claims), split by regime, position and frequency
   (:mod:`tuning.regimes`).
3. **Which**: each effect of the fixed vocabulary (``twin.effects.EFFECT_NAMES``) is added
   to the matched twin, its parameters fitted jointly with J, B and the offset, and the
   gap re-measured on held-out data. Forms used (all from :mod:`twin.effects`):

   - ``coulomb_friction``: ``CoulombFriction`` (tau_pos, tau_neg linear);
   - ``stribeck_friction``: ``StribeckFriction`` (tau_s, v_s, shape by PSO) -- the extra
     low-speed friction, on its own (on top of Coulomb once that is selected);
   - ``cogging``: ``Cogging``, periods per revolution scanned 3..256, amplitude and
     phase linear (as sine and cosine coefficients); with a measured ``i_q``, order,
     amplitude, phase and F-test come from a wide band of the measured current
     (``_WideEvidence``) and the ripple enters the model as a known torque;
   - ``gravity``: ``Gravity`` on the link angle (``pos / gear_ratio`` for motor-side
     motion), m g r and phase linear (as cosine and sine coefficients); with ``q2``,
     ``q3`` logged on axis 2 or 3: cos / sin of q2 and q2 + q3 (``_pose_gravity``);
   - ``flexibility``: with ``u_q`` logged, judged on its own band (``tuning.flexibility``,
     H18): the two-mass plant predicting the band-passed motor position from the current
     rebuilt from u_q (output error), then added to the effort model as the exact
     resonance term -J_load s^2 / (s^2 + 2 zeta w0 s + w0^2) acc (``_resonance_form``);
     without u_q that term scanned in the gap's band, load frequency above 3x the speed
     loop's bandwidth (``_two_mass_split``); ``backlash``: a load in a play with a plastic
     contact (``play_basis``, integrated at the log rate; linear in J_load, width
     scanned and refined);
   - ``delay``: with ``u_q``, ``i_q`` and ``motor.ke``, chosen and judged on the voltage
     equation (``_VoltageDelay``) and replayed in the current loop; otherwise the effort
     channel shifted in time (``delay_signal``: the drive applies the command ``d``
     later, or measures motion ``d`` late), ``d`` scanned;
   - ``saturation``: the effort channel clipped (``saturate_signal``: a logged command
     beyond the limit produced only the limit's torque), the limit scanned; on the command
     channel the replayed loop's voltage clipped, scanned and refined
     (``_voltage_saturation_scan``).

   Terms are *parallel filtered*: each extra torque is passed through the same
   zero-phase filter as the measured effort (the IDIM practice), so a ripple or a
   friction step is compared with what the filter left of it in the measurement.
4. **Significance** (:class:`SignificanceRule`): an effect counts only if ALL hold:
   (a) it removes at least ``min_reduction`` of the current held-out gap (rms; for a
   delay found on the voltage equation, of the held-out voltage-equation residual);
   (b) a nested F-test on the training data gives p < ``alpha`` (with a Bonferroni
   factor for scanned grids): the reduction is beyond what noise and the extra
   parameters explain. Samples filtered at f_c are correlated over ~fs / (2 f_c)
   samples, so the test counts ``N_eff = N * 2 f_c / fs`` samples (the noise bandwidth,
   as the inverse model's intervals do);
   (c) its parameters are physically meaningful: the amplitude's 95 % interval excludes
   0 (and friction torques are not negative).
   Forward selection keeps the best significant effect (largest held-out reduction),
   re-tests the others on top of it (except those that did not apply, or neither fitted
   the training data, p >= 0.5, nor reduced the held-out gap), and stops when none is
   significant (``none`` if nothing was kept).
   Between the two friction forms the better TRAINING fit goes first (``_friction_choice``).
   Before any effect is selected, ``_stationarity`` asks whether training and held-out
   parts come from the same plant (a state-matched rise of the baseline's residual that
   starts inside training and lasts through the held-out part); if not, no effect is
   blamed (``selected`` stays empty, a note and ``stationarity`` say why).
5. **How far**: baseline vs final gap, overall and per regime, on held-out data.

Held-out part: ``validate``, or a time split (``_time_split``: the last ``holdout``, or the
first when only the rest reverses); replays of the current loop continue from the part
before (``_CommandLoop.replay(warmup=)``). A big log (more than ``tuning.windows.MAX_ROWS``
samples) is diagnosed on the most informative window of each part, its replays continued
from the window's lead-in (``tuning.windows``; ``GapDiagnosis.window`` says which).

The report follows ``shared/spec/gap-report.md`` (``gap-diagnosis/1``).
"""

from __future__ import annotations

import functools
import math
import os
import textwrap
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from numba import njit
from scipy import optimize, signal, stats

from tuning.flexibility import J_RATIO, RHO_BOUNDS, ZETA_BOUNDS, flexibility_evidence, resonance_highpass
from tuning.play import play_basis, play_evidence
from tuning.inverse_model import InverseFit, TorqueTerm, filtered_motion, fit_inverse, param_intervals as _intervals
from tuning.regimes import RegimeThresholds, classify_regimes, gap_by_frequency, gap_by_position, gap_by_regime
from tuning.windows import DIAGNOSE_RULE, WindowRule, choose_windows
from twin.axislog import AxisLog
from twin.effects import EFFECT_NAMES, G, delay_signal, effect_torque, saturate_signal
from twin.errors import DataError, LogFormatError, ParameterError
from twin.fractional import integrator_coefficients
from twin.kernel import fopi_step as _fopi
from twin.params import check_range

FORMAT = "gap-diagnosis/1"
DEFAULT_HOLDOUT = 0.3
MIN_SAMPLES = 400
MIN_DURATION_PERIODS = 20  # training part must span >= 20 filter cut-off periods
MIN_BAND = 1 / 80  # narrowest band the gap is measured in [fraction of the sample rate]
POSE_COLUMNS = ("q2", "q3")  # joint angles [rad] of the arm's pose the gravity of axes 2-3 depends on

__all__ = ["FORMAT", "EFFECT_NAMES", "SignificanceRule", "CandidateResult", "GapDiagnosis", "diagnose",
           "write_report", "write_plots", "format_summary", "check_suitable", "decimate_log", "command_loop",
           "f_test"]


# --------------------------------------------------------------------------- rules and results
@dataclass(frozen=True)
class SignificanceRule:
    """When an added effect counts (module docstring, step 4).

    Args:
        min_reduction: Least fraction of the current held-out gap (rms) it must remove [-].
        alpha: F-test level on the training data [-] (before the Bonferroni factor).
        require_ci: Require the amplitude's 95 % interval to exclude 0.
        min_reduction_dynamic: Least held-out reduction of the PSO-fitted two-mass forms
            (backlash, flexibility) [-]: a searched load resonance has more freedom than
            its three parameters (the F-test undercounts it); on effect-free benchmark logs
            it removed up to 15 % of the gap (seeds 5, 47), real compliances 16-66 %.
            Backlash's play form keeps it: <= 11 % on effect-free logs, up to 19 % on
            other effects' logs (docs/diagnosis.md).
        min_reduction_flex: Least held-out reduction of the flexibility evidence (the
            two-mass plant's output error within an octave of its load frequency on its
            band, ``tuning.flexibility``) [-]: on 116 benchmark logs of the other labels
            (seeds 2001-2006) whose fit passes the physical checks it removed at most 3.6 %
            (effect-free: <= 1 %); true compliances 2-90 % (25 logs, 23 above 7.5 %;
            docs/diagnosis.md).
        min_reduction_voltage_delay: Least reduction of the held-out voltage-equation
            residual by a delay [-]: on 63 development logs without a delay the best shift
            removed <= 7 %, on benchmark backlash / flexibility logs 8.5 % and 10 % (impacts
            and resonances against the hold / spline model of di/dt); real delays 58-98 %.
    """

    min_reduction: float = 0.05
    alpha: float = 1e-3
    require_ci: bool = True
    min_reduction_dynamic: float = 0.2
    min_reduction_flex: float = 0.075
    min_reduction_voltage_delay: float = 0.2

    def __post_init__(self) -> None:
        o = type(self).__name__
        object.__setattr__(self, "min_reduction", check_range(o, "min_reduction", self.min_reduction, 0.0, 1.0))
        object.__setattr__(self, "min_reduction_dynamic",
                           check_range(o, "min_reduction_dynamic", self.min_reduction_dynamic, 0.0, 1.0))
        object.__setattr__(self, "min_reduction_flex",
                           check_range(o, "min_reduction_flex", self.min_reduction_flex, 0.0, 1.0))
        object.__setattr__(self, "alpha", check_range(o, "alpha", self.alpha, 0.0, 1.0, lo_open=True))
        object.__setattr__(self, "min_reduction_voltage_delay",
                           check_range(o, "min_reduction_voltage_delay", self.min_reduction_voltage_delay, 0.0, 1.0))


@dataclass(frozen=True)
class CandidateResult:
    """One effect tried on top of a model (step 3).

    Attributes:
        effect: Effect name.
        params: Physical parameters (SI, names as in ``twin.effects`` where they exist).
        rms_after: Held-out gap with the effect added [channel unit].
        reduction: 1 - rms_after / rms_before, rms_before being the gap of the model it was
            added to (the baseline for the first round) [-].
        significant: All three tests passed.
        p_value: F-test p-value on training (Bonferroni-corrected), None if not computed.
        ci_ok: Amplitude interval excludes 0 (None when not computable).
        reason: Why it is not significant ('' when it is).
        evidence: The held-out reduction the rule judged when the effect is judged on its
            own evidence instead of the channel (a delay: the voltage equation; flexibility
            and backlash: the forward evidence band) [-]; None when that is ``reduction``.
    """

    effect: str
    params: dict
    rms_after: float | None
    reduction: float | None
    significant: bool
    p_value: float | None = None
    ci_ok: bool | None = None
    reason: str = ""
    evidence: float | None = None

    @property
    def strength(self) -> float | None:
        """What forward selection ranks by: the judged reduction (``evidence`` or ``reduction``)."""
        return self.reduction if self.evidence is None else self.evidence

    def as_dict(self) -> dict:
        return {"effect": self.effect, "params": self.params, "rms_after": self.rms_after,
                "reduction": self.reduction, "significant": bool(self.significant),
                "p_value": self.p_value, "ci_excludes_zero": self.ci_ok, "reason": self.reason,
                "evidence_reduction": self.evidence}


@dataclass(frozen=True)
class GapDiagnosis:
    """The answer (see ``shared/spec/gap-report.md``); :meth:`to_dict` gives the JSON.

    Arrays (``t``, residuals, regime labels) are kept for plots; they are not in the JSON.
    ``window``: the windows a big log was diagnosed on (``tuning.windows``), None when the
    whole log was used.
    """

    log: str
    validation: str
    channel: str
    unit: str
    baseline: dict
    where: list
    candidates: list
    selected: list
    final: dict
    by_position: list
    by_frequency: dict
    by_frequency_after: dict
    rounds: list
    matched: dict
    notes: list
    stationarity: dict = field(default_factory=dict)
    t: np.ndarray = field(repr=False, default=None)
    pos: np.ndarray = field(repr=False, default=None)
    residual_before: np.ndarray = field(repr=False, default=None)
    residual_after: np.ndarray = field(repr=False, default=None)
    regimes: object = field(repr=False, default=None)
    dt: float = 0.0
    window: dict | None = None

    def to_dict(self) -> dict:
        """The ``gap-diagnosis/1`` JSON object (no NaN: None, with a note)."""
        notes = list(self.notes)
        d = {"format": FORMAT, "log": self.log, "validation": self.validation, "channel": self.channel,
             "unit": self.unit, "baseline": self.baseline, "where": self.where,
             "candidates": [c.as_dict() for c in self.candidates], "selected": list(self.selected),
             "final": self.final, "by_position": self.by_position, "by_frequency": self.by_frequency,
             "by_frequency_after": self.by_frequency_after, "rounds": self.rounds, "matched": self.matched,
             "stationarity": self.stationarity, "window": self.window}
        d = _finite(d, notes, "")
        d["notes"] = notes
        return d


def _finite(x, notes: list, path: str):
    """Replace non-finite floats by None (noting where), numpy scalars by Python ones."""
    if isinstance(x, dict):
        return {k: _finite(v, notes, f"{path}.{k}" if path else str(k)) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v, notes, f"{path}[{i}]") for i, v in enumerate(x)]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        if not math.isfinite(v):
            notes.append(f"{path}: not computable ({v}); written as null")
            return None
        return v
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


# --------------------------------------------------------------------------- helpers
def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@functools.lru_cache(maxsize=64)
def _sos(wn: float) -> np.ndarray:
    return signal.butter(4, wn, output="sos")


def _zero_phase_rows(x: np.ndarray, dt: float, fc: float) -> np.ndarray:
    """The inverse model's filter (4th-order Butterworth, forward-backward) along the last axis."""
    return signal.sosfiltfilt(_sos(round(2.0 * fc * dt, 12)), x, axis=-1)


def f_test(rss0: float, rss1: float, k: int, n_eff: float, p1: int) -> float:
    """p-value of the nested F-test: does the richer model (p1 params, k extra) fit better?"""
    dof = n_eff - p1
    if k <= 0 or dof <= 1 or rss1 <= 0:
        return 1.0 if rss1 >= rss0 else 0.0
    F = max(rss0 - rss1, 0.0) / k / (rss1 / dof)
    return float(stats.f.sf(F, k, dof))


def _filled(x: np.ndarray) -> np.ndarray:
    """Short gaps (NaN) filled by linear interpolation (the inverse model refuses > 5 % missing)."""
    x = np.asarray(x, dtype=float)
    bad = ~np.isfinite(x)
    if bad.any() and not bad.all():
        idx = np.arange(x.size)
        x = x.copy()
        x[bad] = np.interp(idx[bad], idx[~bad], x[~bad])
    return x


def decimate_log(log: AxisLog, cutoff_hz: float) -> tuple[AxisLog, int]:
    """The log's motion and effort channels, zero-phase filtered at ``cutoff_hz`` and decimated.

    The gap is measured below the cut-off f_c, so the samples can be kept at 4 f_c
    (twice the Nyquist rate of the band) without losing any of it: factor
    ``m = floor(fs / (4 f_c))`` (5 for the default f_c = fs / 20). Each kept
    channel (pos or vel, i_q or effort) is first filtered with the inverse model's own
    filter (no aliasing, no phase lag), its transient (2 / (f_c dt) samples) dropped at
    both ends, then every m-th sample is kept. Fitting and
    scoring then cost m times less; the inverse model filters again at f_c (the same
    filter on every signal: the equations still hold exactly between filtered signals).

    Returns:
        (decimated log, m); m = 1 returns the log unchanged.
    """
    dt = float(np.median(np.diff(log.t)))
    m = int(math.floor(1.0 / (4.0 * cutoff_hz * dt) + 1e-3))  # tolerate sample-time jitter
    if m <= 1:
        return log, 1
    keep = [c for c in ("pos", "vel", "i_q", "effort") + POSE_COLUMNS if log.has(c)]
    if "pos" in keep:
        keep = [c for c in keep if c != "vel"]
    if "i_q" in keep:
        keep = [c for c in keep if c != "effort"]
    edge = int(math.ceil(2.0 / (cutoff_hz * dt)))  # this filter's transient, dropped at both ends
    if log.t.size <= 2 * edge + 50 * m:
        raise DataError(f"{log.path or 'axis log'}: {log.t.size} samples are too few for the {cutoff_hz:.4g} Hz band "
                        f"(needs > {2 * edge + 50 * m})")
    sl = slice(edge, log.t.size - edge, m)
    cols = {c: _zero_phase_rows(_filled(log.columns[c]), dt, cutoff_hz)[sl] for c in keep}
    return AxisLog.from_arrays(log.t[sl], cols, log.meta, path=log.path), m


def _decimation_fits(n: int, dt: float, cutoff_hz: float) -> bool:
    """``decimate_log`` accepts a part of n samples at this band (its transients and 50 samples)."""
    m = int(math.floor(1.0 / (4.0 * cutoff_hz * dt) + 1e-3))
    return m <= 1 or n > 2 * int(math.ceil(2.0 / (cutoff_hz * dt))) + 50 * m


def _band_for_parts(fc: float, fc_max: float, n: int, dt: float, notes: list) -> float:
    """The gap's band f_c [Hz], raised (at most to ``fc_max``, the requested band) until the
    shorter part (n samples) holds its filter transients and 50 decimated samples: a band
    narrowed to half the current loop's bandwidth (fs / 80 at least) needs ~17 / f_c
    seconds per part (a 4 s log at 1 kHz: its 1.2 s held-out part fell 10 % short)."""
    if _decimation_fits(n, dt, fc):
        return fc
    for k in range(1, 60):
        f = fc * 1.05 ** k
        if f > fc_max:
            break
        if _decimation_fits(n, dt, f):
            notes.append(f"band raised from {fc:.4g} to {f:.4g} Hz: the shorter part ({n * dt:.3g} s) is too short "
                         "for the narrower band's filter transients")
            return f
    raise DataError(f"the shorter part of the log ({n} samples, {n * dt:.3g} s) is too short for the gap's "
                    f"{fc:.4g} Hz band (needs about {17.0 / (fc * dt):.0f} samples): record a longer log, pass a "
                    "larger --holdout or a separate --validate log")


def _with_channel(log: AxisLog, channel: str, values: np.ndarray) -> AxisLog:
    cols = dict(log.columns)
    cols[channel] = values
    return AxisLog.from_arrays(log.t, cols, log.meta, path=None)


# --------------------------------------------------------------------------- command channel
@njit(cache=True)
def _current_replay(i_ref, w, dt, R, L, Ke, kp, ki, u_max, d, al, be, delay_samples):
    """Nominal current loop driven by the logged reference: PI (twin.kernel._fopi) + R-L
    plant with back-EMF from the measured speed, zero-order-hold voltage applied
    ``delay_samples`` (fractional) samples late, exact discretization.
    Returns (current the motor gets [A], voltage commanded [V])."""
    T = i_ref.size
    out = np.empty(T)
    u_out = np.empty(T)
    y = np.zeros(al.size)
    st = np.array([0.0, 0.0, 0.0, 0.5 * dt])
    a = math.exp(-R * dt / L)
    b = (1.0 - a) / R
    i = i_ref[0]
    n0 = int(math.floor(delay_samples))
    f = delay_samples - n0
    for k in range(T):
        out[k] = i
        u = _fopi(i_ref[k] - i, kp, ki, u_max, d, al, be, y, st)
        u_out[k] = u
        if delay_samples > 0.0:
            j = k - n0
            u0 = u_out[j] if j >= 0 else 0.0
            u1 = u_out[j - 1] if j - 1 >= 0 else 0.0
            u = (1.0 - f) * u0 + f * u1
        i = a * i + b * (u - Ke * w[k])
    return out, u_out


@dataclass(frozen=True)
class _CommandLoop:
    """The log's own current loop (from its metadata): maps i_q_ref to the current applied."""

    dt: float
    R: float
    L: float
    Ke: float
    kp: float
    ki: float
    u_max: float
    v_rms: float = math.inf  # rms of the voltage equation when R, L were re-matched [V]

    def replay(self, log: AxisLog, u_max: float | None = None, delay: float = 0.0,
               warmup: AxisLog | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(current, voltage) of the loop driven by the log's i_q_ref [A, V].

        ``warmup``: the samples that directly precede ``log`` in time (the other part of a
        time split): the loop is replayed over them first, so its integrator and current
        enter ``log`` in the state the drive had. A cold start leaves the integrator at 0:
        while the voltage is clamped (conditional integration) it stays wrong for the whole
        clamped stretch (measured: 1.69 A rms replay error cold vs 0.007 A warm, on a
        held-out part at the limit 89 % of the time).
        """
        parts = [log] if warmup is None else [warmup, log]
        i_ref = np.concatenate([_filled(lg.columns["i_q_ref"]) for lg in parts])
        if log.has("vel"):
            w = np.concatenate([_filled(lg.columns["vel"]) for lg in parts])
        else:
            w = np.gradient(np.concatenate([_filled(lg.columns["pos"]) for lg in parts]),
                            np.concatenate([lg.t for lg in parts]))
        d, al, be = integrator_coefficients(1.0, self.dt)
        lim = self.u_max if u_max is None else u_max
        i, u = _current_replay(i_ref, w, self.dt, self.R, self.L, self.Ke, self.kp, self.ki, lim,
                               float(d), np.ascontiguousarray(al), np.ascontiguousarray(be), delay / self.dt)
        n0 = i_ref.size - log.t.size
        return i[n0:], u[n0:]

    def rematched(self, log: AxisLog, delay: float = 0.0) -> _CommandLoop:
        """R, L re-matched by the inverse model's voltage equation, the logged u_q applied
        ``delay`` [s] late (unchanged if the log has no u_q or the fit is not physical)."""
        if not (log.has("u_q") and log.has("i_q")):
            return self
        if delay > 0:
            u = delay_signal(_filled(log.columns["u_q"]), [delay], self.dt)[0]
            log = _with_channel(log, "u_q", u)
        fit = fit_inverse(log)
        el = fit.params
        if el.get("R", 0.0) > 0 and el.get("L", 0.0) > 0:
            return replace(self, R=el["R"], L=el["L"], v_rms=float(fit.voltage["rms"]))
        return self


def command_loop(log: AxisLog) -> tuple[_CommandLoop | None, str]:
    """The current loop of a log that carries ``i_q_ref`` and describes its drive, else None.

    Needs ``i_q_ref``, ``motor.{kt, ke, R_nominal, L_nominal}`` and an integer-order
    ``controller.current`` whose ``controller.dt`` equals the log's sample time (1 %).
    Returns (loop or None, why not).
    """
    meta = dict(log.meta or {})
    motor = dict(meta.get("motor") or {})
    ctrl = dict(meta.get("controller") or {})
    cur = dict(ctrl.get("current") or {})
    if not log.has("i_q_ref"):
        return None, "no i_q_ref column"
    need = [k for k in ("kt", "ke", "R_nominal", "L_nominal") if motor.get(k) is None]
    need += [f"controller.current.{k}" for k in ("kp", "ki") if cur.get(k) is None]
    if ctrl.get("dt") is None:
        need.append("controller.dt")
    if need:
        return None, "i_q_ref present but the metadata lacks " + ", ".join(need)
    dt = float(np.median(np.diff(log.t)))
    if abs(float(ctrl["dt"]) - dt) > 0.01 * dt or float(cur.get("lambda", 1.0)) != 1.0:
        return None, "i_q_ref present but the current loop does not run at the log rate with integer order"
    u_max = float(ctrl.get("u_max", math.inf) or math.inf)
    return _CommandLoop(dt, float(motor["R_nominal"]), float(motor["L_nominal"]), float(motor["ke"]),
                        float(cur["kp"]), float(cur["ki"]), u_max), ""


def _command_view(log: AxisLog, loop: _CommandLoop, u_max: float | None = None, delay: float = 0.0,
                  warmup: AxisLog | None = None) -> AxisLog:
    """The log with ``i_q`` := the current the nominal loop makes of ``i_q_ref``."""
    cols = {c: log.columns[c] for c in ("pos", "vel") if log.has(c)}
    cols["i_q"] = loop.replay(log, u_max, delay, warmup)[0]
    return AxisLog.from_arrays(log.t, cols, log.meta, path=log.path)


def _stable_views(train: AxisLog, held: AxisLog, loop: _CommandLoop, loop_h: _CommandLoop,
                  warmups: dict | None = None):
    """Command views of both logs, or None if a replay is unstable (non-finite or > 10x the reference).
    ``warmups``: {"train", "held"}: what precedes each in time (``_CommandLoop.replay``)."""
    out = []
    warmups = warmups or {}
    for log, lp, warm in ((train, loop, warmups.get("train")), (held, loop_h, warmups.get("held"))):
        i = lp.replay(log, warmup=warm)[0]
        scale = float(np.nanmax(np.abs(log.columns["i_q_ref"]))) + 1e-9
        if not (np.all(np.isfinite(i)) and np.max(np.abs(i)) < 10 * scale):
            return None
        cols = {c: log.columns[c] for c in ("pos", "vel") if log.has(c)}
        cols["i_q"] = i
        out.append(AxisLog.from_arrays(log.t, cols, log.meta, path=log.path))
    return tuple(out)


# --------------------------------------------------------------------------- context
@dataclass(frozen=True)
class _Context:
    """What the effect forms need to know about the log (scales, sides, filter)."""

    dt: float  # sample time of the (decimated) signals fitted [s]
    dt_log: float  # sample time of the log as recorded [s]
    fc: float
    channel: str
    v_scale: float
    pos_lo: float
    pos_hi: float
    J: float
    effort_scale: float  # torque units
    to_link: float  # link angle = pos / to_link
    joint_type: str
    passes: int = 1  # filter passes the measured effort went through (2 when decimated)
    a_scale: float = 0.0  # 99th percentile of |filtered acceleration| [rad/s^2 or m/s^2]
    f_split: float = 0.0  # two-mass split: loosely coupled load (play) below, gear compliance above [Hz]


def _two_mass_split(meta: dict, J: float, fc: float) -> float:
    """Frequency [Hz] between a load floating in a play and a gear compliance.

    A commissioned drive keeps its gear resonance well above the speed loop's bandwidth
    kp / (2 pi J) (else the loop excites it); a load that floats in a play couples to the
    motor only in the mean, which a two-mass fit sees as a soft spring IN the speed loop's
    range (15-27 Hz on benchmark backlash logs, real compliances fitted at 57-100 Hz).
    Split at 3 kp / (2 pi J) with ``controller.speed.kp`` as logged; 0.1 f_c when the log
    has no speed-loop gain. On an ``i_q`` log kp is in A/(rad/s) and the bandwidth is
    kp kt / (2 pi J), so this split is 3 / kt times it (kt 0.4-0.8 N m/A on the benchmark:
    4-7x the bandwidth); ``_flex_split`` is the 3x one. Both are kept as the flexibility
    evidence's two low edges (the better on training wins); every benchmark figure of
    docs/diagnosis.md was measured with this split as it is.
    """
    try:
        kp = float(meta["controller"]["speed"]["kp"])
    except (KeyError, TypeError, ValueError):
        kp = float("nan")
    if math.isfinite(kp) and kp > 0 and J > 0:
        return float(min(max(3.0 * kp / (2 * math.pi * J), 0.03 * fc), 0.5 * fc))
    return 0.1 * fc


def _context(log: AxisLog, base: InverseFit, dt_log: float) -> _Context:
    s = base.filtered(log)
    meta = dict(log.meta or {})
    side = str(meta.get("side", "motor"))
    ratio = float(meta.get("gear_ratio", 1.0) or 1.0)
    motor_side = side == "motor" or (side == "link" and s.channel == "i_q")
    return _Context(s.dt, dt_log, s.cutoff_hz, s.channel, float(np.percentile(np.abs(s.vel), 99)),
                    float(np.min(s.pos)), float(np.max(s.pos)), float(base.params["J"]),
                    float(np.percentile(np.abs(s.tau), 99)), ratio if motor_side else 1.0, s.joint_type,
                    a_scale=float(np.percentile(np.abs(s.acc), 99)),
                    f_split=_two_mass_split(meta, float(base.params["J"]), s.cutoff_hz))


# --------------------------------------------------------------------------- effect forms
@dataclass(frozen=True)
class _Form:
    """How one effect enters the inverse model: extra torque terms and/or a log transform."""

    effect: str
    terms: tuple = ()
    transform: Callable[[AxisLog, str], AxisLog] | None = None  # (log, "train" | "held")
    replaces_channel: bool = False  # applied before the other transforms
    k: int = 0  # number of fitted parameters
    scanned: int = 1  # grid points tried (Bonferroni factor)
    physical: Callable[[dict], dict] = None
    amplitude: tuple = ()  # qualified parameter names whose CI must exclude 0
    nonneg: tuple = ()  # qualified names that must not be negative
    scan_value: dict = field(default_factory=dict)


def _filtered_term(name: str, pnames, lo, hi, fn, ctx: _Context, linear: bool, units=()) -> TorqueTerm:
    def torque(p, pos, vel, acc):
        out = fn(p, pos, vel, acc)
        for _ in range(ctx.passes):  # as often as the measured effort was filtered
            out = _zero_phase_rows(out, ctx.dt, ctx.fc)
        return out
    return TorqueTerm(name, tuple(pnames), tuple(lo), tuple(hi), torque, linear, tuple(units))


def _coulomb(ctx: _Context, asymmetric: bool = False) -> _Form:
    """CoulombFriction. Symmetric: tau_c sign(v) (with the model's offset it already gives
    tau_pos = tau_c + offset, tau_neg = tau_c - offset away from standstill). Asymmetric:
    tau_pos and tau_neg separately (told apart from an offset only by standstill samples;
    kept only when it beats the symmetric form by the F-test on training AND by >= 2 % on
    held-out data, see ``_forms_for``)."""
    v_eps = max(1e-3 * ctx.v_scale, 1e-12)
    n = "coulomb_friction."
    big = 10 * ctx.effort_scale + 1.0
    if asymmetric:
        def fn(p, pos, vel, acc):
            return effect_torque("coulomb_friction", np.column_stack([p[:, 0], p[:, 1], np.full(p.shape[0], v_eps)]),
                                 pos, vel)
        term = _filtered_term("coulomb_friction", ("tau_pos", "tau_neg"), (-big, -big), (big, big), fn, ctx, True)
        return _Form("coulomb_friction", (term,), k=2,
                     physical=lambda P: {"tau_pos": P[n + "tau_pos"], "tau_neg": P[n + "tau_neg"], "v_eps": v_eps},
                     amplitude=(n + "tau_pos", n + "tau_neg"), nonneg=(n + "tau_pos", n + "tau_neg"))

    def fn(p, pos, vel, acc):
        rows = np.column_stack([p[:, 0], p[:, 0], np.full(p.shape[0], v_eps)])
        return effect_torque("coulomb_friction", rows, pos, vel)

    term = _filtered_term("coulomb_friction", ("tau_c",), (-big,), (big,), fn, ctx, True)
    return _Form("coulomb_friction", (term,), k=1,
                 physical=lambda P: {"tau_c": P[n + "tau_c"], "tau_pos": P[n + "tau_c"] + P.get("offset", 0.0),
                                     "tau_neg": P[n + "tau_c"] - P.get("offset", 0.0), "v_eps": v_eps},
                 amplitude=(n + "tau_c",), nonneg=(n + "tau_c",))


def _stribeck(ctx: _Context) -> _Form:
    v_eps = max(1e-3 * ctx.v_scale, 1e-12)

    def fn(p, pos, vel, acc):
        rows = np.column_stack([p[:, 0], p[:, 1], p[:, 2], np.full(p.shape[0], v_eps)])
        return effect_torque("stribeck_friction", rows, pos, vel)

    term = _filtered_term("stribeck_friction", ("tau_s", "v_s", "shape"),
                          (0.0, 0.01 * ctx.v_scale, 0.8), (ctx.effort_scale, 0.4 * ctx.v_scale, 2.5), fn, ctx, False)
    n = "stribeck_friction."
    return _Form("stribeck_friction", (term,), k=3,
                 physical=lambda P: {"tau_s": P[n + "tau_s"], "v_s": P[n + "v_s"], "shape": P[n + "shape"],
                                     "v_eps": v_eps},
                 amplitude=(n + "tau_s",), nonneg=(n + "tau_s",))


def _gravity(ctx: _Context) -> _Form:
    q_range = (ctx.pos_hi - ctx.pos_lo) / ctx.to_link
    if ctx.joint_type != "revolute":
        return None
    r = 1.0 / G  # mass * G * radius = 1: a unit link torque amplitude

    def fn(p, pos, vel, acc):
        # rows: [c_cos, c_sin]; torque = c_cos cos(q) - c_sin sin(q) ... built from Gravity's form
        base = effect_torque("gravity", np.array([[1.0, r, 0.0, ctx.to_link, 0.0],
                                                   [1.0, r, 0.5 * math.pi, ctx.to_link, 0.0]]), pos, vel)
        return p @ base

    big = 10 * ctx.effort_scale * ctx.to_link + 1.0
    term = _filtered_term("gravity", ("a_cos", "a_sin"), (-big, -big), (big, big), fn, ctx, True)

    def physical(P):
        a, b = P["gravity.a_cos"], P["gravity.a_sin"]
        # a cos q + b cos(q + pi/2) = A cos(q + phase), A = hypot(a, b), phase = atan2(b, a)
        return {"m_g_r": math.hypot(a, b), "phase": math.atan2(b, a), "gear_ratio": ctx.to_link,
                "link_range": q_range}

    return _Form("gravity", (term,), k=2, physical=physical, amplitude=("gravity.a_cos", "gravity.a_sin"))


def _pose_gravity(ctx: _Context, ev: _Evaluator) -> _Form | None:
    """Gravity of axis 2 or 3 of an arm with parallel axes 2 and 3, from the logged pose.

    The link torque of axis 3 is a cos(q2 + q3) + b sin(q2 + q3) (the forearm and what it
    carries; wrist terms neglected), that of axis 2 the same plus c cos(q2) + d sin(q2)
    (the upper arm): linear in a..d, whose sin / cos pairs absorb the angles' zero offsets.
    Used when the log carries ``q2``, ``q3`` (motor-encoder joint angles [rad]) and
    ``axis`` is 2 or 3; None otherwise (the single-angle form is used). The regressors are
    the filtered angles at the inverse model's samples of the training and held-out logs.
    """
    axis = int(dict(ev.train.meta or {}).get("axis", 0) or 0)
    if axis not in (2, 3) or not all(lg.has(c) for lg in (ev.train, ev.held) for c in POSE_COLUMNS):
        return None
    tables = []
    for lg in (ev.train, ev.held):
        fs = filtered_motion(lg, ev.cutoff_hz)
        q2, q3 = (_zero_phase_rows(_filled(lg.columns[c]), fs.dt, fs.cutoff_hz)[fs.keep] for c in POSE_COLUMNS)
        angles = ([q2] if axis == 2 else []) + [q2 + q3]
        tables.append((fs.pos, np.vstack([f(a) for a in angles for f in (np.cos, np.sin)])))
    labels = (["q2"] if axis == 2 else []) + ["q2_q3"]

    def fn(p, pos, vel, acc):
        for pos_k, rows in tables:
            if pos_k.shape == pos.shape and np.array_equal(pos_k, pos):
                return p @ rows
        raise DataError("gravity with the arm's pose: no q2, q3 samples for this log")

    pnames = [f"{f}_{a}" for a in labels for f in ("a_cos", "a_sin")]
    big = 10 * ctx.effort_scale * ctx.to_link + 1.0
    term = _filtered_term("gravity", pnames, [-big] * len(pnames), [big] * len(pnames), fn, ctx, True)

    def physical(P):
        out = {}
        for a in labels:
            c, sn = P[f"gravity.a_cos_{a}"], P[f"gravity.a_sin_{a}"]
            # c cos x + s sin x = A cos(x - phi): A = hypot(c, s), phi = atan2(s, c) [motor-side torque]
            out[f"amplitude_{a}"], out[f"phase_{a}"] = math.hypot(c, sn), math.atan2(sn, c)
        return out

    return _Form("gravity", (term,), k=len(pnames), physical=physical,
                 amplitude=tuple(f"gravity.{n}" for n in pnames))


def _cogging_form(ctx: _Context, periods: int, scanned: int) -> _Form:
    def fn(p, pos, vel, acc):
        base = effect_torque("cogging", np.array([[1.0, periods, 0.0], [1.0, periods, 0.5 * math.pi]]), pos, vel)
        return p @ base

    big = 10 * ctx.effort_scale + 1.0
    term = _filtered_term("cogging", ("a_sin", "a_cos"), (-big, -big), (big, big), fn, ctx, True)

    def physical(P):
        a, b = P["cogging.a_sin"], P["cogging.a_cos"]
        return {"amplitude": math.hypot(a, b), "periods": float(periods), "phase": math.atan2(b, a)}

    return _Form("cogging", (term,), k=3, scanned=scanned, physical=physical,
                 amplitude=("cogging.a_sin", "cogging.a_cos"), scan_value={"periods": periods})


PLAY_WIDTHS = 16  # play widths scanned (geometric, 1-100 % of the bound): the fit is sharp in the width
PLAY_BAND = 2.0  # motion band of the play model [multiples of f_c]: impact times resolved better than at f_c


def _parts_joined(ev: _Evaluator, dt: float) -> bool:
    """The held-out part follows the training part in time (a time split, last part held out)."""
    return abs(float(ev.raw_held.t[0]) - float(ev.raw_train.t[-1]) - dt) < 0.5 * dt


def _play_motion(ev: _Evaluator, ctx: _Context) -> tuple:
    """Full-rate motor speed and acceleration the play model is driven by, per log.

    The position (motor side) zero-phase filtered at ``PLAY_BAND`` f_c (below 0.45 fs) at
    the LOG rate: the impacts fall between the decimated samples, so the play is
    integrated at the log's sample time. When the held-out part follows the training part
    in time (a time split), the held-out load starts where the training part left it
    (the model runs over both); a separate validation log starts settled.
    Returns ((vel, acc) training, (vel, acc) held-out, dt_log, joined).
    """
    tr, he = ev.raw_train, ev.raw_held
    dt = ctx.dt_log
    fb = min(PLAY_BAND * ctx.fc, 0.45 / dt)
    meta = dict(tr.meta or {})
    ratio = float(meta.get("gear_ratio", 1.0) or 1.0) if (str(meta.get("side", "motor")) == "link"
                                                           and ctx.channel == "i_q") else 1.0

    def motion(logs):
        parts = []
        for lg in logs:
            if lg.has("pos"):
                parts.append(ratio * _filled(lg.columns["pos"]))
            else:
                v = ratio * _filled(lg.columns["vel"])
                parts.append(np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
                             + (parts[-1][-1] if parts else 0.0))
        p = _zero_phase_rows(np.concatenate(parts), dt, fb)
        v = np.gradient(p, dt)
        return v, np.gradient(v, dt)

    joined = _parts_joined(ev, dt)
    if joined:
        v, a = motion((tr, he))
        k = tr.t.size
        return (v[:k], a[:k]), (v[k:], a[k:]), dt, True
    return motion((tr,)), motion((he,)), dt, False


def _play_backlash(ev: _Evaluator, ctx: _Context, motion: tuple, width: float, scanned: int) -> _Form:
    """Backlash as a load in a play (``play_basis``), linear in J_load, ``width`` scanned.

    The basis is computed on the full-rate motion (``_play_motion``), then passed through
    the channel's own processing (filtered at f_c and decimated like the effort channel,
    then filtered again by the inverse model), so it is compared with what the filters
    left of the impacts in the measurement.
    """
    (v_tr, a_tr), (v_h, a_h), dt, joined = motion
    half = 0.5 * width
    if joined:
        b = play_basis(np.concatenate([v_tr, v_h]), np.concatenate([a_tr, a_h]), dt, half)
        b_tr, b_h = b[:v_tr.size], b[v_tr.size:]
    else:
        b_tr, b_h = play_basis(v_tr, a_tr, dt, half), play_basis(v_h, a_h, dt, half)
    scale = max(float(np.max(np.abs(b_tr))), 1e-300)  # unit peak: the channel's plausibility check
    kt = float(dict(dict(ev.raw_train.meta or {}).get("motor") or {}).get("kt", 1.0)) if ctx.channel == "i_q" else 1.0
    views = []
    for raw, b in ((ev.raw_train, b_tr), (ev.raw_held, b_h)):
        cols = {c: raw.columns[c] for c in ("pos", "vel") if raw.has(c)}
        cols[ctx.channel] = b / (scale * kt)
        dec = decimate_log(AxisLog.from_arrays(raw.t, cols, raw.meta), ev.cutoff_hz)[0]
        fs = filtered_motion(dec, ev.cutoff_hz)
        views.append((fs.pos, fs.tau * scale))  # torque units per unit J_load

    def torque(p, pos, vel, acc):
        for pos_k, tau_k in views:
            if pos_k.shape == pos.shape and np.array_equal(pos_k, pos):
                return np.asarray(p)[:, :1] * tau_k[None, :]
        raise DataError("backlash play model: no motion of this log")

    big = 10 * abs(ctx.J) + 1e-12
    term = TorqueTerm("backlash", ("J_load",), (-big,), (big,), torque, True)

    def physical(P):
        return {"width": width, "J_load": P["backlash.J_load"]}

    return _Form("backlash", (term,), k=2, scanned=scanned, physical=physical,
                 amplitude=("backlash.J_load",), nonneg=("backlash.J_load",), scan_value={"width": width})


def _play_scan(ev: _Evaluator, ctx: _Context, selected: list[_Form], grid: np.ndarray) -> tuple[_Form, _Scored]:
    """The play width by TRAINING residual: the grid, then a bounded refinement between the
    best point's neighbours (the fit is sharp in the width: 0.8x the true play removed about
    half of what the true one did on three benchmark logs). The Bonferroni factor counts
    every width tried."""
    motion = _play_motion(ev, ctx)
    best_f, best = _scan(ev, selected, [_play_backlash(ev, ctx, motion, float(w), grid.size) for w in grid])
    k = int(np.argmin(np.abs(grid - best_f.scan_value["width"])))
    lo, hi = math.log(grid[max(k - 1, 0)]), math.log(grid[min(k + 1, grid.size - 1)])
    tried = {}

    def rss(x: float) -> float:
        f = _play_backlash(ev, ctx, motion, math.exp(x), grid.size)
        try:
            sc = ev.evaluate(selected + [f])
        except (DataError, ParameterError):
            return math.inf
        tried[x] = (f, sc)
        return sc.rss_train

    optimize.minimize_scalar(rss, bounds=(lo, hi), method="bounded", options={"xatol": 0.01, "maxiter": 8})
    n = grid.size + len(tried)
    if tried:
        x = min(tried, key=lambda q: tried[q][1].rss_train)
        if tried[x][1].rss_train < best.rss_train:
            best_f, best = tried[x]
    # the second grid point: a best width below it sits at the scan's lower edge (checked in _try)
    return replace(best_f, scanned=n, scan_value={**best_f.scan_value, "width_edge": float(grid[1])}), best


def _delay_form(ctx: _Context, d: float, scanned: int) -> _Form:
    ch = ctx.channel

    def transform(log: AxisLog, which: str) -> AxisLog:
        x = np.asarray(log.columns[ch], dtype=float)
        return _with_channel(log, ch, delay_signal(x, [d], ctx.dt)[0])

    return _Form("delay", (), transform, k=1, scanned=scanned, physical=lambda P: {"delay": d},
                 scan_value={"delay": d})


def _saturation_form(ctx: _Context, limit: float, scanned: int) -> _Form:
    """Effort channel clipped at +-limit: a logged command beyond it produced only the limit."""
    ch = ctx.channel

    def transform(log: AxisLog, which: str) -> AxisLog:
        x = np.asarray(log.columns[ch], dtype=float)
        return _with_channel(log, ch, saturate_signal(x, [limit])[0])

    key = "i_max" if ch == "i_q" else "effort_max"
    return _Form("saturation", (), transform, k=1, scanned=scanned, physical=lambda P: {key: limit},
                 scan_value={"limit": limit}, replaces_channel=True)


def _command_delay_form(ev: _Evaluator, d: float, scanned: int, loop: _CommandLoop | None = None) -> _Form:
    """Command channel: the voltage applied d late inside the current loop, R and L re-matched
    with the same delay (else L absorbs the lag) unless ``loop`` is given, replayed on both logs."""
    loop = ev.loop.rematched(ev.raw_train, d) if loop is None else loop
    views = {}
    for which, raw in (("train", ev.raw_train), ("held", ev.raw_held)):
        i = loop.replay(raw, None, d, ev.warmups.get(which))[0]
        scale = float(np.nanmax(np.abs(raw.columns["i_q_ref"]))) + 1e-9
        if not (np.all(np.isfinite(i)) and np.max(np.abs(i)) < 10 * scale):
            return None  # this delay makes the logged (stable) current loop unstable: not a candidate
        cols = {c: raw.columns[c] for c in ("pos", "vel") if raw.has(c)}
        cols["i_q"] = i
        views[which] = decimate_log(AxisLog.from_arrays(raw.t, cols, raw.meta), ev.cutoff_hz)[0].columns["i_q"]

    def transform(log: AxisLog, which: str) -> AxisLog:
        return _with_channel(log, "i_q", views[which])

    return _Form("delay", (), transform, k=1, scanned=scanned,
                 physical=lambda P: {"delay": d, "R": loop.R, "L": loop.L}, scan_value={"delay": d},
                 replaces_channel=True)


def _voltage_saturation_form(ev: _Evaluator, u_max: float, scanned: int) -> _Form:
    """Command channel: the nominal current loop replayed with its voltage clipped at u_max."""
    views = {}
    for which, raw in (("train", ev.raw_train), ("held", ev.raw_held)):
        views[which] = decimate_log(_command_view(raw, ev.loop, u_max, warmup=ev.warmups.get(which)),
                                    ev.cutoff_hz)[0].columns["i_q"]

    def transform(log: AxisLog, which: str) -> AxisLog:
        return _with_channel(log, "i_q", views[which])

    return _Form("saturation", (), transform, k=1, scanned=scanned, physical=lambda P: {"u_max": u_max},
                 scan_value={"u_max": u_max}, replaces_channel=True)


# --------------------------------------------------------------------------- delay from the voltage equation

# band of the voltage equation for the delay [fraction of the sample rate]: a delay shifts the
# phase at every frequency, while resonances, gear impacts and the hold/spline approximation
# of di/dt near fs / 20 mimic a shift there (benchmark: up to 31 % "delay" on a flexibility
# log at fs / 20, <= 3 % at fs / 40, real delays 50-95 % at both)
VOLTAGE_BAND = 1 / 40
MIN_DELAY_SAMPLES = 0.1  # shorter shifts lie within the hold / spline approximation of di/dt [samples]


@dataclass(frozen=True)
class _VoltageDelay:
    """Delay evidence from the voltage equation u_q(t - d) = R i_q + L di_q/dt + Ke w (step 3).

    A command delay d_c (and a measurement delay d_m of i_q and w) shifts the logged u_q
    against the measured current by d = d_c + d_m; fitted WITHOUT d, R and L absorb part
    of it, and the replayed current loop then mimics the lag in the effort channel (which
    hides it there). So d is chosen on the training voltage equation (R, L re-fitted at
    every d: grid, then bounded refinement), in the band fs / 40 (``VOLTAGE_BAND``), and
    scored by the held-out voltage-equation rms with the training R, L, d against the
    training R, L without delay.
    """

    delay: float  # [s]
    R: float  # [ohm] at that delay
    L: float  # [H] at that delay
    rms_before: float  # held-out voltage-equation rms, no delay [V]
    rms_after: float  # held-out, with the delay [V]
    rss0: float  # training residual sums of squares without / with the delay [V^2]
    rss1: float
    n_eff: float  # training samples counted by the noise bandwidth
    scanned: int  # grid points (Bonferroni factor)
    R_ci: tuple = (-math.inf, math.inf)  # 95 % intervals of R [ohm] and L [H] at that delay (training)
    L_ci: tuple = (-math.inf, math.inf)

    @property
    def reduction(self) -> float:
        return 1.0 - self.rms_after / self.rms_before if self.rms_before > 0 else 0.0


def _has_voltage_equation(log: AxisLog) -> bool:
    return log.has("u_q") and log.has("i_q") and dict(log.meta.get("motor") or {}).get("ke") is not None


def _voltage_equation(log: AxisLog, d: float, band: float = VOLTAGE_BAND):
    """Filtered voltage equation of a full-rate log with u_q applied ``d`` [s] late: (A, target, n_eff)."""
    dt = float(np.median(np.diff(log.t)))
    if d > 0:
        log = _with_channel(log, "u_q", delay_signal(_filled(log.columns["u_q"]), [d], dt)[0])
    s = filtered_motion(log, band / dt)
    if s.u_q is None:
        return None
    ke = float(dict(log.meta.get("motor") or {})["ke"])
    return np.column_stack([s.i_q, s.di_q]), s.u_q - ke * s.w_motor, s.t.size * min(1.0, 2.0 * s.cutoff_hz * s.dt)


def _voltage_delay(train: AxisLog, held: AxisLog, d_max: float, band: float = VOLTAGE_BAND) -> _VoltageDelay | None:
    """The delay that best closes the training voltage equation, scored on held-out (None: no u_q)."""
    dt = float(np.median(np.diff(train.t)))

    def rss(d: float, ci: bool = False):
        eq = _voltage_equation(train, d, band)
        if eq is None:
            return None
        a, y, n_eff = eq
        coef, *_ = np.linalg.lstsq(a, y, rcond=None)
        r = y - a @ coef
        if ci:  # the inverse model's intervals (correlated residuals: N_eff samples)
            return _intervals(a, r, coef, n_eff / y.size, ("R", "L"))
        return float(r @ r), coef, n_eff

    base = rss(0.0)
    if base is None:
        return None
    grid = np.unique(np.concatenate([np.arange(1, 8) * 0.25 * dt, np.geomspace(2 * dt, max(16 * dt, d_max), 14)]))
    vals = [rss(float(d))[0] for d in grid]
    k = int(np.argmin(vals))
    lo, hi = (grid[k - 1] if k > 0 else 0.0), (grid[k + 1] if k + 1 < grid.size else grid[k])
    best = float(grid[k])
    if hi > lo:
        opt = optimize.minimize_scalar(lambda d: rss(float(d))[0], bounds=(lo, hi), method="bounded",
                                       options={"xatol": 0.02 * dt})
        if opt.fun < vals[k]:
            best = float(opt.x)
    rss1, coef1, _ = rss(best)
    ci = rss(best, ci=True)

    def held_rms(d: float, coef: np.ndarray) -> float:
        a, y, _ = _voltage_equation(held, d, band)
        return _rms(y - a @ coef)

    return _VoltageDelay(best, float(coef1[0]), float(coef1[1]), held_rms(0.0, base[1]), held_rms(best, coef1),
                         base[0], rss1, base[2], grid.size, ci["R"] or (-math.inf, math.inf),
                         ci["L"] or (-math.inf, math.inf))


def _try_voltage_delay(ctx, ev, selected, current: _Scored, rule: SignificanceRule, notes: list):
    """The delay candidate of the command channel: chosen and judged on the voltage equation
    (``_VoltageDelay``), then added to the effort model as the loop's voltage applied late."""
    if ev.voltage_delay is None:
        ev.voltage_delay = _voltage_delay(ev.raw_train, ev.raw_held, max(12 * ctx.dt_log, 3e-3)) or False
    vd = ev.voltage_delay
    if vd is False:
        return CandidateResult("delay", {}, None, None, False, reason="no voltage equation (u_q) to fit"), None, None
    form = None
    if ev.loop is not None:  # the loop re-matched with the delay; if that replays unstable, the datasheet loop
        form = _command_delay_form(ev, vd.delay, vd.scanned) or \
            _command_delay_form(ev, vd.delay, vd.scanned, loop=ev.loop_design)
    if form is None:
        # measured i_q (a delay of every measured signal leaves the effort-motion relation as it
        # is), or no stable replay with it: the delay is kept on the voltage equation's evidence
        form = _Form("delay", (), k=1, scanned=vd.scanned, physical=lambda P: {"delay": vd.delay},
                     scan_value={"delay": vd.delay})
    sc = ev.evaluate(selected + [form])
    red = vd.reduction
    p = min(1.0, f_test(vd.rss0, vd.rss1, 1, vd.n_eff, 3) * vd.scanned)
    params = {"delay": vd.delay, "R": vd.R, "L": vd.L, "voltage_rms_before": vd.rms_before,
              "voltage_rms_after": vd.rms_after,
              "effort_reduction": 1.0 - sc.rms_held / current.rms_held if current.rms_held > 0 else 0.0}
    reasons = []
    need = max(rule.min_reduction, rule.min_reduction_voltage_delay)
    if red < need:
        reasons.append(f"held-out voltage-equation reduction {red:.1%} < {need:.0%}")
    if p >= rule.alpha:
        reasons.append(f"F-test p = {p:.2g} >= {rule.alpha:g} (voltage equation)")
    if vd.delay < MIN_DELAY_SAMPLES * ctx.dt_log:
        reasons.append(f"delay {vd.delay:.3g} s < {MIN_DELAY_SAMPLES:g} sample: within the hold / spline "
                       "model of the voltage equation, not resolvable")
    # non-physical only when the data say so (the rule's (c), as for friction): an interval
    # wholly below 0. At a constant speed di/dt is barely excited and L's estimate can fall
    # slightly below 0 while the delay is well determined (a seed-7 benchmark log: d = 0.584 ms
    # for a true 0.583 ms, 73 % of the voltage equation's residual, L = -0.1 mH)
    if vd.R_ci[1] < 0 or vd.L_ci[1] < 0:
        reasons.append(f"R = {vd.R:.3g} ohm, L = {vd.L:.3g} H at this delay: non-physical (95 % interval "
                       f"below 0)")
    res = CandidateResult("delay", params, sc.rms_held, params["effort_reduction"], not reasons, p, None,
                          "; ".join(reasons), evidence=red)
    return res, sc, form


# --------------------------------------------------------------------------- wide band (cogging)
WIDE_BANDS = (1 / 20, 1 / 10, 1 / 5)  # evidence bands of position-periodic ripple [fraction of the sample rate]


@dataclass(frozen=True)
class _WideEvidence:
    """Cogging judged on the measured current in a wide band (step 3).

    Ripple of order n at speed v lies at n |v| / (2 pi): at 24-48 periods per revolution
    and tens of rad/s it is far above the default band (fs / 20, or half the current loop's
    bandwidth on the command channel), so only standstills and reversals show it there.
    The measured ``i_q`` against the measured motion (J acc + B v + offset = Kt i_q + ripple)
    holds up to any frequency, without the current loop: the order is scanned there, in
    each of ``WIDE_BANDS`` (fs / 20, fs / 10, fs / 5; the acceleration noise of a quantized
    encoder grows as f_c^2.5), and the band where the ripple line stands highest above its
    neighbouring orders (``_cogging_periods``) gives order, amplitude, phase and F-test.
    """

    periods: int
    scanned: int
    result: CandidateResult  # on the wide band (reduction, p, CI)


def _wide_cogging(ev: _Evaluator, dt_log: float, rule: SignificanceRule) -> _WideEvidence | None:
    raw_tr, raw_he = ev.raw_train, ev.raw_held
    if not (raw_tr.has("i_q") and raw_he.has("i_q")):
        return None
    motion = "pos" if raw_tr.has("pos") else "vel"
    views = [AxisLog.from_arrays(lg.t, {motion: lg.columns[motion], "i_q": lg.columns["i_q"]}, lg.meta)
             for lg in (raw_tr, raw_he)]
    best = None
    for band in WIDE_BANDS:  # the band whose best order removes most of ITS training residual (cross-validated)
        fc_w = band / dt_log
        (tr, m), (he, _) = (decimate_log(v, fc_w) for v in views)
        ev_w = _Evaluator(tr, he, ev.rng, particles=ev.particles, iterations=ev.iterations, cutoff_hz=fc_w)
        base = ev_w.evaluate([])
        ctx_w = replace(_context(tr, base.fit, dt_log), passes=2 if m > 1 else 1)
        n, scanned, gain = _cogging_periods(ctx_w, base.fit, tr)
        ev.fits += ev_w.fits
        if n and (best is None or gain > best[0]):
            best = (gain, n, scanned * len(WIDE_BANDS), fc_w, ev_w, base, ctx_w)
    if best is None:
        return None
    _, n, scanned, fc_w, ev_w, base, ctx_w = best
    form = _cogging_form(ctx_w, n, scanned)
    sc = ev_w.evaluate([form])
    red = 1.0 - sc.rms_held / base.rms_held if base.rms_held > 0 else 0.0
    p = min(1.0, f_test(base.rss_train, sc.rss_train, form.k, min(sc.n_eff, base.n_eff), sc.p) * scanned)
    ci_ok, ci_reason = _ci_ok(form, sc.fit)
    reasons = []
    if red < rule.min_reduction:
        reasons.append(f"held-out reduction {red:.1%} < {rule.min_reduction:.0%} (measured i_q, {fc_w:.4g} Hz band)")
    if p >= rule.alpha:
        reasons.append(f"F-test p = {p:.2g} >= {rule.alpha:g} (measured i_q, {fc_w:.4g} Hz band)")
    if rule.require_ci and ci_ok is False:
        reasons.append(ci_reason)
    params = {k: float(v) for k, v in form.physical(sc.fit.params).items()}
    params["band_hz"] = fc_w
    return _WideEvidence(n, scanned, CandidateResult("cogging", params, sc.rms_held, red, not reasons, p, ci_ok,
                                                     "; ".join(reasons)))


def _fixed_cogging_form(ev: _Evaluator, ctx: _Context, amplitude: float, periods: int, phase: float,
                        scanned: int) -> _Form:
    """The cogging found on the wide band as a known torque: subtracted from the effort channel
    (computed on the full-rate position, then filtered and decimated like the channel)."""
    meta = dict(ev.raw_train.meta or {})
    kt = float(dict(meta.get("motor") or {}).get("kt", 1.0)) if ctx.channel == "i_q" else 1.0
    ratio = float(meta.get("gear_ratio", 1.0) or 1.0) if str(meta.get("side", "motor")) == "link" else 1.0
    views = {}
    for which, raw in (("train", ev.raw_train), ("held", ev.raw_held)):
        pos = ratio * _filled(raw.columns["pos"])
        tau = effect_torque("cogging", np.array([[amplitude, float(periods), phase]]), pos, np.zeros_like(pos))[0]
        corr = AxisLog.from_arrays(raw.t, {"pos": raw.columns["pos"], ctx.channel: tau / kt}, raw.meta)
        views[which] = decimate_log(corr, ev.cutoff_hz)[0].columns[ctx.channel]

    def transform(log: AxisLog, which: str) -> AxisLog:
        return _with_channel(log, ctx.channel, np.asarray(log.columns[ctx.channel], dtype=float) - views[which])

    return _Form("cogging", (), transform, k=3, scanned=scanned,
                 physical=lambda P: {"amplitude": amplitude, "periods": float(periods), "phase": phase},
                 scan_value={"periods": periods})


def _try_wide_cogging(ctx, ev, selected, current: _Scored, rule: SignificanceRule, notes: list):
    """Cogging: order, amplitude, phase and the F-test from the wide band (``_WideEvidence``);
    the effort model gets that ripple as a known torque, and the held-out reduction is judged
    in its own band (where the gap is measured)."""
    if ev.wide is None:
        ev.wide = _wide_cogging(ev, ctx.dt_log, rule) or False
    w = ev.wide
    if w is False:
        return CandidateResult("cogging", {}, None, None, False, reason="not applicable to this log"), None, None
    wp = w.result.params
    form = _fixed_cogging_form(ev, ctx, wp["amplitude"], w.periods, wp["phase"], w.scanned)
    sc = ev.evaluate(selected + [form])
    red = 1.0 - sc.rms_held / current.rms_held if current.rms_held > 0 else None
    reasons = []
    if red is None or red < rule.min_reduction:
        reasons.append(f"held-out reduction {0 if red is None else red:.1%} < {rule.min_reduction:.0%}")
    if not w.result.significant:  # F-test and interval on the wide band (its held-out figure is not the gap's)
        reasons += [r for r in w.result.reason.split("; ") if not r.startswith("held-out")]
    params = dict(wp, wide_reduction=w.result.reduction)
    return CandidateResult("cogging", params, sc.rms_held, red, not reasons, w.result.p_value, w.result.ci_ok,
                           "; ".join(reasons)), sc, form


# --------------------------------------------------------------------------- flexibility (H18)
def _resonance_form(ctx: _Context, f0: float, zeta: float, scanned: int) -> _Form:
    """Gear compliance in the gap's band: -J_load s^2 / (s^2 + 2 zeta w0 s + w0^2) acc
    (``tuning.flexibility.resonance_highpass``), linear in J_load for the given f0, zeta.

    Linear and time-invariant in the motion, so evaluated on the filtered motion it is
    already filtered like the effort: no parallel filtering (it would filter it twice).
    """
    w0 = 2 * math.pi * f0

    def torque(p, pos, vel, acc):
        return -np.asarray(p)[:, :1] * resonance_highpass(acc, ctx.dt, f0, zeta)[None, :]

    big = 10 * ctx.J + 1e-12
    term = TorqueTerm("flexibility", ("J_load",), (-big,), (big,), torque, True)

    def physical(P):
        jl = P["flexibility.J_load"]
        return {"J_load": jl, "f_load_hz": f0, "zeta": zeta, "stiffness": jl * w0 * w0, "damping": 2 * zeta * w0 * jl}

    return _Form("flexibility", (term,), k=3, scanned=scanned, physical=physical,
                 amplitude=("flexibility.J_load",), nonneg=("flexibility.J_load",),
                 scan_value={"f_load_hz": f0, "zeta": zeta})


def _resonance_scan(ctx: _Context, ev: _Evaluator, selected: list[_Form], current: _Scored):
    """Load frequency and damping of ``_resonance_form`` by TRAINING residual: the current
    model's residual projected on each grid point's column (J, B, offset re-matched), the
    best positive J_load kept; f0 from the two-mass split to 1.5 f_c."""
    s = current.fit.filtered(ev._apply(ev.train, selected, "train"))
    r = current.fit.residual / s.channel_scale
    q, _ = np.linalg.qr(np.column_stack([s.acc, s.vel, np.ones_like(s.vel)]))
    r = r - q @ (q.T @ r)
    grid = np.geomspace(max(0.02 * ctx.fc, ctx.f_split), 1.5 * ctx.fc, 24)
    zetas = (0.01, 0.02, 0.04, 0.08, 0.15)
    best = None
    for f0 in grid:
        for z in zetas:
            y = -resonance_highpass(s.acc, s.dt, float(f0), z)
            y = y - q @ (q.T @ y)
            yy = float(y @ y)
            if yy > 0 and float(r @ y) > 0 and (best is None or float(r @ y) ** 2 / yy > best[0]):
                best = (float(r @ y) ** 2 / yy, float(f0), z)
    if best is None:
        raise DataError("no load resonance with a positive load inertia fits the training residual")
    f = _resonance_form(ctx, best[1], best[2], grid.size * len(zetas))
    return replace(f, scan_value={**f.scan_value, "zeta_top": zetas[-1]}), None


def _flex_split(ev: _Evaluator, ctx: _Context) -> float:
    """Lowest load frequency [Hz] of the flexibility evidence: 3x the speed loop's bandwidth
    kp kt / (2 pi J) (``controller.speed.kp`` in A/(rad/s) on an ``i_q`` log; ``_two_mass_split``
    leaves out kt: its split lies 1 / kt higher, above some benchmark compliances), the
    two-mass split otherwise. Both are tried (``flexibility_evidence``), the better on training."""
    meta = dict(ev.raw_train.meta or {})
    try:
        kp = float(meta["controller"]["speed"]["kp"]) * float(meta["motor"]["kt"])
    except (KeyError, TypeError, ValueError):
        return ctx.f_split
    if not (math.isfinite(kp) and kp > 0 and ctx.J > 0):
        return ctx.f_split
    return float(min(max(3.0 * kp / (2 * math.pi * ctx.J), 0.03 * ctx.fc), 0.5 * ctx.fc))


def _flex_inputs(ev: _Evaluator) -> dict | None:
    """What the forward flexibility evidence needs: pos, i_q, u_q and motor.ke, kt in the log,
    R, L of the winding (the current loop's re-matched ones, else the voltage equation's)."""
    tr = ev.raw_train
    motor = dict(dict(tr.meta or {}).get("motor") or {})
    if not all(lg.has(c) for lg in (tr, ev.raw_held) for c in ("pos", "i_q", "u_q")) or \
            motor.get("ke") is None or motor.get("kt") is None:
        return None
    if ev._flex_rl is None:
        if ev.loop is not None:
            R, L = ev.loop.R, ev.loop.L
        else:
            el = fit_inverse(tr).params
            R, L = el.get("R", 0.0), el.get("L", 0.0)
        ev._flex_rl = (R, L) if R > 0 and L > 0 else False
    if ev._flex_rl is False:
        return None
    return {"R": ev._flex_rl[0], "L": ev._flex_rl[1], "ke": float(motor["ke"]), "kt": float(motor["kt"])}


def _evidence_inputs(ctx, ev, current: _Scored, rule: SignificanceRule) -> dict:
    """The forward evidence band's inputs (flexibility, backlash), computed once per log:
    pos, i_q, u_q of both parts at the log rate and the drive (dt, R, L, ke, kt, b = B / J).

    The current is rebuilt from the APPLIED voltage: a delay the voltage equation shows
    (the delay candidate's evidence: >= min_reduction held-out, >= MIN_DELAY_SAMPLES) is
    applied to u_q first, with that fit's R, L (a delayed voltage otherwise makes the
    rebuilt current lead the motion: measured 37 % "flexibility" on a delay log)."""
    if ev.evidence is None:
        inp = _flex_inputs(ev)
        R, L, d = inp["R"], inp["L"], 0.0
        if ev.voltage_delay is None and _has_voltage_equation(ev.raw_train):
            ev.voltage_delay = _voltage_delay(ev.raw_train, ev.raw_held, max(12 * ctx.dt_log, 3e-3)) or False
        vd = ev.voltage_delay
        if vd and vd.reduction >= rule.min_reduction and vd.delay >= MIN_DELAY_SAMPLES * ctx.dt_log \
                and vd.R > 0 and vd.L > 0:
            R, L, d = vd.R, vd.L, vd.delay
        b = max(float(current.fit.params.get("B", 0.0)) / ctx.J, 0.0)
        cols = [{c: _filled(lg.columns[c]) for c in ("pos", "i_q", "u_q")} for lg in (ev.raw_train, ev.raw_held)]
        if d > 0:
            for c in cols:
                c["u_q"] = delay_signal(c["u_q"], [d], ctx.dt_log)[0]
        ev.evidence = {"train": cols[0], "held": cols[1], "delay": d,
                       "drive": {"dt": ctx.dt_log, "R": R, "L": L, "ke": inp["ke"], "kt": inp["kt"], "b": b}}
    return ev.evidence


def _play_widths(ctx: _Context) -> np.ndarray:
    """Plays scanned [rad or m]: ``PLAY_WIDTHS`` geometric, 1-100 % of min(5 % of the travel,
    0.5 rad) (1 % of the travel on a prismatic joint)."""
    span = max(ctx.pos_hi - ctx.pos_lo, 1e-12)
    w_hi = min(0.05 * span, 0.5 if ctx.joint_type == "revolute" else 0.01 * span)
    return np.geomspace(w_hi / 100, w_hi, PLAY_WIDTHS)


def _try_play_evidence(ctx, ev, selected, current: _Scored, rule: SignificanceRule, res: CandidateResult):
    """Backlash judged on the forward evidence band (``tuning.play``) when the command
    channel's play form was not significant (``res``): the play predicting the band-passed
    motor position from the current rebuilt from u_q, vs the rigid plant, held-out in the
    median window (the candidate's ``evidence_reduction``), >= ``min_reduction_dynamic``;
    F-test on the training output error (Bonferroni by the widths tried); J_load's interval
    above 0; the band's inertia within ``J_RATIO`` of the matched J; the width above the
    scan's second point. The effort model then gets the command channel's play form at that
    width (J_load re-matched; its channel reduction is the candidate's ``reduction``).
    Returns (result, scored, form) when significant there, else None (``res`` stands)."""
    if ev.play is None:
        grid = _play_widths(ctx)
        ev_in = _evidence_inputs(ctx, ev, current, rule)
        e = play_evidence(ev_in["train"], ev_in["held"], f_split=_flex_split(ev, ctx), widths=grid,
                          joined=_parts_joined(ev, ctx.dt_log),
                          **ev_in["drive"])
        ev.play = (e, float(grid[1])) if e is not None else False
    if ev.play is False:
        return None
    e, edge = ev.play
    red = e.reduction
    p = min(1.0, f_test(e.rss_rigid, e.rss_play, 2, e.n_eff, 2) * e.scanned)
    ci_ok = None if e.J_load_ci is None else bool(e.J_load_ci[0] > 0.0)
    reasons = []
    need = max(rule.min_reduction, rule.min_reduction_dynamic)
    if red < need:
        reasons.append(f"held-out reduction {red:.1%} < {need:.0%} (output error, median of "
                       f"{len(e.window_reductions)} windows, {e.band[0]:.4g}-{e.band[1]:.4g} Hz)")
    if p >= rule.alpha:
        reasons.append(f"F-test p = {p:.2g} >= {rule.alpha:g} (output error)")
    if rule.require_ci and ci_ok is not True:
        reasons.append("J_load: 95 % interval includes 0 (output error)")
    if not (math.isfinite(e.J) and J_RATIO[0] <= e.J / ctx.J <= J_RATIO[1]):
        reasons.append(f"the band's inertia {e.J:.3g} disagrees with the matched J = {ctx.J:.3g} "
                       f"(outside {J_RATIO[0]:g}-{J_RATIO[1]:g}x)")
    if e.width < edge:
        reasons.append(f"play width {e.width:.3g} rad at the scan's lower edge (< {edge:.3g} rad): no play resolved")
    if reasons:
        return None
    f = _play_backlash(ev, ctx, _play_motion(ev, ctx), e.width, e.scanned)
    sc = ev.evaluate(selected + [f])
    params = {"width": e.width, "J_load": e.J_load, "J_band": e.J, "band_lo_hz": e.band[0], "band_hi_hz": e.band[1],
              "evidence_rms_reduction": e.rms_reduction,
              "voltage_delay": ev.evidence["delay"], "command_channel_reduction": res.reduction,
              "effort_reduction": 1.0 - sc.rms_held / current.rms_held if current.rms_held > 0 else None,
              "J_load_effort": sc.fit.params["backlash.J_load"]}
    f = replace(f, physical=lambda P: dict(params))
    return CandidateResult("backlash", params, sc.rms_held, params["effort_reduction"], True, p, ci_ok, "",
                           evidence=red), sc, f


def _try_flexibility(ctx, ev, selected, current: _Scored, rule: SignificanceRule, notes: list):
    """Flexibility judged on its evidence band (``tuning.flexibility``): the two-mass plant
    predicting the band-passed motor position from the current rebuilt from u_q, vs the
    rigid plant, on held-out data within an octave of the resonance (the candidate's
    ``evidence_reduction``); F-test on the training output error (Bonferroni by the grid);
    rho's interval excludes 0; zeta and rho off their bounds; the band's inertia agrees with
    the inverse model's. The effort model then gets the compliance at that f0, zeta
    (``_resonance_form``, J_load re-matched in the gap's band; its channel reduction is the
    candidate's ``reduction``)."""
    if not ctx.J > 0:
        return CandidateResult("flexibility", {}, None, None, False,
                               reason=f"not identifiable: the matched inertia J = {ctx.J:.3g} is not positive"), \
            None, None
    if ev.flex is None:
        ev_in = _evidence_inputs(ctx, ev, current, rule)
        ev.flex = flexibility_evidence(ev_in["train"], ev_in["held"], f_split=(_flex_split(ev, ctx), ctx.f_split),
                                       **ev_in["drive"]) or False
    e = ev.flex
    if e is False:
        return CandidateResult("flexibility", {}, None, None, False, reason="not applicable: no band between the "
                               "two-mass split and fs / 10, or too short for it"), None, None
    red = e.reduction
    p = min(1.0, f_test(e.rss_rigid, e.rss_flex, 3, e.n_eff, 4) * e.scanned)
    ci_ok = None if e.rho_ci is None else bool(e.rho_ci[0] > 0.0)
    need = max(rule.min_reduction, rule.min_reduction_flex)
    reasons = []
    if red < need:
        reasons.append(f"held-out reduction {red:.1%} < {need:.0%} (output error within an octave of "
                       f"{e.f_load:.4g} Hz; band {e.band[0]:.4g}-{e.band[1]:.4g} Hz)")
    if p >= rule.alpha:
        reasons.append(f"F-test p = {p:.2g} >= {rule.alpha:g} (output error)")
    if rule.require_ci and ci_ok is False:
        reasons.append("J_load / J: 95 % interval includes 0")
    if e.zeta >= 0.99 * ZETA_BOUNDS[1]:
        reasons.append(f"damping ratio at its bound {ZETA_BOUNDS[1]:g}: a broad trend, not a resonance peak")
    if e.zeta <= 1.01 * ZETA_BOUNDS[0]:
        reasons.append(f"damping ratio at its bound {ZETA_BOUNDS[0]:g}: a line, not a load resonance")
    if e.rho >= 0.99 * RHO_BOUNDS[1]:
        reasons.append(f"J_load / J at its bound {RHO_BOUNDS[1]:g}: no motor left to resonate against")
    # the matched J (the gap's band) lies between the motor's J (1 - rho) and the total J: a
    # band above the resonance sees the motor alone (a 10 s log at 8 kHz, compliance at 117 Hz:
    # fitted at 123 Hz, rho 0.62, band J 2.5x the matched J; its J_load 2.3x the truth)
    hi = J_RATIO[1] / max(1.0 - e.rho, 1e-9)
    if not (e.J > 0 and J_RATIO[0] <= e.J / ctx.J <= hi):
        reasons.append(f"the band's inertia {e.J:.3g} disagrees with the matched J = {ctx.J:.3g} "
                       f"(outside {J_RATIO[0]:g}-{hi:.3g}x): the band is not a two-mass plant")
    w0 = 2 * math.pi * e.f_load
    jl = e.rho * e.J
    params = {"J_load": jl, "J_frac": e.rho, "f_load_hz": e.f_load, "zeta": e.zeta, "stiffness": jl * w0 * w0,
              "damping": 2 * e.zeta * w0 * jl, "J_band": e.J, "band_lo_hz": e.band[0], "band_hi_hz": e.band[1],
              "band_reduction": e.band_reduction,
              "voltage_delay": ev.evidence["delay"]}
    form = _resonance_form(ctx, e.f_load, e.zeta, e.scanned)
    sc = ev.evaluate(selected + [form])
    params["effort_reduction"] = 1.0 - sc.rms_held / current.rms_held if current.rms_held > 0 else None
    params["J_load_effort"] = sc.fit.params["flexibility.J_load"]
    form = replace(form, physical=lambda P: dict(params))
    return CandidateResult("flexibility", params, sc.rms_held, params["effort_reduction"], not reasons, p, ci_ok,
                           "; ".join(reasons), evidence=red), sc, form


# --------------------------------------------------------------------------- fitting a model
@dataclass
class _Scored:
    forms: tuple
    fit: InverseFit
    rss_train: float
    n_train: int
    n_eff: float
    p: int
    rms_held: float
    resid_held: np.ndarray


class _Evaluator:
    """Fits a set of forms on the training log and scores it on the held-out log."""

    def __init__(self, train: AxisLog, held: AxisLog, rng: np.random.Generator, *, particles: int, iterations: int,
                 cutoff_hz: float):
        self.train, self.held, self.rng = train, held, rng
        self.particles, self.iterations = particles, iterations
        self.cutoff_hz = cutoff_hz
        self.fits = 0

    raw_train: AxisLog = None  # command channel: the undecimated logs and their current loop
    raw_held: AxisLog = None
    loop: _CommandLoop = None
    voltage_delay: object = None  # _VoltageDelay once computed (False: not computable)
    loop_design: _CommandLoop = None  # the loop with the datasheet R, L
    wide: object = None  # _WideEvidence once computed (False: not applicable)
    warmups: dict = {}  # {"train", "held"}: the raw samples just before each part (time split), for replays
    flex: object = None  # FlexEvidence once computed (False: not computable)
    evidence: dict = None  # the forward evidence band's inputs (``_evidence_inputs``)
    play: object = None  # PlayEvidence once computed (False: not computable)
    _flex_rl: object = None  # (R, L) of the winding for the flexibility evidence (False: none)

    def _apply(self, log: AxisLog, forms: Sequence[_Form], which: str) -> AxisLog:
        for f in sorted(forms, key=lambda f: not f.replaces_channel):
            if f.transform is not None:
                log = f.transform(log, which)
        return log

    def score(self, forms: Sequence[_Form], fit: InverseFit) -> tuple[float, np.ndarray]:
        h = self._apply(self.held, forms, "held")
        s = fit.filtered(h)
        r = s.measured - fit.predict_filtered(s)
        # the measured channel of the UNtransformed held-out log is the reference
        return _rms(r), r

    def evaluate(self, forms: Sequence[_Form]) -> _Scored:
        terms = [t for f in forms for t in f.terms]
        tr = self._apply(self.train, forms, "train")
        nonlinear = any(not t.linear for t in terms)
        fit = fit_inverse(tr, extra=terms, rng=self.rng if nonlinear else None, cutoff_hz=self.cutoff_hz,
                          particles=self.particles, iterations=self.iterations)
        self.fits += 1
        rms_h, r_h = self.score(forms, fit)
        resid = fit.residual
        p = 3 + sum(f.k for f in forms)
        n_eff = resid.size * min(1.0, 2.0 * fit.model.cutoff_hz * float(np.median(np.diff(fit.t))))
        return _Scored(tuple(forms), fit, float(resid @ resid), resid.size, n_eff, p, rms_h, r_h)


def _ci_ok(form: _Form, fit: InverseFit) -> tuple[bool | None, str]:
    if not form.amplitude:
        return None, ""
    for name in form.nonneg:
        if fit.params.get(name, 0.0) < 0.0:
            ci = fit.ci95.get(name)
            if ci is None or ci[1] < 0.0:
                return False, f"{name} = {fit.params[name]:.4g} is negative (non-physical)"
    any_known = False
    for name in form.amplitude:
        ci = fit.ci95.get(name)
        if ci is None:
            continue
        any_known = True
        if ci[0] > 0.0 or ci[1] < 0.0:
            return True, ""
    if not any_known:
        return None, "confidence interval not computable"
    return False, "amplitude's 95 % interval includes 0"


# --------------------------------------------------------------------------- stationarity
# A plant change (a payload picked, a gear exchanged) is no unmodelled effect. Its trace: the
# residual of the model fitted on training rises at some instant INSIDE the training part, in
# the operating states (speed, acceleration, position) the earlier training visited, and stays
# up through the held-out part. An effect is excited by states, so it raises the residual in
# the same states before and after any instant alike; an effect that only the held-out part
# excites (an extrapolation) lies in new states, which are not compared. Thresholds:
# docs/diagnosis.md (measured on benchmark logs, the demo, closed-form J steps).
STATIONARITY_WINDOWS = 40  # change times tried: a grid of 1/40 of the log [-]
STATIONARITY_MIN_AFTER = 3  # grid steps of training on each side of a change time, at least [-]
STATIONARITY_RATIO = 2.0  # state-matched residual level after / before the change [-]
STATIONARITY_EXCESS = 0.1  # and the excess over the old level, relative to the effort's rms [-]
POS_BINS = 3  # position bins of the state cells
N_CELLS = 14 * POS_BINS


def _state_cells(pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, pos_range: tuple, v_scale: float,
                 a_scale: float) -> np.ndarray:
    """Operating-state cell of each sample [0..N_CELLS-1]: standstill (|v| < 5 % of v_scale) or
    the speed's sign x 3 magnitude bins (5-30-60-100 %), times |acc| below / above 30 % of
    a_scale, times ``POS_BINS`` equal bins of ``pos_range`` (gravity and other pose-dependent
    loads change with the position: a stretch at new positions is not "the same state")."""
    av = np.abs(vel) / max(v_scale, 1e-300)
    mag = np.digitize(av, [0.05, 0.3, 0.6])  # 0 standstill, 1..3
    sv = np.where(mag == 0, 0, np.where(vel > 0, mag, mag + 3))  # 0..6
    lo, hi = pos_range
    pb = np.clip(((pos - lo) / max(hi - lo, 1e-300) * POS_BINS).astype(int), 0, POS_BINS - 1)
    return (sv * 2 + (np.abs(acc) > 0.3 * a_scale)) * POS_BINS + pb


def _state_matched_rise(cells_a, r_a, cells_x, r_x, min_n: int = 10) -> tuple[float, float, float]:
    """rms of stretch X relative to what stretch A's residual level per state cell predicts for
    X's mix of states; the share of X's samples in cells both stretches visit; the rms excess
    sqrt(mean(r_x^2) - predicted) over those samples [channel unit]."""
    n_cells = N_CELLS
    na = np.bincount(cells_a, minlength=n_cells)
    msa = np.bincount(cells_a, weights=r_a * r_a, minlength=n_cells) / np.maximum(na, 1)
    nx = np.bincount(cells_x, minlength=n_cells)
    ssx = np.bincount(cells_x, weights=r_x * r_x, minlength=n_cells)
    ok = (na >= min_n) & (nx >= min_n)
    if not ok.any():
        return 1.0, 0.0, 0.0
    pred, ss, n = float(np.sum(nx[ok] * msa[ok])), float(np.sum(ssx[ok])), float(nx[ok].sum())
    rise = math.sqrt(ss / pred) if pred > 0 else 1.0
    return rise, n / max(float(nx.sum()), 1.0), math.sqrt(max(ss - pred, 0.0) / n)


def _level_change(s_tr, r_tr: np.ndarray, s_he, r_he: np.ndarray, scale: float) -> dict:
    """The strongest lasting, state-matched rise of the residual level that starts inside training.

    For each candidate change time t_c on a grid of ``STATIONARITY_WINDOWS`` steps, with at
    least ``STATIONARITY_MIN_AFTER`` steps of training on each side: A = training before
    t_c, B = training after, C = held-out. Each stretch's residual is compared with A's in
    the same operating states (``_state_cells``: standstill, speed sign and size,
    acceleration, position), so an effect that some speeds, reversals or poses excite
    raises B or C only as far as those states are new; rise = min(ratio B / A, ratio C / A), counted where >= half
    of B's and C's samples lie in states A visited; ``excess``: the smaller of B's and C's
    rms excess over A's level, relative to ``scale`` (the measured channel's rms). Returns
    {t_change [s], rise, coverage, excess, judged (some t_c had the coverage)}.
    """
    v_scale = float(np.percentile(np.abs(np.concatenate([s_tr.vel, s_he.vel])), 99))
    a_scale = float(np.percentile(np.abs(np.concatenate([s_tr.acc, s_he.acc])), 99))
    pos_all = np.concatenate([s_tr.pos, s_he.pos])
    pr = (float(np.min(pos_all)), float(np.max(pos_all)))
    c_tr = _state_cells(s_tr.pos, s_tr.vel, s_tr.acc, pr, v_scale, a_scale)
    c_he = _state_cells(s_he.pos, s_he.vel, s_he.acc, pr, v_scale, a_scale)
    t = s_tr.t
    grid = np.linspace(float(t[0]), float(max(t[-1], s_he.t[-1])), STATIONARITY_WINDOWS + 1)[1:-1]
    step = grid[1] - grid[0] if grid.size > 1 else math.inf
    best = {"t_change": None, "rise": 1.0, "coverage": 0.0, "excess": 0.0, "judged": False}
    for tc in grid:
        if tc - t[0] < STATIONARITY_MIN_AFTER * step or t[-1] - tc < STATIONARITY_MIN_AFTER * step:
            continue
        a, b = t < tc, t >= tc
        rb, cov_b, eb = _state_matched_rise(c_tr[a], r_tr[a], c_tr[b], r_tr[b])
        rc, cov_c, ec = _state_matched_rise(c_tr[a], r_tr[a], c_he, r_he)
        if min(cov_b, cov_c) < 0.5:
            continue
        best["judged"] = True
        rise = min(rb, rc)
        if rise > best["rise"]:
            best.update(t_change=float(tc), rise=rise, coverage=min(cov_b, cov_c),
                        excess=min(eb, ec) / scale if scale > 0 else 0.0)
    return best


def _ci_text(ci) -> str:
    return "[n/a]" if ci is None else f"[{ci[0]:.4g}, {ci[1]:.4g}]"


def _flipped(s):
    """A filtered log's t, vel, acc, measured in reversed time (t -> -t), for ``_level_change``."""
    from types import SimpleNamespace
    return SimpleNamespace(t=-s.t[::-1], pos=s.pos[::-1], vel=s.vel[::-1], acc=s.acc[::-1],
                           measured=s.measured[::-1])


def _stationarity(base: _Scored, ev: _Evaluator, reverse: bool = False) -> dict:
    """Do the training and held-out parts come from the same plant?

    ``_level_change`` on the residual of J, B, offset fitted on training, on the MEASURED
    effort against the measured motion (the mechanics alone: a payload changes them, a
    voltage limit or a delay of the current loop does not); and the same model re-matched
    on the held-out part, for the reader (J, B, offset with 95 % intervals on each part).
    """
    views = []
    for lg in (ev.raw_train, ev.raw_held):
        cols = {c: lg.columns[c] for c in ("pos", "vel", "i_q", "effort") if lg.has(c)}
        views.append(decimate_log(AxisLog.from_arrays(lg.t, cols, lg.meta), ev.cutoff_hz)[0])
    tr, he = views
    fit = fit_inverse(tr, cutoff_hz=ev.cutoff_hz)
    s_tr, s_he = fit.filtered(tr), fit.filtered(he)
    r_he = s_he.measured - fit.predict_filtered(s_he)
    scale = _rms(np.concatenate([s_tr.measured, s_he.measured]))
    if reverse:  # the held-out part came first: the same test in reversed time
        lc = _level_change(_flipped(s_tr), fit.residual[::-1], _flipped(s_he), r_he[::-1], scale)
        if lc["t_change"] is not None:
            lc["t_change"] = -lc["t_change"]
    else:
        lc = _level_change(s_tr, fit.residual, s_he, r_he, scale)
    same = not (lc["rise"] >= STATIONARITY_RATIO and lc["excess"] >= STATIONARITY_EXCESS)
    out = {"same_plant": same if lc["judged"] else None, "channel": s_tr.channel, "level_change": lc,
           "rule": {"windows": STATIONARITY_WINDOWS, "min_training_windows_after": STATIONARITY_MIN_AFTER,
                    "rise": STATIONARITY_RATIO, "excess": STATIONARITY_EXCESS}}
    try:
        fit_h = fit_inverse(he, cutoff_hz=ev.cutoff_hz)
        out["rematched"] = {n: {"train": fit.params[n], "held": fit_h.params[n],
                                "train_ci95": fit.ci95.get(n), "held_ci95": fit_h.ci95.get(n)}
                            for n in ("J", "B", "offset") if n in fit.params and n in fit_h.params}
    except (DataError, ParameterError, ValueError) as exc:
        out["rematched"] = None
        out["rematched_reason"] = str(exc)
    if not lc["judged"]:
        out["reason"] = ("not judged: no change time leaves half of the later stretches in operating states "
                         "(speed, acceleration, position cells, >= 10 samples) the earlier training visited")
    return out


# --------------------------------------------------------------------------- suitability
def _motion_view(log: AxisLog) -> AxisLog:
    """The log with only its motion and effort columns (no copy): what the suitability check and
    the time split filter. Their speed is the same (it comes from pos or vel alone); dropping
    u_q skips the voltage equation's splines (a 1.2 M-row log: ~300 MB and seconds)."""
    return replace(log, columns={c: a for c, a in log.columns.items() if c in ("pos", "vel", "i_q", "effort")})


def check_suitable(log: AxisLog, what: str = "log") -> None:
    """Raise DataError / LogFormatError saying what the log lacks for a diagnosis.

    Checks: an effort channel (``i_q`` or ``effort``), a motion channel, enough samples,
    actual motion, and speed variation (constant speed alone cannot separate inertia
    from friction).
    """
    where = f"{what} {log.path}" if log.path is not None else what
    if not (log.has("i_q") or log.has("effort")):
        raise LogFormatError(f"{where}: no effort channel ('i_q' or 'effort'); the diagnosis measures the gap on "
                             "the effort (position tracking hides model error behind the feedback loop)")
    if not (log.has("pos") or log.has("vel")):
        raise LogFormatError(f"{where}: no motion channel ('pos' or 'vel'); the twin predicts effort from motion")
    if len(log) < MIN_SAMPLES:
        raise DataError(f"{where}: {len(log)} samples; a diagnosis needs at least {MIN_SAMPLES} "
                        "(training and held-out parts must each survive the filter transients)")
    s = filtered_motion(_motion_view(log))
    v = s.vel
    v_s = float(np.percentile(np.abs(v), 99))
    span = float(np.ptp(s.pos))
    if v_s <= 0 or span <= 0 or not np.isfinite(v_s):
        raise DataError(f"{where}: the axis does not move (speed ~ 0 throughout); record a motion "
                        "(reversals, accelerations) to diagnose")
    dur = float(s.t[-1] - s.t[0])
    if dur * s.cutoff_hz < MIN_DURATION_PERIODS / max(1.0 - DEFAULT_HOLDOUT, 0.1):
        raise DataError(f"{where}: {dur:.3g} s of usable samples; a diagnosis needs at least "
                        f"{MIN_DURATION_PERIODS / (1 - DEFAULT_HOLDOUT) / s.cutoff_hz:.3g} s at this sample rate")
    dev = np.abs(v - np.median(v))
    if np.mean(dev > 0.1 * v_s) < 0.02:
        raise DataError(f"{where}: constant speed only (speed varies by < 10 % on 98 % of the samples); inertia, "
                        "friction and offset cannot be separated; record accelerations and reversals")


# --------------------------------------------------------------------------- the diagnosis
def _reversals(log: AxisLog, v_scale: float) -> tuple[int, float]:
    """Speed reversals of a log (sign changes between excursions beyond 5 % of v_scale) and
    the share of its samples beyond that speed."""
    v = filtered_motion(_motion_view(log)).vel
    moving = np.abs(v) > 0.05 * v_scale
    sg = np.sign(v[moving])
    return int(np.sum(sg[1:] != sg[:-1])), float(np.mean(moving))


def _time_split(log: AxisLog, holdout: float) -> tuple[AxisLog, AxisLog, str, bool]:
    """(train, held, validation text, held_first): the last ``holdout`` of the log held out,
    or the FIRST when the first part has no speed reversal and the rest does (and the first
    ``holdout`` moves on at least half of its samples: a standstill validates nothing).

    Friction changes sign with the speed: on a training part that never reverses it is
    collinear with the offset (tau_c sign(v) = const), its fit is arbitrary and fails on a
    held-out part that reverses (development log: Coulomb -197 % held-out, the log missed).
    The choice uses the motion only (never the gap).
    """
    train, held = log.split(1.0 - holdout)
    v_scale = float(np.percentile(np.abs(filtered_motion(_motion_view(log)).vel), 99))
    last = (train, held, f"time split: the last {holdout:.0%} of the log (t >= {held.t[0]:.6g} s) held out; "
            f"fitted on the first {1 - holdout:.0%}", False)
    try:
        if _reversals(train, v_scale)[0] > 0 or _reversals(held, v_scale)[0] == 0:
            return last
        held2, train2 = log.split(holdout)
        if _reversals(train2, v_scale)[0] == 0 or _reversals(held2, v_scale)[1] < 0.5:
            return last
    except (DataError, ParameterError):  # a part too short for the filter: keep the default
        return last
    return (train2, held2, f"time split: the first {holdout:.0%} of the log (t < {train2.t[0]:.6g} s) held out; "
            f"fitted on the last {1 - holdout:.0%} (the first {1 - holdout:.0%} has no speed reversal, the rest "
            "has: friction's sign change is identifiable only where the speed reverses)", True)


def _scan(ev: _Evaluator, selected: list[_Form], forms: list[_Form]) -> tuple[_Form, _Scored]:
    """Best of a grid of linear forms by TRAINING residual (the held-out part is not used to choose)."""
    best = None
    for f in forms:
        try:
            sc = ev.evaluate(selected + [f])
        except (DataError, ParameterError):
            continue
        if best is None or sc.rss_train < best[1].rss_train:
            best = (f, sc)
    if best is None:
        raise DataError("no grid point could be fitted")
    return best


def _voltage_saturation_scan(ev: _Evaluator, selected: list[_Form]) -> tuple[_Form, _Scored]:
    """The voltage limit u_max of the replayed current loop: grid, then bounded refinement.

    Grid: 0.5-0.95 of the unclipped replay's peak voltage on training, plus the largest
    |u_q| the log itself shows on training (a clamped command plateaus there). Then a
    bounded scalar search between the best point's neighbours, by TRAINING rss. The limit
    must be found finely: where the drive runs at the limit, the current is set by the
    headroom u_max - Ke w - R i, a few % of u_max (a grid point 1.4 % below the true limit
    left a 25 V limit at 64 rad/s, 89 % of the held-out part at the limit, with no headroom:
    held-out -115 %, a seed-83 benchmark log). Bonferroni factor: the grid's size.
    """
    u_peak = float(np.max(np.abs(ev.loop.replay(ev.raw_train, warmup=ev.warmups.get("train"))[1])))
    grid = u_peak * np.array([0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95])
    if ev.raw_train.has("u_q"):
        u_log = float(np.nanmax(np.abs(ev.raw_train.columns["u_q"])))
        if 0.3 * u_peak < u_log < u_peak:
            grid = np.append(grid, u_log)
    grid = np.unique(grid)
    n = grid.size
    scored = {}

    def fit(u: float):
        if u not in scored:
            form = _voltage_saturation_form(ev, u, n)
            scored[u] = (form, ev.evaluate(selected + [form]))
        return scored[u]

    rss = []
    for u in grid:
        try:
            rss.append(fit(float(u))[1].rss_train)
        except (DataError, ParameterError):
            rss.append(math.inf)
    k = int(np.argmin(rss))
    if not math.isfinite(rss[k]):
        raise DataError("no voltage limit of the grid could be fitted")
    lo, hi = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, n - 1)])

    def cost(u: float) -> float:
        try:
            return fit(float(u))[1].rss_train
        except (DataError, ParameterError):
            return math.inf
    if hi > lo:
        optimize.minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3 * lo, "maxiter": 12})
    best = min(scored, key=lambda u: scored[u][1].rss_train)
    return scored[best]


def _cogging_periods(ctx: _Context, base_fit: InverseFit, train: AxisLog) -> tuple[int, int, float]:
    """Periods per revolution of the strongest ripple LINE in the training residual (scan).

    For every order n the residual's energy along the (filtered) sin / cos of n pos is its
    gain; a ripple is a line: its gain stands above its neighbours' (n +- 1, n +- 2), while a
    slow misfit that happens to correlate with position spreads over many neighbouring orders.
    The order with the largest excess over its neighbours wins; orders 1-2 (eccentricity and
    unbalance, gravity-like) are not cogging. Returns (n or 0, grid size, excess relative to
    the median order's gain: the line's height above the floor, comparable across bands).
    """
    s = base_fit.filtered(train)
    r = base_fit.residual
    pos = s.pos
    span = ctx.pos_hi - ctx.pos_lo
    n_max = 256  # cogging / ripple orders of servo motors stay below ~200 per revolution
    n_min = max(3, int(math.ceil(2 * math.pi * 2 / max(span, 1e-12))))  # >= 2 ripple periods over the travel
    if ctx.joint_type != "revolute" or n_min > n_max:
        return 0, 0, 0.0
    orders = np.arange(max(1, n_min - 2), n_max + 3)
    gain = np.empty(orders.size)
    for j, n in enumerate(orders):
        basis = _zero_phase_rows(np.vstack([np.sin(n * pos), np.cos(n * pos)]), ctx.dt, ctx.fc)
        q, _ = np.linalg.qr(basis.T)
        gain[j] = float(np.sum((q.T @ r) ** 2))
    best, best_excess = 0, 0.0
    for j, n in enumerate(orders):
        if n < n_min or n > n_max:
            continue
        near = [gain[i] for i in (j - 2, j - 1, j + 1, j + 2) if 0 <= i < orders.size]
        excess = gain[j] - max(near)
        if excess > best_excess:
            best, best_excess = int(n), excess
    floor = float(np.median(gain))  # what a typical order picks up: the residual's floor per order
    return best, n_max - n_min + 1, best_excess / floor if floor > 0 else 0.0


def _forms_for(effect: str, ctx: _Context, ev: _Evaluator, selected: list[_Form], base: _Scored):
    """The (possibly scanned) form of one effect given the current model; None if not applicable."""
    if effect == "coulomb_friction":
        sym = _coulomb(ctx)
        sc_s = ev.evaluate(selected + [sym])
        asym = _coulomb(ctx, asymmetric=True)
        try:
            sc_a = ev.evaluate(selected + [asym])
        except DataError:  # no standstill: asymmetry and offset cannot be told apart
            return sym, sc_s
        p = f_test(sc_s.rss_train, sc_a.rss_train, 1, min(sc_s.n_eff, sc_a.n_eff), sc_a.p)
        ok = all(sc_a.fit.params[q] >= 0 for q in asym.nonneg)
        better = sc_a.rms_held < 0.98 * sc_s.rms_held  # and it must generalize (>= 2 % less held-out gap)
        return (asym, sc_a) if (p < 1e-3 and ok and better) else (sym, sc_s)
    if effect == "stribeck_friction":
        return _stribeck(ctx), None
    if effect == "gravity":
        return _pose_gravity(ctx, ev) or _gravity(ctx), None
    if effect == "backlash":
        if not ctx.J > 0:
            raise DataError(f"the matched inertia J = {ctx.J:.3g} is not positive: no load inertia to split off")
        # the play alone: the two-mass spring below the split (a floating load coupled in the
        # mean) was the false alarm on effect-free logs (25 %, docs/diagnosis.md)
        return _play_scan(ev, ctx, selected, _play_widths(ctx))
    if effect == "flexibility":  # without u_q: the exact resonance form in the gap's band (H18)
        if not ctx.J > 0:
            raise DataError(f"the matched inertia J = {ctx.J:.3g} is not positive: no load inertia to split off")
        return _resonance_scan(ctx, ev, selected, base)
    if effect == "cogging":
        n, scanned, _ = _cogging_periods(ctx, base.fit, ev._apply(ev.train, selected, "train"))
        return (_cogging_form(ctx, n, scanned), None) if n else (None, None)
    if effect == "delay" and ev.loop is not None and ev.raw_train.has("u_q"):
        # drive delays: a fraction of a sample up to a few ms (computation, PWM, fieldbus)
        grid = np.unique(np.concatenate([np.array([0.5, 1.0, 1.5]) * ctx.dt_log,
                                         np.geomspace(2 * ctx.dt_log, max(12 * ctx.dt_log, 3e-3), 10)]))
        forms = [f for f in (_command_delay_form(ev, float(d), grid.size) for d in grid) if f is not None]
        if not forms:
            return None, None
        return _scan(ev, selected, forms)
    if effect == "delay" and ev.loop is not None:
        # the channel is the current loop replayed with the DATASHEET R, L (no u_q to re-match
        # them): a shift of it mimics their error. Measured with u_q dropped from benchmark logs
        # (seed 9302): effect-free logs 8.5-20 % "delay", true delays 7-19 %: no rule separates them
        raise DataError("without u_q a delay of the replayed current loop cannot be told from the error of its "
                        "datasheet R, L; log u_q (or pass a log without i_q_ref: the measured current is then the "
                        "channel)")
    if effect == "delay":
        d_max = max(20 * ctx.dt_log, 0.5 / ctx.fc)
        grid = np.unique(np.concatenate([np.arange(1, 9) * 0.25 * ctx.dt_log,
                                         np.geomspace(2.5 * ctx.dt_log, d_max, 12)]))
        f, sc = _scan(ev, selected, [_delay_form(ctx, float(d), grid.size) for d in grid])
        return f, sc
    if effect == "saturation" and ev.loop is not None:
        return _voltage_saturation_scan(ev, selected)
    if effect == "saturation":
        raw = np.abs(np.asarray(ev.train.columns[ctx.channel], dtype=float))
        raw = raw[np.isfinite(raw)]
        qs = np.quantile(raw, [0.90, 0.93, 0.95, 0.97, 0.98, 0.99, 0.995])
        grid = np.unique(qs[qs > 0])
        if grid.size == 0:
            return None, None
        f, sc = _scan(ev, selected, [_saturation_form(ctx, float(s), grid.size) for s in grid])
        return f, sc
    raise ParameterError(f"effect {effect!r} unknown; valid options: {', '.join(EFFECT_NAMES)}")


FRICTION_FORMS = ("coulomb_friction", "stribeck_friction")


def _friction_choice(winners: list) -> tuple:
    """The effect forward selection keeps: the significant one with the largest held-out
    reduction, except between the two friction forms. Coulomb and Stribeck friction are two
    shapes of one friction curve (a constant level vs one decaying with speed); when both
    are significant, the one that fits the TRAINING part better goes first: their held-out
    reductions differ by how the curve extrapolates to the held-out part's speeds, the
    training fit by its shape. Measured on 57 development logs (seeds 5-83): the smaller
    training rss names the hidden friction in 56, the larger held-out reduction in 54
    (a Stribeck log whose held-out part stood still half the time went to Coulomb)."""
    top = winners[0]
    if top[0].effect in FRICTION_FORMS:
        other = next((w for w in winners[1:] if w[0].effect in FRICTION_FORMS), None)
        if other is not None and other[1] is not None and top[1] is not None \
                and other[1].rss_train < top[1].rss_train:
            return other
    return top


def _try(effect, ctx, ev, selected, current: _Scored, rule: SignificanceRule, notes: list):
    """Fit one effect on top of ``selected``; return (CandidateResult, scored or None, form)."""
    if effect == "delay" and _has_voltage_equation(ev.raw_train):
        return _try_voltage_delay(ctx, ev, selected, current, rule, notes)
    if effect == "flexibility" and _flex_inputs(ev) is not None:
        try:
            return _try_flexibility(ctx, ev, selected, current, rule, notes)
        except (DataError, ParameterError, ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            notes.append(f"flexibility: not fitted on its evidence band ({exc})")
            return CandidateResult(effect, {}, None, None, False, reason=f"not identifiable: {exc}"), None, None
    if effect == "cogging" and ev.raw_train.has("i_q") and ctx.joint_type == "revolute":
        try:
            return _try_wide_cogging(ctx, ev, selected, current, rule, notes)
        except (DataError, ParameterError, ValueError, FloatingPointError) as exc:
            notes.append(f"cogging: not fitted on the wide band ({exc})")
            return CandidateResult(effect, {}, None, None, False, reason=f"not identifiable: {exc}"), None, None
    try:
        form, sc = _forms_for(effect, ctx, ev, selected, current)
        if form is None:
            return CandidateResult(effect, {}, None, None, False, reason="not applicable to this log"), None, None
        if sc is None:
            sc = ev.evaluate(selected + [form])
    except (DataError, ParameterError, ValueError, FloatingPointError) as exc:
        notes.append(f"{effect}: not fitted ({exc})")
        return CandidateResult(effect, {}, None, None, False, reason=f"not identifiable: {exc}"), None, None
    params = {k: float(v) for k, v in form.physical(sc.fit.params).items()}
    red = 1.0 - sc.rms_held / current.rms_held if current.rms_held > 0 else None
    n_eff = min(sc.n_eff, current.n_eff)
    p = f_test(current.rss_train, sc.rss_train, form.k, n_eff, sc.p)
    p = min(1.0, p * form.scanned)
    ci_ok, ci_reason = _ci_ok(form, sc.fit)
    reasons = []
    need = max(rule.min_reduction, rule.min_reduction_dynamic) if effect in ("backlash", "flexibility") \
        else rule.min_reduction
    if red is None or red < need:
        reasons.append(f"held-out reduction {0 if red is None else red:.1%} < {need:.0%}")
    if p >= rule.alpha:
        reasons.append(f"F-test p = {p:.2g} >= {rule.alpha:g}")
    if rule.require_ci and ci_ok is False:
        reasons.append(ci_reason)
    edge = form.scan_value.get("width_edge")
    if effect == "backlash" and edge is not None and form.scan_value["width"] < edge:
        # like a damping ratio at its bound: the data want a play below what the scan resolves,
        # i.e. a correction at every reversal, not a play (an effect-free 8 kHz log: 24 %)
        reasons.append(f"play width {form.scan_value['width']:.3g} rad at the scan's lower edge "
                       f"(< {edge:.3g} rad): no play resolved")
    top = form.scan_value.get("zeta_top")
    if effect == "flexibility" and top is not None and form.scan_value["zeta"] >= top:
        # as on the evidence band: a fit at the damping grid's top is a broad trend, not a
        # peak (measured-current logs, u_q and i_q_ref dropped: backlash, cogging and delay
        # logs were taken for 47-127 Hz "compliances" at 23-50 %, every one at zeta 0.15)
        reasons.append(f"damping ratio at the scan's top {top:g}: a broad trend, not a resonance peak")
    res = CandidateResult(effect, params, sc.rms_held, red, not reasons, p, ci_ok, "; ".join(reasons))
    if effect == "backlash" and not res.significant and ctx.J > 0 and _flex_inputs(ev) is not None:
        try:
            on_band = _try_play_evidence(ctx, ev, selected, current, rule, res)
        except (DataError, ParameterError, ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            notes.append(f"backlash: not fitted on the evidence band ({exc})")
            on_band = None
        if on_band is not None:
            return on_band
    return res, sc, form


def diagnose(log: AxisLog, validate: AxisLog | None = None, *, rng: np.random.Generator,
             candidates: Sequence[str] = EFFECT_NAMES, rule: SignificanceRule | None = None,
             holdout: float = DEFAULT_HOLDOUT, thresholds: RegimeThresholds | None = None,
             max_effects: int = 3, particles: int = 20, iterations: int = 15, band: float = 1 / 20,
             window_rule: WindowRule | None = DIAGNOSE_RULE) -> GapDiagnosis:
    """Diagnose the sim-to-real gap of an axis log (module docstring).

    Args:
        log: The training log (the whole log when ``validate`` is None: its last
            ``holdout`` fraction is then held out).
        validate: Optional separate held-out log (another run of the same axis).
        rng: Seeded generator (PSO stages of nonlinear effects).
        candidates: Effect names to try (default: all of ``EFFECT_NAMES``).
        rule: Significance rule.
        holdout: Held-out fraction of ``log`` when ``validate`` is None, in (0.1, 0.6).
        thresholds: Regime split thresholds.
        max_effects: Most effects forward selection may keep.
        particles, iterations: PSO budget per nonlinear fit.
        band: Upper edge of the band the gap is measured in, as a fraction of the sample
            rate (zero-phase filter cut-off f_c = band * fs), in [0.02, 0.2]. The default
            fs / 20 is the inverse model's; a wider band shows more of cogging and
            flexibility but also the current loop's own dynamics (false alarms measured
            at fs / 8 on the benchmark's effect-free logs).
        window_rule: Big logs (more than ``max_rows`` samples, the log or ``validate``)
            are diagnosed on the most informative window of the training part and of the
            held-out part (``tuning.windows``; a note and ``window`` say which); None uses
            every sample.

    Returns:
        GapDiagnosis (``to_dict()`` is the ``gap-diagnosis/1`` JSON).

    Raises:
        DataError, LogFormatError: the log lacks what a diagnosis needs (message says what).
    """
    rule = rule or SignificanceRule()
    for c in candidates:
        if c not in EFFECT_NAMES:
            raise ParameterError(f"candidate {c!r} unknown; valid options: {', '.join(EFFECT_NAMES)}")
    check_range("diagnose", "holdout", holdout, 0.1, 0.6)
    check_range("diagnose", "band", band, 0.02, 0.2)
    check_suitable(log, "log")
    notes: list[str] = []
    held_first = False
    if validate is None:
        train, held, validation, held_first = _time_split(log, holdout)
    else:
        check_suitable(validate, "validation log")
        train, held = log, validate
        validation = f"separate log {validate.path}" if validate.path is not None else "separate validation log"
    # a time split: each part's replays continue from the part before it
    warmups = {"train": held if held_first else None, "held": None if held_first else train} \
        if validate is None else {}
    windows = choose_windows(train, held, window_rule, holdout if validate is None else None)
    if windows is not None:  # each part's window, its replays continued from its lead-in
        w, wh = windows.train, windows.held
        warmups = {"train": train.rows(w.lead_start, w.start) if w.lead else None,
                   "held": held.rows(wh.lead_start, wh.start) if wh.lead else None}
        train, held = train.rows(w.start, w.stop), held.rows(wh.start, wh.stop)
        notes.append(windows.message)

    dt_log = float(np.median(np.diff(train.t)))
    fc = band / dt_log  # the band the gap is measured in: default fs / 20 (the inverse model's)
    orig_train, orig_held = train, held
    loop, why = command_loop(train)
    loop_h = command_loop(held)[0] if loop is not None else None
    loop_design = loop  # datasheet R, L (L sets the current loop's design bandwidth)
    views = None
    if loop is not None and loop_h is not None and train.has("u_q") and train.has("i_q"):
        # re-match R, L of the current loop: the inverse model's voltage equation on training
        m = loop.rematched(train)
        views = _stable_views(train, held, m, replace(loop_h, R=m.R, L=m.L), warmups)
        if views is not None:
            loop, loop_h = m, replace(loop_h, R=m.R, L=m.L)
            notes.append(f"current loop re-matched from u_q: R = {m.R:.4g} ohm, L = {m.L:.4g} H")
        else:
            notes.append(f"current loop re-matched from u_q (R = {m.R:.4g} ohm, L = {m.L:.4g} H) replays unstable: "
                         "nominal R, L kept")
    if loop is not None and loop_h is not None and views is None:
        views = _stable_views(train, held, loop, loop_h, warmups)
        if views is None:
            notes.append("the nominal current loop replays unstable: the gap is measured on i_q instead")
            loop = None
    if loop is not None and loop_h is not None:
        raw_train, raw_held = views
        notes.append("channel i_q_ref: the logged current reference through the log's own current loop "
                     "(controller.current, motor R_nominal, L_nominal, ke) is the twin's current")
        channel_label = "i_q_ref"
    else:
        raw_train, raw_held, loop = train, held, None
        channel_label = None
        if why != "no i_q_ref column":
            notes.append(why + "; the gap is measured on the measured channel")
    if loop is not None:
        # keep the band below the current loop's own bandwidth (~kp / L): above it the replayed
        # current loop, not the mechanics, dominates the gap (false alarms otherwise); the
        # larger of the datasheet and re-matched L (the narrower band), but not below fs / 80
        # (a re-matched L that absorbed a delay can be 10x the datasheet's)
        f_cl = loop.kp / max(loop.L, loop_design.L) / (2 * math.pi)
        if 0.5 * f_cl < fc:
            fc = max(0.5 * f_cl, MIN_BAND / dt_log)
            notes.append(f"band limited to {fc:.4g} Hz: half the current loop's bandwidth ({f_cl:.4g} Hz), "
                         f"at least fs * {MIN_BAND:g}")
    fc = _band_for_parts(fc, band / dt_log, min(raw_train.t.size, raw_held.t.size), dt_log, notes)
    train, m_tr = decimate_log(raw_train, fc)
    held, m_h = decimate_log(raw_held, fc)
    if m_tr > 1:
        notes.append(f"fitted and scored on the {fc:.4g} Hz band, decimated by {m_tr} (training) / {m_h} (held-out)")
    ev = _Evaluator(train, held, rng, particles=particles, iterations=iterations, cutoff_hz=fc)
    ev.raw_train, ev.raw_held, ev.loop, ev.loop_design = orig_train, orig_held, loop, loop_design
    ev.warmups = warmups
    base = ev.evaluate([])
    ctx = replace(_context(train, base.fit, dt_log), passes=2 if m_tr > 1 else 1)
    s_held = base.fit.filtered(held)
    unit = {"i_q": "A"}.get(ctx.channel, "N" if ctx.joint_type == "prismatic" else "N m")
    measured_rms = _rms(s_held.measured)

    try:
        stationarity = _stationarity(base, ev, reverse=held_first)
    except (DataError, ParameterError, ValueError) as exc:
        stationarity = {"same_plant": None, "reason": f"not checked: {exc}"}
    changed = ""
    if stationarity.get("same_plant") is False:
        lc = stationarity["level_change"]
        changed = (f"not judged: the plant changed (the {stationarity['channel']} residual of the model fitted on "
                   f"training rose {lc['rise']:.1f}x at t = {lc['t_change']:.4g} s in the same operating states "
                   f"and stayed there through the held-out part)")
        jr = (stationarity.get("rematched") or {}).get("J")
        jtxt = (f"; J re-matched on the held-out part {jr['held']:.4g} {_ci_text(jr['held_ci95'])} vs "
                f"{jr['train']:.4g} {_ci_text(jr['train_ci95'])} on training" if jr else "")
        notes.append(f"NOT A DIAGNOSIS: training and held-out parts do not come from the same plant: {changed[12:]}"
                     f"{jtxt}; no effect is blamed for that; diagnose a stationary stretch of the log (or pass "
                     "--validate with a log of the same plant)")
    current, selected, sel_names, rounds = base, [], [], []
    first_round: list[CandidateResult] = []
    remaining = list(candidates)
    while remaining and len(selected) < max_effects:
        tried = []
        for effect in remaining:
            res, sc, form = _try(effect, ctx, ev, selected, current, rule, notes)
            tried.append((res, sc, form))
        # by the judged held-out reduction (a delay's is that of the voltage equation, flexibility's
        # that of its evidence band: ``strength``; their ``reduction`` is the channel's, per the spec)
        tried.sort(key=lambda x: (x[0].strength is None, -(x[0].strength or 0.0)))
        if not rounds:
            first_round = [x[0] for x in tried]
        rounds.append({"on_top_of": list(sel_names), "rms_before": current.rms_held,
                       "tried": [{"effect": r.effect, "reduction": r.reduction, "evidence_reduction": r.evidence,
                                  "significant": r.significant}
                                 for r, _, _ in tried]})
        winners = [x for x in tried if x[0].significant]
        if changed:  # a plant change: what each effect would have removed is reported, none is selected
            first_round = [replace(r, significant=False, reason="; ".join(x for x in (changed, r.reason) if x))
                           for r in first_round]
            rounds[-1]["tried"] = [dict(x, significant=False) for x in rounds[-1]["tried"]]
            break
        if not winners:
            break
        res, sc, form = _friction_choice(winners)
        selected.append(form)
        sel_names.append(res.effect)
        current = sc
        remaining.remove(res.effect)
        # not retried on top of it: effects that do not apply to this log, and effects that
        # neither fit the training data (p >= 0.5) nor reduce the held-out gap
        for r, _, _ in tried:
            hopeless = r.rms_after is None or ((r.p_value is None or r.p_value >= 0.5) and (r.strength or 0.0) <= 0.0)
            if hopeless and r.effect in remaining:
                remaining.remove(r.effect)

    split = classify_regimes(s_held.t, s_held.vel, s_held.acc, s_held.measured, thresholds)
    r0, r1 = base.resid_held, current.resid_held
    where = gap_by_regime(r0, split, after=r1)
    final = {"rms": current.rms_held, "nrmse": current.rms_held / measured_rms if measured_rms > 0 else None,
             "reduction": 1.0 - current.rms_held / base.rms_held if base.rms_held > 0 else None}
    if sel_names:
        final["params"] = {f.effect: {k: float(v) for k, v in f.physical(current.fit.params).items()}
                           for f in selected}
    matched = {k: current.fit.params[k] for k in ("J", "B", "offset") if k in current.fit.params}
    matched_base = {k: base.fit.params[k] for k in ("J", "B", "offset") if k in base.fit.params}
    return GapDiagnosis(
        log=str(log.path) if log.path is not None else "in-memory log", validation=validation,
        channel=channel_label or ctx.channel, unit=unit,
        baseline={"rms": base.rms_held, "nrmse": base.rms_held / measured_rms if measured_rms > 0 else None,
                  "params": matched_base},
        where=where, candidates=first_round, selected=sel_names, final=final,
        by_position=gap_by_position(s_held.pos, r0), by_frequency=gap_by_frequency(r0, ctx.dt),
        by_frequency_after=gap_by_frequency(r1, ctx.dt), rounds=rounds,
        matched={"baseline": matched_base, "final": matched, "cutoff_hz": ctx.fc, "fits": ev.fits,
                 "rule": {"min_reduction": rule.min_reduction, "min_reduction_dynamic": rule.min_reduction_dynamic,
                          "min_reduction_flex": rule.min_reduction_flex,
                          "min_reduction_voltage_delay": rule.min_reduction_voltage_delay,
                          "alpha": rule.alpha, "require_ci": rule.require_ci}},
        notes=notes, stationarity=stationarity, t=s_held.t, pos=s_held.pos, residual_before=r0, residual_after=r1,
        regimes=split, dt=ctx.dt, window=None if windows is None else windows.as_dict())


# --------------------------------------------------------------------------- output
def write_report(diag: GapDiagnosis, path: str | os.PathLike) -> Path:
    """Write the ``gap-diagnosis/1`` JSON atomically (:func:`twin.outputs.write_json_atomic`)."""
    from twin.outputs import write_json_atomic

    return write_json_atomic(path, diag.to_dict())


def _bar(share: float | None, width: int) -> str:
    n = 0 if share is None else int(round(max(0.0, min(1.0, share)) * width))
    return "#" * n


def format_summary(diag: GapDiagnosis, width: int = 80) -> str:
    """The answer for a person: gap share vs time share per regime, candidates, selection (<= 80 cols)."""
    u = diag.unit
    lines = [f"gap diagnosis of {diag.log}"[:width],
             f"held-out: {diag.validation}"[:width],
             *textwrap.wrap(f"windowed: {diag.window['message']}" if diag.window else "", width,
                            subsequent_indent="  "),
             f"channel {diag.channel} [{u}]: baseline rms {diag.baseline['rms']:.4g}"
             f" (nrmse {_pct(diag.baseline['nrmse'])})",
             f"  final rms {diag.final['rms']:.4g} (nrmse {_pct(diag.final['nrmse'])}, "
             f"{_pct(diag.final['reduction'])} less)",
             "",
             "WHERE (held-out)   time   gap  change gap share (#) vs time share (|)",
             ]
    bw = max(10, width - 42)
    for row in diag.where:
        bar = list(_bar(row["gap_share"], bw).ljust(bw))
        k = int(round(row["time_share"] * bw))
        if 0 <= k < bw:
            bar[k] = "|"
        red = row.get("reduction")
        lines.append(f"  {row['regime']:<15}{_pct(row['time_share']):>6}{_pct(row['gap_share']):>6}"
                     f"{_pct(None if red is None else -red):>7}  {''.join(bar)}"[:width])
    freq = diag.by_frequency
    if freq.get("peak_hz") is not None:
        top = max(freq["bands"], key=lambda b: b["power_share"] or 0.0)
        lines.append(f"  spectrum: peak {freq['peak_hz']:.3g} Hz; {_pct(top['power_share'])} of the gap power in "
                     f"{top['lo_hz']:g}-{top['hi_hz']:g} Hz"[:width])
    lines += ["", "WHICH (each alone on the matched twin)",
              f"  {'effect':<19}{'reduction':>9}{'evidence':>10}  signif.  parameters"]
    for c in diag.candidates:
        ps = ", ".join(f"{k}={v:.3g}" for k, v in list(c.params.items())[:3])
        ev = "" if c.evidence is None else _pct(c.evidence)
        lines.append(f"  {c.effect:<19}{_pct(c.reduction):>9}{ev:>10}  {'yes' if c.significant else 'no':<7}  "
                     f"{ps}"[:width])
    if any(c.evidence is not None for c in diag.candidates):
        lines += textwrap.wrap("(reduction: of the held-out gap on the channel; evidence: the held-out reduction "
                               "the rule judged on the effect's own evidence, the voltage equation or the forward "
                               "band)", width, initial_indent="  ", subsequent_indent="  ")
    sel = " + ".join(diag.selected) if diag.selected else "none (nothing significant beyond noise)"
    st = diag.stationarity or {}
    if st.get("same_plant") is False:
        lc = st["level_change"]
        sel = (f"NOT DIAGNOSED: the plant changed at t ~ {lc['t_change']:.3g} s (residual level x{lc['rise']:.1f} "
               "in the same operating states): no effect is blamed; diagnose a stationary stretch")
    lines += ["", *textwrap.wrap(f"SELECTED: {sel}", width, subsequent_indent="  ")]
    return "\n".join(line[:width] for line in lines)


def _pct(x: float | None) -> str:
    return "  n/a" if x is None or not math.isfinite(x) else f"{100 * x:.1f}%"


def write_plots(diag: GapDiagnosis, folder: str | os.PathLike) -> list[Path]:
    """PNGs: residual vs time with regimes shaded, gap by regime, by position, spectrum (Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    u = diag.unit
    fig, ax = plt.subplots(figsize=(10, 4))
    colors = plt.cm.tab10(np.arange(len(diag.regimes.names)))
    lab = diag.regimes.labels
    edges = np.flatnonzero(np.diff(lab)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [lab.size]])
    seen = set()
    for s, e in zip(starts, ends):
        k = int(lab[s])
        name = diag.regimes.names[k]
        ax.axvspan(diag.t[s], diag.t[min(e, lab.size - 1)], color=colors[k], alpha=0.15, lw=0,
                   label=None if name in seen else name)
        seen.add(name)
    ax.plot(diag.t, diag.residual_before, lw=0.7, color="k", label="gap, matched twin")
    ax.plot(diag.t, diag.residual_after, lw=0.7, color="C3", label="gap, with " + (" + ".join(diag.selected) or "none"))
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{diag.channel} gap [{u}]")
    ax.legend(loc="upper right", fontsize=7, ncol=2)
    ax.set_title("held-out gap vs time (regimes shaded)")
    out.append(_save(fig, folder / "gap_vs_time.png"))

    fig, ax = plt.subplots(figsize=(7, 4))
    names = [r["regime"] for r in diag.where]
    x = np.arange(len(names))
    ax.bar(x - 0.2, [r["time_share"] for r in diag.where], 0.4, label="time share")
    ax.bar(x + 0.2, [r["gap_share"] or 0.0 for r in diag.where], 0.4, label="gap share")
    ax.set_xticks(x, names, rotation=20)
    ax.legend()
    ax.set_title("held-out gap by regime")
    out.append(_save(fig, folder / "gap_by_regime.png"))

    fig, ax = plt.subplots(figsize=(7, 4))
    bp = diag.by_position
    ax.bar([0.5 * (b["lo"] + b["hi"]) for b in bp], [b["rms"] for b in bp],
           width=[0.9 * (b["hi"] - b["lo"]) for b in bp])
    ax.set_xlabel("position [rad or m]")
    ax.set_ylabel(f"gap rms [{u}]")
    ax.set_title("held-out gap by position")
    out.append(_save(fig, folder / "gap_by_position.png"))

    from tuning.regimes import residual_spectrum
    fig, ax = plt.subplots(figsize=(7, 4))
    for r, lbl in ((diag.residual_before, "matched twin"), (diag.residual_after, "with selected effects")):
        f, p = residual_spectrum(r, diag.dt)
        ax.loglog(f[1:], p[1:], label=lbl)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel(f"gap PSD [{u}^2/Hz]")
    ax.legend()
    ax.set_title("held-out gap spectrum (Welch)")
    out.append(_save(fig, folder / "gap_spectrum.png"))
    return out


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path
