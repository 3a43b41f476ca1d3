"""A complete OPC UA setup on loopback, for ``servotwin demo --transport opcua``, bench/ and tests.

:func:`loopback_setup` makes, in a folder: the server's PKI folder (its certificate is
created by the server on its first start), a client certificate + key for the twin
(copied into the server's trust list), a users file with one operator whose password is
random (returned, never written), and a free TCP port on 127.0.0.1 for the endpoint.
"""

from __future__ import annotations

import secrets
import shutil
import socket
from dataclasses import dataclass
from pathlib import Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class Loopback:
    """Paths and credentials of a loopback setup (see :func:`loopback_setup`)."""

    url: str
    pki: Path
    users: Path
    cert: Path
    key: Path
    user: str
    password: str

    def server_args(self) -> list[str]:
        """The ``servotwin standin`` options that serve this setup."""
        return ["--opcua", self.url, "--pki", str(self.pki), "--users", str(self.users)]

    def link(self, **kw):
        """An (unconnected) :class:`twin.opcua_client.OpcuaLink` as the operator."""
        from twin.opcua_client import OpcuaLink

        return OpcuaLink(self.url, cert=self.cert, key=self.key, user=self.user, password=self.password, **kw)


def loopback_setup(folder: Path, *, user: str = "twin", port: int | None = None) -> Loopback:
    """Create the setup in ``folder`` (module docstring) and return it."""
    from twin.opcua_pki import make_client_certificate, pki_paths
    from twin.opcua_users import UserEntry, format_users, hash_password

    folder = Path(folder)
    p = pki_paths(folder / "pki")
    p["trusted"].mkdir(parents=True, exist_ok=True)
    cert, key = folder / "twin.der", folder / "twin.pem"
    make_client_certificate(cert, key)
    shutil.copy(cert, p["trusted"] / "twin.der")
    password = secrets.token_urlsafe(16)
    users = folder / "users.toml"
    users.write_text(format_users({user: UserEntry(user, "operator", hash_password(password))}), encoding="utf-8")
    url = f"opc.tcp://127.0.0.1:{port or free_port()}/servotwin"
    return Loopback(url, folder / "pki", users, cert, key, user, password)


def connect_when_up(lb: Loopback, timeout_s: float = 60.0, alive=lambda: True):
    """Connect the operator's link, retrying until the server listens (or ``timeout_s`` [s] / ``alive()`` false)."""
    import time

    from twin.opcua_client import OpcuaError

    t_end = time.monotonic() + timeout_s
    while True:
        try:
            cert = pki_cert(lb)  # pinned once the server created it
            return lb.link(server_cert=cert if cert.exists() else None).connect()
        except OpcuaError:
            if time.monotonic() > t_end or not alive():
                raise
            time.sleep(0.2)


def pki_cert(lb: Loopback) -> Path:
    """The server certificate of the setup (exists once the server started)."""
    from twin.opcua_pki import pki_paths

    return pki_paths(lb.pki)["cert"]


__all__ = ["Loopback", "loopback_setup", "free_port", "connect_when_up", "pki_cert"]
