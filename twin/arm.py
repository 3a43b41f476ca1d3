"""The MuJoCo arm and the ``arm`` plant: the axis-4 drive controlling ``joint_4``.

:class:`Arm` wraps the ER20C-like model (``models.load_model``): gravity torques at any
pose (MuJoCo's bias force at zero velocity), payload changes, and the gravity load of
one joint as a :class:`twin.effects.TableGravity` for the effects library.

The ``arm`` plant (:class:`ArmPlant`, :func:`simulate_arm_step`) runs the same cascaded
drive as the twin (``twin.kernel._fopi``: speed FOPI -> i_q reference clamped at i_max ->
current FOPI -> u_q clamped at u_max) on the q-axis motor of axis 4 (ER20C_AXIS4's R, L,
Kt, Ke), whose torque drives ``joint_4`` through the reducer:

    joint torque = N eta Kt i_q           (qfrc_applied on joint_4's dof)
    motor speed  = N qvel_4,  motor position = N (q_4 - q_4(0))

The rotor inertia is the joint's ``armature`` (J_rotor N^2, already in the model) and the
load torque on axis 4 (gravity at the current pose, Coriolis/inertial coupling of the
other joints, payload, joint damping and frictionloss) comes from MuJoCo. ``joint_4``'s
own position servo is switched off (gain and bias zero); the other five joints are held
by their position servos at the pose.

Multi-rate scheme (one numba call per MuJoCo step): each MuJoCo step h_mj (default the
model's 1 ms) is split into n = h_mj / dt drive sub-steps (dt = 1e-4 s, 10 kHz). Within
a MuJoCo step the joint speed is HELD at its value at the step start (the mechanics move
at the MuJoCo rate); the controller samples that speed, and the electrical state is
integrated exactly (zero-order hold of u and w: i' = i_inf + (i - i_inf) e^(-R h / L),
i_inf = (u - Ke w) / R). The MEAN current over the step sets the joint torque applied
during the next mj_step, so the impulse delivered to the joint is the drive's.
Consequence: a one-MuJoCo-step lag between the speed the drive sees and the true one
(first order in the MuJoCo step). Measured against the rigid reduction (``coeffs()`` run
by twin.kernel, joint friction off), 400 rpm step, speed loop ~170 rad/s: 1 ms step ->
overshoot 17.6 % vs 18.1 %, peak and settling times within 1 ms, largest speed gap
3 rad/s during the rise (0.5 ms -> 1.4 rad/s) (tests/twin/test_arm.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from twin.effects import TableGravity
from twin.errors import ParameterError, UnstableError
from twin.kernel import fopi_step  # the numba FOPI sample (same discretization as the twin)
from twin.params import CascadeGains, MotorParams
from twin.axis4 import ER20C_AXIS4, joint4_gear_ratio
from twin.plant_model import Plant
from twin.units import rpm_to_rad_s

JOINT = "joint_4"
DRIVE_DT = 1e-4  # drive (current + speed loop) period [s]
EFFICIENCY = 0.9  # reducer efficiency [-] (RV / harmonic class 0.8-0.9, estimate)


def _mujoco():
    import mujoco  # noqa: PLC0415 (heavy; MUJOCO_GL must be set by the caller before this)

    return mujoco


class Arm:
    """The ER20C-like arm in MuJoCo with an optional payload.

    Args:
        payload_kg: Payload at the flange [kg] (0..20).
        payload_com: Payload centre of mass in the tool0 frame [m].
        pose: Joint angles [6] [rad] (default: the ``home`` keyframe).

    Raises:
        ModelFileError: the model files are missing or corrupt.
        ParameterError: payload or pose out of range.
    """

    def __init__(self, payload_kg: float = 0.0, payload_com=(0.0, 0.0, 0.1), pose=None) -> None:
        self.model = None
        self.set_payload(payload_kg, payload_com)
        self.pose = self.home if pose is None else self._check_pose(pose)

    def set_payload(self, payload_kg: float, payload_com=(0.0, 0.0, 0.1)) -> None:
        """Rebuild the model with a new payload [kg] at ``payload_com`` [m] (tool0 frame)."""
        import models  # noqa: PLC0415

        try:
            self.model = models.load_model(scene=False, payload_kg=float(payload_kg),
                                           payload_com=tuple(payload_com))
        except ValueError as exc:
            raise ParameterError(f"Arm payload: {exc}") from None
        self.payload_kg = float(payload_kg)
        self.payload_com = tuple(float(c) for c in payload_com)
        mj = _mujoco()
        self.data = mj.MjData(self.model)
        self.home = np.array(self.model.key("home").qpos, dtype=np.float64)
        self.joint_id = self.model.joint(JOINT).id
        self.dof = int(self.model.jnt_dofadr[self.joint_id])
        self.qpos_adr = int(self.model.jnt_qposadr[self.joint_id])

    def _check_pose(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64).ravel()
        if q.shape != (self.model.nq,) or not np.all(np.isfinite(q)):
            raise ParameterError(f"Arm pose must be {self.model.nq} finite joint angles [rad], got {q.shape}")
        lo, hi = self.model.jnt_range[:, 0], self.model.jnt_range[:, 1]
        bad = np.nonzero((q < lo - 1e-9) | (q > hi + 1e-9))[0]
        if bad.size:
            j = int(bad[0])
            raise ParameterError(f"Arm pose joint_{j + 1} = {q[j]:.4g} rad is outside its range "
                                 f"[{lo[j]:.4g}, {hi[j]:.4g}] rad")
        return q

    def gravity_torques(self, q=None) -> np.ndarray:
        """Joint torques [6] [N m] that hold the arm still at pose ``q`` [rad] against gravity.

        MuJoCo's bias force ``qfrc_bias`` at zero velocity (= gravity; Coriolis vanishes),
        computed by mj_forward on a scratch MjData.
        """
        mj = _mujoco()
        q = self.pose if q is None else self._check_pose(q)
        d = mj.MjData(self.model)
        d.qpos[:] = q
        d.qvel[:] = 0.0
        mj.mj_forward(self.model, d)
        return d.qfrc_bias.copy()

    def mass_matrix(self, q=None) -> np.ndarray:
        """Joint-space inertia [6, 6] [kg m^2] at pose ``q`` (armature included)."""
        mj = _mujoco()
        q = self.pose if q is None else self._check_pose(q)
        d = mj.MjData(self.model)
        d.qpos[:] = q
        mj.mj_forward(self.model, d)
        m = np.zeros((self.model.nv, self.model.nv))
        mj.mj_fullM(self.model, d, m)  # mujoco 4 signature: (model, data, dst)
        return m

    def gravity_effect(self, pose=None, *, n: int = 360, gear_ratio: float | None = None) -> TableGravity:
        """Gravity load of joint_4 over one turn at ``pose`` (other joints fixed), as an effect.

        Args:
            pose: The other joints' angles [6] [rad] (joint_4's entry is ignored).
            n: Table points over [0, 2 pi).
            gear_ratio: Motor / link ratio (default: the model's joint_4 table value).
        """
        q = (self.pose if pose is None else self._check_pose(pose)).copy()
        grid = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
        tau = np.empty(n)
        for k, a in enumerate(grid):
            q[self.qpos_adr] = math.remainder(a, 2 * math.pi)  # within the +-200 deg range
            tau[k] = self.gravity_torques(q)[self.dof]
        ratio = gear_ratio if gear_ratio is not None else joint4_gear_ratio()
        q_start = float((self.pose if pose is None else np.asarray(pose, dtype=np.float64))[self.qpos_adr])
        # motor angle 0 = joint_4 at its pose angle: link angle = q_start + theta / N
        return TableGravity(grid, tau, 1.0, ratio, q_start)


def joint4_motor() -> MotorParams:
    """The axis-4 motor's electrical data (ER20C_AXIS4: R, L, Kt, Ke, limits) [SI]."""
    return ER20C_AXIS4


# ----------------------------------------------------------------------------- drive sub-steps
@njit(cache=True)
def _drive_substeps(k0, nsub, ref, w, par, coef, state, out):
    """Run nsub drive samples from sample k0 at the held motor speed w; return the mean current.

    par = [R, L, Ke, kp_i, ki_i, kp_s, ki_s, i_max, u_max, d_i, d_s, dt];
    coef = [alpha_i | beta_i | alpha_s | beta_s] (m sections each);
    state = [i | st_i (4) | st_s (4) | y_i (m) | y_s (m)] (few arguments: cheap numba dispatch).
    """
    R, L, Ke, h = par[0], par[1], par[2], par[11]
    m = coef.size // 4
    al_i, be_i, al_s, be_s = coef[0:m], coef[m:2 * m], coef[2 * m:3 * m], coef[3 * m:4 * m]
    st_i, st_s = state[1:5], state[5:9]
    y_i, y_s = state[9:9 + m], state[9 + m:9 + 2 * m]
    a = R / L
    e = math.exp(-a * h)
    acc = 0.0
    for s in range(nsub):
        k = k0 + s
        i = state[0]
        i_ref = fopi_step(ref[k] - w, par[5], par[6], par[7], par[10], al_s, be_s, y_s, st_s)
        u = fopi_step(i_ref - i, par[3], par[4], par[8], par[9], al_i, be_i, y_i, st_i)
        out[k, 0] = w
        out[k, 1] = i
        out[k, 2] = i_ref
        out[k, 3] = u
        i_inf = (u - Ke * w) / R
        state[0] = i_inf + (i - i_inf) * e
        acc += i_inf * h + (i - i_inf) * (1.0 - e) / a
    return acc / (nsub * h)


def _drive_substeps_py(k0, nsub, ref, w, motor, ctl, x, out, dt):
    """Pure-Python twin of :func:`_drive_substeps` (controller = twin.controllers, same arithmetic)."""
    a = motor.R / motor.L
    e = math.exp(-a * dt)
    acc = 0.0
    for s in range(nsub):
        k = k0 + s
        i = x[0]
        i_ref, u = ctl.step(ref[k], w, i)
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = w, i, i_ref, u
        i_inf = (u - motor.Ke * w) / motor.R
        x[0] = i_inf + (i - i_inf) * e
        acc += i_inf * dt + (i - i_inf) * (1.0 - e) / a
    return acc / (nsub * dt)


# ----------------------------------------------------------------------------- the arm plant
@dataclass(frozen=True)
class ArmPlant(Plant):
    """The ``arm`` plant: axis-4 drive on the MuJoCo arm (see module docstring).

    Its coefficient form (``coeffs()``) is the rigid q-axis reduction of axis 4 at the
    pose: J = M_44 / (N^2 eta) (M_44 from MuJoCo, armature included), B = joint damping /
    (N^2 eta), so kernel-based tuning can use it; :meth:`simulate` runs the real thing.

    Extra fields:
        gear_ratio: N [-]. efficiency: eta [-]. payload_kg: [kg]. pose: [6] [rad].
        mujoco_dt: MuJoCo step [s]. drive_dt: drive period [s].
    """

    gear_ratio: float = 80.0
    efficiency: float = EFFICIENCY
    payload_kg: float = 0.0
    pose: tuple = ()
    mujoco_dt: float = 1e-3
    drive_dt: float = DRIVE_DT
    arm: Arm | None = field(default=None, compare=False, repr=False)

    @classmethod
    def build(cls, *, payload_kg: float = 0.0, pose=None, efficiency: float = EFFICIENCY,
              mujoco_dt: float | None = None, drive_dt: float = DRIVE_DT, motor: MotorParams | None = None,
              arm: Arm | None = None) -> "ArmPlant":
        """Build the plant (loads the model once)."""
        arm = arm or Arm(payload_kg=payload_kg, pose=pose)
        if pose is not None:
            arm.pose = arm._check_pose(pose)
        if not (0.0 < efficiency <= 1.0):
            raise ParameterError(f"ArmPlant.efficiency = {efficiency!r} is outside the valid range (0, 1]")
        mj_dt = float(arm.model.opt.timestep if mujoco_dt is None else mujoco_dt)
        nsub = mj_dt / drive_dt
        if not (abs(nsub - round(nsub)) < 1e-9 and round(nsub) >= 1):
            raise ParameterError(f"ArmPlant: the MuJoCo step {mj_dt:g} s must be a whole multiple of the drive "
                                 f"period {drive_dt:g} s (e.g. 1e-3 and 1e-4)")
        n = joint4_gear_ratio()
        m = motor or joint4_motor()
        m44 = arm.mass_matrix()[arm.dof, arm.dof]
        j_eff = m44 / (n * n * efficiency)
        b_eff = float(arm.model.dof_damping[arm.dof]) / (n * n * efficiency)
        mp = MotorParams(R=m.R, L=m.L, Kt=m.Kt, Ke=m.Ke, J=j_eff, B=b_eff, i_max=m.i_max, u_max=m.u_max,
                         pole_pairs=m.pole_pairs)
        return cls(name="arm", a_e=mp.R / mp.L, b_e=1.0 / mp.L, c_emf=mp.Ke / mp.L, a_m=mp.B / mp.J,
                   b_m=mp.Kt / mp.J, g_load=1.0 / mp.J, i_max=mp.i_max, u_max=mp.u_max, speed_unit="rad/s",
                   motor=mp, gear_ratio=n, efficiency=float(efficiency), payload_kg=arm.payload_kg,
                   pose=tuple(arm.pose), mujoco_dt=mj_dt, drive_dt=float(drive_dt), arm=arm)

    def simulate(self, gains: CascadeGains, ref, *, python_substeps: bool = False):
        """Closed-loop run on the arm for a motor speed reference ``ref`` [T] [rad/s] at drive_dt.

        Args:
            gains: Cascade gains (SI: speed loop A/(rad/s), current loop V/A).
            ref: Motor speed reference per drive sample [rad/s]; T is rounded down to
                whole MuJoCo steps.
            python_substeps: Use the pure-Python sub-step loop (``twin.controllers``),
                the slow reference / benchmark baseline.

        Returns:
            ``twin.simulate.Response`` (signals per drive sample: speed [rad/s] = the held
            motor speed the drive saw, i_q, i_q_ref, u_q, position [rad] motor side,
            load_torque [N m] motor side, q1..q6 [rad] joint angles, held over each MuJoCo step).
        """
        from twin.fractional import integrator_coefficients
        from twin.response import Response

        mj = _mujoco()
        arm = self.arm if self.arm is not None else Arm(self.payload_kg, pose=self.pose or None)
        model, dof, qadr = arm.model, arm.dof, arm.qpos_adr
        nsub = int(round(self.mujoco_dt / self.drive_dt))
        ref = np.ascontiguousarray(ref, dtype=np.float64)
        n_mj = ref.size // nsub
        if n_mj < 1:
            raise ParameterError(f"ArmPlant.simulate: ref needs at least {nsub} samples, got {ref.size}")
        T = n_mj * nsub
        # joint_4's own position servo off; the others hold the pose
        act = model.actuator(JOINT).id
        saved = (model.actuator_gainprm[act].copy(), model.actuator_biasprm[act].copy(), model.opt.timestep)
        model.actuator_gainprm[act, :] = 0.0
        model.actuator_biasprm[act, :] = 0.0
        model.opt.timestep = self.mujoco_dt
        try:
            d = mj.MjData(model)
            d.qpos[:] = np.asarray(self.pose, dtype=np.float64)
            d.ctrl[:] = d.qpos[model.jnt_qposadr[model.actuator_trnid[:, 0]]]  # position servos hold the pose
            mj.mj_forward(model, d)
            m, N, eta = self.motor, self.gear_ratio, self.efficiency
            g = gains.to_vector6()
            dt = self.drive_dt
            out = np.zeros((T, 4))
            x = np.zeros(1)
            q_start = d.qpos.copy()
            q0 = float(q_start[qadr])
            q_all = np.empty((n_mj, model.nq))
            tl = np.empty(n_mj)
            m44 = arm.mass_matrix()[dof, dof]
            if python_substeps:
                from twin.controllers import CascadeController

                ctl = CascadeController(gains, dt, m.i_max, m.u_max)
            else:
                d_i, al_i, be_i = integrator_coefficients(g[2], dt)
                d_s, al_s, be_s = integrator_coefficients(g[5], dt)
                par = np.array([m.R, m.L, m.Ke, g[0], g[1], g[3], g[4], m.i_max, m.u_max, float(d_i),
                                float(d_s), dt])
                coef = np.concatenate([al_i, be_i, al_s, be_s])
                state = np.zeros(9 + 2 * al_i.size)
                state[4] = state[8] = 0.5 * dt  # st = [I, e_prev, v_prev, dt/2] (twin.kernel._fopi)
                x = state
            qvel, qfrc, qpos, qacc = d.qvel, d.qfrc_applied, d.qpos, d.qacc
            step = mj.mj_step
            w_bound = 1e3 * (float(np.max(np.abs(ref))) + 1.0)
            kt_joint = N * eta * m.Kt
            for s in range(n_mj):
                w = N * qvel[dof]
                if python_substeps:
                    i_mean = _drive_substeps_py(s * nsub, nsub, ref, w, m, ctl, x, out, dt)
                else:
                    i_mean = _drive_substeps(s * nsub, nsub, ref, w, par, coef, state, out)
                tau = kt_joint * i_mean
                qfrc[dof] = tau
                step(model, d)
                q_all[s] = qpos
                # load torque on joint 4 = drive torque - M_44 qacc_4 (gravity, coupling, friction...)
                tl[s] = (tau - m44 * qacc[dof]) / (N * eta)
                if not abs(qvel[dof]) * N < w_bound:
                    raise UnstableError(f"the arm plant diverged at t = {(s + 1) * self.mujoco_dt:.4g} s "
                                        f"with gains {gains.to_list()}; reduce the gains")
        finally:
            model.actuator_gainprm[act], model.actuator_biasprm[act], model.opt.timestep = saved
        t = np.arange(T) * dt
        # joint angles held over each MuJoCo step, like the speed the drive saw
        q_hold = np.repeat(np.vstack((q_start, q_all[:-1])), nsub, axis=0)
        joints = {f"q{j + 1}": q_hold[:, j].copy() for j in range(model.nq)}
        signals = {"speed_ref": ref[:T].copy(), "speed": out[:, 0].copy(), "i_q": out[:, 1].copy(),
                   "i_q_ref": out[:, 2].copy(), "u_q": out[:, 3].copy(),
                   "position": N * (joints[f"q{qadr + 1}"] - q0), "load_torque": np.repeat(tl, nsub), **joints}
        units = {"speed_ref": "rad/s", "speed": "rad/s", "i_q": "A", "i_q_ref": "A", "u_q": "V",
                 "position": "rad", "load_torque": "N m", **{k: "rad" for k in joints}}
        return Response(t=t, signals=signals, units=units, plant=self, gains=gains, dt=dt,
                        meta={"payload_kg": self.payload_kg, "pose": list(self.pose),
                              "mujoco_dt": self.mujoco_dt, "substeps": nsub})


# ----------------------------------------------------------------------------- MuJoCo's own motor
def dcmotor_model(motor: MotorParams, dt: float = 1e-4, *, integrator: str = "Euler"):
    """A one-joint MuJoCo model of ``motor`` driven by MuJoCo's native ``<dcmotor>`` actuator.

    Hinge with inertia J and damping B, dcmotor with resistance R and inductance L (one
    activation state: the current). MuJoCo's dcmotor uses ONE constant K for torque and
    back-EMF (K = sqrt(Kt Ke)); the q-axis model allows Kt != Ke (Kt = 1.5 Ke in the dq
    convention), which maps exactly by scaling the current: with c = sqrt(Kt / Ke),
    i_mj = c i and v_mj = c u give L di/dt = u - R i - Ke w and torque Kt i. So feed
    ``ctrl = c u`` and read ``i = act / c`` (:func:`dcmotor_open_loop` does this).

    Args:
        motor: Motor + load (R, L, Kt, Ke, J, B) [SI].
        dt: MuJoCo timestep [s].
        integrator: MuJoCo integrator name.

    Returns:
        (mujoco.MjModel, c) with c = sqrt(Kt / Ke) the current scale.
    """
    mj = _mujoco()
    k = math.sqrt(motor.Kt * motor.Ke)
    xml = f"""<mujoco model="dcmotor_check">
  <option timestep="{dt!r}" integrator="{integrator}" gravity="0 0 0"/>
  <worldbody><body name="rotor">
    <joint name="shaft" type="hinge" axis="0 0 1" damping="{motor.B!r}"/>
    <inertial pos="0 0 0" mass="1" diaginertia="{motor.J!r} {motor.J!r} {motor.J!r}"/>
  </body></worldbody>
  <actuator>
    <dcmotor name="motor" joint="shaft" motorconst="{k!r}" resistance="{motor.R!r}" inductance="{motor.L!r}"/>
  </actuator>
</mujoco>"""
    return mj.MjModel.from_xml_string(xml), math.sqrt(motor.Kt / motor.Ke)


def dcmotor_open_loop(motor: MotorParams, u, dt: float = 1e-4, *, integrator: str = "Euler"):
    """MuJoCo dcmotor response to the voltage samples ``u[T]`` [V] (held over each step).

    Returns:
        (i[T] [A], w[T] [rad/s]): current and speed at t_k = k dt (before step k's input).
    """
    mj = _mujoco()
    model, c = dcmotor_model(motor, dt, integrator=integrator)
    d = mj.MjData(model)
    u = np.asarray(u, dtype=np.float64)
    i, w = np.empty(u.size), np.empty(u.size)
    for k in range(u.size):
        i[k], w[k] = d.act[0] / c, d.qvel[0]
        d.ctrl[0] = c * u[k]
        mj.mj_step(model, d)
    return i, w


def get_plant(*, payload_kg: float = 0.0, pose=None) -> ArmPlant:
    """The ``arm`` plant (hook used by ``twin.plants.get_plant("arm")``)."""
    return ArmPlant.build(payload_kg=payload_kg, pose=pose)


def simulate_arm_step(gains: CascadeGains, *, step_rpm: float = 400.0, duration: float = 0.5,
                      payload_kg: float = 0.0, pose=None, plant: ArmPlant | None = None):
    """Motor-speed step of the axis-4 drive on the MuJoCo arm.

    Args:
        gains: Cascade gains (SI: speed loop [A/(rad/s)], current loop [V/A]).
        step_rpm: Motor speed step at t = 0 [rpm] (joint speed = step / N).
        duration: Simulated time [s].
        payload_kg: Payload [kg].
        pose: Starting joint angles [6] [rad] (default: home).
        plant: A prebuilt ArmPlant (skips reloading the model).

    Returns:
        ``twin.simulate.Response`` with speed in motor rad/s (``.metrics()`` works).

    Raises:
        UnstableError: the loop diverged or oscillates without decay (``twin.simulate.check_stable``).
    """
    if not (math.isfinite(step_rpm) and step_rpm != 0 and abs(step_rpm) <= 6000.0):
        raise ParameterError(f"simulate_arm_step step_rpm = {step_rpm!r} must be non-zero within +-6000 rpm")
    if not (0.01 <= duration <= 100.0):
        raise ParameterError(f"simulate_arm_step duration = {duration!r} s must be in [0.01, 100] s")
    p = plant or ArmPlant.build(payload_kg=payload_kg, pose=pose)
    n = int(round(duration / p.drive_dt)) + 1
    nsub = int(round(p.mujoco_dt / p.drive_dt))
    n = -(-n // nsub) * nsub
    from twin.response import check_stable

    return check_stable(p.simulate(gains, np.full(n, rpm_to_rad_s(float(step_rpm)))))


__all__ = ["dcmotor_model", "dcmotor_open_loop", "Arm", "ArmPlant", "get_plant", "simulate_arm_step", "joint4_gear_ratio", "joint4_motor",
           "JOINT", "DRIVE_DT", "EFFICIENCY"]
