"""The stand-in as a secure OPC UA server (asyncua): its state to read and subscribe, gains only via ApplyGains.

Address space (namespace ``urn:servotwin:standin``), under ``Objects/StandIn``:

* ``Axis1`` .. ``Axis6``: ``Position`` [rad] (link side, the MuJoCo joint);
* ``Axis4`` also (motor side, SI, the drive of the stand-in): ``Speed`` [rad/s] (drive
  estimate), ``SpeedReference`` [rad/s], ``MotorPosition`` [rad] (encoder), ``IQ`` [A]
  (measured), ``IQReference`` [A], ``UQ`` [V], ``SimTime`` [s]; the running gains
  ``KpI`` [V/A], ``KiI`` [V/(A s^lambda)], ``LambdaI``, ``KpS`` [A/(rad/s)], ``KiS``
  [A/(rad/s s^lambda)], ``LambdaS``, ``GainsKind`` (``pi``/``fopi``),
  ``ParameterSetId`` (the id of the applied update, 0 = commissioning gains);
  ``ControllerState`` (``starting``/``running``/``stopped``), ``Cycle`` (the motion cycle
  that runs), ``LastUpdateStatus`` (text). All variables are read-only.
* Method ``Axis4.ApplyGains(ParameterSetId: Int64, Gains: Double[]) -> Status: String``:
  ``Gains`` in the project's order, current loop first (4 numbers for PI:
  kp_i, ki_i, kp_s, ki_s; 6 for FOPI: kp_i, ki_i, lambda_i, kp_s, ki_s, lambda_s). The
  call is checked at once against :class:`GainLimits`: refused -> status
  ``BadOutOfRange`` (``BadInvalidArgument`` for a malformed call), a
  ``GainsRefusedEventType`` event, nothing changes; accepted -> ``Good``, status text
  "accepted", and the stand-in applies the newest accepted call at its next cycle
  boundary (axis 4 at rest), then the variables show it and a ``GainsAppliedEventType``
  event is emitted (events on ``Axis4``: ``ParameterSetId``, ``Cycle``, ``Reason``).
  The stand-in also records ``update_applied`` / ``update_refused`` in the store.

Security: endpoints Basic256Sha256 Sign and SignAndEncrypt only; with
``insecure_read_only`` a None endpoint is added and the method is never created. With a
users file (:mod:`twin.opcua_users`) only username/password sessions are accepted
(anonymous refused), readers cannot Call; without one, the server is read-only (no
method, anonymous readers). Client certificates must be in the trust list
(:mod:`twin.opcua_pki`). The asyncua server runs in its own thread and event loop; the
stand-in (another thread) calls :meth:`StandinServer.publish`, :meth:`take_pending`,
:meth:`applied` and :meth:`set_state`, all thread-safe.
"""

from __future__ import annotations

import asyncio
import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from twin.errors import ParameterError
from twin.params import CascadeGains

NAMESPACE = "urn:servotwin:standin"
#: published sample channel -> Axis4 variable
CHANNELS = {"t": "SimTime", "vel": "Speed", "vel_ref": "SpeedReference", "pos": "MotorPosition", "i_q": "IQ",
            "i_q_ref": "IQReference", "u_q": "UQ"}
GAIN_VARS = {"kp_i": "KpI", "ki_i": "KiI", "lambda_i": "LambdaI", "kp_s": "KpS", "ki_s": "KiS",
             "lambda_s": "LambdaS"}
#: variables that are not Double
VARIANT_TYPES = {"GainsKind": "String", "ControllerState": "String", "LastUpdateStatus": "String",
                 "ParameterSetId": "Int64", "Cycle": "Int32"}


@dataclass(frozen=True)
class GainLimits:
    """The ranges ApplyGains accepts (the drive's parameter limits; SI, closed intervals).

    Defaults: kp_i 0.1..100 V/A, ki_i 1..1e5 V/(A s), kp_s 1e-4..1 A/(rad/s), ki_s
    1e-3..100 A/(rad/s s), lambda 0.5..1.5 (the tuning's lambda range). The stand-in's
    commissioning gains (7, 1800, 0.015, 0.6) lie well inside.
    """

    kp_i: tuple = (0.1, 100.0)
    ki_i: tuple = (1.0, 1e5)
    kp_s: tuple = (1e-4, 1.0)
    ki_s: tuple = (1e-3, 100.0)
    lam: tuple = (0.5, 1.5)

    def problem(self, g: CascadeGains) -> str | None:
        """None if ``g`` is within the limits, else what is outside (one line)."""
        d = g.as_dict()
        d.setdefault("lambda_i", 1.0)
        d.setdefault("lambda_s", 1.0)
        for name, v in d.items():
            lo, hi = self.lam if name.startswith("lambda") else getattr(self, name)
            if not (math.isfinite(v) and lo <= v <= hi):
                return f"{name} = {v:g} outside the drive's limits [{lo:g}, {hi:g}]"
        return None


