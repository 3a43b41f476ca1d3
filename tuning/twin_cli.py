"""``servotwin twin --db URL``: the twin service (:class:`tuning.loop.TwinLoop`) following a machine's run.

Samples and cycle events come from the store (``--db``, run ``--run-name``), as from the
stand-in (``servotwin standin --db URL``). Gains go back through the store (``update_sent``)
unless ``--source opc.tcp://...`` names the machine's OPC UA server: then they go ONLY
through its ``ApplyGains`` method, in a Basic256Sha256 session with ``--cert`` / ``--key``
(the client certificate, which the server must trust) as ``--user`` (an operator; the
password from ``--password-stdin``, else ``SERVOTWIN_OPCUA_PASSWORD``, else asked on the
terminal). The same verify-on-twin, verify-on-machine and rollback gates apply either way.
OPC UA carries only the slow state (controller state, running gains, gain events):
servo-rate samples stay on the store. Runs until the followed run stopped and all its
cycles were processed, or ``--timeout``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from twin.errors import ParameterError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--db", required=True, metavar="URL", help="data store with the machine's samples")
    parser.add_argument("--run-name", default="standin", help="name of the run to follow (default: %(default)s)")
    parser.add_argument("--timeout", type=float, default=math.inf, metavar="S",
                        help="stop after S seconds (default: when the run stopped and was processed)")
    parser.add_argument("--seed", type=int, default=0, help="seed of matching and tuning (default 0)")
    ua = parser.add_argument_group("OPC UA machine link (optional extra: pip install -e \".[opcua]\")")
    ua.add_argument("--source", metavar="URL", default=None,
                    help="the machine's OPC UA server, e.g. opc.tcp://cell:4840/servotwin: gains go only through "
                         "its ApplyGains method")
    ua.add_argument("--cert", type=Path, default=None, help="client certificate (DER/PEM; servotwin opcua-cert)")
    ua.add_argument("--key", type=Path, default=None, help="client private key (PEM)")
    ua.add_argument("--user", default=None, help="OPC UA user (role operator to send gains)")
    ua.add_argument("--password-stdin", action="store_true", help="read the user's password from stdin (one line)")
    ua.add_argument("--server-cert", type=Path, default=None,
                    help="pin the server certificate (DER; e.g. the stand-in's PKI/own/cert.der); default: the one "
                         "the server presents")
    ua.add_argument("--mode", choices=("SignAndEncrypt", "Sign"), default="SignAndEncrypt",
                    help="message security mode (default %(default)s)")


def _password(args) -> str | None:
    if args.user is None:
        return None
    if args.password_stdin:
        return sys.stdin.readline().rstrip("\r\n")
    if os.environ.get("SERVOTWIN_OPCUA_PASSWORD"):
        return os.environ["SERVOTWIN_OPCUA_PASSWORD"]
    import getpass

    return getpass.getpass(f"OPC UA password of {args.user}: ")


def machine_link(args):
    """The connected :class:`twin.opcua_client.OpcuaLink` of ``--source`` (None without it).

    Raises ParameterError for inconsistent options, OpcuaError when the server refuses.
    """
    if args.source is None:
        for opt in ("cert", "key", "user", "server_cert"):
            if getattr(args, opt) is not None:
                raise ParameterError(f"--{opt.replace('_', '-')} needs --source opc.tcp://... (the machine's server)")
        return None
    if args.cert is None or args.key is None:
        raise ParameterError("--source needs --cert and --key (the client certificate the server trusts and its key; "
                             "servotwin opcua-cert writes a pair)")
    try:
        import asyncua  # noqa: F401
    except ImportError:
        raise ParameterError("--source needs the asyncua library: pip install -e \".[opcua]\"") from None
    from twin.opcua_client import OpcuaLink

    link = OpcuaLink(args.source, cert=args.cert, key=args.key, user=args.user, password=None,
                     server_cert=args.server_cert, mode=args.mode)  # checks the options before asking
    link.password = _password(args)
    return link.connect()


def run(args: argparse.Namespace) -> int:
    """Follow the run until it stopped (or ``--timeout``); gains via ApplyGains with ``--source``."""
    from tuning.loop import LoopConfig, TwinLoop

    if not args.timeout > 0:
        raise ParameterError(f"--timeout = {args.timeout!r} must be > 0 [s]")
    link = machine_link(args)
    try:
        if link is not None:
            print(f"twin: connected to {args.source} ({args.mode}, user {args.user or 'anonymous'}); gains only "
                  "through ApplyGains", flush=True)
        loop = TwinLoop(args.db, args.run_name, LoopConfig(seed=args.seed), machine=link)
        loop.run(until=lambda lp: lp.finished(), timeout_s=args.timeout)
    finally:
        if link is not None:
            link.close()
    print(f"twin: {len(loop.cycles)} cycle(s) processed, {len(loop.matches)} match(es), {len(loop.tunes)} tune(s)",
          flush=True)
    return 0
