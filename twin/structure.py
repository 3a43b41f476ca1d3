"""The drive's declared structure: what a real drive runs beyond the textbook cascade.

An axis log may declare, in ``controller.structure`` and ``controller.u_max``
(``../shared/spec/axis-log.md``, section "The drive's structure"), how its loop differs
from the textbook cascade. :class:`DriveStructure` is that declaration as a value; the
kernel (:mod:`twin.kernel`) runs it from the small float64 vector of
:meth:`DriveStructure.vector` (named slots ``S_*``). Every field absent (None) is the
textbook cascade, and the kernel's answers on it are bit for bit those without a structure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from twin.errors import ParameterError

SPEED_METHODS = ("measured", "difference", "filtered_difference")
STRUCTURE_KEYS = ("bemf_feedforward", "speed_estimate", "speed_loop_dt", "voltage_delay_s",
                  "current_integrator_limit_v")
SPEED_ESTIMATE_KEYS = ("method", "encoder_counts", "lowpass_hz")
_PREFIX = "controller.structure"

# kernel slots of the structure vector (float64[N_STRUCT])
S_FF_KE = 0        # back-EMF feed-forward gain [V s/rad] (0 = off, NaN = the plant's own ke)
S_EST_METHOD = 1   # 0 measured, 1 difference, 2 filtered_difference
S_EST_COUNTS = 2   # encoder counts per revolution (0 = no quantization)
S_EST_LOWPASS = 3  # low-pass corner [Hz] (filtered_difference)
S_SPEED_DIV = 4    # speed loop every k-th current-loop step (k >= 1)
S_DELAY = 5        # voltage delay [whole current-loop samples]
S_I_INT_LIMIT = 6  # clamp of the current integrator's contribution [V] (inf = none)
S_U_MAX = 7        # inverter limit on the applied voltage [V] (inf = none)
N_STRUCT = 8
TEXTBOOK = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0, math.inf, math.inf])
"""The textbook cascade's structure vector (what the kernel runs by default)."""


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _bad(key: str, value, what: str):
    raise ParameterError(f"{_PREFIX}.{key} = {value!r} is invalid; it must be {what}")


