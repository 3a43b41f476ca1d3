"""The one CLI, ``servotwin``: a thin dispatcher.

Each subcommand lives in the package that owns its job and is imported only when that
subcommand runs, so ``servotwin --help`` stays fast and ``twin`` never imports
``tuning`` or ``viewer``. A command module exposes ``add_arguments(parser)`` and
``run(args) -> int``. Any :class:`twin.errors.TwinError` becomes one line on stderr and
exit status 2 (usage / data error); so does a stray ``OSError`` (last line of defence:
the commands check their outputs first, :mod:`twin.outputs`).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from servotwin import __version__

# name -> (module, one-line help). Modules are imported lazily.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("tuning.demo", "Run the twin end to end on embedded defaults (SQLite, stand-in)."),
    "simulate": ("twin.simulate_cli", "Simulate a cascaded PI / FOPI speed step on a plant."),
    "analyze": ("twin.analyze_cli", "Frequency response and margins of the speed and current loops."),
    "tune": ("tuning.tune_cli", "Tune PI-PI or FOPI-FOPI gains by ITAE (improved PSO)."),
    "match": ("tuning.match_cli", "Identify J, B, R, L of the twin from an axis log."),
    "diagnose": ("tuning.diagnose_cli", "Diagnose the sim-to-real gap of an axis log."),
    "import": ("twin.import_cli", "Convert real data (EMPS, KUKA KR300) to axis-log/1."),
    "standin": ("twin.standin_cli", "Run the physical stand-in (plays the real robot)."),
    "twin": ("tuning.twin_cli", "Follow a machine (store samples; gains back via OPC UA ApplyGains or the store)."),
    "opcua-user": ("twin.opcua_user_cli", "Add a user (reader / operator) to an OPC UA users file."),
    "opcua-cert": ("twin.opcua_cert_cli", "Write a self-signed OPC UA client certificate for the twin."),
    "monitor": ("viewer.monitor_cli", "Open the browser 3D monitor (viser)."),
    "report": ("viewer.report_cli", "Write a self-contained HTML report."),
    "doctor": ("servotwin.doctor", "Show what this machine has for servotwin; --install the rest."),
}


def _top_parser() -> argparse.ArgumentParser:
    lines = [f"  {name:<10} {help_}" for name, (_, help_) in COMMANDS.items()]
    parser = argparse.ArgumentParser(
        prog="servotwin",
        description="Digital twin of an ER20C-like six-axis robot on MuJoCo.",
        epilog="commands:\n" + "\n".join(lines) + "\n\nRun 'servotwin COMMAND --help' for a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"servotwin {__version__}")
    parser.add_argument("command", nargs="?", help="one of: " + ", ".join(COMMANDS))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``servotwin COMMAND ...`` (``argv`` default: ``sys.argv[1:]``); returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    top = _top_parser()
    if not argv or argv[0].startswith("-"):
        top.parse_args(argv)  # handles --help / --version
        top.print_help()
        return 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"servotwin: unknown command {name!r}; valid commands: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    module_name, help_ = COMMANDS[name]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f"servotwin {name}", description=help_)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    from twin.errors import ModelFileError, TwinError

    try:
        return int(module.run(args) or 0)
    except (TwinError, ModelFileError) as exc:
        print(f"servotwin {name}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # last line of defence: an OS error no command turned into its own message
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"servotwin {name}: error:{where} {exc.strerror or exc}; check the path, its permissions and "
              "free space", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"servotwin {name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
