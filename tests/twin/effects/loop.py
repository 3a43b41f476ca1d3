"""The closed loop the effect tests run: the ER20C axis-4 drive at 10 kHz under PI-PI.

Every forward test runs the real closed loop (simulate_with_effects) and checks the
physical signature the effect must leave.
"""

from __future__ import annotations

import numpy as np

from twin import effects as fx
from twin.params import CascadeGains
from twin.plants import ER20C_AXIS4

DT = 1e-4
MOTOR = ER20C_AXIS4
# current loop ~1000 rad/s (kp = L wc, ki = R wc), speed loop ~170 rad/s
GAINS = CascadeGains.from_list([3.5, 900.0, 0.04, 1.0], "pi")


def run(ref, effects=(), *, gains=GAINS, motor=MOTOR, rng=None, load=None):
    """simulate_with_effects of the test drive on speed reference ``ref`` [rad/s]."""
    return fx.simulate_with_effects(motor, gains, np.asarray(ref, float), DT, effects, rng=rng, load=load)


def steady(x, n=2000):
    """Mean of the last ``n`` samples."""
    return float(np.mean(x[-n:]))
