"""Planned outputs: every file or folder a command writes, checked before the work, written at the end.

A command declares its outputs up front in an :class:`OutputPlan` and calls
:meth:`OutputPlan.check` before any computation: each path's folder must exist, a file
must not be a folder and a folder must not be a file, and the folder must really take a
new file (a temporary file is created and removed there; ``/proc`` fails). At the end
everything is written through :meth:`OutputPlan.staging`, all or nothing:

* a file is staged as a temporary file in its target folder (same name with a
  ``.tmp-...`` infix, extension kept so writers such as matplotlib pick the format), an
  axis log as a temporary ``.csv`` + ``.json`` pair;
* a folder that does not exist yet is staged as a temporary sibling folder and renamed
  into place; a folder that exists already is kept: its new files are staged in a
  temporary folder inside it and moved up one by one (other files in it are left alone);
  a folder with ``marker`` (e.g. a report folder) is replaced as a whole, and an existing
  folder without the marker is refused;
* a file whose folder is itself a planned folder output is staged inside that folder's stage.

When the ``with`` block ends without error, every staged file is flushed to disk
(fsync) and renamed into place; if anything fails first, every temporary file and
folder is removed and no target is touched. An ``OSError`` becomes :class:`OutputError`
(one message naming the option, the path and what to do).

:func:`write_json_atomic` (one JSON file, temp + fsync + rename; inf / NaN -> null) is
the one JSON writer of the project; :func:`clean_json` makes data JSON-able.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from twin.errors import TwinError

FILE, FOLDER = "file", "folder"


class OutputError(TwinError):
    """An output path cannot be written (missing folder, a folder where a file is wanted, no permission)."""


@dataclass(frozen=True)
class Output:
    """One planned output.

    Attributes:
        option: CLI option the path came from (``--json``), for messages.
        path: Target path (for an axis log: the stem; its files are ``stem + suffix``).
        kind: ``"file"`` or ``"folder"``.
        suffixes: For a file written as several files (an axis log: ``(".csv", ".json")``),
            the suffixes added to ``path``; empty for a plain file.
        marker: For a folder: an existing folder is replaced as a whole only when it holds
            this file; None: an existing folder is kept and the new files are added to it.
        what: For a folder with a marker: what such a folder is, for the refusal message.
        given: The path as the user gave it, for messages (default: ``path``).
    """

    option: str
    path: Path
    kind: str = FILE
    suffixes: tuple[str, ...] = ()
    marker: str | None = None
    what: str = "folder this command wrote"
    given: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in (FILE, FOLDER):
            raise ValueError(f"Output kind {self.kind!r}; valid: {FILE}, {FOLDER}")

    @property
    def targets(self) -> tuple[Path, ...]:
        """The paths this output creates or replaces."""
        if self.suffixes:
            return tuple(Path(f"{self.path}{s}") for s in self.suffixes)
        return (self.path,)

    def fail(self, problem: str, todo: str) -> OutputError:
        """The OutputError naming this option and path, the problem and what to do."""
        return OutputError(f"{self.option} {self.given or self.path}: {problem}; {todo}")


def _folder_of(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def _probe(folder: Path, out: Output) -> None:
    """Really create and remove a file in ``folder`` (raises OutputError if that fails).

    The folder's access and modification times are put back, so a check leaves no trace.
    """
    try:
        st = os.stat(folder)
        fd, tmp = tempfile.mkstemp(prefix=".servotwin-probe-", suffix=".tmp", dir=folder)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise out.fail(f"cannot write in folder {folder} ({exc.strerror or exc})",
                       "choose a folder you can write to") from None
    try:
        os.utime(folder, ns=(st.st_atime_ns, st.st_mtime_ns))
    except OSError:
        pass


def _fsync_file(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


def _fsync_tree(folder: Path) -> None:
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            _fsync_file(p)


class OutputPlan:
    """The outputs of one command (see the module docstring).

    Example::

        plan = OutputPlan()
        plan.file("--json", args.json)
        plan.axis_log("--log", args.log)
        plan.check()                  # before the work
        ...                           # the work
        with plan.staging() as stage:
            stage.json("--json", data)
            resp.to_axis_log(stage.path("--log"))
    """

    def __init__(self) -> None:
        self._outputs: dict[str, Output] = {}

    def _add(self, out: Output) -> None:
        if out.option in self._outputs:
            raise ValueError(f"output {out.option} planned twice")
        self._outputs[out.option] = out

    def file(self, option: str, path: str | os.PathLike | None) -> "OutputPlan":
        """Plan one file (nothing when ``path`` is None)."""
        if path is not None:
            self._add(Output(option, Path(path), FILE))
        return self

    def axis_log(self, option: str, path: str | os.PathLike | None) -> "OutputPlan":
        """Plan an axis-log/1 pair: ``NAME.csv`` / ``NAME.json`` / ``NAME`` -> both files."""
        if path is not None:
            p = Path(path)
            stem = p.with_suffix("") if p.suffix.lower() in (".csv", ".json") else p
            self._add(Output(option, stem, FILE, (".csv", ".json"), given=str(path)))
        return self

    def folder(self, option: str, path: str | os.PathLike | None, *, marker: str | None = None,
               what: str = "folder this command wrote") -> "OutputPlan":
        """Plan a folder (nothing when ``path`` is None); see :class:`Output` for ``marker``."""
        if path is not None:
            self._add(Output(option, Path(path), FOLDER, marker=marker, what=what))
        return self

    def __contains__(self, option: str) -> bool:
        return option in self._outputs

    def target(self, option: str) -> Path:
        """The final path of a planned output (the stem for an axis log)."""
        return self._outputs[option].path

    def _inside_planned_folder(self, out: Output) -> Output | None:
        parent = _folder_of(out.path).resolve()
        for other in self._outputs.values():
            if other.kind == FOLDER and other is not out and other.path.resolve() == parent:
                return other
        return None

    # ----------------------------------------------------------------- checks
    def check(self) -> "OutputPlan":
        """Validate every planned output now (before the work); raises OutputError."""
        seen: dict[Path, str] = {}
        for out in self._outputs.values():
            for t in out.targets:
                key = t.resolve()
                if key in seen:
                    raise out.fail(f"writes {t}, which {seen[key]} writes too", "give the outputs different names")
                seen[key] = out.option
            if out.kind == FILE:
                self._check_file(out)
            else:
                self._check_folder(out)
        return self

    def _check_file(self, out: Output) -> None:
        if out.given is not None and Path(out.given).is_dir():
            raise out.fail("is a folder", "give a file name (e.g. a path inside that folder)")
        for t in out.targets:
            what = "" if t == out.path else f"{t} "
            if t.is_dir():
                raise out.fail(f"{what}is a folder", "give a file name (e.g. a path inside that folder)")
            if t.exists() and not t.is_file():
                raise out.fail(f"{what}exists and is not a regular file", "give another file name")
        if self._inside_planned_folder(out) is not None:
            return  # written inside that folder's stage; the folder's checks cover it
        folder = _folder_of(out.path)
        if not folder.is_dir():
            raise out.fail(f"folder {folder} does not exist" if not folder.exists() else f"{folder} is not a folder",
                           "create the folder first or give another path")
        _probe(folder, out)

    def _check_folder(self, out: Output) -> None:
        p = out.path
        if p.exists() and not p.is_dir():
            raise out.fail("is a file, not a folder", "give a folder name")
        if p.is_dir():
            if out.marker is not None and not (p / out.marker).is_file():
                raise out.fail(f"exists and is not a {out.what} (no {out.marker} file)",
                               f"choose a new folder (a folder with its {out.marker} file is replaced)")
            _probe(p, out)
            if out.marker is not None:
                _probe(_folder_of(p), out)  # the replacement is staged beside it
            return
        parent = _folder_of(p)
        if not parent.is_dir():
            raise out.fail(f"parent folder {parent} does not exist", "create it first or give another path")
        _probe(parent, out)

    # ----------------------------------------------------------------- writing
    @contextmanager
    def staging(self) -> Iterator["Stage"]:
        """Stage every output; commit them all when the block ends without error (module docstring)."""
        stage = Stage(self)
        try:
            yield stage
            stage._commit()
        except OSError as exc:
            stage._discard()
            raise OutputError(f"{stage._blame(exc)}: could not write ({exc.strerror or exc}); nothing was "
                              "written: check the folder's permissions and free space") from None
        except BaseException:
            stage._discard()
            raise


class Stage:
    """Temporary paths of a plan's outputs, committed by :meth:`OutputPlan.staging`."""

    def __init__(self, plan: OutputPlan) -> None:
        self.plan = plan
        self.token = uuid.uuid4().hex[:10]
        self._folders: dict[str, Path] = {}   # option -> staged folder
        self._files: dict[str, Path] = {}     # option -> staged path (stem for an axis log)
        self._current: str | None = None

    # -- what the command calls
    def path(self, option: str) -> Path:
        """The temporary path to write ``option``'s output to (a folder is created)."""
        self._current = option
        out = self.plan._outputs[option]
        if out.kind == FOLDER:
            if option not in self._folders:
                self._folders[option] = self._make_folder(out)
            return self._folders[option]
        if option not in self._files:
            home = self.plan._inside_planned_folder(out)
            if home is not None:
                self._files[option] = self.path(home.option) / out.path.name
                self._current = option
            else:
                name = out.path.name
                stem, ext = (name, "") if out.suffixes else (Path(name).stem, Path(name).suffix)
                self._files[option] = _folder_of(out.path) / f".{stem}.tmp-{self.token}{ext}"
        return self._files[option]

    def json(self, option: str, data) -> Path:
        """Write ``clean_json(data)`` as ``option``'s staged file."""
        path = self.path(option)
        _write_text(path, _json_text(data))
        return path

    # -- internals
    def _make_folder(self, out: Output) -> Path:
        p = out.path
        if p.is_dir() and out.marker is None:
            staged = p / f".{p.name}.tmp-{self.token}"
        else:
            staged = _folder_of(p) / f".{p.name}.tmp-{self.token}"
        staged.mkdir()
        os.chmod(staged, 0o777 & ~_umask())
        return staged

    def _blame(self, exc: OSError) -> str:
        name = getattr(exc, "filename", None)
        for option, staged in {**self._files, **self._folders}.items():
            if name is not None and str(name).startswith(str(staged)):
                return self._label(option)
        if self._current is not None:
            return self._label(self._current)
        return "output"

    def _label(self, option: str) -> str:
        out = self.plan._outputs[option]
        return f"{option} {out.given or out.path}"

    def _staged_files(self, option: str) -> list[tuple[Path, Path]]:
        out = self.plan._outputs[option]
        staged = self._files[option]
        if out.suffixes:
            return [(Path(f"{staged}{s}"), t) for s, t in zip(out.suffixes, out.targets)]
        return [(staged, out.path)]

    def _commit(self) -> None:
        missing = [o for o in self.plan._outputs if o not in self._files and o not in self._folders]
        if missing:
            raise RuntimeError(f"planned outputs not written: {', '.join(missing)}")
        for option in self._files:
            for src, _ in self._staged_files(option):
                if not src.is_file():
                    raise RuntimeError(f"{option}: the writer did not write {src}")
                _fsync_file(src)
        for staged in self._folders.values():
            _fsync_tree(staged)
        inside = {o for o in self._files if self.plan._inside_planned_folder(self.plan._outputs[o]) is not None}
        for option in self._files:
            if option not in inside:
                for src, dst in self._staged_files(option):
                    os.replace(src, dst)
        for option, staged in self._folders.items():
            out = self.plan._outputs[option]
            self._current = option
            if staged.parent == out.path:  # merge into the existing folder
                for p in sorted(staged.iterdir()):
                    os.replace(p, out.path / p.name)
                staged.rmdir()
            elif out.path.exists():  # replace a marked folder as a whole
                old = _folder_of(out.path) / f".{out.path.name}.old-{self.token}"
                os.replace(out.path, old)
                os.replace(staged, out.path)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(staged, out.path)
        self._files.clear()
        self._folders.clear()

    def _discard(self) -> None:
        for option in list(self._files):
            for src, _ in self._staged_files(option):
                try:
                    src.unlink()
                except OSError:
                    pass
        for staged in self._folders.values():
            shutil.rmtree(staged, ignore_errors=True)
        self._files.clear()
        self._folders.clear()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _write_text(path: Path, text: str) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())


# ----------------------------------------------------------------------------- JSON
def clean_json(x):
    """Recursively turn numpy scalars / arrays into JSON types; inf and NaN -> None."""
    import numpy as np

    if isinstance(x, dict):
        return {str(k): clean_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean_json(v) for v in x]
    if isinstance(x, np.ndarray):
        return [clean_json(v) for v in x.tolist()]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _json_text(data) -> str:
    return json.dumps(clean_json(data), indent=2, allow_nan=False) + "\n"


def write_json_atomic(path: str | os.PathLike, data, *, option: str = "--json") -> Path:
    """Write ``clean_json(data)`` to ``path`` alone: checked, staged (fsync), renamed.

    Raises:
        OutputError: The path cannot be written (nothing is written).
    """
    plan = OutputPlan().file(option, path).check()
    with plan.staging() as stage:
        stage.json(option, data)
    return Path(path)


def check_output_folder(path: str | os.PathLike | None, option: str = "--json") -> None:
    """Raise OutputError now if the file ``path`` cannot be written (call before long work)."""
    OutputPlan().file(option, path).check()


__all__ = ["OutputPlan", "Output", "Stage", "OutputError", "write_json_atomic", "check_output_folder", "clean_json"]
