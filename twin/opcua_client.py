"""The twin's OPC UA client to a machine (or the stand-in's server, :mod:`twin.opcua_server`).

:class:`OpcuaLink` opens a Basic256Sha256 SignAndEncrypt (or Sign) session with a client
certificate + key and a username/password, reads and subscribes to the slow state of
``Objects/StandIn/Axis4`` (running gains, controller state, cycle, ...; publishing
interval ``publishing_ms``) and its GainsApplied / GainsRefused events, and calls
``ApplyGains``, the only thing it ever writes. The asyncua client runs in its own thread
and event loop; every public method is synchronous and thread-safe.

OPC UA publishing intervals are tens of milliseconds: servo-rate samples (1 kHz and
more) never come through this link; they come through the store or a trace file.
"""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path
from typing import Callable

from twin.errors import TwinError
from twin.params import CascadeGains

NAMESPACE = "urn:servotwin:standin"


class OpcuaError(TwinError):
    """The OPC UA link failed: refused (certificate, user, role), unreachable, timed out."""


def _reason(exc: BaseException) -> str:
    name = type(exc).__name__
    return f"{name}: {exc}" if str(exc) and str(exc) != name else name


class OpcuaLink:
    """A synchronous OPC UA session to the stand-in's server (module docstring).

    Args:
        url: ``opc.tcp://host:port/path``.
        cert, key: Client certificate (DER/PEM, its URI becomes the application URI) and key (PEM).
        user, password: Username and password (None: anonymous, which a server with users refuses).
        server_cert: The server certificate to pin (DER); None: take it from the endpoint list.
        mode: ``"SignAndEncrypt"`` (default) or ``"Sign"``.
        timeout_s: Connect / request timeout [s].
    """

    def __init__(self, url: str, *, cert: Path, key: Path, user: str | None = None, password: str | None = None,
                 server_cert: Path | None = None, mode: str = "SignAndEncrypt", timeout_s: float = 10.0) -> None:
        from twin.errors import ParameterError

        if not str(url).startswith("opc.tcp://"):
            raise ParameterError(f"--source {url!r} must be an opc.tcp:// URL")
        for opt, p in (("--cert", cert), ("--key", key), ("--server-cert", server_cert)):
            if p is not None and not Path(p).is_file():
                raise ParameterError(f"{opt} {p} is not a file; give the path of the certificate / key")
        if mode not in ("SignAndEncrypt", "Sign"):
            raise ParameterError(f"mode {mode!r}; valid options: SignAndEncrypt, Sign")
        self.url, self.cert, self.key = url, Path(cert), Path(key)
        self.user, self.password, self.server_cert, self.mode = user, password, server_cert, mode
        self.timeout_s = float(timeout_s)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self.nodes: dict[str, object] = {}

    # -- lifecycle ----------------------------------------------------------------------
    def connect(self) -> "OpcuaLink":
        """Open the session. Raises OpcuaError with the server's reason when refused.

        asyncua's own log (tracebacks of a closed connection, revised intervals) is muted
        to CRITICAL unless the application configured the ``asyncua`` logger: the link
        reports failures itself, as OpcuaError / refused calls.
        """
        import logging

        lg = logging.getLogger("asyncua")
        if lg.level == logging.NOTSET:
            lg.setLevel(logging.CRITICAL)
        ready = threading.Event()
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._run_loop, args=(ready,), name="opcua-client", daemon=True)
        self._thread.start()
        ready.wait()
        try:
            self._call(self._connect(), self.timeout_s + 5.0)
        except OpcuaError as exc:
            self._stop_loop()
            raise OpcuaError(f"{exc} (cannot open the session: check that the server runs there, that its trust "
                             "list holds --cert, and the user and password)") from None
        except BaseException:
            self._stop_loop()
            raise
        return self

    def _run_loop(self, ready: threading.Event) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.call_soon(ready.set)
        self._loop.run_forever()

    def _stop_loop(self) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5.0)
            self._loop = None

    def _call(self, coro, timeout_s: float | None = None):
        try:
            return asyncio.run_coroutine_threadsafe(coro, self._loop).result(timeout_s or self.timeout_s)
        except TwinError:
            raise
        except Exception as exc:  # noqa: BLE001 - asyncua raises many kinds; one message for all
            raise OpcuaError(f"OPC UA {self.url}: {_reason(exc)}") from None

    async def _connect(self) -> None:
        from asyncua import Client, ua
        from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

        from twin.opcua_pki import certificate_uri

        client = Client(self.url, timeout=self.timeout_s)
        client.application_uri = certificate_uri(self.cert)
        mode = getattr(ua.MessageSecurityMode, self.mode)
        await client.set_security(SecurityPolicyBasic256Sha256, str(self.cert), str(self.key),
                                  server_certificate=None if self.server_cert is None else str(self.server_cert),
                                  mode=mode)
        if self.user is not None:
            client.set_user(self.user)
            client.set_password(self.password or "")
        try:
            await client.connect()
        except BaseException:
            try:
                await client.disconnect_socket()
            except Exception:  # noqa: BLE001
                pass
            raise
        self._client = client
        idx = await client.get_namespace_index(NAMESPACE)
        self.axis4 = await client.nodes.objects.get_child([f"{idx}:StandIn", f"{idx}:Axis4"])
        for child in await self.axis4.get_children():
            self.nodes[(await child.read_browse_name()).Name] = child
        self._idx = idx

    def close(self) -> None:
        """Close the session (never raises)."""
        if self._loop is None:
            return
        try:
            self._call(self._client.disconnect(), 5.0)
        except Exception:  # noqa: BLE001 - a dead server: nothing to close
            pass
        self._stop_loop()

    def __enter__(self) -> "OpcuaLink":
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- reading ------------------------------------------------------------------------
    def read(self, *names: str) -> dict:
        """Current values of Axis4 variables by name (``KpS``, ``ControllerState``, ...)."""
        async def go():
            return {n: await self.nodes[n].read_value() for n in names}
        return self._call(go())

    def running_gains(self) -> tuple[int, CascadeGains]:
        """(ParameterSetId, the running gains) as the server shows them."""
        from twin.opcua_server import GAIN_VARS

        v = self.read("GainsKind", "ParameterSetId", *GAIN_VARS.values())
        vec = [v["KpI"], v["KiI"], v["LambdaI"], v["KpS"], v["KiS"], v["LambdaS"]]
        kind = v["GainsKind"]
        return int(v["ParameterSetId"]), CascadeGains.from_list(vec if kind == "fopi" else
                                                                [vec[0], vec[1], vec[3], vec[4]], kind)

    def subscribe(self, names, on_change: Callable[[str, object], None], *, publishing_ms: float = 50.0,
                  on_event: Callable[[str, dict], None] | None = None):
        """Subscribe to Axis4 variables (``on_change(name, value)``, called in the client thread)
        and, with ``on_event``, to its GainsApplied / GainsRefused events
        (``on_event(kind, {ParameterSetId, Cycle, Reason, Message})``)."""
        link = self

        class Handler:
            def datachange_notification(self, node, val, data):
                on_change(link._names.get(node.nodeid, str(node.nodeid)), val)

            def event_notification(self, event):
                if on_event is None:
                    return
                f = event.get_event_props_as_fields_dict()
                kind = "applied" if "Applied" in str(link._event_kinds.get(f.get("EventType").Value, "")) else "refused"
                on_event(kind, {k: f[k].Value for k in ("ParameterSetId", "Cycle", "Reason") if k in f}
                         | {"Message": f["Message"].Value.Text if "Message" in f else ""})

        async def go():
            sub = await self._client.create_subscription(publishing_ms, Handler())
            nodes = [self.nodes[n] for n in names]
            self._names = {n.nodeid: name for n, name in zip(nodes, names)}
            if nodes:
                await sub.subscribe_data_change(nodes)
            if on_event is not None:
                types = [await self._client.nodes.base_event_type.get_child(f"{self._idx}:{t}")
                         for t in ("GainsAppliedEventType", "GainsRefusedEventType")]
                self._event_kinds = {t.nodeid: t_name for t, t_name in
                                     zip(types, ("GainsAppliedEventType", "GainsRefusedEventType"))}
                await sub.subscribe_events(self.axis4, types)
            return sub
        return self._call(go())

    #: the slow state the twin follows (:meth:`follow`)
    SLOW_STATE = ("ControllerState", "Cycle", "ParameterSetId", "GainsKind", "KpI", "KiI", "LambdaI", "KpS", "KiS",
                  "LambdaS", "LastUpdateStatus")

    def follow(self, publishing_ms: float = 50.0) -> None:
        """Subscribe to :attr:`SLOW_STATE` and the gain events; :attr:`state` then holds the newest
        values, :meth:`drain` returns what happened since the last call."""
        self.state: dict = {}
        self._queue: list[tuple[str, dict]] = []
        lock = self._lock = threading.Lock()

        def on_change(name, value):
            with lock:
                self.state[name] = value

        def on_event(kind, payload):
            with lock:
                self._queue.append((kind, payload))

        self.subscribe(self.SLOW_STATE, on_change, publishing_ms=publishing_ms, on_event=on_event)

    def drain(self) -> list[tuple[str, dict]]:
        """The gain events (``("applied" | "refused", {ParameterSetId, Cycle, Reason, Message})``) since the last call."""
        with self._lock:
            out, self._queue = self._queue, []
        return out

    # -- the one write ------------------------------------------------------------------
    def apply_gains(self, param_id: int, gains: CascadeGains) -> tuple[bool, str]:
        """Call ApplyGains(param_id, gains); returns (accepted, the server's status text).

        A refusal (limits, role, no method on a read-only server) is (False, why), never an exception;
        a broken link raises OpcuaError.
        """
        from asyncua import ua

        async def go():
            method = self.nodes.get("ApplyGains")
            if method is None:
                return False, "the server has no ApplyGains method (read-only server)"
            req = ua.CallMethodRequest()
            req.ObjectId, req.MethodId = self.axis4.nodeid, method.nodeid
            req.InputArguments = [ua.Variant(int(param_id), ua.VariantType.Int64),
                                  ua.Variant([float(v) for v in gains.to_list()], ua.VariantType.Double)]
            try:
                res = (await self._client.uaclient.call([req]))[0]
            except ua.UaStatusCodeError as exc:
                return False, f"refused by the server: {_reason(exc)}"
            text = res.OutputArguments[0].Value if res.OutputArguments else ""
            if not res.StatusCode.is_good():
                return False, f"{res.StatusCode.name}: {text}"
            return True, text
        return self._call(go())


__all__ = ["OpcuaLink", "OpcuaError", "NAMESPACE"]