def parse_gains(values) -> CascadeGains:
    """CascadeGains from the ApplyGains array (4 numbers: PI, 6: FOPI). Raises ParameterError."""
    vals = [float(v) for v in (values or [])]
    kind = {4: "pi", 6: "fopi"}.get(len(vals))
    if kind is None:
        raise ParameterError(f"Gains needs 4 (PI: kp_i, ki_i, kp_s, ki_s) or 6 (FOPI: kp_i, ki_i, lambda_i, kp_s, "
                             f"ki_s, lambda_s) numbers, got {len(vals)}")
    return CascadeGains.from_list(vals, kind)


@dataclass
class Pending:
    """An accepted ApplyGains call waiting for the cycle boundary."""

    param_id: int
    gains: CascadeGains


class StandinServer:
    """The stand-in's OPC UA server (module docstring), in a background thread.

    Args:
        url: Endpoint, e.g. ``opc.tcp://127.0.0.1:4840/servotwin``.
        pki: PKI folder (:mod:`twin.opcua_pki`); server certificate created on first start.
        users: Users file (TOML, :mod:`twin.opcua_users`); None = read-only server.
        insecure_read_only: Also offer a None endpoint (then no ApplyGains at all).
        limits: What ApplyGains accepts.
        gains: The running (commissioning) gains shown at the start.
        log: ``log(line)`` for progress lines.
    """

    def __init__(self, url: str, pki: Path, users: Path | None = None, *, insecure_read_only: bool = False,
                 limits: GainLimits | None = None, gains: CascadeGains | None = None,
                 log: Callable[[str], None] | None = None) -> None:
        from twin.opcua_users import read_users

        if not url.startswith("opc.tcp://"):
            raise ParameterError(f"--opcua {url!r} must be an opc.tcp:// URL, e.g. opc.tcp://127.0.0.1:4840/servotwin")
        self.url = url
        self.pki = Path(pki)
        self.users = read_users(users) if users is not None else None
        self.insecure = bool(insecure_read_only)
        self.limits = limits or GainLimits()
        self.log = log or (lambda line: None)
        self.method_enabled = self.users is not None and not self.insecure
        self._gains0 = gains
        self._lock = threading.Lock()
        self._pending: Pending | None = None
        self._refused: list[dict] = []
        self._latest: dict | None = None
        self._flush_scheduled = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stopped: asyncio.Event | None = None
        self._error: BaseException | None = None
        self.nodes: dict[str, object] = {}

    # -- lifecycle ----------------------------------------------------------------------
    def start(self, timeout_s: float = 30.0) -> "StandinServer":
        """Start serving (returns once the endpoint listens). Raises ParameterError on failure."""
        from twin.opcua_pki import ensure_server_pki

        self.paths = ensure_server_pki(self.pki)
        self._thread = threading.Thread(target=self._thread_main, name="opcua-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise ParameterError(f"OPC UA server on {self.url} did not start within {timeout_s:g} s")
        if self._error is not None:
            raise ParameterError(f"OPC UA server on {self.url} failed to start: {self._error}; "
                                 "is the port free and the host address local?") from None
        return self

    def stop(self) -> None:
        """Set ControllerState = stopped, stop the server and its thread."""
        if self._loop is None or self._stopped is None:
            return
        try:
            self._call(self._write({"ControllerState": "stopped"}), 5.0)
        except Exception:  # noqa: BLE001 - stopping must not fail on a broken loop
            pass
        self._loop.call_soon_threadsafe(self._stopped.set)
        if self._thread is not None:
            self._thread.join(10.0)

    def _thread_main(self) -> None:
        self._loop = asyncio.new_event_loop()
        try:
            self._loop.run_until_complete(self._serve())
        except BaseException as exc:  # noqa: BLE001 - reported to start()
            self._error = exc
            self._ready.set()
        finally:
            self._loop.close()

    def _call(self, coro, timeout_s: float = 10.0):
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result(timeout_s)

    # -- the server ---------------------------------------------------------------------
    async def _serve(self) -> None:
        from asyncua import Server, ua

        from twin.opcua_pki import SERVER_URI, trust_list_validator
        from twin.opcua_users import anonymous_reader_manager, role_ruleset, user_manager

        um = user_manager(self.users) if self.users is not None else anonymous_reader_manager()
        server = Server(user_manager=um)
        await server.init()
        server.set_endpoint(self.url)
        server.set_server_name("servotwin stand-in")
        await server.set_application_uri(SERVER_URI)
        await server.load_certificate(str(self.paths["cert"]))
        await server.load_private_key(str(self.paths["key"]))
        policies = [ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt, ua.SecurityPolicyType.Basic256Sha256_Sign]
        if self.insecure:
            policies.append(ua.SecurityPolicyType.NoSecurity)
        server.set_security_policy(policies, permission_ruleset=role_ruleset())
        tokens = [ua.UserNameIdentityToken] if self.users is not None else [ua.AnonymousIdentityToken]
        if self.insecure and ua.AnonymousIdentityToken not in tokens:
            tokens.append(ua.AnonymousIdentityToken)
        server.set_identity_tokens(tokens)
        server.set_certificate_validator(trust_list_validator(self.paths["trusted"]))
        idx = await server.register_namespace(NAMESPACE)
        root = await server.nodes.objects.add_object(idx, "StandIn")
        for j in range(1, 7):
            ax = await root.add_object(idx, f"Axis{j}")
            self.nodes[f"q{j}"] = await ax.add_variable(idx, "Position", 0.0, ua.VariantType.Double)
            if j == 4:
                axis4 = ax
        for var in CHANNELS.values():
            self.nodes[var] = await axis4.add_variable(idx, var, 0.0, ua.VariantType.Double)
        g0 = self._gains0.as_dict() if self._gains0 is not None else {}
        for key, var in GAIN_VARS.items():
            self.nodes[var] = await axis4.add_variable(idx, var, float(g0.get(key, 1.0 if "lambda" in key else 0.0)),
                                                       ua.VariantType.Double)
        kind = self._gains0.kind if self._gains0 is not None else "pi"
        for var, val, vt in (("GainsKind", kind, ua.VariantType.String),
                             ("ParameterSetId", 0, ua.VariantType.Int64),
                             ("ControllerState", "starting", ua.VariantType.String),
                             ("Cycle", 0, ua.VariantType.Int32),
                             ("LastUpdateStatus", "commissioning gains", ua.VariantType.String)):
            self.nodes[var] = await axis4.add_variable(idx, var, val, vt)
        props = [("ParameterSetId", ua.VariantType.Int64), ("Cycle", ua.VariantType.Int32),
                 ("Reason", ua.VariantType.String)]
        applied_t = await server.create_custom_event_type(idx, "GainsAppliedEventType", ua.ObjectIds.BaseEventType,
                                                          props)
        refused_t = await server.create_custom_event_type(idx, "GainsRefusedEventType", ua.ObjectIds.BaseEventType,
                                                          props)
        self._ev_applied = await server.get_event_generator(applied_t, axis4)
        self._ev_refused = await server.get_event_generator(refused_t, axis4)
        if self.method_enabled:
            pid_arg = ua.Argument(Name="ParameterSetId", DataType=ua.NodeId(ua.ObjectIds.Int64), ValueRank=-1)
            g_arg = ua.Argument(Name="Gains", DataType=ua.NodeId(ua.ObjectIds.Double), ValueRank=1,
                                ArrayDimensions=[0])
            st_arg = ua.Argument(Name="Status", DataType=ua.NodeId(ua.ObjectIds.String), ValueRank=-1)
            self.nodes["ApplyGains"] = await axis4.add_method(idx, "ApplyGains", self._apply_gains, [pid_arg, g_arg],
                                                              [st_arg])
        self.nodes["Axis4"] = axis4
        self._server = server
        self._stopped = asyncio.Event()
        async with server:
            self._ready.set()
            mode = "read-only" if not self.method_enabled else f"{len(self.users)} user(s), ApplyGains for operators"
            self.log(f"stand-in: OPC UA server on {self.url} (Basic256Sha256 Sign + SignAndEncrypt"
                     f"{' + None (insecure, read-only)' if self.insecure else ''}; {mode}; trust list "
                     f"{self.paths['trusted']})")
            await self._stopped.wait()

    async def _write(self, values: dict) -> None:
        from asyncua import ua

        for var, v in values.items():
            vt = getattr(ua.VariantType, VARIANT_TYPES.get(var, "Double"))
            v = float(v) if vt == ua.VariantType.Double else v
            await self._server.write_attribute_value(self.nodes[var].nodeid, ua.DataValue(ua.Variant(v, vt)))

    async def _apply_gains(self, parent, pid, gains):
        """The ApplyGains method (server thread): check, queue the newest accepted call, or refuse."""
        from asyncua import ua

        pid_v = int(pid.Value) if hasattr(pid, "Value") else int(pid)
        raw = gains.Value if hasattr(gains, "Value") else gains
        try:
            g = parse_gains(raw)
            problem = self.limits.problem(g)
            code = ua.StatusCodes.BadOutOfRange
        except (ParameterError, TypeError, ValueError) as exc:
            problem, code = str(exc), ua.StatusCodes.BadInvalidArgument
        if problem is not None:
            status = f"refused: {problem}"
            with self._lock:
                self._refused.append({"param_id": pid_v, "error": problem})
            await self._write({"LastUpdateStatus": f"parameter set {pid_v} {status}"})
            await self._event(self._ev_refused, pid_v, -1, problem, f"ApplyGains {pid_v} {status}")
            self.log(f"stand-in: ApplyGains {pid_v} {status}")
            res = ua.CallMethodResult()
            res.StatusCode = ua.StatusCode(code)
            res.OutputArguments = [ua.Variant(status, ua.VariantType.String)]
            return res
        with self._lock:
            self._pending = Pending(pid_v, g)
        status = "accepted: applied at the next cycle boundary"
        await self._write({"LastUpdateStatus": f"parameter set {pid_v} {status}"})
        self.log(f"stand-in: ApplyGains {pid_v} {status}")
        return [ua.Variant(status, ua.VariantType.String)]

    async def _event(self, gen, pid: int, cycle: int, reason: str, message: str) -> None:
        from asyncua import ua

        gen.event.ParameterSetId = ua.Variant(int(pid), ua.VariantType.Int64)
        gen.event.Cycle = ua.Variant(int(cycle), ua.VariantType.Int32)
        gen.event.Reason = ua.Variant(reason, ua.VariantType.String)
        await gen.trigger(message=message)

    # -- the stand-in's side (any thread) -----------------------------------------------
    def publish(self, sample: dict) -> None:
        """Show the newest sample (``t, vel, vel_ref, pos, i_q, i_q_ref, u_q, q1..q6``); never blocks.

        Calls coalesce: the server thread writes the newest values once per turn of its loop.
        """
        with self._lock:
            self._latest = sample
            if self._flush_scheduled or self._loop is None:
                return
            self._flush_scheduled = True
        self._loop.call_soon_threadsafe(lambda: self._loop.create_task(self._flush()))

    async def _flush(self) -> None:
        with self._lock:
            sample, self._latest, self._flush_scheduled = self._latest, None, False
        if sample:
            await self._write({CHANNELS.get(k, k): v for k, v in sample.items() if k in CHANNELS or k in self.nodes})

    def set_state(self, state: str, cycle: int) -> None:
        """ControllerState and Cycle (waits for the write)."""
        self._call(self._write({"ControllerState": state, "Cycle": int(cycle)}))

    def take_pending(self) -> tuple[Pending | None, list[dict]]:
        """At a cycle boundary: (the newest accepted call or None, the refusals since the last boundary)."""
        with self._lock:
            p, self._pending = self._pending, None
            refused, self._refused = self._refused, []
        return p, refused

    def applied(self, p: Pending, cycle: int) -> None:
        """The stand-in applied ``p`` at the boundary before ``cycle``: variables + GainsApplied event."""
        d = p.gains.as_dict()
        values = {var: float(d.get(key, 1.0)) for key, var in GAIN_VARS.items()}
        values.update(GainsKind=p.gains.kind, ParameterSetId=int(p.param_id),
                      LastUpdateStatus=f"parameter set {p.param_id} applied at cycle {cycle}")

        async def go():
            await self._write(values)
            await self._event(self._ev_applied, p.param_id, cycle, "applied at the cycle boundary",
                              f"ApplyGains {p.param_id} applied at cycle {cycle}")

        self._call(go())


__all__ = ["StandinServer", "GainLimits", "Pending", "parse_gains", "NAMESPACE", "CHANNELS", "GAIN_VARS"]
