"""``servotwin doctor [--install [--dry-run]]``: what this machine has for servotwin.

Prints one table (80 columns): Python and the key packages, the off-screen GL backends
(EGL, OSMesa; each probed for real in a child process), Chromium (path, version), the
databases on loopback (reachable, driver present, a real ``SELECT 1``), and for what is
missing what to install. Exit 0 when the core works (Python >= 3.11, ``mujoco`` imports,
the numba kernel ``twin.kernel`` imports); missing optional parts are listed, not errors;
exit 1 when the core does not work.

``--install`` runs ``apt-get update`` and ``apt-get install -y`` of the Debian packages
that bring the missing system parts (as root; otherwise it prints the command and exits
2); ``--dry-run`` prints the commands without running them. The tests use the same
checks (tests/system.py) to skip, or in CI to fail, a test whose system part is missing.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import importlib.util
import os
import shlex
import socket
import subprocess
import sys
from dataclasses import dataclass

from twin.errors import TwinError

CHROMIUM_ENV = "SERVOTWIN_CHROMIUM"  # overrides the Chromium executable (tests, bench)
CHROMIUM_DEFAULT = "/usr/bin/chromium"  # Debian package chromium
SECTIONS = ("Python", "Off-screen rendering (MuJoCo)", "Browser (monitor tests, report --pdf)",
            "Databases on loopback")
# distribution name as pip knows it; the core ones must be there for anything to run
PACKAGES = ("mujoco", "numba", "numpy", "scipy", "viser", "trimesh", "manifold3d", "SQLAlchemy", "playwright")
CORE_PACKAGES = ("mujoco", "numba", "numpy", "scipy")
TEST_PACKAGES = ("playwright",)  # in the [test] extra
# name, SQLAlchemy URL (the ones tests/twin/test_store.py uses), driver module, driver distribution
DATABASES = (
    ("MariaDB", "mysql+pymysql://root@127.0.0.1:3306/test", "pymysql", "PyMySQL"),
    ("PostgreSQL", "postgresql+psycopg://postgres@127.0.0.1:5432/test", "psycopg", "psycopg"),
)
DB_TIMEOUT_S = 3.0
CHROMIUM_TIMEOUT_S = 30.0
WIDTH = 80
NAME_W, STATE_W = 12, 8


class DoctorError(TwinError):
    """``doctor --install`` cannot do what was asked (not root, apt-get failed)."""


@dataclass(frozen=True)
class Check:
    """One line of the doctor's table.

    Attributes:
        section: One of :data:`SECTIONS`.
        name: What was checked (``mujoco``, ``EGL``, ``Chromium``, ...).
        ok: It is there and works.
        detail: Version, path, or why it does not work.
        apt: Debian packages that bring it (empty: not a Debian matter).
        fix: What to do when it is missing, when that is not an ``apt-get install``.
        core: servotwin cannot run without it (the exit status depends on it).
    """

    section: str
    name: str
    ok: bool
    detail: str
    apt: tuple[str, ...] = ()
    fix: str = ""
    core: bool = False

    def __post_init__(self):
        if self.section not in SECTIONS:
            raise ValueError(f"Check.section {self.section!r} unknown; valid: {', '.join(SECTIONS)}")
        if not self.name:
            raise ValueError("Check.name is empty")


def chromium_path() -> str:
    """The Chromium executable the browser tests and the benchmark use (``SERVOTWIN_CHROMIUM``)."""
    return os.environ.get(CHROMIUM_ENV, "").strip() or CHROMIUM_DEFAULT


def _last_line(text: str, default: str) -> str:
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else default


def _short_error(err: str) -> str:
    """An error line without its exception's module path (``OpenGL.error.X: m`` -> ``X: m``)."""
    kind, sep, message = err.partition(": ")
    return kind.rsplit(".", 1)[-1] + sep + message if sep and " " not in kind else err


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _importable(module: str) -> str | None:
    """None when ``module`` imports, else the error in one line."""
    try:
        importlib.import_module(module)
    except Exception as exc:  # any import failure is what the doctor reports
        return _last_line(f"{type(exc).__name__}: {exc}", type(exc).__name__)
    return None


def python_checks() -> list[Check]:
    """Python itself, the key packages, and the compiled kernel's module."""
    version = sys.version.split()[0]
    checks = [Check("Python", "python", sys.version_info >= (3, 11), version if sys.version_info >= (3, 11)
                    else f"{version}: servotwin needs Python >= 3.11", fix="use Python >= 3.11", core=True)]
    for dist in PACKAGES:
        found = _version(dist)
        core = dist in CORE_PACKAGES
        fix = 'pip install -e ".[test]"' if dist in TEST_PACKAGES else "pip install -e ."
        if found is None:
            checks.append(Check("Python", dist, False, "not installed", fix=fix, core=core))
            continue
        err = _importable("mujoco") if dist == "mujoco" else None
        checks.append(Check("Python", dist, err is None, found if err is None else f"{found}: {err}",
                            fix=fix, core=core))
    err = _importable("twin.kernel")
    checks.append(Check("Python", "twin.kernel", err is None, "numba kernel importable" if err is None else err,
                        fix="pip install -e .", core=True))
    return checks


def gl_checks(backends: tuple[str, ...] | None = None) -> list[Check]:
    """EGL and OSMesa (or ``backends``), each tried for real: a GL context in a child process."""
    from viewer.render import DEBIAN_PACKAGES, GL_BACKENDS, probe_gl_backend

    names = {"egl": "EGL", "osmesa": "OSMesa"}
    in_use = os.environ.get("MUJOCO_GL", "").strip().lower()
    checks = []
    for backend in GL_BACKENDS if backends is None else backends:
        err = probe_gl_backend(backend)
        detail = "works" + (" (MUJOCO_GL)" if backend == in_use else "") if err is None else _short_error(err)
        checks.append(Check(SECTIONS[1], names[backend], err is None, detail,
                            apt=tuple(DEBIAN_PACKAGES[backend].split())))
    return checks


