"""Sensor models (composable like effects, not gap-report effects): encoder quantization,
current noise and the speed estimated from position."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from twin.effects.base import Effect, EffectParam
from twin.errors import ParameterError


@dataclass(frozen=True)
class EncoderQuantization(Effect):
    """Incremental encoder: measured angle = floor(theta / q) q, q = 2 pi / counts_per_rev.

    Args:
        counts_per_rev: Counts per motor revolution [-] (after quadrature), whole number.
    """

    counts_per_rev: float

    name: ClassVar[str] = "encoder_quantization"
    PARAMS: ClassVar[tuple[EffectParam, ...]] = (
        EffectParam("counts_per_rev", "1/rev", 1.0, 1e9, 1.0, 1e9, frozen=True),
    )

    def _check(self) -> None:
        if self.counts_per_rev != round(self.counts_per_rev):
            raise ParameterError(f"EncoderQuantization.counts_per_rev = {self.counts_per_rev!r} "
                                 "must be a whole number")

    @property
    def step(self) -> float:
        """Quantization step [rad]."""
        return 2 * math.pi / self.counts_per_rev

    def quantize(self, theta: np.ndarray) -> np.ndarray:
        """Measured angle [rad] of true angle(s) theta [rad]."""
        return np.floor(np.asarray(theta) / self.step) * self.step

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "EncoderQuantization":
        """A plausible instance: 4096, 16384 or 65536 counts per revolution (``scale`` unused)."""
        return cls(float(rng.choice([4096, 16384, 65536])))


@dataclass(frozen=True)
class CurrentNoise(Effect):
    """White Gaussian noise on the measured q-axis current (seeded rng in the simulation).

    Args:
        std: Standard deviation [A].
    """

    std: float

    name: ClassVar[str] = "current_noise"
    PARAMS: ClassVar[tuple[EffectParam, ...]] = (EffectParam("std", "A", 0.0, 1e3, 0.0, 1.0),)

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "CurrentNoise":
        """A plausible instance: noise 0.01-0.05 A std (times ``scale``)."""
        return cls(rng.uniform(0.01, 0.05) * scale)


@dataclass(frozen=True)
class SpeedEstimation(Effect):
    """Speed from position: backward difference + first-order low-pass.

        w_raw[k] = (p[k] - p[k-1]) / dt,
        w_est[k] = w_est[k-1] + a (w_raw[k] - w_est[k-1]),  a = 1 - exp(-2 pi f_c dt),
    p the (quantized, if EncoderQuantization is on) measured position. This estimate is
    what the speed loop sees and what is logged as speed.

    Args:
        cutoff_hz: Filter cut-off f_c [Hz].
    """

    cutoff_hz: float = 1000.0

    name: ClassVar[str] = "speed_estimation"
    PARAMS: ClassVar[tuple[EffectParam, ...]] = (EffectParam("cutoff_hz", "Hz", 0.0, 1e6, 10.0, 5e3, lo_open=True),)

    def alpha(self, dt: float) -> float:
        """Filter coefficient a [-] at sample time dt [s]."""
        return 1.0 - math.exp(-2 * math.pi * self.cutoff_hz * dt)

    def estimate(self, pos: np.ndarray, dt: float, w0: float = 0.0) -> np.ndarray:
        """Filtered backward-difference speed [rad/s] of positions ``pos[T]`` [rad]."""
        return _speed_filter(np.asarray(pos, dtype=np.float64), dt, self.alpha(dt), w0)

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "SpeedEstimation":
        """A plausible instance: cut-off 500-2000 Hz (``scale`` unused)."""
        return cls(rng.uniform(500.0, 2000.0))


@njit(cache=True)
def _speed_filter(pos, dt, a, w0):
    out = np.empty_like(pos)
    w = w0
    out[0] = w
    for k in range(1, pos.size):
        w += a * ((pos[k] - pos[k - 1]) / dt - w)
        out[k] = w
    return out
