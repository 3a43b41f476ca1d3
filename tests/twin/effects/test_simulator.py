"""The forward simulation with effects (twin.effects.simulator, .kernels)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.twin.effects.loop import DT, GAINS, MOTOR, run
from twin import effects as fx
from twin.effects import kernels
from twin.errors import UnstableError
from twin.params import CascadeGains, MotorParams
from twin.plants import Plant


def test_no_effects_equals_the_batched_kernel():
    from twin.kernel import closed_loop_batch

    ref = np.full(4000, 40.0)
    r = run(ref)
    for gains in (GAINS, CascadeGains.from_list([3.5, 900.0, 0.9, 0.04, 1.0, 1.1], "fopi")):
        r = run(ref, gains=gains)
        b = closed_loop_batch(Plant.from_motor(MOTOR).coeffs(), gains.to_vector6(), ref, DT)
        # RK4 (h = 1e-4 s, |lambda| h <= 0.26) vs the kernel's exact ZOH: local error ~ (lambda h)^5/120;
        # 1e-5 rad/s on a 40 rad/s step (2.5e-7 relative) leaves room for accumulation.
        assert np.max(np.abs(r.signals["speed"] - b.speed[0])) < 1e-5
        assert np.max(np.abs(r.signals["i_q"] - b.i_q[0])) < 1e-5  # [A], same argument


def test_divergence_is_reported():
    bad = CascadeGains.from_list([3.5, 900.0, 50.0, 1e5], "pi")
    with pytest.raises(UnstableError, match="diverged"):
        run(np.full(3000, 40.0), gains=bad, motor=MotorParams(0.9, 3.5e-3, 0.58, 0.387, 2.4e-4, 1e-4))


def test_named_slots_cover_the_packed_vector():
    slots = {n: v for n, v in vars(kernels).items() if n.startswith("EP_") and n != "EP_SIZE"}
    assert sorted(slots.values()) == list(range(kernels.EP_SIZE))  # one name per slot, no gap
    assert sorted(fx.EFFECT_SLOTS.values()) == list(range(kernels.EP_SIZE))
    effects = [fx.Delay(3 * DT, 2 * DT), fx.Backlash(0.1, 1e-4, 500.0, 0.01),
               fx.CoulombFriction(0.2, 0.1, side="load"), fx.Saturation(50.0, 3.0)]
    setup = fx.pack_effects(MOTOR, effects, DT)
    ep = setup.ep
    assert ep.shape == (kernels.EP_SIZE,)
    assert ep[kernels.EP_DELAY_COMMAND] == pytest.approx(3.0) and ep[kernels.EP_DELAY_MEASUREMENT] == pytest.approx(2.0)
    assert ep[kernels.EP_TWO_MASS] == 1.0 and ep[kernels.EP_J_LOAD] == 1e-4
    assert ep[kernels.EP_SHAFT_STIFFNESS] == 500.0 and ep[kernels.EP_SHAFT_DAMPING] == 0.01
    assert ep[kernels.EP_BACKLASH_HALF_WIDTH] == 0.05
    assert ep[kernels.EP_COULOMB_TAU_POS] == 0.2 and ep[kernels.EP_COULOMB_ON_LOAD] == 1.0
    assert ep[kernels.EP_U_MAX] == min(MOTOR.u_max, 50.0) and ep[kernels.EP_I_MAX] == min(MOTOR.i_max, 3.0)
    assert setup.J_m == MOTOR.J - 1e-4
