"""Where the monitor listens: the port probe, the reachable addresses, the exposure warning."""

from __future__ import annotations

import ipaddress
import socket

from twin.errors import ParameterError, TwinError


class PortInUseError(TwinError):
    """The monitor's TCP port is taken by another program."""



def check_port_free(host: str, port: int) -> None:
    """Raise :class:`PortInUseError` when ``host:port`` cannot be bound right now.

    The probe binds like the server does (SO_REUSEADDR, so a port in TIME_WAIT after a
    previous monitor counts as free) and closes again at once.
    """
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ParameterError(f"monitor host {host!r} cannot be resolved ({exc}); use e.g. 127.0.0.1") from exc
    for family, kind, proto, _, address in infos:
        with socket.socket(family, kind, proto) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind(address)
            except OSError as exc:
                raise PortInUseError(port_in_use_message(host, port, str(exc))) from exc


def listen_addresses(host: str) -> list[str]:
    """The addresses a server bound to ``host`` can be reached at, non-loopback first.

    An unspecified host (``0.0.0.0``, ``::`` or empty) is every interface: the IPv4
    addresses of this machine's interfaces (Linux; elsewhere those of its host name),
    plus ``::1`` for ``::``. Any other host is what it resolves to.
    """
    if host in ("", "0.0.0.0", "::"):
        found = _interface_addresses() + (["::1"] if host == "::" else [])
    else:
        try:
            found = [info[4][0] for info in socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)]
        except socket.gaierror as exc:
            raise ParameterError(f"monitor host {host!r} cannot be resolved ({exc}); use e.g. 127.0.0.1") from None
    unique = list(dict.fromkeys(a.split("%")[0] for a in found)) or ["127.0.0.1"]
    return sorted(unique, key=lambda a: ipaddress.ip_address(a).is_loopback)


def _interface_addresses() -> list[str]:
    """IPv4 addresses of the network interfaces (SIOCGIFADDR per interface on Linux)."""
    try:
        import fcntl
        import struct

        addresses = []
        for _, name in socket.if_nameindex():
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                try:
                    packed = fcntl.ioctl(probe.fileno(), 0x8915, struct.pack("256s", name[:15].encode()))  # SIOCGIFADDR
                except OSError:  # the interface has no IPv4 address
                    continue
                addresses.append(socket.inet_ntoa(packed[20:24]))
        return addresses or ["127.0.0.1"]
    except (ImportError, OSError, AttributeError):  # not Linux
        try:
            return socket.gethostbyname_ex(socket.gethostname())[2] + ["127.0.0.1"]
        except OSError:
            return ["127.0.0.1"]


def exposure_warning(host: str, *, allow_update: bool) -> str | None:
    """A warning when ``host`` is reachable from other machines (None on loopback only)."""
    addresses = listen_addresses(host)
    outside = [a for a in addresses if not ipaddress.ip_address(a).is_loopback]
    if not outside:
        return None
    can = "watch it, write to the store and send gains (--allow-update)" if allow_update else "watch it"
    return (f"warning: --host {host} listens beyond this machine, at {', '.join(addresses)}: anyone who can reach "
            f"these addresses can {can} (no login); use --host 127.0.0.1 to keep the monitor local")


def port_in_use_message(host: str, port: int, why: str) -> str:
    """What to tell a person whose ``port`` on ``host`` is taken (``why``: the system's reason)."""
    return (
        f"port {port} on {host} is already in use ({why}); another monitor or program is "
        f"listening there. Choose another port with --port N (or --port 0 for any free one), "
        f"or stop the other program (find it with: ss -ltnp 'sport = :{port}')"
    )
