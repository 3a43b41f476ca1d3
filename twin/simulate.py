"""Simulate a cascaded PI / FOPI speed step on a plant and keep the response.

``simulate`` runs the batched kernel (:mod:`twin.kernel`) with n = 1 and stride 1, so
this reference path and tuning see exactly the same numbers. The response holds the
signals in the plant's own units (speed in rpm for the paper plants, rad/s otherwise);
:meth:`Response.to_axis_log` writes SI (axis-log/1). An unstable loop raises
``UnstableError``: beyond the kernel's divergence bound, or (:func:`check_stable`) as a
sustained oscillation / limit cycle at a current or voltage limit. :class:`Response` and
:func:`check_stable` are :mod:`twin.response` (re-exported here).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from twin.errors import ParameterError, UnstableError
from twin.kernel import closed_loop_record
from twin.params import CascadeGains
from twin.structure import DriveStructure
from twin.plants import Plant, get_plant
from twin.response import SIGNALS, Response, check_stable
from twin.units import rpm_to_rad_s


def simulate(plant: Plant | str, gains: CascadeGains, *, step_rpm: float = 400.0,
             duration: float = 0.5, dt: float = 1e-4, load=None, structure: DriveStructure | None = None) -> Response:
    """Speed step response of the cascaded loop on ``plant``.

    Args:
        plant: A :class:`Plant` or a plant name (:data:`twin.plants.PLANT_NAMES`).
        gains: Cascade gains (speed-loop gains in A per plant speed unit).
        step_rpm: Speed step at t = 0 [rpm] (converted once to the plant's unit).
        duration: Simulated time [s]; samples t = 0, dt, ..., duration.
        dt: Loop period of both loops [s].
        load: Load torque [N m]: None, a constant, or an array of the samples' length.
        structure: The drive's structure (:class:`twin.structure.DriveStructure`, checked
            against ``dt``; its feed-forward uses the plant's Ke), or None: the textbook
            cascade. A physical plant (speed in rad/s) is needed for a non-textbook one.

    Returns:
        The :class:`Response`.

    Raises:
        ParameterError: invalid plant, step, duration, dt or load.
        UnstableError: the loop diverged with these gains.
    """
    if isinstance(plant, str):
        plant = get_plant(plant)
    if not isinstance(plant, Plant):
        raise ParameterError(f"plant must be a twin.plants.Plant or a plant name, got {type(plant).__name__}")
    if not isinstance(gains, CascadeGains):
        raise ParameterError(f"gains must be a twin.params.CascadeGains, got {type(gains).__name__}")
    for name, v in (("step_rpm", step_rpm), ("duration", duration), ("dt", dt)):
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise ParameterError(f"simulate {name} = {v!r} must be a finite number")
    if step_rpm == 0.0 or abs(step_rpm) > 1e5:
        raise ParameterError(f"simulate step_rpm = {step_rpm!r} must be non-zero with |step| <= 1e5 rpm")
    if not (0.0 < dt <= 0.01):
        raise ParameterError(f"simulate dt = {dt!r} s is outside (0, 0.01]; use e.g. 1e-4 (10 kHz)")
    if not (10 * dt <= duration <= 100.0):
        raise ParameterError(f"simulate duration = {duration!r} s must be in [10 dt, 100] s")
    n = int(round(duration / dt)) + 1
    t = np.arange(n) * dt
    ref = np.full(n, plant.speed_from_rad_s(rpm_to_rad_s(float(step_rpm))))
    if load is None:
        tl = np.zeros(n)
    elif np.ndim(load) == 0:
        tl = np.full(n, float(load))
    else:
        tl = np.asarray(load, dtype=np.float64)
        if tl.shape != (n,):
            raise ParameterError(f"simulate load has shape {tl.shape}; need a constant or ({n},) samples")
    sv = None
    if structure is not None:
        structure = dataclasses.replace(structure, dt=float(dt))       # checks speed_loop_dt, lowpass_hz
        sv = structure.vector(dt, ke=plant.motor.Ke if plant.motor is not None else None)
        if plant.speed_unit != "rad/s" and not structure.is_textbook:
            raise ParameterError(f"simulate structure needs a plant with speed in rad/s; {plant.name!r} runs in "
                                 f"{plant.speed_unit}")
    out, i_ref = closed_loop_record(plant.coeffs(), gains.to_vector6(), ref, dt, load=tl, structure=sv)
    if out.diverged[0]:
        raise UnstableError(
            f"the {gains.kind} loop on plant {plant.name!r} diverged with gains {gains.to_list()} "
            "(speed or current beyond the divergence bound): the gains are unstable; try smaller "
            "gains (start with the speed-loop kp and ki)")
    w = out.speed[0]
    w_rad = plant.speed_to_rad_s(w)
    pos = np.concatenate(([0.0], np.cumsum(0.5 * dt * (w_rad[1:] + w_rad[:-1]))))
    su = plant.speed_unit
    signals = {"speed_ref": ref, "speed": w, "i_q_ref": i_ref[0], "i_q": out.i_q[0],
               "u_q": out.u_q[0], "position": pos, "load_torque": tl}
    units = {"speed_ref": su, "speed": su, "i_q_ref": "A", "i_q": "A", "u_q": "V",
             "position": "rad", "load_torque": "A (equivalent)" if su == "rpm" else "N m"}
    return check_stable(Response(t=t, signals=signals, units=units, plant=plant, gains=gains, dt=float(dt),
                                 structure=structure))


__all__ = ["Response", "simulate", "check_stable", "SIGNALS"]
