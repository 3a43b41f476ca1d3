"""``servotwin opcua-cert --cert twin.der --key twin.pem``: a self-signed OPC UA client certificate for the twin.

RSA 2048 / SHA-256, one year, client-auth use, application URI ``--uri`` (default
``urn:servotwin:twin``) in its subject alternative name. Copy the ``.der`` file into the
server's trust list (``PKI/trusted/`` of ``servotwin standin --pki PKI``) to be let in.
Refuses to overwrite existing files.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from twin.errors import ParameterError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--cert", type=Path, required=True, help="certificate to write (DER)")
    parser.add_argument("--key", type=Path, required=True, help="private key to write (PEM, mode 0600)")
    parser.add_argument("--uri", default=None, help="application URI (default urn:servotwin:twin)")


def run(args: argparse.Namespace) -> int:
    """Write the certificate and key (both or neither)."""
    from twin.opcua_pki import CLIENT_URI, make_client_certificate
    from twin.outputs import OutputPlan

    for opt, p in (("--cert", args.cert), ("--key", args.key)):
        if p.exists():
            raise ParameterError(f"{opt} {p} exists; remove it first or name a new file (nothing written)")
    if args.cert.resolve() == args.key.resolve():
        raise ParameterError("--cert and --key must be two different files")
    uri = args.uri or CLIENT_URI
    if not uri.startswith("urn:"):
        raise ParameterError(f"--uri {uri!r} must be a URN, e.g. urn:servotwin:twin")
    plan = OutputPlan().file("--cert", args.cert).file("--key", args.key).check()
    with plan.staging() as stage:
        make_client_certificate(stage.path("--cert"), stage.path("--key"), uri)
    print(f"opcua-cert: wrote {args.cert} (application URI {uri}) and {args.key}; copy {args.cert} into the "
          "server's PKI/trusted/ folder")
    return 0
