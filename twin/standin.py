"""The physical stand-in: plays the real robot when none is connected.

It is the MuJoCo ER20C-like arm (:class:`twin.arm.Arm`) whose axis 4 is driven by a
high-fidelity drive the twin does NOT fully model, running a program of motions and
publishing what a real controller would put on its fieldbus into the data store
(:class:`twin.store.Store`). The twin talks to it only through the store.

Drive of axis 4 (per 1 ms MuJoCo step, 10 drive sub-steps of ``drive_dt`` = 100 us, the
multi-rate scheme of :mod:`twin.arm`: the joint speed is held over the MuJoCo step):

* dq PMSM (the model of :mod:`twin.pmsm_dq`, parameters ``DQMotorParams.from_q_axis``
  of the axis-4 motor), surface magnets (L_d = L_q = L), psi_f = Ke / p, electrical
  speed w_e = p w; d- and q-axis current loops (same FOPI gains, i_d_ref = 0), voltage
  circle |u| <= u_max with d-axis priority (as ``twin.pmsm_dq``)::

      L di_d/dt = u_d - R i_d + w_e L i_q
      L di_q/dt = u_q - R i_q - w_e L i_d - w_e psi_f,    T_em = 1.5 p psi_f i_q = Kt i_q

  integrated EXACTLY over a sub-step with u and w_e held (complex form
  z = i_d + j i_q, dz/dt = -(R/L + j w_e) z + (u_d + j (u_q - w_e psi_f)) / L): here the
  speed comes from MuJoCo (held over each 1 ms step), not from the rigid J that
  ``twin.pmsm_dq.simulate_dq`` integrates.
* effects from :mod:`twin.effects` (their packed form, :func:`twin.effects.pack_effects`):
  Coulomb + Stribeck friction and cogging at the motor shaft (torques of
  ``twin.effects.motor_side_torque``), command and measurement delays (whole drive
  samples), current-sensor noise, encoder quantization + speed estimation (filtered
  backward difference, what the speed loop sees and what is published as ``vel``);
  optional resistance drift ``R(t) = R0 (1 + r_drift_per_s t)`` (winding heating).
  MuJoCo adds the joint's own damping and frictionloss, gravity, the payload and the
  coupling of the other joints. Backlash and gear flexibility are not included
  (they would need the rotor as a separate body coupled at 1 kHz).
* Joint torque = N eta (T_em - T_effects) (mean over the MuJoCo step), applied to
  ``joint_4``; the other joints follow the program with their MuJoCo position servos.

Motion program (:class:`Program`), one CYCLE = speed steps of axis 4 (+step, rest,
-step, rest: motor speed, e.g. +-400 rpm) followed by a pick-and-place style move of the
other joints (out and back, smooth) while axis 4 holds zero speed. Operator events:
payload change (0 -> 20 kg at a set time, applied at the next MuJoCo step).

Samples published per fieldbus period (``rate_hz``, 1 kHz default; batches of
``batch`` samples, one store transaction each), source ``physical``, motor side of axis
4 [SI]: ``t``, ``pos`` (encoder, quantized), ``vel`` (drive speed estimate), ``vel_ref``,
``i_q`` (measured), ``i_q_ref``, ``u_q`` (command), and ``q1..q6`` (link side [rad]).

Store protocol (events of the stand-in's run; payload fields):

* ``standin_started`` {config}; ``cycle_start`` {cycle, t0, gains}; ``cycle_end``
  {cycle, t0, t1}; ``payload_changed`` {payload_kg, t}; ``standin_stopped`` {t, samples}.
* Gain updates IN: the twin saves a parameter set of kind ``gains`` and logs an event
  ``update_sent`` {param_id, gains: {kp_i, ki_i, kp_s, ki_s[, lambda_i, lambda_s]},
  kind: "pi"|"fopi", reason}. The stand-in reads new ``update_sent`` events only at a
  cycle boundary (between two motion cycles, axis 4 at rest), applies the newest one and
  logs ``update_applied`` {param_id, cycle, t, gains} (or ``update_refused`` {param_id,
  error} when the gains are invalid). The controller state (integrators) is kept.
* Lockstep barrier (optional, ``sync_timeout_s`` > 0, for batch work in fast mode): at
  each cycle boundary the stand-in waits until the twin logged ``twin_sync`` {cycle >=
  the finished cycle} (or the timeout passed: event ``sync_timeout``), then looks for
  updates. Real time never waits.

Pacing: ``realtime`` (wall clock, ``speed`` x) or as fast as possible; the achieved
rate and the worst lag behind the wall clock are reported (:class:`StandinStats`).

Fault injection (for the twin's tests): ``fault=("nan", t0, t1)`` publishes NaN for
``vel`` and ``i_q`` in [t0, t1) (lost samples), ``("freeze", t0, t1)`` repeats their last
values (stale fieldbus data), ``("pause", t0, t1)`` stalls for t1 - t0 wall seconds at
t0; stopping and restarting the process is a new run of the same name.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Sequence

import numpy as np
from numba import njit

from twin.effects import (EFFECT_SLOTS, CoulombFriction, Cogging, CurrentNoise, Delay, Effect, EncoderQuantization,
                          SpeedEstimation, StribeckFriction, motor_side_torque, pack_effects)
from twin.errors import ParameterError
from twin.kernel import fopi_step
from twin.params import CascadeGains, MotorParams, check_range
from twin.structure import DriveStructure
from twin.units import rpm_to_rad_s

DRIVE_DT = 1e-4          # drive (current + speed loop) period [s]
EFFICIENCY = 0.9         # reducer efficiency [-] (as twin.arm)
WORK_POSE = (0.0, 0.349, -0.349, 0.0, math.pi / 2, 0.0)  # [rad] tool pointing sideways: payload off axis 4
PAYLOAD_COM = (0.0, 0.0, 0.1)  # payload centre of mass in the tool0 frame [m]
RING = 64                # delay ring-buffer length [drive samples]
FAULTS = ("nan", "freeze", "pause")

#: Initial ("init-IOPI") cascade gains of the stand-in's axis-4 drive (SI):
#: current loop kp = 7 V/A, ki = 1800 V/(A s) (crossover ~2000 rad/s on L = 3.5 mH, zero at R/L);
#: speed loop kp = 0.015 A/(rad/s), ki = 0.6 A/(rad/s s): a sluggish, overshooting factory tuning.
INIT_GAINS = CascadeGains.from_list([7.0, 1800.0, 0.015, 0.6], "pi")


def default_effects() -> tuple[Effect, ...]:
    """The unmodelled effects of the stand-in's axis-4 drive (motor side, SI).

    Coulomb 0.12 / 0.10 N m and Stribeck +0.05 N m (v_s 5 rad/s) friction with a smooth sign
    of 2 rad/s (keeps the 1 kHz mechanical coupling stable near standstill), cogging
    0.03 N m at 36 periods/rev, 200 us command + 100 us measurement delay, 0.03 A current
    noise, 20-bit (2^20 counts/rev) encoder with a 1 kHz speed filter.
    """
    return (CoulombFriction(0.12, 0.10, 2.0), StribeckFriction(0.05, 5.0, 2.0, 2.0),
            Cogging(0.03, 36.0, 0.0), Delay(2e-4, 1e-4), CurrentNoise(0.03),
            EncoderQuantization(float(2**20)), SpeedEstimation(1000.0))


# ----------------------------------------------------------------------------- program
@dataclass(frozen=True)
class Program:
    """One motion cycle of the stand-in (repeated).

    Segments: [0, hold) +step; [hold, hold+rest) 0; [.., 2 hold + rest) -step;
    [.., 2 hold + 2 rest) 0; then ``move_s`` of pick-and-place motion of the other joints
    (out and back, q = pose + amp sin^2(pi x)) with axis 4 at zero speed reference.

    Args:
        step_rpm: Axis-4 motor speed step [rpm] (non-zero, |.| <= 3000).
        hold_s: Duration of each step [s].
        rest_s: Rest after each step [s].
        move_s: Pick-and-place move of the other joints [s] (0 = none).
        move_deg: Amplitudes of joints 1..6 for the move [deg] (joint 4's entry ignored).
    """

    step_rpm: float = 400.0
    hold_s: float = 0.5
    rest_s: float = 0.25
    move_s: float = 0.8
    move_deg: tuple = (20.0, 8.0, -8.0, 0.0, 15.0, 30.0)

    def __post_init__(self) -> None:
        o = "Program"
        if not (math.isfinite(self.step_rpm) and 0 < abs(self.step_rpm) <= 3000.0):
            raise ParameterError(f"{o}.step_rpm = {self.step_rpm!r} must be non-zero within +-3000 rpm")
        object.__setattr__(self, "hold_s", check_range(o, "hold_s", self.hold_s, 0.02, 10.0))
        object.__setattr__(self, "rest_s", check_range(o, "rest_s", self.rest_s, 0.01, 10.0))
        object.__setattr__(self, "move_s", check_range(o, "move_s", self.move_s, 0.0, 60.0))
        if len(self.move_deg) != 6:
            raise ParameterError(f"{o}.move_deg needs 6 amplitudes [deg], got {len(self.move_deg)}")

    @property
    def cycle_s(self) -> float:
        """Cycle duration [s]."""
        return 2 * self.hold_s + 2 * self.rest_s + self.move_s

    @property
    def step_rad_s(self) -> float:
        """Step size [rad/s] (motor side)."""
        return float(rpm_to_rad_s(self.step_rpm))

    def steps(self) -> tuple[tuple[float, float], ...]:
        """(start, sign) of the speed steps within a cycle [s]."""
        return ((0.0, 1.0), (self.hold_s + self.rest_s, -1.0))

    def axis4_ref(self, tc: np.ndarray) -> np.ndarray:
        """Axis-4 motor speed reference [rad/s] at times within the cycle ``tc`` [s]."""
        tc = np.asarray(tc, dtype=float)
        out = np.zeros(tc.shape)
        for start, sign in self.steps():
            out[(tc >= start - 1e-12) & (tc < start + self.hold_s - 1e-12)] = sign * self.step_rad_s
        return out

    def joint_targets(self, tc: float, pose: np.ndarray) -> np.ndarray:
        """Position-servo targets of all six joints [rad] at cycle time ``tc`` [s]."""
        t_move = 2 * self.hold_s + 2 * self.rest_s
        q = np.array(pose, dtype=float)
        if self.move_s > 0 and tc >= t_move:
            x = min(1.0, (tc - t_move) / self.move_s)
            q = q + np.radians(self.move_deg) * math.sin(math.pi * x) ** 2
        return q


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class StandinConfig:
    """What the stand-in runs.

    Args:
        duration_s: Simulated time [s]; the run stops at the first cycle boundary at or
            after it.
        rate_hz: Fieldbus (publish) rate [Hz]: 1000, 500, 250 ... (1000 / rate whole).
        batch: Samples per store transaction.
        realtime: Pace to the wall clock (else as fast as possible).
        speed: Real-time factor when ``realtime`` (1 = wall clock).
        payload_kg: Payload at the start [kg] (0..20).
        payload_change_at_s: Time of the payload change [s] (None = none).
        payload_after_kg: Payload after the change [kg].
        program: Motion cycle.
        effects: Unmodelled drive effects (:func:`default_effects`).
        gains: Initial controller gains (SI).
        r_drift_per_s: Relative resistance drift per second [1/s] (0 = none).
        sync_timeout_s: Lockstep barrier timeout [s] (0 = off; see module docstring).
        fault: Fault injection ``(kind, t0, t1)`` [s]: ``"nan"`` publishes NaN for vel and
            i_q in [t0, t1) (lost samples), ``"freeze"`` repeats their last values before t0
            (a stuck fieldbus / stale sensor data), ``"pause"`` stops publishing at simulated
            time t0 for t1 - t0 seconds of WALL time, then goes on (a stalled controller);
            None = off.
        seed: Seed of the sensor noise.
        pose: Working pose [6] [rad].
    """

    duration_s: float = 30.0
    rate_hz: float = 1000.0
    batch: int = 100
    realtime: bool = False
    speed: float = 1.0
    payload_kg: float = 0.0
    payload_change_at_s: float | None = None
    payload_after_kg: float = 20.0
    program: Program = field(default_factory=Program)
    effects: tuple = field(default_factory=default_effects)
    gains: CascadeGains = INIT_GAINS
    r_drift_per_s: float = 0.0
    sync_timeout_s: float = 0.0
    fault: tuple | None = None
    seed: int = 0
    pose: tuple = WORK_POSE

    def __post_init__(self) -> None:
        o = "StandinConfig"
        object.__setattr__(self, "duration_s", check_range(o, "duration_s", self.duration_s, 0.0, 1e6, lo_open=True))
        r = check_range(o, "rate_hz", self.rate_hz, 1.0, 1000.0)
        if abs(1000.0 / r - round(1000.0 / r)) > 1e-9:
            raise ParameterError(f"{o}.rate_hz = {self.rate_hz!r}: 1000 / rate_hz must be a whole number "
                                 "(the MuJoCo step is 1 ms), e.g. 1000, 500, 250")
        object.__setattr__(self, "rate_hz", r)
        if int(self.batch) != self.batch or not 1 <= self.batch <= 65536:
            raise ParameterError(f"{o}.batch = {self.batch!r} must be a whole number in [1, 65536]")
        object.__setattr__(self, "speed", check_range(o, "speed", self.speed, 0.0, 1e3, lo_open=True))
        for name in ("payload_kg", "payload_after_kg"):
            object.__setattr__(self, name, check_range(o, name, getattr(self, name), 0.0, 20.0))
        if self.payload_change_at_s is not None:
            check_range(o, "payload_change_at_s", self.payload_change_at_s, 0.0, 1e6)
        check_range(o, "r_drift_per_s", self.r_drift_per_s, -1e-2, 1e-2)
        check_range(o, "sync_timeout_s", self.sync_timeout_s, 0.0, 3600.0)
        if self.fault is not None and not (len(self.fault) == 3 and self.fault[0] in FAULTS
                                           and float(self.fault[1]) < float(self.fault[2])):
            raise ParameterError(f"{o}.fault = {self.fault!r} must be (kind, t0, t1) with kind one of "
                                 f"{', '.join(FAULTS)} and t0 < t1 [s]")
        if not isinstance(self.gains, CascadeGains):
            raise ParameterError(f"{o}.gains must be twin.params.CascadeGains, got {type(self.gains).__name__}")

    def as_json(self) -> dict:
        """JSON-able description (for the run's meta and the ``standin_started`` event)."""
        d = {k: v for k, v in asdict(self).items() if k not in ("effects", "gains", "program")}
        d["program"] = asdict(self.program)
        d["program"]["move_deg"] = list(self.program.move_deg)
        d["effects"] = [{"name": e.name, **e.as_dict()} for e in self.effects]
        d["gains"] = gains_to_json(self.gains)
        d["pose"] = list(self.pose)
        d["fault"] = None if self.fault is None else list(self.fault)
        return d


def gains_to_json(g: CascadeGains) -> dict:
    """{kp_i, ki_i, kp_s, ki_s[, lambda_i, lambda_s], kind} (SI) of cascade gains."""
    return {**g.as_dict(), "kind": g.kind}


def gains_from_json(d: dict) -> CascadeGains:
    """Inverse of :func:`gains_to_json` (kind defaults to fopi when lambdas are present)."""
    try:
        kind = d.get("kind") or ("fopi" if "lambda_s" in d else "pi")
        if kind == "pi":
            return CascadeGains.from_list([d["kp_i"], d["ki_i"], d["kp_s"], d["ki_s"]], "pi")
        return CascadeGains.from_list([d["kp_i"], d["ki_i"], d.get("lambda_i", 1.0), d["kp_s"], d["ki_s"],
                                       d.get("lambda_s", 1.0)], "fopi")
    except (KeyError, TypeError, AttributeError) as exc:
        raise ParameterError(f"gains {d!r} need kp_i, ki_i, kp_s, ki_s (and lambda_i, lambda_s for fopi); "
                             f"missing {exc}") from None


# ----------------------------------------------------------------------------- drive
@njit(cache=True)
def _drive_step(ref_w, w, nsub, h, R, L, Kt, Ke, p, ep, d_cmd, d_meas, counts, est_a, noise,
                g4, i_lim, u_lim, d_i, al_i, be_i, d_s, al_s, be_s,
                yq, stq, yd, std_, ys, sts, x, ring, k0, out):
    """Run ``nsub`` drive samples at the held motor speed ``w`` [rad/s].

    x = [i_d, i_q, theta_m, w_est, p_prev]; ring[RING, 4] holds (p_meas, i_q_meas,
    u_q_cmd, u_d_cmd) histories indexed by the global drive sample ``k0 + s``.
    out[5] = (vel, pos, i_q, i_q_ref, u_q) measured at the first sub-step.
    Returns the mean motor-shaft torque over the step, T_em - T_effects [N m].
    """
    psi = Ke / p
    q = 2.0 * math.pi / counts if counts > 0.0 else 0.0
    we = p * w
    a = complex(R / L, we)
    e = np.exp(-a * h)
    acc = 0.0
    n = ring.shape[0]
    for s in range(nsub):
        k = k0 + s
        th = x[2]
        p_raw = math.floor(th / q) * q if q > 0.0 else th
        slot = k % n
        ring[slot, 0] = p_raw
        ring[slot, 1] = x[1] + noise[s]
        md = (k - d_meas) % n if k >= d_meas else -1
        p_m = ring[md, 0] if md >= 0 else 0.0
        i_m = ring[md, 1] if md >= 0 else 0.0
        if q > 0.0 or est_a > 0.0:
            w_raw = (p_m - x[4]) / h if k > 0 else 0.0
            x[3] = x[3] + est_a * (w_raw - x[3]) if est_a > 0.0 else w_raw
            w_m = x[3]
        else:
            w_m = w
        x[4] = p_m
        i_ref = fopi_step(ref_w - w_m, g4[2], g4[3], i_lim, d_s, al_s, be_s, ys, sts)
        u_d = fopi_step(-x[0], g4[0], g4[1], u_lim, d_i, al_i, be_i, yd, std_)
        uq_lim = math.sqrt(max(u_lim * u_lim - u_d * u_d, 0.0)) if math.isfinite(u_lim) else u_lim
        u_q = fopi_step(i_ref - i_m, g4[0], g4[1], uq_lim, d_i, al_i, be_i, yq, stq)
        ring[slot, 2] = u_q
        ring[slot, 3] = u_d
        if s == 0:
            out[0] = w_m
            out[1] = p_m
            out[2] = i_m
            out[3] = i_ref
            out[4] = u_q
        cd = (k - d_cmd) % n if k >= d_cmd else -1
        uq_a = ring[cd, 2] if cd >= 0 else 0.0
        ud_a = ring[cd, 3] if cd >= 0 else 0.0
        z = complex(x[0], x[1])
        u = complex(ud_a, uq_a - we * psi) / L
        z_inf = u / a
        z_mean = z_inf + (z - z_inf) * (1.0 - e) / (a * h)
        z = z_inf + (z - z_inf) * e
        x[0] = z.real
        x[1] = z.imag
        acc += Kt * z_mean.imag - motor_side_torque(th, w, ep)
        x[2] = th + w * h
    return acc / nsub


@dataclass(frozen=True)
class StandinStats:
    """How a stand-in run went.

    Attributes:
        run_id: Store run id.
        samples: Samples published.
        sim_s: Simulated time [s].
        wall_s: Wall time of the run (after model load) [s].
        rate_hz: Achieved publish rate, samples / wall_s [Hz].
        max_lag_s: Worst lag behind the paced wall clock (realtime only, else 0) [s].
        cycles: Cycles completed.
        updates: Updates applied.
    """

    run_id: int
    samples: int
    sim_s: float
    wall_s: float
    rate_hz: float
    max_lag_s: float
    cycles: int
    updates: int


class Standin:
    """The physical stand-in (see module docstring).

    Args:
        store: The data store (``twin.store.Store``).
        config: What to run.
        run_name: Name of the store run it creates.
        log: ``log(line)`` for progress lines (default: nothing).
        server: Optional OPC UA server (:class:`twin.opcua_server.StandinServer`, started):
            it shows every batch's newest sample and the controller state, and gain
            updates come ONLY from its ApplyGains calls (``update_sent`` events in the
            store are then ignored).

    Raises:
        StoreError: the store cannot be reached.
        ParameterError / ModelFileError: bad config or model files.
    """

    def __init__(self, store, config: StandinConfig | None = None, *, run_name: str = "standin",
                 log: Callable[[str], None] | None = None, server=None) -> None:
        from twin.arm import Arm, joint4_gear_ratio, joint4_motor

        self.server = server
        self.store = store
        self.cfg = config or StandinConfig()
        self.log = log or (lambda line: None)
        self.arm = Arm(payload_kg=self.cfg.payload_kg, payload_com=PAYLOAD_COM, pose=self.cfg.pose)
        # the model with the next payload is built now: a rebuild mid-run would stall real time (~0.1 s)
        self._arm_after = (Arm(payload_kg=self.cfg.payload_after_kg, payload_com=PAYLOAD_COM, pose=self.cfg.pose)
                           if self.cfg.payload_change_at_s is not None else None)
        self.N = joint4_gear_ratio()
        from twin.pmsm_dq import DQMotorParams

        self.motor: MotorParams = joint4_motor()
        self.dq = DQMotorParams.from_q_axis(self.motor)  # surface PMSM: L_d = L_q
        self.gains = self.cfg.gains
        self.setup = pack_effects(self.motor, self.cfg.effects, DRIVE_DT)
        self.rng = np.random.default_rng(self.cfg.seed)
        self.run_name = run_name
        self.run_id = self.store.create_run(run_name, "live", self._meta(), provenance=
                                            "servotwin stand-in (twin.standin): MuJoCo ER20C-like arm, "
                                            "axis-4 dq PMSM drive with unmodelled effects")
        self._seen_event = 0
        self._stop = False
        self._frozen: dict[str, float] = {}
        self._init_sim()

    # -- setup --------------------------------------------------------------------------
    def _meta(self) -> dict:
        m, g = self.motor, self.cfg.gains
        ctrl = _controller_meta(g, m.i_max)
        ctrl.update(STANDIN_STRUCTURE.as_meta())   # the structure its drive runs (declared; textbook: no keys)
        return {"format": "axis-log/1", "joint_type": "revolute", "side": "motor", "axis": 4,
                "gear_ratio": self.N,
                "motor": {"kt": m.Kt, "ke": m.Ke, "pole_pairs": m.pole_pairs, "R_nominal": m.R,
                          "L_nominal": m.L, "J_rotor": float(self.arm.model.dof_armature[self.arm.dof]) / self.N**2},
                "controller": ctrl,
                "source": "servotwin stand-in: MuJoCo ER20C-like arm, axis-4 dq PMSM with unmodelled effects",
                "notes": "controller = the initial gains; updates are the run's update_applied events",
                "standin": self.cfg.as_json()}

    def _init_sim(self) -> None:
        from twin.arm import JOINT
        from twin.fractional import integrator_coefficients  # noqa: F401  (used in _set_gains)

        self._mj = __import__("mujoco")
        self._joint = JOINT
        self._new_data(None)
        ep = self.setup.ep
        self.d_cmd = int(round(ep[EFFECT_SLOTS["d_cmd"]]))
        self.d_meas = int(round(ep[EFFECT_SLOTS["d_meas"]]))
        if max(self.d_cmd, self.d_meas) >= RING - 1:
            raise ParameterError(f"stand-in delays must stay below {(RING - 1) * DRIVE_DT:g} s")
        self.counts = float(ep[EFFECT_SLOTS["counts"]])
        self.est_a = float(ep[EFFECT_SLOTS["est_alpha"]])
        self.i_lim = float(ep[EFFECT_SLOTS["i_max"]])
        self.u_lim = float(ep[EFFECT_SLOTS["u_max"]])
        self.nsub = int(round(self.arm.model.opt.timestep / DRIVE_DT))
        self.x = np.zeros(5)
        self.ring = np.zeros((RING, 4))
        self.k_drive = 0
        self.t = 0.0
        self.out = np.zeros(5)
        self._set_gains(self.gains, reset=True)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile / load the drive kernel now, so real-time pacing starts on time."""
        m = self.motor
        d_i, al_i, be_i, d_s, al_s, be_s = self.fo
        st = {k: v.copy() for k, v in self.st.items()}
        y = {k: v.copy() for k, v in self.y.items()}
        _drive_step(0.0, 0.0, self.nsub, DRIVE_DT, m.R, m.L, m.Kt, m.Ke, float(m.pole_pairs), self.setup.ep,
                    self.d_cmd, self.d_meas, self.counts, self.est_a, np.zeros(self.nsub), self.g4, self.i_lim,
                    self.u_lim, d_i, al_i, be_i, d_s, al_s, be_s, y["q"], st["q"], y["d"], st["d"], y["s"],
                    st["s"], self.x.copy(), self.ring.copy(), 0, np.zeros(5))

    def _new_data(self, old) -> None:
        """Fresh MjData for the current model (state copied from ``old``), joint_4 servo off."""
        mj = self._mj
        model = self.arm.model
        act = model.actuator(self._joint).id
        model.actuator_gainprm[act, :] = 0.0
        model.actuator_biasprm[act, :] = 0.0
        d = mj.MjData(model)
        if old is None:
            d.qpos[:] = np.asarray(self.cfg.pose, dtype=float)
        else:
            d.qpos[:] = old.qpos
            d.qvel[:] = old.qvel
            d.act[:] = old.act
        d.ctrl[:] = d.qpos[model.jnt_qposadr[model.actuator_trnid[:, 0]]]
        mj.mj_forward(model, d)
        self.data = d

    def _set_gains(self, gains: CascadeGains, *, reset: bool = False) -> None:
        """Load controller gains (keeps the integrator values unless ``reset``)."""
        from twin.fractional import integrator_coefficients

        g = gains.to_vector6()
        self.g4 = np.array([g[0], g[1], g[3], g[4]])
        d_i, al_i, be_i = integrator_coefficients(g[2], DRIVE_DT)
        d_s, al_s, be_s = integrator_coefficients(g[5], DRIVE_DT)
        self.fo = (float(d_i), np.ascontiguousarray(al_i, dtype=float), np.ascontiguousarray(be_i, dtype=float),
                   float(d_s), np.ascontiguousarray(al_s, dtype=float), np.ascontiguousarray(be_s, dtype=float))
        if reset:
            self.st = {k: np.array([0.0, 0.0, 0.0, 0.5 * DRIVE_DT]) for k in ("q", "d", "s")}
        # fractional sections restart from zero on a change of order (their memory is order-specific)
        self.y = {"q": np.zeros(al_i.size), "d": np.zeros(al_i.size), "s": np.zeros(al_s.size)}
        self.gains = gains

    # -- one MuJoCo step ----------------------------------------------------------------
    def _step(self, ref_w: float, targets: np.ndarray) -> tuple:
        mj, d, arm = self._mj, self.data, self.arm
        m = self.dq
        R = m.R * (1.0 + self.cfg.r_drift_per_s * self.t)
        noise = (self.rng.normal(0.0, self.setup.noise_std, self.nsub) if self.setup.noise_std > 0
                 else np.zeros(self.nsub))
        w = self.N * float(d.qvel[arm.dof])
        d_i, al_i, be_i, d_s, al_s, be_s = self.fo
        tau_m = _drive_step(ref_w, w, self.nsub, DRIVE_DT, R, m.L_q, m.Kt, m.Ke, float(m.pole_pairs),
                            self.setup.ep, self.d_cmd, self.d_meas, self.counts, self.est_a, noise,
                            self.g4, self.i_lim, self.u_lim, d_i, al_i, be_i, d_s, al_s, be_s,
                            self.y["q"], self.st["q"], self.y["d"], self.st["d"], self.y["s"], self.st["s"],
                            self.x, self.ring, self.k_drive, self.out)
        sample = (self.t, *self.out, ref_w, *d.qpos[:6])
        d.ctrl[:] = targets
        d.qfrc_applied[arm.dof] = self.N * EFFICIENCY * tau_m
        mj.mj_step(arm.model, d)
        self.k_drive += self.nsub
        self.t = round(self.t + arm.model.opt.timestep, 9)
        if not (abs(d.qvel[arm.dof]) * self.N < 1e4 and math.isfinite(self.x[1])):
            from twin.errors import UnstableError

            raise UnstableError(f"stand-in axis 4 diverged at t = {self.t:.4g} s with gains "
                                f"{self.gains.to_list()}; the drive stopped")
        return sample

    # -- store protocol -----------------------------------------------------------------
    def _event(self, kind: str, payload: dict) -> None:
        self.store.log_event(self.run_id, kind, payload)

    def _wait_sync(self, cycle: int) -> None:
        t_end = time.monotonic() + self.cfg.sync_timeout_s
        while time.monotonic() < t_end and not self._stop:
            for ev in self.store.events(self.run_id, kinds=("twin_sync",)):
                if int((ev["payload"] or {}).get("cycle", -1)) >= cycle:
                    return
            time.sleep(0.005)
        self._event("sync_timeout", {"cycle": cycle, "timeout_s": self.cfg.sync_timeout_s})
        self.log(f"stand-in: no twin_sync for cycle {cycle} within {self.cfg.sync_timeout_s:g} s; running on")

    def _apply_updates(self, cycle: int) -> int:
        """Apply the newest unseen ``update_sent`` (at a cycle boundary); returns 1 if applied."""
        if self.server is not None:
            return self._apply_server_updates(cycle)
        new = self.store.events(self.run_id, after_id=self._seen_event)
        if not new:
            return 0
        self._seen_event = max(e["id"] for e in new)
        sent = [e for e in new if e["kind"] == "update_sent"]
        if not sent:
            return 0
        ev = sent[-1]
        payload = ev["payload"] or {}
        try:
            g = gains_from_json(payload.get("gains") or {})
        except ParameterError as exc:
            self._event("update_refused", {"param_id": payload.get("param_id"), "error": str(exc), "cycle": cycle})
            self.log(f"stand-in: update refused ({exc})")
            return 0
        self._set_gains(g)
        self._event("update_applied", {"param_id": payload.get("param_id"), "cycle": cycle, "t": self.t,
                                       "gains": gains_to_json(g), "reason": payload.get("reason", "")})
        self.log(f"stand-in: gains applied at t = {self.t:.3f} s (cycle {cycle}): {gains_to_json(g)}")
        return 1

    def _apply_server_updates(self, cycle: int) -> int:
        """The OPC UA path: record the refused ApplyGains calls, apply the newest accepted one."""
        pending, refused = self.server.take_pending()
        for r in refused:
            self._event("update_refused", {**r, "cycle": cycle, "via": "opcua"})
        if pending is None:
            return 0
        self._set_gains(pending.gains)
        self._event("update_applied", {"param_id": pending.param_id, "cycle": cycle, "t": self.t,
                                       "gains": gains_to_json(pending.gains), "via": "opcua"})
        self.server.applied(pending, cycle)
        self.log(f"stand-in: gains applied at t = {self.t:.3f} s (cycle {cycle}, OPC UA ApplyGains "
                 f"{pending.param_id}): {gains_to_json(pending.gains)}")
        return 1

    def stop(self) -> None:
        """Ask a running :meth:`run` to stop at the next batch."""
        self._stop = True

    # -- the run ------------------------------------------------------------------------
    def run(self) -> StandinStats:
        """Run the program until ``duration_s`` (whole cycles) and publish everything."""
        cfg, prog = self.cfg, self.cfg.program
        every = int(round(1000.0 / cfg.rate_hz))
        dt_mj = float(self.arm.model.opt.timestep)
        steps_per_cycle = int(round(prog.cycle_s / dt_mj))
        n_cycles = max(1, int(math.ceil(cfg.duration_s / prog.cycle_s - 1e-9)))
        tc_grid = np.arange(steps_per_cycle) * dt_mj
        ref_cycle = prog.axis4_ref(tc_grid)
        pose = np.asarray(cfg.pose, dtype=float)
        targets = np.array([prog.joint_targets(tc, pose) for tc in tc_grid])
        payload_changed = cfg.payload_change_at_s is None
        self._event("standin_started", {"config": cfg.as_json(), "cycle_s": prog.cycle_s, "cycles": n_cycles})
        buf: list[tuple] = []
        samples = updates = 0
        max_lag = 0.0
        paused = False
        wall0 = time.monotonic()
        cycle = 0
        for cycle in range(n_cycles):
            if self._stop:
                break
            t0 = self.t
            self._event("cycle_start", {"cycle": cycle, "t0": t0, "gains": gains_to_json(self.gains)})
            if self.server is not None:
                self.server.set_state("running", cycle)
            for k in range(steps_per_cycle):
                if not payload_changed and self.t >= cfg.payload_change_at_s - 1e-12:
                    self._change_payload(cfg.payload_after_kg)
                    payload_changed = True
                s = self._step(float(ref_cycle[k]), targets[k])
                if k % every == 0:
                    buf.append(s)
                if len(buf) >= cfg.batch:
                    samples += self._publish(buf)
                    buf = []
                    max_lag = max(max_lag, self._pace(wall0))
                    f = cfg.fault
                    if f is not None and f[0] == "pause" and not paused and self.t >= float(f[1]):
                        paused = True
                        self.log(f"stand-in: pausing {float(f[2]) - float(f[1]):g} s (fault injection)")
                        time.sleep(float(f[2]) - float(f[1]))
                        wall0 += float(f[2]) - float(f[1])
                    if self._stop:
                        break
            if buf:
                samples += self._publish(buf)
                buf = []
            self._event("cycle_end", {"cycle": cycle, "t0": t0, "t1": self.t})
            if cfg.sync_timeout_s > 0:
                self._wait_sync(cycle)
            updates += self._apply_updates(cycle + 1)
        wall = time.monotonic() - wall0
        self._event("standin_stopped", {"t": self.t, "samples": samples, "wall_s": wall})
        self.log(f"stand-in: {samples} samples, {self.t:.2f} s simulated in {wall:.2f} s wall")
        return StandinStats(self.run_id, samples, self.t, wall, samples / wall if wall > 0 else math.inf,
                            max_lag, cycle + 1, updates)

    def _change_payload(self, kg: float) -> None:
        old = self.data
        self.arm = self._arm_after
        self._new_data(old)
        self._event("payload_changed", {"payload_kg": kg, "t": self.t})
        self.log(f"stand-in: payload -> {kg:g} kg at t = {self.t:.3f} s")

    def _publish(self, buf: Sequence[tuple]) -> int:
        a = np.asarray(buf, dtype=float)
        t = a[:, 0]
        cols = {"vel": a[:, 1], "pos": a[:, 2], "i_q": a[:, 3], "i_q_ref": a[:, 4], "u_q": a[:, 5],
                "vel_ref": a[:, 6], **{f"q{j + 1}": a[:, 7 + j] for j in range(6)}}
        f = self.cfg.fault
        if f is not None:
            bad = (t >= float(f[1])) & (t < float(f[2]))
            for c in ("vel", "i_q"):
                if f[0] == "freeze" and t[0] < float(f[1]):
                    self._frozen[c] = cols[c][t < float(f[1])][-1]
                if bad.any():
                    fill = np.nan if f[0] == "nan" else self._frozen.get(c, cols[c][0])
                    cols[c] = np.where(bad, fill, cols[c])
        self.store.append_samples(self.run_id, t, cols, "physical")
        if self.server is not None:
            self.server.publish({"t": float(t[-1]), **{k: float(v[-1]) for k, v in cols.items()}})
        return t.size

    def _pace(self, wall0: float) -> float:
        """Sleep to keep sim time = speed x wall time; returns the current lag [s]."""
        if not self.cfg.realtime:
            return 0.0
        due = wall0 + self.t / self.cfg.speed
        now = time.monotonic()
        if now < due:
            time.sleep(due - now)
            return 0.0
        return now - due


STANDIN_STRUCTURE = DriveStructure()
"""The declared structure of the stand-in's drive: the textbook cascade (its voltage circle
clamps the current PI's output and u_q is logged after it, so no ``u_max`` is declared;
its encoder, speed filter and delays are withheld effects, not declared structure)."""


def _controller_meta(g: CascadeGains, i_max: float) -> dict:
    c, s = g.current, g.speed
    return {"type": "pi-pi" if g.kind == "pi" else "fopi-fopi", "dt": DRIVE_DT,
            "speed": {"kp": s.kp, "ki": s.ki, "lambda": s.lam},
            "current": {"kp": c.kp, "ki": c.ki, "lambda": c.lam}, "i_max": i_max}


def controller_meta(g: CascadeGains, i_max: float) -> dict:
    """The axis-log/1 ``controller`` block of gains ``g`` (SI) at the drive period."""
    return _controller_meta(g, i_max)


def run_standin(url: str, config: StandinConfig | None = None, *, run_name: str = "standin",
                log: Callable[[str], None] | None = None) -> StandinStats:
    """Open the store at ``url``, run the stand-in, close the store; returns its stats."""
    from twin.store import Store

    store = Store(url)
    try:
        return Standin(store, config, run_name=run_name, log=log).run()
    finally:
        store.close()


__all__ = ["Standin", "StandinConfig", "StandinStats", "Program", "default_effects", "run_standin",
           "gains_to_json", "gains_from_json", "controller_meta", "INIT_GAINS", "DRIVE_DT", "WORK_POSE",
           "PAYLOAD_COM"]
