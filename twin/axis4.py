"""Axis 4 of the ER20C-like arm (forearm roll) seen from its motor: the motor data and the reducer.

:data:`ER20C_AXIS4` (:class:`twin.params.MotorParams`, SI) is read from
``models/er20c/params.toml`` (joint_4), with the same values as constants for when the
table is absent; :func:`joint4_gear_ratio` is the reducer ratio of that table. The
``er20c-axis4`` plant (:mod:`twin.plants`) and the MuJoCo arm (:mod:`twin.arm`) share them.
"""

from __future__ import annotations

import math

from twin.params import MotorParams

# --- ER20C axis 4 (forearm roll): 750 W PMSM class through an ~80:1 reducer ---------
# Sources: DESIGN.md "Numbers to know"; 750 W / 200 V servo motor datasheets of this
# class (e.g. Yaskawa SGM7J-08A: rated 2.39 N m, peak 7.16 N m, peak current 16.9 A).
_GEAR_RATIO_AXIS4 = 80.0          # [-] reducer ratio (DESIGN.md, ~80:1)
_J_ROTOR = 1.59e-4                # [kg m^2] rotor inertia (datasheet class, DESIGN.md)
_J_LINK_AXIS4 = 0.0888            # [kg m^2] link-side inertia about joint_4 at `home`, no payload:
                                  # MuJoCo's mass matrix M[3,3] of models/er20c minus the armature
                                  # (1.1064 - 1.0176; 0.146 with 20 kg at the flange)
_KT = 0.58                        # [N m/A] torque per ampere of i_q (DESIGN.md)


def _axis4_motor() -> MotorParams:
    """Build ER20C_AXIS4 from ``models/er20c/params.toml`` (joint_4), constants as fallback."""
    ratio, j_rotor, kt, r, l, pp = _GEAR_RATIO_AXIS4, _J_ROTOR, _KT, 0.9, 3.5e-3, 4
    try:  # the sourced parameter table is the single source of truth
        from models import load_params

        j4 = load_params()["joints"]["joint_4"]
        m = j4["motor"]
        ratio, j_rotor, kt = float(j4["gear_ratio"]), float(m["j_rotor"]), float(m["kt_rms"])
        r, l, pp = float(m["r_phase"]), float(m["l_q"]), int(m.get("pole_pairs", pp))
    except Exception:  # noqa: BLE001 - table absent or laid out differently: the same values
        pass
    return MotorParams(
        R=r,                                     # [ohm] phase resistance (estimate, class 0.6-1.5)
        L=l,                                     # [H] q-axis inductance (estimate, class 3-5 mH)
        Kt=kt,                                   # [N m/A] taken per ampere of i_q
        Ke=kt / 1.5,                             # [V s/rad] amplitude-invariant Park: Kt = 1.5 Ke
        J=j_rotor + _J_LINK_AXIS4 / ratio**2,    # [kg m^2] rotor + reflected link inertia
        B=1.0e-4,                                # [N m s/rad] viscous friction (estimate)
        i_max=16.9,                              # [A] peak current (datasheet class)
        u_max=310.0 / math.sqrt(3.0),            # [V] SVPWM limit of a 310 V DC bus (estimate)
        pole_pairs=pp,                           # [-] (estimate)
    )


ER20C_AXIS4: MotorParams = _axis4_motor()
"""Axis 4 (forearm roll) of the ER20C-like arm, seen from the motor shaft.

Values: R = 0.9 ohm (estimate, class range 0.6-1.5), L = 3.5 mH (estimate, 3-5 mH),
Kt = 0.58 N m/A per ampere of i_q (DESIGN.md), Ke = Kt / 1.5 = 0.387 V s/rad
(convention: amplitude-invariant Park transform, torque = 1.5 p psi_f i_q, back-EMF
u = p psi_f w, so Kt = 1.5 Ke), J = 1.59e-4 kg m^2 rotor + 0.5 kg m^2 link-side roll
inertia (estimate, consistent with params.toml's servo_inertia 1.5 kg m^2 minus the
reflected rotor 1.59e-4 * 80^2 = 1.02) / 80^2. Gear ratio, rotor inertia, Kt, R, L and
pole pairs are read from ``models.load_params()["joints"]["joint_4"]`` (the sourced
table; the constants here are the same values, used only if the table is absent).
B = 1e-4 N m s/rad (estimate), i_max = 16.9 A peak (750 W datasheet class),
u_max = 310 V / sqrt(3) = 179 V (SVPWM phase-voltage amplitude of a 310 V bus, estimate).
"""


def joint4_gear_ratio() -> float:
    """joint_4's reducer ratio from ``models.load_params()`` [-]."""
    import models  # noqa: PLC0415

    return float(models.load_params()["joints"]["joint_4"]["gear_ratio"])


__all__ = ["ER20C_AXIS4", "joint4_gear_ratio"]
