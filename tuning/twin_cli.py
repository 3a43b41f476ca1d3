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

from twin.errors import ParameterError
from twin.opcua_options import add_link_arguments, link_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--db", required=True, metavar="URL", help="data store with the machine's samples")
    parser.add_argument("--run-name", default="standin", help="name of the run to follow (default: %(default)s)")
    parser.add_argument("--timeout", type=float, default=math.inf, metavar="S",
                        help="stop after S seconds (default: when the run stopped and was processed)")
    parser.add_argument("--seed", type=int, default=0, help="seed of matching and tuning (default 0)")
    add_link_arguments(parser, "gains go only through its ApplyGains method")


def run(args: argparse.Namespace) -> int:
    """Follow the run until it stopped (or ``--timeout``); gains via ApplyGains with ``--source``."""
    from tuning.loop import LoopConfig, TwinLoop

    if not args.timeout > 0:
        raise ParameterError(f"--timeout = {args.timeout!r} must be > 0 [s]")
    link = link_from_args(args)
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
