"""``servotwin opcua-user add FILE NAME --role operator``: add (or replace) a user of the stand-in's OPC UA server.

Asks for the password twice on a terminal (``--password-stdin``: reads one line from
stdin, for scripts and tests) and writes FILE (:mod:`twin.opcua_users`: TOML, scrypt
hash with a random salt, role ``reader`` or ``operator``; mode 0600), keeping the other
users. The file is written whole or not at all (:class:`twin.outputs.OutputPlan`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twin.errors import ParameterError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("action", choices=("add",), help="add: add a user or replace its password / role")
    parser.add_argument("file", type=Path, help="users file (TOML; created when absent)")
    parser.add_argument("name", help="user name (letters, digits, _ . -)")
    parser.add_argument("--role", required=True, choices=("reader", "operator"),
                        help="reader: browse, read, subscribe; operator: also call ApplyGains")
    parser.add_argument("--password-stdin", action="store_true", help="read the password from stdin (one line)")


def _password(from_stdin: bool) -> str:
    if from_stdin:
        pw = sys.stdin.readline().rstrip("\r\n")
    else:
        import getpass

        pw = getpass.getpass("password: ")
        if getpass.getpass("again: ") != pw:
            raise ParameterError("the two passwords differ; nothing written")
    if len(pw) < 8:
        raise ParameterError("the password needs at least 8 characters; nothing written")
    return pw


def run(args: argparse.Namespace) -> int:
    """Add or replace ``args.name`` in ``args.file``."""
    import os

    from twin.opcua_users import UserEntry, check_name, format_users, hash_password, read_users
    from twin.outputs import OutputPlan

    name = check_name(args.name)
    plan = OutputPlan().file("FILE", args.file).check()
    users = read_users(args.file) if args.file.exists() else {}
    replaced = name in users
    users[name] = UserEntry(name, args.role, hash_password(_password(args.password_stdin)))
    with plan.staging() as stage:
        path = stage.path("FILE")
        path.write_text(format_users(users), encoding="utf-8")
        os.chmod(path, 0o600)
    print(f"opcua-user: {'replaced' if replaced else 'added'} {name} ({args.role}) in {args.file}")
    return 0
