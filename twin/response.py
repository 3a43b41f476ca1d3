"""A simulated step response (:class:`Response`) and the stability check of a response.

What :func:`twin.simulate.simulate` and the MuJoCo arm (:mod:`twin.arm`) return:
the signals in the plant's own units (speed in rpm for the paper plants, rad/s
otherwise), their step metrics and error integrals, and :meth:`Response.to_axis_log`
(SI, axis-log/1). :func:`check_stable` raises ``UnstableError`` for a sustained
oscillation / limit cycle at a current or voltage limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twin.axis4 import joint4_gear_ratio
from twin.errors import UnstableError
from twin.metrics import StepMetrics, iae, ise, itae, step_metrics, sustained_oscillation
from twin.params import CascadeGains
from twin.plant_model import Plant

SIGNALS = ("speed_ref", "speed", "i_q_ref", "i_q", "u_q", "position", "load_torque")
"""The signals of a simulated response (the arm adds its joint angles ``q1..q6``)."""


@dataclass(frozen=True)
class Response:
    """A simulated step response.

    Attributes:
        t: Sample times [s] (t_k = k dt, from 0).
        signals: ``speed_ref``, ``speed`` [plant speed unit], ``i_q_ref``, ``i_q`` [A],
            ``u_q`` [V], ``position`` [rad] (motor side, integral of speed from 0),
            ``load_torque`` [N m] (equivalent A for the paper plants).
        units: Unit of each signal.
        plant: The plant simulated.
        gains: The controller gains.
        dt: Loop period [s].
        structure: The drive structure that ran (:class:`twin.structure.DriveStructure`),
            None for the textbook cascade; :meth:`to_axis_log` writes it.
    """

    t: np.ndarray
    signals: dict[str, np.ndarray]
    units: dict[str, str]
    plant: Plant
    gains: CascadeGains
    dt: float
    meta: dict = field(default_factory=dict)
    structure: Any = None

    @property
    def target(self) -> float:
        """Final speed reference [plant speed unit]."""
        return float(self.signals["speed_ref"][-1])

    def metrics(self, band: float = 0.02) -> StepMetrics:
        """Step metrics of the speed toward the final reference (``band`` fraction, 2 %)."""
        return step_metrics(self.t, self.signals["speed"], self.target, band)

    def error_integrals(self) -> dict[str, float]:
        """ITAE [unit s^2], IAE [unit s], ISE [unit^2 s] of the speed error (plant speed unit)."""
        e = self.signals["speed_ref"] - self.signals["speed"]
        return {"itae": itae(self.t, e), "iae": iae(self.t, e), "ise": ise(self.t, e)}

    def to_axis_log(self, stem, **meta) -> Path:
        """Write this response as axis-log/1 (SI: speeds in rad/s) with ``twin.axislog``.

        Args:
            stem: ``NAME`` / ``NAME.csv`` / ``NAME.json``; the folder must exist.
            **meta: Extra / overriding metadata fields (e.g. ``notes``, ``axis``).

        Metadata: ``axis`` and ``gear_ratio`` (see :func:`_axis_of`), the controller (with
        ``controller.structure`` / ``u_max`` when a structure ran), the motor; the arm plant also writes its joint angles ``q1..q6``.

        Returns:
            The stem written.
        """
        from twin.axislog import write_axis_log

        p, s = self.plant, self.signals
        cols = {
            "pos": s["position"],
            "vel": p.speed_to_rad_s(s["speed"]),
            "vel_ref": p.speed_to_rad_s(s["speed_ref"]),
            "i_q": s["i_q"],
            "i_q_ref": s["i_q_ref"],
            "u_q": s["u_q"],
            **{f"q{j}": s[f"q{j}"] for j in range(1, 7) if f"q{j}" in s},   # the arm's joint angles
        }
        g = self.gains
        k = p.speed_scale  # A per (speed unit) -> A per rad/s
        ctl = {"type": "pi-pi" if g.kind == "pi" else "fopi-fopi", "dt": self.dt,
               "speed": {"kp": g.speed.kp * k, "ki": g.speed.ki * k, "lambda": g.speed.lam},
               "current": {"kp": g.current.kp, "ki": g.current.ki, "lambda": g.current.lam}}
        if math.isfinite(p.i_max):
            ctl["i_max"] = p.i_max
        if self.structure is not None:
            ctl.update(self.structure.as_meta())       # controller.structure / u_max as they ran
        info = {"joint_type": "revolute", "side": "motor", **_axis_of(p), "controller": ctl,
                "source": f"servotwin simulate: plant {p.name}, {g.kind} gains {g.to_list()}"}
        if p.motor is not None:
            m = p.motor
            info["motor"] = {"kt": m.Kt, "ke": m.Ke, "pole_pairs": int(m.pole_pairs),
                             "R_nominal": m.R, "L_nominal": m.L}
        else:  # a coefficient plant: torque in equivalent amperes (Kt = 1, twin.plants), R = a_e / b_e, L = 1 / b_e
            info["motor"] = {"kt": 1.0, "R_nominal": p.a_e / p.b_e, "L_nominal": 1.0 / p.b_e}
            info["notes"] = (f"coefficient plant {p.name!r}: only Kt/J is identified, so torque is in equivalent "
                             "amperes (motor.kt = 1 by convention) and there is no back-EMF; match it with --plant "
                             f"{p.name}")
        info.update(meta)
        return write_axis_log(self.t, stem, info, columns=cols)


def _axis_of(plant: Plant) -> dict:
    """``axis`` and ``gear_ratio`` of a simulated plant's log (readers need the ratio for motor-side ``pos``).

    The arm plant and ``er20c-axis4`` are axis 4 of the arm through its reducer (the
    ratio of ``models/er20c/params.toml``); any other plant is a motor with no reducer in
    its model, so the motor shaft is the axis (ratio 1).
    """
    if hasattr(plant, "gear_ratio"):                   # twin.arm.ArmPlant
        return {"axis": 4, "gear_ratio": float(plant.gear_ratio)}
    if plant.name == "er20c-axis4":
        return {"axis": 4, "gear_ratio": joint4_gear_ratio()}
    return {"gear_ratio": 1.0}


def check_stable(resp: Response) -> Response:
    """``resp`` itself, or UnstableError when its speed oscillates without decay to the end.

    The loop's divergence bound (the kernel's, the arm's) catches a growing response only
    while nothing limits it; at a current or voltage limit an unstable loop settles into a
    limit cycle instead. This reports that case with the same error, by one rule on the
    speed (:func:`twin.metrics.sustained_oscillation`: excursions out of the 2 % band,
    alternating, not decaying over the last periods), and names a limit that held for at
    least half of those periods. Cheap (one pass over the samples); not used by tuning's
    batched cost.

    Raises:
        UnstableError: a sustained oscillation / limit cycle of the speed.
    """
    osc = sustained_oscillation(resp.t, resp.signals["speed"], resp.target)
    if osc is None:
        return resp
    p, s, g = resp.plant, resp.signals, resp.gains
    last = resp.t >= osc.start_s
    limits = []
    for name, limit, unit in (("u_q", p.u_max, "V"), ("i_q_ref", p.i_max, "A")):
        if math.isfinite(limit):
            held = float(np.mean(np.abs(s[name][last]) >= (1.0 - 1e-9) * limit))
            if held >= 0.5:
                limits.append(f"{name} at its limit +-{limit:.4g} {unit} {100 * held:.0f} % of the time")
    what = "a limit cycle" if limits else "a growing oscillation" if osc.ratio > 1.0 else "a sustained oscillation"
    w, su = s["speed"][last], p.speed_unit
    raise UnstableError(
        f"the {g.kind} loop on plant {p.name!r} is unstable with gains {g.to_list()}: {what} of the speed "
        f"({float(np.min(w)):.4g} to {float(np.max(w)):.4g} {su} about {resp.target:.4g} {su}, period "
        f"{1e3 * osc.period_s:.3g} ms, not decaying over {2 * osc.periods} periods"
        + (f"; {', '.join(limits)}" if limits else "")
        + "); try smaller gains (start with the speed-loop kp and ki)")


__all__ = ["Response", "check_stable", "SIGNALS"]
