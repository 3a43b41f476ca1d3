"""The packed effect vector and the numba kernels of the forward simulation that read it.

:func:`twin.effects.simulator.pack_effects` resolves a list of effects into one float64
vector ``ep`` (no Python objects in compiled code); the ``EP_*`` constants below name its
slots. Numba reads module-level ints as compile-time constants, so ``ep[EP_GRAVITY_ON]``
compiles exactly like ``ep[10]``. The layout lives in this file, beside the kernels,
because numba's on-disk cache (``cache=True``) is invalidated only when the file of a
kernel changes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from twin.kernel import fopi_step  # the numba FOPI sample (same discretization as the twin)

# coulomb friction (both torques 0 = off)
EP_COULOMB_TAU_POS = 0       # [N m]
EP_COULOMB_TAU_NEG = 1       # [N m]
EP_COULOMB_V_EPS = 2         # smooth-sign velocity scale [rad/s]
# stribeck friction (tau_s 0 = off)
EP_STRIBECK_TAU_S = 3        # [N m]
EP_STRIBECK_V_S = 4          # [rad/s]
EP_STRIBECK_SHAPE = 5        # [-]
EP_STRIBECK_V_EPS = 6        # [rad/s]
# cogging (amplitude 0 = off)
EP_COGGING_AMPLITUDE = 7     # [N m]
EP_COGGING_PERIODS = 8       # [1/rev]
EP_COGGING_PHASE = 9         # [rad]
# gravity (the link torque table is passed separately)
EP_GRAVITY_ON = 10           # 1 = on
EP_GRAVITY_GEAR_RATIO = 11   # [-]
EP_GRAVITY_Q_OFFSET = 12     # [rad]
# two-mass drive (backlash and / or flexibility)
EP_TWO_MASS = 13             # 1 = on
EP_J_LOAD = 14               # [kg m^2]
EP_SHAFT_STIFFNESS = 15      # [N m/rad]
EP_SHAFT_DAMPING = 16        # [N m s/rad]
EP_BACKLASH_HALF_WIDTH = 17  # [rad] (0 = no play)
# delays, in samples of the control period
EP_DELAY_COMMAND = 18        # [samples]
EP_DELAY_MEASUREMENT = 19    # [samples]
# effective limits (the tighter of the motor's and the Saturation effect's)
EP_U_MAX = 20                # [V]
EP_I_MAX = 21                # [A]
# sensors
EP_ENCODER_COUNTS = 22       # counts per motor revolution (0 = off)
EP_SPEED_FILTER_ALPHA = 23   # speed-estimate filter coefficient [-] (0 = off)
# which mass friction acts on in a two-mass drive
EP_COULOMB_ON_LOAD = 24      # 1 = load side
EP_STRIBECK_ON_LOAD = 25     # 1 = load side
EP_SIZE = 26                 # length of the packed vector

EFFECT_SLOTS = {
    "tau_pos": EP_COULOMB_TAU_POS, "tau_neg": EP_COULOMB_TAU_NEG, "veps_c": EP_COULOMB_V_EPS,
    "tau_s": EP_STRIBECK_TAU_S, "v_s": EP_STRIBECK_V_S, "shape": EP_STRIBECK_SHAPE,
    "veps_s": EP_STRIBECK_V_EPS,
    "cog_amp": EP_COGGING_AMPLITUDE, "cog_n": EP_COGGING_PERIODS, "cog_phase": EP_COGGING_PHASE,
    "grav_on": EP_GRAVITY_ON, "grav_ratio": EP_GRAVITY_GEAR_RATIO, "grav_q0": EP_GRAVITY_Q_OFFSET,
    "two_mass": EP_TWO_MASS, "J_l": EP_J_LOAD, "k_s": EP_SHAFT_STIFFNESS, "c_s": EP_SHAFT_DAMPING,
    "half": EP_BACKLASH_HALF_WIDTH,
    "d_cmd": EP_DELAY_COMMAND, "d_meas": EP_DELAY_MEASUREMENT,
    "u_max": EP_U_MAX, "i_max": EP_I_MAX,
    "counts": EP_ENCODER_COUNTS, "est_alpha": EP_SPEED_FILTER_ALPHA,
    "fric_load_c": EP_COULOMB_ON_LOAD, "fric_load_s": EP_STRIBECK_ON_LOAD,
}
"""Short slot name -> index in the packed effect vector (the names used before ``EP_*``)."""


@njit(cache=True)
def _interp_hist(hist, k, d):
    """hist at fractional sample index k - d (linear); before the start: hist[0]."""
    x = k - d
    if x <= 0.0:
        return hist[0]
    i0 = int(math.floor(x))
    f = x - i0
    if f == 0.0:
        return hist[i0]
    return (1.0 - f) * hist[i0] + f * hist[i0 + 1]


@njit(cache=True)
def _load_side_torque(th, ep, grav, t_ext):
    """Load-side torque at the motor shaft: gravity(theta) + external [N m]."""
    tq = t_ext
    if ep[EP_GRAVITY_ON] > 0.0:
        ratio = ep[EP_GRAVITY_GEAR_RATIO]
        n = grav.size
        x = ((ep[EP_GRAVITY_Q_OFFSET] + th / ratio) % (2.0 * math.pi)) * (n / (2.0 * math.pi))
        i0 = int(math.floor(x))
        f = x - i0
        i0 = i0 % n
        tq += ((1.0 - f) * grav[i0] + f * grav[(i0 + 1) % n]) / ratio
    return tq


@njit(cache=True)
def _friction(w, ep, which):
    """Coulomb + Stribeck torque [N m] at speed w; which: 0 all, 1 motor-side ones, 2 load-side ones."""
    tq = 0.0
    if ((ep[EP_COULOMB_TAU_POS] > 0.0 or ep[EP_COULOMB_TAU_NEG] > 0.0)
            and (which == 0 or (ep[EP_COULOMB_ON_LOAD] > 0.0) == (which == 2))):
        s = math.tanh(w / ep[EP_COULOMB_V_EPS])
        tq += ep[EP_COULOMB_TAU_POS] * s if s >= 0.0 else ep[EP_COULOMB_TAU_NEG] * s
    if ep[EP_STRIBECK_TAU_S] > 0.0 and (which == 0 or (ep[EP_STRIBECK_ON_LOAD] > 0.0) == (which == 2)):
        tq += (ep[EP_STRIBECK_TAU_S] * math.exp(-(abs(w) / ep[EP_STRIBECK_V_S]) ** ep[EP_STRIBECK_SHAPE])
               * math.tanh(w / ep[EP_STRIBECK_V_EPS]))
    return tq


@njit(cache=True)
def motor_side_torque(th, w, ep):
    """Friction (motor side) + cogging [N m] of a packed effect vector at motor angle th [rad], speed w [rad/s]."""
    tq = _friction(w, ep, 1 if ep[EP_TWO_MASS] > 0.0 else 0)  # rigid drive: every friction on the one mass
    if ep[EP_COGGING_AMPLITUDE] > 0.0:
        tq += ep[EP_COGGING_AMPLITUDE] * math.sin(ep[EP_COGGING_PERIODS] * th + ep[EP_COGGING_PHASE])
    return tq


@njit(cache=True)
def _shaft_torque(d, dw, k, c, half):
    """Spring-damper torque [N m] across a dead zone of half width ``half`` [rad]."""
    if d > half:
        return k * (d - half) + c * dw
    if d < -half:
        return k * (d + half) + c * dw
    return 0.0


@njit(cache=True)
def _deriv(x, u, R, L, Kt, Ke, B, J_m, ep, grav, t_ext, dx):
    """State derivative dx of x = (i, w_m, th_m, w_l, th_l) at applied voltage u."""
    i, w_m, th_m, w_l, th_l = x[0], x[1], x[2], x[3], x[4]
    dx[0] = (u - R * i - Ke * w_m) / L
    tm = Kt * i - B * w_m - motor_side_torque(th_m, w_m, ep)
    if ep[EP_TWO_MASS] > 0.0:
        ts = _shaft_torque(th_m - th_l, w_m - w_l, ep[EP_SHAFT_STIFFNESS], ep[EP_SHAFT_DAMPING],
                           ep[EP_BACKLASH_HALF_WIDTH])
        dx[1] = (tm - ts) / J_m
        dx[3] = (ts - _load_side_torque(th_l, ep, grav, t_ext) - _friction(w_l, ep, 2)) / ep[EP_J_LOAD]
        dx[4] = w_l
    else:
        dx[1] = (tm - _load_side_torque(th_m, ep, grav, t_ext)) / J_m
        dx[3] = dx[1]
        dx[4] = w_m
    dx[2] = w_m


@njit(cache=True)
def _rk4(x, u, h, R, L, Kt, Ke, B, J_m, ep, grav, t_ext, k1, k2, k3, k4, xt):
    """One RK4 step of length h [s] in place, voltage u [V] held."""
    _deriv(x, u, R, L, Kt, Ke, B, J_m, ep, grav, t_ext, k1)
    for j in range(5):
        xt[j] = x[j] + 0.5 * h * k1[j]
    _deriv(xt, u, R, L, Kt, Ke, B, J_m, ep, grav, t_ext, k2)
    for j in range(5):
        xt[j] = x[j] + 0.5 * h * k2[j]
    _deriv(xt, u, R, L, Kt, Ke, B, J_m, ep, grav, t_ext, k3)
    for j in range(5):
        xt[j] = x[j] + h * k3[j]
    _deriv(xt, u, R, L, Kt, Ke, B, J_m, ep, grav, t_ext, k4)
    for j in range(5):
        x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit(cache=True)
def simulate_kernel(motor6, gains5, d_i, al_i, be_i, d_s, al_s, be_s, ref, load, dt, nsub, J_m,
                    ep, grav, noise, out):
    """Closed-loop drive with effects; fills out rows (T, 13) and returns the samples done.

    Column 12 is 1 in the last row written if the loop diverged; see
    :func:`twin.effects.simulator.simulate_with_effects` for the other columns.
    """
    R, L, Kt, Ke, B = motor6[0], motor6[1], motor6[2], motor6[3], motor6[4]
    kp_i, ki_i, kp_s, ki_s = gains5[0], gains5[1], gains5[2], gains5[3]
    T = ref.size
    x = np.zeros(5)
    k1 = np.zeros(5); k2 = np.zeros(5); k3 = np.zeros(5); k4 = np.zeros(5); xt = np.zeros(5)
    ys_i = np.zeros(al_i.size); ys_s = np.zeros(al_s.size)
    st_i = np.array([0.0, 0.0, 0.0, 0.5 * dt]); st_s = np.array([0.0, 0.0, 0.0, 0.5 * dt])
    pos_h = np.zeros(T); i_h = np.zeros(T); w_h = np.zeros(T); u_h = np.zeros(T)
    i_lim, u_lim = ep[EP_I_MAX], ep[EP_U_MAX]
    counts, est_a = ep[EP_ENCODER_COUNTS], ep[EP_SPEED_FILTER_ALPHA]
    d_cmd, d_meas = ep[EP_DELAY_COMMAND], ep[EP_DELAY_MEASUREMENT]
    q = 2.0 * math.pi / counts if counts > 0.0 else 0.0
    w_est = 0.0
    pos_prev = 0.0
    h = dt / nsub
    for k in range(T):
        # sensors
        p_raw = math.floor(x[2] / q) * q if q > 0.0 else x[2]
        pos_h[k] = p_raw
        i_h[k] = x[0] + noise[k]
        w_h[k] = x[1]
        p_m = _interp_hist(pos_h, k, d_meas)
        i_m = _interp_hist(i_h, k, d_meas)
        if q > 0.0 or est_a > 0.0:
            w_raw = (p_m - pos_prev) / dt if k > 0 else 0.0
            w_est = w_est + est_a * (w_raw - w_est) if est_a > 0.0 else w_raw
            w_m = w_est
        else:
            w_m = _interp_hist(w_h, k, d_meas)
        pos_prev = p_m
        # cascade: speed loop -> current reference -> current loop -> voltage command
        i_ref = fopi_step(ref[k] - w_m, kp_s, ki_s, i_lim, d_s, al_s, be_s, ys_s, st_s)
        u_cmd = fopi_step(i_ref - i_m, kp_i, ki_i, u_lim, d_i, al_i, be_i, ys_i, st_i)
        u_h[k] = u_cmd
        u_app = _interp_hist(u_h, k, d_cmd) if d_cmd > 0.0 else u_cmd
        if d_cmd > 0.0 and k - d_cmd < 0.0:
            u_app = 0.0  # nothing was commanded before t = 0
        # load torque seen by the motor (for the log)
        tm_side = motor_side_torque(x[2], x[1], ep)
        if ep[EP_TWO_MASS] > 0.0:
            t_load = tm_side + _shaft_torque(x[2] - x[4], x[1] - x[3], ep[EP_SHAFT_STIFFNESS],
                                             ep[EP_SHAFT_DAMPING], ep[EP_BACKLASH_HALF_WIDTH])
        else:
            t_load = tm_side + _load_side_torque(x[2], ep, grav, load[k])
        o = out[k]
        o[0] = w_m; o[1] = x[1]; o[2] = i_m; o[3] = x[0]; o[4] = i_ref; o[5] = u_cmd; o[6] = u_app
        o[7] = p_m; o[8] = x[2]; o[9] = t_load; o[10] = x[4]; o[11] = x[3]
        o[12] = 0.0
        for _ in range(nsub):
            _rk4(x, u_app, h, R, L, Kt, Ke, B, J_m, ep, grav, load[k], k1, k2, k3, k4, xt)
        if not (abs(x[1]) < 1e7 and abs(x[0]) < 1e7):
            o[12] = 1.0
            return k + 1
    return T
