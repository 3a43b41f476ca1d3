"""``servotwin monitor``: open the browser 3D monitor (viser).

Without ``--replay`` and ``--db`` it runs the built-in live simulation of the arm (a
"physical" MuJoCo arm with an unknown payload and its twin as a ghost), so there is
always something moving. ``--replay`` takes an axis log (``NAME.csv`` / ``NAME.json`` /
the stem) or, with ``--db``, a stored run (its id or name). ``--db`` alone follows the
newest run in the store live (the store must exist: the monitor never creates one).
Ctrl-C or SIGTERM stops it cleanly (the port is freed). Port in use -> a one-line message
and exit status 2. A ``--host`` reachable from other machines prints a warning on stderr
naming the addresses it listens on. ``--source opc.tcp://... --cert --key --user`` (with
``--db`` and ``--allow-update``): "Send gains" goes only through the machine's OPC UA
``ApplyGains`` method (``docs/connect.md``); the samples still come from the store.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the monitor's options to ``parser`` (defaults from :class:`viewer.monitor.MonitorConfig`)."""
    from viewer.monitor import LOW_PIXEL_RATIO, MonitorConfig  # light: numpy and twin.errors only

    d = MonitorConfig()
    parser.add_argument("--host", default="127.0.0.1",
                        help="interface to bind (default 127.0.0.1: this machine only; 0.0.0.0: every interface, "
                             "reachable by anyone on the network, with a warning)")
    parser.add_argument("--port", type=int, default=8080, help="TCP port (default 8080; 0: any free port)")
    parser.add_argument("--replay", metavar="RUN_OR_LOG",
                        help="replay an axis log (NAME.csv, NAME.json or stem) or, with --db, a stored run id/name")
    parser.add_argument("--db", metavar="URL",
                        help="an existing data store's URL or SQLite path (e.g. sqlite:///servotwin.sqlite; "
                             "never created here): follow its newest run live")
    parser.add_argument("--allow-update", action="store_true",
                        help="allow the actions that write to the store: 'Send gains' to the physical controller "
                             "(asks for confirmation) and, with --db, 'Run matching' / 'Run tuning' (they save results)")
    parser.add_argument("--rate", type=float, default=d.rate_hz, help=f"plot update rate [Hz] (default {d.rate_hz:g})")
    parser.add_argument("--scene-rate", type=float, default=d.scene_rate_hz,
                        help=f"arm pose update rate [Hz] (default {d.scene_rate_hz:g}; each pose update is 3D frames to draw)")
    parser.add_argument("--window", type=float, default=d.window_s, help=f"time span of the plots [s] (default {d.window_s:g})")
    parser.add_argument("--pixel-ratio", type=float, default=0.0,
                        help="resolution of the 3D view per CSS pixel (default 0: the browser's own, sharp on a GPU, "
                             f"see --min-fps; {LOW_PIXEL_RATIO:g}: coarse but fast in software WebGL, without a GPU)")
    parser.add_argument("--min-fps", type=float, default=d.min_fps,
                        help=f"without --pixel-ratio, a page that draws fewer frames/s than this drops its 3D view to "
                             f"{LOW_PIXEL_RATIO:g} x resolution and says so (default {d.min_fps:g}; 0: never)")
    parser.add_argument("--mesh-tolerance", type=float, default=1000.0 * d.mesh_tolerance_m, metavar="MM",
                        help=f"draw the arm with meshes simplified to this tolerance [mm] (default {1000.0 * d.mesh_tolerance_m:g}: "
                             "a third of the triangles, edges within a pixel; 0: the model's full meshes)")
    parser.add_argument("--environment-map", action="store_true",
                        help="light the arm with an HDRI environment map (nicer, slow without a GPU)")
    from twin.opcua_options import add_link_arguments

    add_link_arguments(parser, "'Send gains' goes only through its ApplyGains method (with --db and --allow-update)")


def run(args: argparse.Namespace) -> int:
    """Serve until Ctrl-C / SIGTERM. Returns 0 (errors raise TwinError -> exit 2)."""
    from viewer.monitor import MonitorConfig, build_monitor, exposure_warning

    config = MonitorConfig(host=args.host, port=args.port, allow_update=args.allow_update,
                           rate_hz=args.rate, scene_rate_hz=args.scene_rate, window_s=args.window,
                           pixel_ratio=args.pixel_ratio or None, min_fps=args.min_fps, environment_map=args.environment_map,
                           mesh_tolerance_m=args.mesh_tolerance / 1000.0 or None)
    from twin.errors import ParameterError
    from twin.opcua_options import link_from_args

    if getattr(args, "source", None) is not None and not args.db:
        raise ParameterError("--source needs --db URL (the samples the monitor shows come from the store)")
    machine = link_from_args(args) if hasattr(args, "source") else None
    try:
        monitor = build_monitor(config, replay=args.replay, db=args.db, machine=machine)
    except BaseException:
        if machine is not None:
            machine.close()
        raise
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        monitor.start()
        print(f"servotwin monitor: serving {monitor.recording.title} at {' '.join(monitor.urls)}", flush=True)
        warning = exposure_warning(config.host, allow_update=config.allow_update)
        if warning:
            print(f"servotwin monitor: {warning}", file=sys.stderr, flush=True)
        if config.mesh_tolerance_m is not None and not monitor.meshes_simplified:
            print("servotwin monitor: manifold3d is not installed, so the arm is drawn with its full meshes "
                  "(3D frames cost ~1.7x in software WebGL); pip install manifold3d", flush=True)
        print("servotwin monitor: press Ctrl-C to stop", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        monitor.stop()
        if machine is not None:
            machine.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print("servotwin monitor: stopped", file=sys.stderr, flush=True)
    return 0
