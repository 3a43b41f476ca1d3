"""``servotwin standin``: run the physical stand-in as its own process (see :mod:`twin.standin`).

It publishes the axis-4 samples of the MuJoCo arm into the store at the fieldbus rate
and applies controller updates (``update_sent`` events) at cycle boundaries. The twin
(``tuning.loop``) talks to it only through the store. Progress lines go to stdout;
at the end one line with the achieved rate and worst lag.

``--opcua URL --pki DIR [--users FILE] [--insecure-read-only]`` also serves the stand-in
as an OPC UA server (:mod:`twin.opcua_server`, needs ``pip install -e ".[opcua]"``);
gain updates then come only from its ApplyGains method, never from the store.
"""

from __future__ import annotations

import argparse
import signal
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--db", required=True, metavar="URL",
                        help="data store URL or SQLite path (e.g. sqlite:///servotwin.sqlite)")
    parser.add_argument("--run-name", default="standin", help="name of the store run (default: %(default)s)")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--realtime", dest="realtime", action="store_true", default=True,
                      help="pace to the wall clock (default)")
    pace.add_argument("--fast", dest="realtime", action="store_false", help="run as fast as possible")
    parser.add_argument("--speed", type=float, default=1.0, help="real-time factor with --realtime (default 1)")
    parser.add_argument("--duration", type=float, default=30.0, help="simulated time [s], whole cycles (default 30)")
    parser.add_argument("--rate", type=float, default=1000.0, help="fieldbus rate [Hz] (default 1000)")
    parser.add_argument("--batch", type=int, default=100, help="samples per store transaction (default 100)")
    parser.add_argument("--payload", type=float, default=0.0, help="payload at the start [kg] (default 0)")
    parser.add_argument("--payload-change-at", type=float, default=None, metavar="S",
                        help="time of the payload change [s] (default: none)")
    parser.add_argument("--payload-after", type=float, default=20.0, help="payload after the change [kg] (default 20)")
    parser.add_argument("--step-rpm", type=float, default=400.0, help="axis-4 motor speed step [rpm] (default 400)")
    parser.add_argument("--r-drift", type=float, default=0.0, metavar="PER_S",
                        help="relative resistance drift per second [1/s] (default 0)")
    parser.add_argument("--sync-timeout", type=float, default=0.0, metavar="S",
                        help="wait up to S seconds for the twin's twin_sync at each cycle boundary (0: off)")
    parser.add_argument("--no-effects", action="store_true", help="switch the unmodelled drive effects off")
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    ua = parser.add_argument_group("OPC UA server (optional extra: pip install -e \".[opcua]\")")
    ua.add_argument("--opcua", metavar="URL", default=None,
                    help="serve the stand-in on this endpoint, e.g. opc.tcp://127.0.0.1:4840/servotwin; gains then "
                         "come only from its ApplyGains method")
    ua.add_argument("--pki", type=Path, default=None, metavar="DIR",
                    help="server certificate folder (own/cert.der + own/key.pem created on first start; "
                         "DIR/trusted/ holds the trusted client certificates)")
    ua.add_argument("--users", type=Path, default=None, metavar="FILE",
                    help="users file (servotwin opcua-user add); without it the server is read-only")
    ua.add_argument("--insecure-read-only", action="store_true",
                    help="also offer an unencrypted None endpoint; the server is then read-only (no ApplyGains)")


def _check_opcua(args) -> None:
    from twin.errors import ParameterError

    if args.opcua is None:
        for opt, v in (("--pki", args.pki), ("--users", args.users), ("--insecure-read-only", args.insecure_read_only)):
            if v:
                raise ParameterError(f"{opt} needs --opcua URL (the OPC UA endpoint to serve)")
        return
    if not args.opcua.startswith("opc.tcp://"):
        raise ParameterError(f"--opcua {args.opcua!r} must be an opc.tcp:// URL, e.g. opc.tcp://127.0.0.1:4840/servotwin")
    if args.pki is None:
        raise ParameterError("--opcua needs --pki DIR (where the server certificate is created and "
                             "DIR/trusted/ lists the client certificates it trusts)")
    if args.pki.exists() and not args.pki.is_dir():
        raise ParameterError(f"--pki {args.pki} is a file; name a folder (created when absent)")
    if args.users is not None:
        from twin.opcua_users import read_users

        read_users(args.users)
    try:
        import asyncua  # noqa: F401
    except ImportError:
        raise ParameterError("--opcua needs the asyncua library: pip install -e \".[opcua]\"") from None


def run(args: argparse.Namespace) -> int:
    """Run the stand-in until its duration; SIGTERM / Ctrl-C stop it at the next batch."""
    from twin.standin import Program, Standin, StandinConfig
    from twin.store import Store

    _check_opcua(args)

    cfg = StandinConfig(duration_s=args.duration, rate_hz=args.rate, batch=args.batch, realtime=args.realtime,
                        speed=args.speed, payload_kg=args.payload, payload_change_at_s=args.payload_change_at,
                        payload_after_kg=args.payload_after, program=Program(step_rpm=args.step_rpm),
                        effects=() if args.no_effects else StandinConfig().effects, r_drift_per_s=args.r_drift,
                        sync_timeout_s=args.sync_timeout, seed=args.seed)
    store = Store(args.db)
    server = None
    say = lambda line: print(line, flush=True)  # noqa: E731
    try:
        if args.opcua is not None:
            from twin.opcua_server import StandinServer

            server = StandinServer(args.opcua, args.pki, args.users, insecure_read_only=args.insecure_read_only,
                                   gains=cfg.gains, log=say).start()
        standin = Standin(store, cfg, run_name=args.run_name, log=say, server=server)
        previous = signal.signal(signal.SIGTERM, lambda *_: standin.stop())
        try:
            print(f"stand-in: run {standin.run_id} ({args.run_name}) on {store.url}, "
                  f"{'real time x%g' % cfg.speed if cfg.realtime else 'fast'}, {cfg.rate_hz:g} Hz", flush=True)
            stats = standin.run()
        finally:
            signal.signal(signal.SIGTERM, previous)
    finally:
        if server is not None:
            server.stop()
        store.close()
    print(f"stand-in: done: {stats.samples} samples in {stats.wall_s:.2f} s wall, achieved {stats.rate_hz:.0f} "
          f"samples/s, worst lag {1e3 * stats.max_lag_s:.1f} ms, {stats.updates} update(s) applied", flush=True)
    return 0
