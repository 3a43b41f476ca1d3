"""The command-line options of a machine link (``--source opc.tcp://... --cert --key --user``), shared by
``servotwin twin`` and ``servotwin monitor``, and the connected :class:`twin.opcua_client.OpcuaLink` they give.

The password comes from ``--password-stdin`` (one line), else the environment variable
``SERVOTWIN_OPCUA_PASSWORD``, else the terminal (asked once). asyncua is imported only
when ``--source`` is given.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from twin.errors import ParameterError


def add_link_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """Register ``--source``, ``--cert``, ``--key``, ``--user``, ``--password-stdin``, ``--server-cert``,
    ``--mode``; ``what`` says what the link is for (help text)."""
    ua = parser.add_argument_group("OPC UA machine link (optional extra: pip install -e \".[opcua]\")")
    ua.add_argument("--source", metavar="URL", default=None,
                    help=f"the machine's OPC UA server, e.g. opc.tcp://cell:4840/servotwin: {what}")
    ua.add_argument("--cert", type=Path, default=None, help="client certificate (DER/PEM; servotwin opcua-cert)")
    ua.add_argument("--key", type=Path, default=None, help="client private key (PEM)")
    ua.add_argument("--user", default=None, help="OPC UA user (role operator to send gains)")
    ua.add_argument("--password-stdin", action="store_true",
                    help="read the user's password from stdin (one line; else SERVOTWIN_OPCUA_PASSWORD, else asked)")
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


def link_from_args(args):
    """The connected link of ``--source`` (None without it).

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


__all__ = ["add_link_arguments", "link_from_args"]