@dataclass(frozen=True)
class DriveStructure:
    """A drive's declared loop structure (every field None = the textbook default).

    Attributes:
        bemf_feedforward: The current loop adds ke x (speed estimate) to its PI output.
        speed_method: ``measured`` | ``difference`` | ``filtered_difference`` (None = measured).
        encoder_counts: Encoder counts per motor revolution (quantization of the position) [-].
        lowpass_hz: First-order low-pass corner of ``filtered_difference`` [Hz], below the
            Nyquist frequency 1 / (2 dt) of the current loop.
        speed_loop_dt: Speed-loop sample time, a whole multiple of ``dt`` [s].
        voltage_delay_s: Delay between the logged ``u_q`` and the applied voltage [s] (>= 0).
        current_integrator_limit_v: Clamp of the current integrator's contribution [V] (> 0).
        u_max: Inverter limit on the applied q voltage [V] (> 0); ``u_q`` is logged before it.
        dt: Current-loop sample time the structure is checked against [s] (None: unchecked).
    """

    bemf_feedforward: bool | None = None
    speed_method: str | None = None
    encoder_counts: int | None = None
    lowpass_hz: float | None = None
    speed_loop_dt: float | None = None
    voltage_delay_s: float | None = None
    current_integrator_limit_v: float | None = None
    u_max: float | None = None
    dt: float | None = None

    def __post_init__(self) -> None:
        if self.bemf_feedforward is not None and not isinstance(self.bemf_feedforward, bool):
            _bad("bemf_feedforward", self.bemf_feedforward, "true or false")
        m = self.speed_method
        if m is not None and m not in SPEED_METHODS:
            _bad("speed_estimate.method", m, "one of " + ", ".join(repr(s) for s in SPEED_METHODS))
        c = self.encoder_counts
        if c is not None and (not isinstance(c, int) or isinstance(c, bool) or c < 1):
            _bad("speed_estimate.encoder_counts", c, "a whole number >= 1 [counts per revolution]")
        dt = self.dt
        if dt is not None and not (_num(dt) and dt > 0):
            raise ParameterError(f"controller.dt = {dt!r} is invalid; it must be a positive number [s]")
        f = self.lowpass_hz
        if m == "filtered_difference" and f is None:
            _bad("speed_estimate.lowpass_hz", f, "given (a number in (0, Nyquist) [Hz]) for "
                 "method 'filtered_difference'")
        if f is not None:
            if m != "filtered_difference":
                _bad("speed_estimate.lowpass_hz", f, "absent unless method is 'filtered_difference' "
                     f"(method is {m or 'measured'!r})")
            nyq = math.inf if dt is None else 0.5 / dt
            if not (_num(f) and 0 < f < nyq):
                _bad("speed_estimate.lowpass_hz", f, f"a number in (0, {nyq:g}) [Hz] (below the Nyquist "
                     "frequency 1/(2 dt) of the current loop)")
        s = self.speed_loop_dt
        if s is not None:
            if not (_num(s) and s > 0):
                _bad("speed_loop_dt", s, "a positive number [s]")
            if dt is not None:
                k = s / dt
                if round(k) < 1 or abs(k - round(k)) > 1e-6 * k:
                    _bad("speed_loop_dt", s, f"a whole multiple >= 1 of controller.dt = {dt:g} s "
                         f"(it is {k:.6g} dt)")
        d = self.voltage_delay_s
        if d is not None and not (_num(d) and d >= 0):
            _bad("voltage_delay_s", d, "a number >= 0 [s]")
        lim = self.current_integrator_limit_v
        if lim is not None and not (_num(lim) and lim > 0):
            _bad("current_integrator_limit_v", lim, "a positive number [V]")
        u = self.u_max
        if u is not None and not (_num(u) and u > 0):
            raise ParameterError(f"controller.u_max = {u!r} is invalid; it must be a positive number [V]")

    @property
    def is_textbook(self) -> bool:
        """True when nothing beyond the textbook cascade is declared."""
        return np.array_equal(self.vector(self.dt or 1.0), TEXTBOOK)

    @classmethod
    def from_meta(cls, controller: Mapping[str, Any] | None, dt: float | None = None) -> "DriveStructure":
        """Read ``controller.structure`` and ``controller.u_max`` of an axis log's metadata.

        Args:
            controller: The log's ``controller`` object (or None: the textbook structure).
            dt: Current-loop sample time [s] (default ``controller.dt``; else the log's dt).

        Raises:
            ParameterError: an unknown key (naming it and listing the valid ones) or a value
                out of range (naming the key, the value and the range).
        """
        ctl = dict(controller or {})
        if dt is None and _num(ctl.get("dt")):
            dt = float(ctl["dt"])
        st = ctl.get("structure")
        if st is None:
            st = {}
        if not isinstance(st, Mapping):
            raise ParameterError(f"{_PREFIX} = {st!r} is invalid; it must be an object with keys "
                                 + ", ".join(STRUCTURE_KEYS))
        unknown = [k for k in st if k not in STRUCTURE_KEYS]
        if unknown:
            raise ParameterError(f"{_PREFIX}.{unknown[0]}: unknown key; valid keys: " + ", ".join(STRUCTURE_KEYS))
        se = st.get("speed_estimate")
        if se is None:
            se = {}
        if not isinstance(se, Mapping):
            raise ParameterError(f"{_PREFIX}.speed_estimate = {se!r} is invalid; it must be an object with "
                                 "keys " + ", ".join(SPEED_ESTIMATE_KEYS))
        unknown = [k for k in se if k not in SPEED_ESTIMATE_KEYS]
        if unknown:
            raise ParameterError(f"{_PREFIX}.speed_estimate.{unknown[0]}: unknown key; valid keys: "
                                 + ", ".join(SPEED_ESTIMATE_KEYS))
        lowpass = se.get("lowpass_hz")
        return cls(bemf_feedforward=st.get("bemf_feedforward"), speed_method=se.get("method"),
                   encoder_counts=se.get("encoder_counts"), lowpass_hz=lowpass,
                   speed_loop_dt=st.get("speed_loop_dt"), voltage_delay_s=st.get("voltage_delay_s"),
                   current_integrator_limit_v=st.get("current_integrator_limit_v"),
                   u_max=ctl.get("u_max"), dt=dt)

    def as_meta(self) -> dict:
        """The ``controller`` keys of this structure: ``u_max`` and ``structure`` (present keys only)."""
        st: dict[str, Any] = {}
        if self.bemf_feedforward is not None:
            st["bemf_feedforward"] = self.bemf_feedforward
        se = {k: v for k, v in (("method", self.speed_method), ("encoder_counts", self.encoder_counts),
                                ("lowpass_hz", self.lowpass_hz)) if v is not None}
        if se:
            st["speed_estimate"] = se
        for key in ("speed_loop_dt", "voltage_delay_s", "current_integrator_limit_v"):
            if getattr(self, key) is not None:
                st[key] = getattr(self, key)
        out: dict[str, Any] = {}
        if self.u_max is not None:
            out["u_max"] = self.u_max
        if st:
            out["structure"] = st
        return out

    def vector(self, dt: float | None = None, ke: float | None = None) -> np.ndarray:
        """The kernel's structure vector float64[N_STRUCT] (slots ``S_*``).

        Args:
            dt: Current-loop (kernel) period [s]; default the structure's ``dt``.
            ke: Back-EMF constant the drive's feed-forward uses [V s/rad]; None = the
                simulated plant's own (ideal) ke.

        The voltage delay becomes round(voltage_delay_s / dt) whole samples (a fractional
        part is rounded to the nearest sample, halves up, see :mod:`twin.kernel`).
        """
        dt = self.dt if dt is None else dt
        v = TEXTBOOK.copy()
        if self.bemf_feedforward:
            v[S_FF_KE] = math.nan if ke is None else float(ke)
        if self.speed_method is not None:
            v[S_EST_METHOD] = float(SPEED_METHODS.index(self.speed_method))
        if self.encoder_counts is not None:
            v[S_EST_COUNTS] = float(self.encoder_counts)
        if self.lowpass_hz is not None:
            v[S_EST_LOWPASS] = float(self.lowpass_hz)
        if dt is None and (self.speed_loop_dt is not None or self.voltage_delay_s):
            raise ParameterError("DriveStructure.vector needs the current-loop dt [s]")
        if self.speed_loop_dt is not None:
            v[S_SPEED_DIV] = float(max(1, round(self.speed_loop_dt / dt)))
        if self.voltage_delay_s:
            v[S_DELAY] = float(math.floor(self.voltage_delay_s / dt + 0.5 + 1e-9))
        if self.current_integrator_limit_v is not None:
            v[S_I_INT_LIMIT] = float(self.current_integrator_limit_v)
        if self.u_max is not None:
            v[S_U_MAX] = float(self.u_max)
        return v


TEXTBOOK_STRUCTURE = DriveStructure()

__all__ = ["DriveStructure", "TEXTBOOK", "TEXTBOOK_STRUCTURE", "SPEED_METHODS", "STRUCTURE_KEYS",
           "SPEED_ESTIMATE_KEYS", "N_STRUCT", "S_FF_KE", "S_EST_METHOD", "S_EST_COUNTS", "S_EST_LOWPASS",
           "S_SPEED_DIV", "S_DELAY", "S_I_INT_LIMIT", "S_U_MAX"]
