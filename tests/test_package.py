"""The package surface: flat lazy exports, import direction, fast CLI help; the structure rules
(no import cycle, command modules imported only by the dispatcher, no private imports across
modules, docstrings, module and function sizes)."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
import types

import pytest

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("package", ["twin", "tuning"])
def test_every_flat_export_resolves_to_its_object_not_a_module(package):
    pkg = importlib.import_module(package)
    for name in pkg.__all__:
        obj = getattr(pkg, name)
        # A name that shadows a submodule would turn into the module once it is imported.
        assert not isinstance(obj, types.ModuleType), f"{package}.{name} is a module"
        importlib.import_module(f"{package}.{pkg._EXPORTS[name]}")
        assert getattr(pkg, name) is obj, f"{package}.{name} changed after importing its submodule"


def test_twin_never_imports_tuning_or_viewer():
    # A fresh interpreter: importing every twin module must not pull in tuning or viewer.
    code = (
        "import sys, pkgutil, importlib, twin\n"
        "for m in pkgutil.iter_modules(twin.__path__):\n"
        "    importlib.import_module('twin.' + m.name)\n"
        "bad = sorted(k for k in sys.modules if k.split('.')[0] in ('tuning', 'viewer'))\n"
        "print(bad); sys.exit(1 if bad else 0)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True,
                         env={"PYTHONPATH": str(REPO_ROOT), "MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin"})
    assert res.returncode == 0, res.stdout + res.stderr


def test_tuning_pso_knows_nothing_of_mujoco():
    code = "import sys, tuning.pso; sys.exit(1 if 'mujoco' in sys.modules else 0)"
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True,
                         env={"PYTHONPATH": str(REPO_ROOT), "PATH": "/usr/bin:/bin"})
    assert res.returncode == 0, res.stderr


def test_cli_help_imports_no_heavy_package():
    code = ("import sys\nfrom servotwin.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('numpy', 'mujoco', 'numba', 'viser', 'sqlalchemy') if m in sys.modules]\n"
            "print(heavy); sys.exit(1 if heavy else 0)\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True,
                         env={"PYTHONPATH": str(REPO_ROOT), "PATH": "/usr/bin:/bin"})
    assert res.returncode == 0, res.stdout + res.stderr


def test_cli_unknown_command_and_version():
    from servotwin import __version__
    from servotwin.cli import main

    assert main(["no-such-command"]) == 2
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert __version__


# ----------------------------------------------------------------------------- structure (AST)
# Static checks over the library's source (models, twin, tuning, viewer, servotwin), every
# import included, also those inside functions (a function-level import is a dependency
# all the same; hiding a cycle in a function does not break it). Each failure lists every
# offender as path:line. Tests may import a command's ``*_cli`` module, but only to test
# that command (tests/test_cli_outputs.py, tests/twin/test_demo.py); the rule is about
# the library (and what shows how to use it: examples/, bench/).

LIBRARY = ("models", "twin", "tuning", "viewer", "servotwin")
MAX_MODULE_LINES = 800
MAX_FUNCTION_LINES = 120
CLI_DISPATCHER = "servotwin.cli"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO_ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _library_modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in LIBRARY for p in sorted((REPO_ROOT / pkg).rglob("*.py"))}


def _imports(path: Path, modules) -> list[tuple[str, str | None, int]]:
    """``(module imported, name taken from it or None, line)`` for every import in ``path``."""
    name = _module_name(path) if any(path.is_relative_to(REPO_ROOT / p) for p in LIBRARY) else path.stem
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def known(dotted: str) -> str | None:
        parts = dotted.split(".")
        while parts and ".".join(parts) not in modules:
            parts.pop()
        return ".".join(parts) or None

    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(m, None, node.lineno) for a in node.names if (m := known(a.name))]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for a in node.names:
                if f"{source}.{a.name}" in modules:  # ``from twin import arm``: the submodule
                    out.append((f"{source}.{a.name}", None, node.lineno))
                elif m := known(source):
                    out.append((m, a.name, node.lineno))
    return out


def _rel(path: Path) -> str:
    return str(path.relative_to(REPO_ROOT))


def test_no_import_cycle_between_modules():
    modules = _library_modules()
    graph = {m: {dep for dep, _, _ in _imports(p, modules) if dep != m} for m, p in modules.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    detail = []
    for comp in cycles:
        edges = [f"{_rel(modules[m])}:{line} imports {dep}" for m in comp
                 for dep, _, line in _imports(modules[m], modules) if dep in comp and dep != m]
        detail.append(" <-> ".join(comp) + "\n      " + "\n      ".join(edges))
    assert not cycles, "import cycles (function-level imports included):\n  " + "\n  ".join(detail)


def test_only_the_dispatcher_imports_command_modules():
    modules = _library_modules()
    users = [*((m, p) for m, p in modules.items() if m != CLI_DISPATCHER),
             *((p.stem, p) for d in ("examples", "bench") for p in sorted((REPO_ROOT / d).glob("*.py")))]
    bad = [f"{_rel(p)}:{line} imports {dep}" for _, p in users for dep, _, line in _imports(p, modules)
           if dep.rpartition(".")[2].endswith("_cli")]
    assert not bad, f"only {CLI_DISPATCHER} may import a *_cli module (move what they need to the library):\n  " \
        + "\n  ".join(bad)


def test_no_module_imports_another_modules_private_name():
    modules = _library_modules()
    bad = [f"{_rel(p)}:{line} imports {name} from {dep}" for m, p in modules.items()
           for dep, name, line in _imports(p, modules)
           if name and name.startswith("_") and not name.startswith("__") and dep != m]
    assert not bad, "private names imported across modules (give them a public name where they are shared):\n  " \
        + "\n  ".join(bad)


def _public_definitions(tree: ast.Module):
    """Public module-level functions and classes, and the public methods of public classes."""
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and not node.name.startswith("_"):
            yield node.name, node
            if isinstance(node, ast.ClassDef):
                for sub in node.body:
                    if (isinstance(sub, (ast.FunctionDef, ast.AsyncFunctionDef)) and not sub.name.startswith("_")
                            and not any(isinstance(d, ast.Attribute) and d.attr in ("setter", "deleter")
                                        for d in sub.decorator_list)):
                        yield f"{node.name}.{sub.name}", sub


def test_every_public_function_and_class_has_a_docstring():
    bad = []
    for path in _library_modules().values():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        if ast.get_docstring(tree) is None:
            bad.append(f"{_rel(path)}: the module (say what it owns)")
        bad += [f"{_rel(path)}:{node.lineno} {name}" for name, node in _public_definitions(tree)
                if ast.get_docstring(node) is None]
    assert not bad, f"{len(bad)} public definitions without a docstring:\n  " + "\n  ".join(bad)


def test_no_module_over_800_lines():
    bad = [f"{_rel(p)}: {n} lines" for p in _library_modules().values()
           if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES]
    assert not bad, f"modules over {MAX_MODULE_LINES} lines (split them by concept):\n  " + "\n  ".join(bad)


def test_no_function_over_120_lines():
    bad = []
    for path in _library_modules().values():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    bad.append(f"{_rel(path)}:{node.lineno} {node.name}: {n} lines")
    assert not bad, f"functions over {MAX_FUNCTION_LINES} lines:\n  " + "\n  ".join(bad)
