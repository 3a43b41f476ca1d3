"""The command channel: the log's own current loop (from its metadata) replayed from the logged
current reference ``i_q_ref``, which then gives the current the twin's motor gets."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from tuning.diagnose.rules import UNSTABLE_REPLAY
from tuning.diagnose.signals import filled, with_channel
from tuning.inverse_model import fit_inverse
from twin.axislog import AxisLog
from twin.effects import delay_signal
from twin.fractional import integrator_coefficients
from twin.kernel import fopi_step
from twin.kernel_structure import applied_voltage, fopi_clamped
from twin.structure import S_DELAY, S_FF_KE, S_I_INT_LIMIT, S_U_MAX, DriveStructure


@njit(cache=True)
def current_replay(i_ref, w, dt, R, L, Ke, kp, ki, u_max, d, al, be, delay_samples,
                   ff_ke=0.0, ilim=math.inf, nd=0, u_inv=math.inf):
    """Current loop driven by the logged reference, with the log's declared structure.

    PI (``twin.kernel.fopi_step``; with a declared integrator clamp ``ilim`` [V] the
    kernel's ``fopi_clamped``), plus the declared back-EMF feed-forward ``ff_ke`` x the
    logged speed (the commanded voltage, as logged in u_q), then the declared voltage delay
    (``nd`` whole samples) and inverter limit ``u_inv`` [V] by the kernel's rule
    (``twin.kernel_structure.applied_voltage``), then an EXTRA (candidate) delay of
    ``delay_samples`` (fractional) samples; R-L plant with back-EMF from the measured speed,
    zero-order-hold voltage, exact discretization. Every declared part off is the textbook
    loop bit for bit.
    Returns (current the motor gets [A], voltage commanded [V])."""
    T = i_ref.size
    out = np.empty(T)
    u_out = np.empty(T)
    u_app = np.empty(T)
    ubuf = np.zeros(max(nd, 1))
    y = np.zeros(al.size)
    st = np.array([0.0, 0.0, 0.0, 0.5 * dt])
    a = math.exp(-R * dt / L)
    b = (1.0 - a) / R
    i = i_ref[0]
    n0 = int(math.floor(delay_samples))
    f = delay_samples - n0
    for k in range(T):
        out[k] = i
        if math.isinf(ilim):
            u = fopi_step(i_ref[k] - i, kp, ki, u_max, d, al, be, y, st)
        else:
            u = fopi_clamped(i_ref[k] - i, kp, ki, u_max, ilim, d, al, be, y, st)
        if ff_ke != 0.0:
            u += ff_ke * w[k]
        u_out[k] = u
        u = applied_voltage(u, nd, ubuf, k, u_inv)
        u_app[k] = u
        if delay_samples > 0.0:
            j = k - n0
            u0 = u_app[j] if j >= 0 else 0.0
            u1 = u_app[j - 1] if j - 1 >= 0 else 0.0
            u = (1.0 - f) * u0 + f * u1
        i = a * i + b * (u - Ke * w[k])
    return out, u_out


@dataclass(frozen=True)
class Declared:
    """What a log declares of its current loop (``controller.structure``, ``controller.u_max``):
    part of the twin, never judged as a gap (:class:`twin.structure.DriveStructure`)."""

    ff_ke: float = 0.0          # back-EMF feed-forward gain [V s/rad] (0 = none)
    int_limit: float = math.inf  # current integrator clamp [V]
    delay_s: float = 0.0        # voltage delay as the kernel runs it: whole current-loop samples [s]
    u_inv: float = math.inf     # inverter limit on the applied voltage [V]
    dt: float = 1.0             # the log's sample period [s]

    @property
    def delay_n(self) -> int:
        """The declared voltage delay in whole samples of the log (the replay runs at controller.dt = the log's)."""
        return int(round(self.delay_s / self.dt))

    @property
    def any(self) -> bool:
        """True when the log declares a part of the current loop."""
        return self.ff_ke != 0.0 or math.isfinite(self.int_limit) or self.delay_s > 0 or math.isfinite(self.u_inv)

    def note(self) -> str:
        """The JSON note of what was taken as declared ("" when nothing)."""
        parts = []
        if self.delay_s > 0:
            parts.append(f"voltage_delay_s {self.delay_s:.4g}")
        if math.isfinite(self.u_inv):
            parts.append(f"u_max {self.u_inv:.4g} V")
        if self.ff_ke != 0.0:
            parts.append(f"bemf_feedforward ke {self.ff_ke:.4g} V s/rad")
        if math.isfinite(self.int_limit):
            parts.append(f"current_integrator_limit_v {self.int_limit:.4g} V")
        return ("declared: " + ", ".join(parts) + " (part of the twin, not judged)") if parts else ""

    def applied(self, u_q: np.ndarray) -> np.ndarray:
        """The applied voltage of a logged (commanded) ``u_q``: delayed and limited as declared [V]."""
        u = np.asarray(u_q, dtype=float)
        if self.delay_s > 0:
            u = delay_signal(u, [self.delay_s], self.dt)[0]
        return np.clip(u, -self.u_inv, self.u_inv) if math.isfinite(self.u_inv) else u


def declared(log: AxisLog) -> Declared:
    """The current-loop parts ``log`` declares (the textbook loop when none or no controller block)."""
    meta = dict(log.meta or {})
    ctrl = meta.get("controller")
    if not isinstance(ctrl, dict) or (ctrl.get("structure") is None and ctrl.get("u_max") is None):
        return Declared()
    dt = float(np.median(np.diff(log.t)))
    dt_c = float(ctrl["dt"]) if ctrl.get("dt") else dt  # the current loop's period (the log may be slower)
    ke = (meta.get("motor") or {}).get("ke")
    sv = DriveStructure.from_meta(ctrl).vector(dt_c, ke=None if ke is None else float(ke))
    ff = float(sv[S_FF_KE])
    return Declared(0.0 if math.isnan(ff) else ff, float(sv[S_I_INT_LIMIT]), float(sv[S_DELAY]) * dt_c,
                    float(sv[S_U_MAX]), dt)


@dataclass(frozen=True)
class CommandLoop:
    """The log's own current loop (from its metadata): maps i_q_ref to the current applied."""

    dt: float
    R: float
    L: float
    Ke: float
    kp: float
    ki: float
    u_max: float
    v_rms: float = math.inf  # rms of the voltage equation when R, L were re-matched [V]
    declared: Declared = Declared()  # the log's declared current-loop structure (run, never judged)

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
        i_ref = np.concatenate([filled(lg.columns["i_q_ref"]) for lg in parts])
        if log.has("vel"):
            w = np.concatenate([filled(lg.columns["vel"]) for lg in parts])
        else:
            w = np.gradient(np.concatenate([filled(lg.columns["pos"]) for lg in parts]),
                            np.concatenate([lg.t for lg in parts]))
        d, al, be = integrator_coefficients(1.0, self.dt)
        lim = self.u_max if u_max is None else u_max
        dc = self.declared
        i, u = current_replay(i_ref, w, self.dt, self.R, self.L, self.Ke, self.kp, self.ki, lim,
                               float(d), np.ascontiguousarray(al), np.ascontiguousarray(be), delay / self.dt,
                               dc.ff_ke, dc.int_limit, dc.delay_n, dc.u_inv)
        n0 = i_ref.size - log.t.size
        return i[n0:], u[n0:]

    def rematched(self, log: AxisLog, delay: float = 0.0) -> CommandLoop:
        """R, L re-matched by the inverse model's voltage equation, the logged u_q applied as
        declared (delay, inverter limit) and ``delay`` [s] later (unchanged if the log has no
        u_q or the fit is not physical)."""
        if not (log.has("u_q") and log.has("i_q")):
            return self
        if delay > 0 or self.declared.any:
            u = self.declared.applied(filled(log.columns["u_q"]))
            if delay > 0:
                u = delay_signal(u, [delay], self.dt)[0]
            log = with_channel(log, "u_q", u)
        fit = fit_inverse(log)
        el = fit.params
        if el.get("R", 0.0) > 0 and el.get("L", 0.0) > 0:
            return replace(self, R=el["R"], L=el["L"], v_rms=float(fit.voltage["rms"]))
        return self


def command_loop(log: AxisLog) -> tuple[CommandLoop | None, str]:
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
    # controller.u_max is the inverter's limit on the APPLIED voltage, u_q is logged before it
    # (axis-log spec): the declared structure runs it after u_q (Declared.u_inv); the PI's own
    # output is not clamped by it (its integrator clamp is current_integrator_limit_v)
    return CommandLoop(dt, float(motor["R_nominal"]), float(motor["L_nominal"]), float(motor["ke"]),
                        float(cur["kp"]), float(cur["ki"]), math.inf, declared=declared(log)), ""


def command_view(log: AxisLog, loop: CommandLoop, u_max: float | None = None, delay: float = 0.0,
                  warmup: AxisLog | None = None) -> AxisLog:
    """The log with ``i_q`` := the current the nominal loop makes of ``i_q_ref``."""
    cols = {c: log.columns[c] for c in ("pos", "vel") if log.has(c)}
    cols["i_q"] = loop.replay(log, u_max, delay, warmup)[0]
    return AxisLog.from_arrays(log.t, cols, log.meta, path=log.path)


def stable_views(train: AxisLog, held: AxisLog, loop: CommandLoop, loop_h: CommandLoop,
                  warmups: dict | None = None):
    """Command views of both logs, or None if a replay is unstable (non-finite or > ``UNSTABLE_REPLAY`` x the reference).
    ``warmups``: {"train", "held"}: what precedes each in time (``CommandLoop.replay``)."""
    out = []
    warmups = warmups or {}
    for log, lp, warm in ((train, loop, warmups.get("train")), (held, loop_h, warmups.get("held"))):
        i = lp.replay(log, warmup=warm)[0]
        scale = float(np.nanmax(np.abs(log.columns["i_q_ref"]))) + 1e-9
        if not (np.all(np.isfinite(i)) and np.max(np.abs(i)) < UNSTABLE_REPLAY * scale):
            return None
        cols = {c: log.columns[c] for c in ("pos", "vel") if log.has(c)}
        cols["i_q"] = i
        out.append(AxisLog.from_arrays(log.t, cols, log.meta, path=log.path))
    return tuple(out)