def chromium_check(path: str | None = None) -> Check:
    """The Chromium executable (default :func:`chromium_path`) and the version it prints."""
    path = chromium_path() if path is None else path
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        return Check(SECTIONS[2], "Chromium", False, f"{path} not found ({CHROMIUM_ENV} for another)",
                     apt=("chromium",))
    try:
        done = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=CHROMIUM_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return Check(SECTIONS[2], "Chromium", False, f"{path}: {exc}", apt=("chromium",))
    if done.returncode != 0:
        return Check(SECTIONS[2], "Chromium", False, f"{path}: {_last_line(done.stderr, 'fails')}",
                     apt=("chromium",))
    version = _last_line(done.stdout, "?").split(" built on")[0]  # "Chromium 156.0.8078.149 built on Debian ..."
    return Check(SECTIONS[2], "Chromium", True, f"{path}, {version}", apt=("chromium",))


def _port_open(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=DB_TIMEOUT_S):
            return True
    except OSError:
        return False


def database_checks() -> list[Check]:
    """MariaDB and PostgreSQL on loopback: port, driver, and a real ``SELECT 1``."""
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    checks = []
    for name, url, module, dist in DATABASES:
        u = make_url(url)
        where = f"{u.host}:{u.port} {u.username}"
        fix = "start it (.ci/run starts both)"
        driver = _version(dist) if importlib.util.find_spec(module) else None
        if not _port_open(u.host, u.port):
            state = f"{where}: not reachable; driver {dist} " + (driver or "missing")
            checks.append(Check(SECTIONS[3], name, False, state, fix=fix))
            continue
        if driver is None:
            checks.append(Check(SECTIONS[3], name, False, f"{where}: reachable; driver {dist} missing",
                                fix='pip install -e ".[test]"'))
            continue
        engine = create_engine(url, connect_args={"connect_timeout": int(DB_TIMEOUT_S)})
        try:
            with engine.connect() as conn:
                conn.execute(text("SELECT 1"))
        except Exception as exc:  # any login / protocol failure is reported, not raised
            checks.append(Check(SECTIONS[3], name, False, f"{where}: {_last_line(str(exc), 'fails')}", fix=fix))
            continue
        finally:
            engine.dispose()
        checks.append(Check(SECTIONS[3], name, True, f"{where}, {dist} {driver}, SELECT 1 ok"))
    return checks


def run_checks() -> list[Check]:
    """Every check, in table order."""
    return python_checks() + gl_checks() + [chromium_check()] + database_checks()


def apt_packages(checks: list[Check]) -> list[str]:
    """The Debian packages that bring every missing system part (sorted, no repeats)."""
    return sorted({pkg for c in checks if not c.ok for pkg in c.apt})


def install_commands(packages: list[str]) -> list[list[str]]:
    """What ``doctor --install`` runs for ``packages`` (nothing when the list is empty)."""
    if not packages:
        return []
    return [["apt-get", "update"], ["apt-get", "install", "-y", *packages]]


def _fit(line: str) -> str:
    return line if len(line) <= WIDTH else line[:WIDTH - 3] + "..."


def format_table(checks: list[Check]) -> str:
    """The table (every line at most 80 columns), then what to install."""
    lines = []
    for section in SECTIONS:
        rows = [c for c in checks if c.section == section]
        if not rows:
            continue
        lines.append(section)
        for c in rows:
            state = "ok" if c.ok else ("MISSING" if c.core else "missing")
            lines.append(_fit(f"  {c.name:<{NAME_W}} {state:<{STATE_W}} {c.detail}"))
    missing = [c for c in checks if not c.ok]
    lines.append("")
    if not missing:
        lines.append("Everything is there.")
    packages = apt_packages(checks)
    if packages:
        lines.append("To install the missing system parts (as root; or: servotwin doctor --install):")
        lines.append(_fit("  " + " && ".join(shlex.join(cmd) for cmd in install_commands(packages))))
    for c in missing:
        if c.fix:
            lines.append(_fit(f"  {c.name}: {c.fix}"))
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--install", action="store_true",
                        help="apt-get install the Debian packages of the missing system parts (root)")
    parser.add_argument("--dry-run", action="store_true", help="with --install: print the commands, run nothing")


def run(args: argparse.Namespace) -> int:
    """Print what this machine has; with ``--install``, install the missing system packages."""
    if args.dry_run and not args.install:
        raise DoctorError("--dry-run goes with --install")
    checks = run_checks()
    print(format_table(checks))
    if args.install:
        commands = install_commands(apt_packages(checks))
        if not commands:
            print("\nnothing to install")
        elif args.dry_run:
            print("\nwould run:")
            for cmd in commands:
                print("  " + shlex.join(cmd))
        elif os.geteuid() != 0:
            raise DoctorError("--install needs root; run as root: " + " && ".join(shlex.join(c) for c in commands))
        else:
            env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
            for cmd in commands:
                print(f"\n$ {shlex.join(cmd)}", flush=True)
                if subprocess.run(cmd, env=env).returncode != 0:
                    raise DoctorError(f"`{shlex.join(cmd)}` failed; nothing else was run")
            checks = run_checks()
            print("\nafter the install:\n" + format_table(checks))
    return 0 if all(c.ok for c in checks if c.core) else 1
