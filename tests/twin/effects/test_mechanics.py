"""Signatures of cogging, gravity, backlash and flexibility (twin.effects.mechanics)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tests.twin.effects.loop import DT, MOTOR, run, steady
from twin import effects as fx
from twin.params import CascadeGains


def test_cogging_ripple_at_the_spatial_frequency():
    periods, amp = 36, 0.05
    r = run(np.full(20000, 30.0), [fx.Cogging(amp, periods, 0.4)])
    th = r.signals["position_true"][5000:]
    w = r.signals["speed_true"][5000:]
    # resample the speed ripple on a uniform motor-angle grid over whole turns, then FFT vs angle
    turns = int((th[-1] - th[0]) / (2 * math.pi))
    grid = th[0] + np.linspace(0.0, 2 * math.pi * turns, 4096 * turns, endpoint=False)
    ripple = np.interp(grid, th, w - w.mean())
    spec = np.abs(np.fft.rfft(ripple))
    cycles_per_rev = np.fft.rfftfreq(grid.size, d=1.0 / 4096)  # cycles per revolution
    assert cycles_per_rev[np.argmax(spec[1:]) + 1] == pytest.approx(periods, abs=1e-9)  # exact bin
    # the load torque seen by the motor is the ripple itself: amplitude from the FFT bin
    tl = np.interp(grid, th, r.signals["load_torque"][5000:])
    k = np.argmin(np.abs(cycles_per_rev - periods))
    assert 2 * np.abs(np.fft.rfft(tl))[k] / grid.size == pytest.approx(amp, rel=1e-3)  # interp error ~1e-5


def test_gravity_matches_mgr_cos():
    g = fx.Gravity(mass=12.0, radius=0.15, phase=0.3, gear_ratio=80.0)
    q = np.array([-2.0, -0.5, 0.0, 0.7, 1.9, 3.0])
    t = fx.effect_torque("gravity", g.to_vector()[None], q * 80.0, np.zeros(q.size))
    np.testing.assert_allclose(t[0], 12.0 * 9.80665 * 0.15 * np.cos(q + 0.3) / 80.0, rtol=1e-12)
    for q0 in (-1.0, 0.4, 2.5):  # hold still at several link angles: the drive supplies m g r cos / N
        gq = fx.Gravity(12.0, 0.15, 0.3, 80.0, q_offset=q0)
        r = run(np.zeros(8000), [gq])
        q_end = q0 + r.signals["position_true"][-1] / 80.0
        # the speed loop holds the axis (small drift while settling, q_end used): 1e-4 relative
        assert steady(r.signals["i_q"], 500) * MOTOR.Kt == pytest.approx(
            12.0 * 9.80665 * 0.15 * math.cos(q_end + 0.3) / 80.0, rel=1e-3, abs=1e-5)


def test_gravity_matches_mujoco_pendulum():
    mujoco = pytest.importorskip("mujoco")
    m, r, phase = 3.0, 0.4, 0.25
    xml = f"""<mujoco><option gravity="0 0 -9.80665"/><worldbody><body>
      <joint name="j" type="hinge" axis="0 -1 0"/>
      <geom type="sphere" size="0.01" mass="{m}" pos="{r * math.cos(phase)} 0 {r * math.sin(phase)}"/>
      </body></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    g = fx.Gravity(m, r, phase)
    for q in (-1.2, 0.0, 0.6, 2.0):
        data.qpos[0], data.qvel[0] = q, 0.0
        mujoco.mj_forward(model, data)
        # qfrc_bias at rest = gravity holding torque; sphere inertia has no effect at rest
        assert g.link_torque(q) == pytest.approx(data.qfrc_bias[0], rel=1e-9)


def test_backlash_dead_band_on_reversal():
    width, jl = 0.2, 1.0e-4
    t = np.arange(20000) * DT
    ref = 3.0 * np.sin(2 * math.pi * 1.0 * t)
    bl = fx.Backlash(width, jl, k_contact=2000.0, c_contact=0.02)
    # bearing friction on the load keeps it on the driving flank until the speed reverses
    r = run(ref, [bl, fx.CoulombFriction(0.05, 0.05, 0.05, side="load")])
    th_m, th_l = r.signals["position_true"], r.signals["position_load"]
    d = th_m - th_l
    ts = r.signals["load_torque"]
    # the twist spans the play: from +width/2 to -width/2 plus the contact deflection |T_s| / k
    defl = np.max(np.abs(ts)) / 2000.0
    assert np.max(d) - np.min(d) == pytest.approx(width, abs=2 * defl + 1e-3)
    # find the reversal after t = 0.5 s (motor speed crosses zero downward) and the gap crossing
    k0 = 5000 + np.argmax(r.signals["speed_true"][5000:] < 0)
    in_gap = np.abs(d[k0:]) < width / 2
    k1 = k0 + np.argmax(in_gap)
    k2 = k1 + np.argmax(~in_gap[k1 - k0:])
    motor_travel = abs(th_m[k2] - th_m[k1])
    load_travel = abs(th_l[k2] - th_l[k1])
    assert motor_travel == pytest.approx(width, rel=0.05)  # the motor crosses the whole gap ...
    assert load_travel < 0.05 * width                     # ... while the load (nearly) stands still
    assert np.all(np.abs(ts[k1 + 1:k2]) < 1e-12)           # and no torque is transmitted in the gap


def test_flexibility_resonance():
    k, jl = 10.0, 1.0e-4
    fl = fx.Flexibility(stiffness=k, damping=0.0, J_load=jl)
    expected = fl.resonance(MOTOR.J)  # sqrt(k (1/J_m + 1/J_l)) [rad/s]
    # speed loop off, the current loop holds i = 0; back-EMF off (Ke ~ 0) so that the
    # imperfect current loop does not couple into the mechanics: the two masses swing freely
    gains = CascadeGains.from_list([17.5, 4500.0, 0.0, 0.0], "pi")
    motor = dataclasses.replace(MOTOR, Ke=1e-9)
    T = 40000
    load = np.zeros(T)
    load[100:110] = 0.5  # 1 ms torque pulse on the load
    r = run(np.zeros(T), [fl], gains=gains, load=load, motor=motor)
    twist = (r.signals["position_true"] - r.signals["position_load"])[200:2200]  # 0.2 s ring-down
    twist = twist - np.polyval(np.polyfit(np.arange(twist.size), twist, 1), np.arange(twist.size))
    spec = np.abs(np.fft.rfft(twist, 64 * twist.size))  # zero padding: bin 0.08 rad/s
    f = np.fft.rfftfreq(64 * twist.size, DT) * 2 * math.pi
    peak = f[np.argmax(spec)]
    # 0.5 %: B = 1e-4 N m s/rad barely detunes it; the FFT bin is 0.08 rad/s; RK4 is exact here to 1e-6
    assert peak == pytest.approx(expected, rel=0.005)
