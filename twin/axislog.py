"""Axis logs (``axis-log/1``): the strict reader and the atomic writer.

A log is two files with one stem: ``NAME.csv`` (samples) and ``NAME.json`` (metadata),
exactly as ``shared/spec/axis-log.md`` defines them. The reader rejects anything else
with one :class:`~twin.errors.LogFormatError` that names the file, the column or field,
the 1-based line number and what to do.

Decisions the spec leaves open (documented in ``docs/data.md``):

* A UTF-8 byte-order mark is rejected ("save the file as UTF-8 without BOM").
* Line endings ``\\n`` or ``\\r\\n``; spaces around a number are allowed.
* Literal ``nan`` / ``inf`` text is an error; an EMPTY field is a missing sample (NaN),
  counted per column in :attr:`AxisLog.missing`. ``t`` may have no missing sample.
* A column that is entirely empty counts as absent: a log whose only motion column
  (``pos``/``vel``) or only effort column (``i_q``/``effort``) is entirely empty is refused.
* Magnitude bounds (:data:`BOUNDS`), beyond which a value is taken to be a unit or
  scaling mistake: ``|pos|, |pos_ref|`` <= 1e8 [rad or m], ``|vel|, |vel_ref|`` <= 1e5
  [rad/s or m/s], ``|i_q|, |i_q_ref|`` <= 1e4 [A], ``|u_q|`` <= 1e5 [V], ``|effort|`` <=
  1e7 [N m or N], ``|q1..q6|`` <= 1e4 [rad], ``|t|`` <= 1e9 [s] and the span of ``t`` <=
  1e6 [s]. Unknown columns are only checked for finiteness.
* Sampling jitter: :attr:`AxisLog.jitter` = max |dt_k - median dt| [s]; a warning is added
  when it exceeds 5 % of the median dt.

Numbers are parsed by a compiled, correctly rounded parser (``twin.decimal_parse``) (Clinger fast path +
Eisel-Lemire, with Python's ``float`` as the fallback for the rare ambiguous case), so
reading is bit-exact and a 1.2 M-row log reads in well under a second. A file above
``PIECEWISE_MIN_BYTES`` (64 MB) is read in 16 MB pieces of whole lines straight into its
columns (``_read_piecewise``: peak memory the columns plus one piece, not the whole text
plus a table); anything but plain samples there (comments, CR, a bad field) sends it to
the whole-file path, which words the error. The writer uses
``repr`` (shortest round-trip digits), so write -> read is bit-for-bit.
"""

from __future__ import annotations

import codecs
import json
import math
import os
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from twin.decimal_parse import EXACT_P10, P10_HI, P10_LO, parse_csv_block
from twin.errors import LogFormatError, ParameterError
from twin.structure import DriveStructure

FORMAT = "axis-log/1"
MOTION_COLUMNS = ("pos", "vel")
EFFORT_COLUMNS = ("i_q", "effort")
KNOWN_COLUMNS = ("t", "pos", "vel", "pos_ref", "vel_ref", "i_q", "i_q_ref", "u_q", "effort",
                 "q1", "q2", "q3", "q4", "q5", "q6")
#: Largest plausible |value| per known column (beyond it: a unit or scaling mistake).
BOUNDS: dict[str, float] = {
    "t": 1e9, "pos": 1e8, "pos_ref": 1e8, "vel": 1e5, "vel_ref": 1e5,
    "i_q": 1e4, "i_q_ref": 1e4, "u_q": 1e5, "effort": 1e7,
    **{f"q{k}": 1e4 for k in range(1, 7)},
}
UNITS: dict[str, str] = {
    "t": "s", "pos": "rad or m", "pos_ref": "rad or m", "vel": "rad/s or m/s",
    "vel_ref": "rad/s or m/s", "i_q": "A", "i_q_ref": "A", "u_q": "V", "effort": "N m or N",
    **{f"q{k}": "rad" for k in range(1, 7)},
}
MAX_T_SPAN = 1e6  # [s]
_UMASK = os.umask(0o022)
os.umask(_UMASK)
JITTER_WARN = 0.05  # fraction of the median dt

# ----------------------------------------------------------------------------------------
# The AxisLog value.
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AxisLog:
    """One drive axis's recorded samples and metadata (``axis-log/1``).

    Attributes:
        t: Sample times [s], strictly increasing (read-only array).
        columns: Every column but ``t``, by name (read-only arrays; NaN = missing sample).
        meta: The JSON metadata (``format`` is ``axis-log/1``).
        path: Stem the log was read from or written to (``None`` if built in memory).
        jitter: Max |dt_k - median dt| [s] (0 for fewer than 3 samples).
        missing: Missing (empty) samples per column.
        warnings: Non-fatal findings (unknown columns, irregular sampling).
    """

    t: np.ndarray
    columns: dict[str, np.ndarray]
    meta: dict[str, Any]
    path: Path | None = None
    jitter: float = 0.0
    missing: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @classmethod
    def from_arrays(cls, t, columns: Mapping[str, Any], meta: Mapping[str, Any] | None = None,
                    *, path: str | os.PathLike | None = None) -> "AxisLog":
        """Build and validate a log from arrays (the same checks as the reader).

        Args:
            t: Sample times [s], strictly increasing, finite.
            columns: Column name -> 1-D array of len(t) (SI units; NaN = missing sample).
            meta: JSON metadata; ``format`` is filled in when absent.
            path: Optional stem to remember.
        """
        where = "in-memory axis log" if path is None else str(path)
        meta = dict(meta or {})
        meta.setdefault("format", FORMAT)
        _check_meta(meta, where)
        t = np.array(t, dtype=np.float64, copy=True).reshape(-1)
        cols: dict[str, np.ndarray] = {}
        for name, values in columns.items():
            arr = np.array(values, dtype=np.float64, copy=True).reshape(-1)
            if arr.size != t.size:
                raise LogFormatError(f"{where}: column {name!r} has {arr.size} samples but t has {t.size}; "
                                     "give every column one value per sample (NaN for a missing one)")
            cols[str(name)] = arr
        names = ["t", *cols]
        _check_header(names, where)
        if t.size == 0:
            raise LogFormatError(f"{where}: the log has no samples; record at least one row")
        if np.isinf(t).any() or np.isnan(t).any():
            k = int(np.flatnonzero(~np.isfinite(t))[0])
            raise LogFormatError(f"{where}: column 't' at sample {k} is {float(t[k])!r}; t must be finite in every row")
        for name, arr in cols.items():
            if np.isinf(arr).any():
                k = int(np.flatnonzero(np.isinf(arr))[0])
                raise LogFormatError(f"{where}: column {name!r} at sample {k} is {float(arr[k])!r}; values must be "
                                     "finite (use NaN only for a missing sample)")
        return _finish(t, cols, meta, where, lambda k: f"sample {k}", None if path is None else _stem(path))

    # -- known columns ----------------------------------------------------------------
    def column(self, name: str) -> np.ndarray | None:
        """The named column, or ``None`` when the log does not have it."""
        return self.t if name == "t" else self.columns.get(name)

    pos = property(lambda self: self.column("pos"), doc="Axis position [rad or m] or None.")
    vel = property(lambda self: self.column("vel"), doc="Axis velocity [rad/s or m/s] or None.")
    pos_ref = property(lambda self: self.column("pos_ref"), doc="Position reference [rad or m] or None.")
    vel_ref = property(lambda self: self.column("vel_ref"), doc="Speed reference [rad/s or m/s] or None.")
    i_q = property(lambda self: self.column("i_q"), doc="Measured q-axis current [A] or None.")
    i_q_ref = property(lambda self: self.column("i_q_ref"), doc="q-axis current reference [A] or None.")
    u_q = property(lambda self: self.column("u_q"), doc="q-axis voltage command [V] or None.")
    effort = property(lambda self: self.column("effort"), doc="Torque [N m] / force [N] or None.")

    @property
    def q(self) -> np.ndarray | None:
        """Arm joint positions q1..q6 [rad] as an (N, 6) array, or None unless all six exist."""
        names = [f"q{k}" for k in range(1, 7)]
        if not all(n in self.columns for n in names):
            return None
        return np.column_stack([self.columns[n] for n in names])

    @property
    def dt(self) -> float:
        """Median sample time [s] (NaN for a single sample)."""
        return float(np.median(np.diff(self.t))) if self.t.size > 1 else math.nan

    @property
    def duration(self) -> float:
        """t[-1] - t[0] [s]."""
        return float(self.t[-1] - self.t[0])

    def __len__(self) -> int:
        return int(self.t.size)

    def has(self, col: str) -> bool:
        """True when the column exists and holds at least one sample."""
        arr = self.column(col)
        return arr is not None and bool(np.isfinite(arr).any())

    def require(self, meta_field: str):
        """Value of a (dotted) metadata field, e.g. ``"motor.kt"``; raises LogFormatError if absent.

        Use it where an operation needs the field, so the message names it.
        """
        node: Any = self.meta
        for part in meta_field.split("."):
            if not isinstance(node, dict) or node.get(part) is None:
                where = f"{self.path}.json" if self.path is not None else "the log's metadata"
                raise LogFormatError(f"{where}: field {meta_field!r} is required for this operation but is "
                                     f"missing; add it to the JSON (see shared/spec/axis-log.md)")
            node = node[part]
        return node

    def slice_time(self, t0: float | None = None, t1: float | None = None) -> "AxisLog":
        """The samples with t0 <= t < t1 [s] (None = open end) as a new log."""
        lo = 0 if t0 is None else int(np.searchsorted(self.t, t0, side="left"))
        hi = self.t.size if t1 is None else int(np.searchsorted(self.t, t1, side="left"))
        if hi <= lo:
            raise LogFormatError(f"{self.path or 'axis log'}: no sample in [{t0}, {t1}) s; the log spans "
                                 f"[{self.t[0]:g}, {self.t[-1]:g}] s")
        return self._take(slice(lo, hi))

    def rows(self, start: int, stop: int) -> "AxisLog":
        """Samples ``start:stop`` (indices, 0 <= start < stop <= len) as a new log."""
        if not 0 <= start < stop <= self.t.size:
            raise LogFormatError(f"{self.path or 'axis log'}: rows {start}:{stop} are outside its "
                                 f"{self.t.size} samples")
        return self._take(slice(start, stop))

    def split(self, fraction: float) -> tuple["AxisLog", "AxisLog"]:
        """(train, held_out): the first ``fraction`` of the samples and the rest, in time order."""
        if not 0.0 < fraction < 1.0:
            raise LogFormatError(f"split fraction {fraction!r} is outside (0, 1); give e.g. 0.7")
        k = int(round(fraction * self.t.size))
        if k < 1 or k >= self.t.size:
            raise LogFormatError(f"split({fraction}) of a {self.t.size}-sample log leaves one part empty")
        return self._take(slice(0, k)), self._take(slice(k, None))

    def _take(self, sl: slice) -> "AxisLog":
        t = self.t[sl].copy()
        cols = {n: a[sl].copy() for n, a in self.columns.items()}
        for a in (t, *cols.values()):
            a.setflags(write=False)
        return AxisLog(t, cols, dict(self.meta), self.path, _jitter(t),
                       {n: int(np.isnan(a).sum()) for n, a in cols.items()}, list(self.warnings))


# ----------------------------------------------------------------------------------------
# Validation shared by reader and writer.
# ----------------------------------------------------------------------------------------
def _stem(path: str | os.PathLike) -> Path:
    p = Path(path)
    if p.suffix.lower() in (".csv", ".json"):
        p = p.with_suffix("")
    return p


def _pair(path: str | os.PathLike) -> tuple[Path, Path]:
    stem = _stem(path)
    return Path(f"{stem}.csv"), Path(f"{stem}.json")


def _check_header(names: list[str], where: str) -> None:
    if not names or names[0] != "t":
        if "t" in names:
            raise LogFormatError(f"{where}: column 't' must be the first column (found at position "
                                 f"{names.index('t') + 1}); move it first")
        raise LogFormatError(f"{where}: required column 't' [s] is missing (header: {','.join(names)}); "
                             "the first column must be t")
    for k, n in enumerate(names):
        if not n:
            raise LogFormatError(f"{where}: header field {k + 1} is empty; name every column")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise LogFormatError(f"{where}: duplicate column name(s) {dup} in the header; each column once")
    if not any(n in names for n in MOTION_COLUMNS):
        raise LogFormatError(f"{where}: no motion column; axis-log/1 needs 'pos' or 'vel' "
                             f"(header: {','.join(names)})")
    if not any(n in names for n in EFFORT_COLUMNS):
        raise LogFormatError(f"{where}: no effort column; axis-log/1 needs 'i_q' or 'effort' "
                             f"(header: {','.join(names)})")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_meta(meta: Any, where: str) -> None:
    """Validate the JSON metadata types and ranges (every field but format optional)."""
    if not isinstance(meta, dict):
        raise LogFormatError(f"{where}: the JSON must be an object {{...}}, got {type(meta).__name__}")
    fmt = meta.get("format")
    if fmt is None:
        raise LogFormatError(f"{where}: field 'format' is missing; add \"format\": \"{FORMAT}\"")
    if fmt != FORMAT:
        raise LogFormatError(f"{where}: field 'format' is {fmt!r}; this reader reads only {FORMAT!r}")

    def bad(name, value, what):
        raise LogFormatError(f"{where}: field {name!r} = {value!r} is invalid; it must be {what}")

    def positive(name, value):
        if not _is_number(value) or value <= 0:
            bad(name, value, "a positive number")

    def choice(name, value, options):
        if value not in options:
            bad(name, value, "one of " + ", ".join(repr(o) for o in options))

    if meta.get("joint_type") is not None:
        choice("joint_type", meta["joint_type"], ("revolute", "prismatic"))
    if meta.get("side") is not None:
        choice("side", meta["side"], ("motor", "link"))
    if meta.get("axis") is not None:
        a = meta["axis"]
        if not isinstance(a, int) or isinstance(a, bool) or a < 1:
            bad("axis", a, "a positive integer (1 for the first axis)")
    if meta.get("gear_ratio") is not None:
        positive("gear_ratio", meta["gear_ratio"])
    for key in ("source", "notes"):
        if meta.get(key) is not None and not isinstance(meta[key], str):
            bad(key, meta[key], "a string")
    motor = meta.get("motor")
    if motor is not None:
        if not isinstance(motor, dict):
            bad("motor", motor, "an object")
        for key in ("kt", "ke", "R_nominal", "L_nominal", "J_rotor"):
            if motor.get(key) is not None:
                positive(f"motor.{key}", motor[key])
        pp = motor.get("pole_pairs")
        if pp is not None and (not isinstance(pp, int) or isinstance(pp, bool) or pp < 1):
            bad("motor.pole_pairs", pp, "a positive integer")
    ctl = meta.get("controller")
    if ctl is not None:
        if not isinstance(ctl, dict):
            bad("controller", ctl, "an object")
        if ctl.get("type") is not None:
            choice("controller.type", ctl["type"], ("pi-pi", "fopi-fopi"))
        for key in ("dt", "i_max"):
            if ctl.get(key) is not None:
                positive(f"controller.{key}", ctl[key])
        for loop in ("speed", "current"):
            g = ctl.get(loop)
            if g is None:
                continue
            if not isinstance(g, dict):
                bad(f"controller.{loop}", g, "an object with kp, ki, lambda")
            for key in ("kp", "ki"):
                if g.get(key) is not None and (not _is_number(g[key]) or g[key] < 0):
                    bad(f"controller.{loop}.{key}", g[key], "a number >= 0")
            lam = g.get("lambda")
            if lam is not None and (not _is_number(lam) or not 0 < lam <= 2):
                bad(f"controller.{loop}.lambda", lam, "a number in (0, 2] (1 = integer order)")
        _check_structure(ctl, None, where)


def _check_structure(ctl: dict, dt: float | None, where: str) -> None:
    """Validate ``controller.structure`` / ``controller.u_max`` (:class:`twin.structure.DriveStructure`)."""
    try:
        DriveStructure.from_meta(ctl, dt)
    except ParameterError as exc:
        raise LogFormatError(f"{where}: field {exc}") from None


def _jitter(t: np.ndarray) -> float:
    if t.size < 3:
        return 0.0
    d = np.diff(t)
    return float(np.max(np.abs(d - np.median(d))))


def _finish(t, cols, meta, where, locate, path) -> AxisLog:
    """Common checks on parsed arrays; build the read-only AxisLog."""
    d = np.diff(t)
    if d.size and not (d > 0).all():
        k = int(np.flatnonzero(d <= 0)[0]) + 1
        what = "duplicates" if d[k - 1] == 0 else "is earlier than"
        raise LogFormatError(f"{where}: column 't' at {locate(k)} ({float(t[k])!r} s) {what} the previous sample "
                             f"({float(t[k - 1])!r} s); t must be strictly increasing: sort the rows and drop duplicates")
    if abs(t[-1] - t[0]) > MAX_T_SPAN or np.abs(t).max() > BOUNDS["t"]:
        raise LogFormatError(f"{where}: column 't' spans {t[0]:g} .. {t[-1]:g} s; the limits are a span of "
                             f"{MAX_T_SPAN:g} s and |t| <= {BOUNDS['t']:g} s: t must be in seconds")
    for name, arr in cols.items():
        bound = BOUNDS.get(name)
        if bound is None:
            continue
        over = np.abs(arr) > bound  # NaN compares False
        if over.any():
            k = int(np.flatnonzero(over)[0])
            raise LogFormatError(f"{where}: column {name!r} at {locate(k)} is {float(arr[k])!r}, beyond the plausible "
                                 f"|{name}| <= {bound:g} [{UNITS[name]}]; check the unit/scaling (files are SI)")
    missing = {n: int(np.isnan(a).sum()) for n, a in cols.items()}
    warnings: list[str] = []
    for group, label in ((MOTION_COLUMNS, "motion"), (EFFORT_COLUMNS, "effort")):
        present = [n for n in group if n in cols]
        if present and all(missing[n] == t.size for n in present):
            raise LogFormatError(f"{where}: required {label} column(s) {present} hold no sample at all (every "
                                 f"field empty); record {' or '.join(group)}")
    for n, count in missing.items():
        if count == t.size:
            warnings.append(f"column {n!r} is entirely empty")
    unknown = [n for n in cols if n not in KNOWN_COLUMNS]
    if unknown:
        warnings.append(f"unknown column(s) kept but not interpreted: {', '.join(unknown)}")
    ctl = meta.get("controller")
    if isinstance(ctl, dict) and ctl.get("dt") is None and ctl.get("structure") and t.size >= 2:
        _check_structure(ctl, float(np.median(d)), where)   # Nyquist etc. against the log's dt
    jit = _jitter(t)
    if t.size >= 3:
        med = float(np.median(d))
        if jit > JITTER_WARN * med:
            warnings.append(f"irregular sampling: dt varies by up to {jit:.3g} s around its median {med:.3g} s")
    t.setflags(write=False)
    for a in cols.values():
        a.setflags(write=False)
    return AxisLog(t, cols, meta, path, jit, missing, warnings)


# ----------------------------------------------------------------------------------------
# Reading.
# ----------------------------------------------------------------------------------------
def _read_meta(json_path: Path) -> dict:
    if not json_path.is_file():
        raise LogFormatError(f"{json_path}: metadata file is missing; an axis log is NAME.csv + NAME.json "
                             f"with at least {{\"format\": \"{FORMAT}\"}}")
    raw = json_path.read_bytes()
    if raw.startswith(codecs.BOM_UTF8):
        raise LogFormatError(f"{json_path}: starts with a UTF-8 byte-order mark (BOM); save it as UTF-8 without BOM")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise LogFormatError(f"{json_path}: line {line}: not valid UTF-8 (byte {raw[exc.start]:#04x}); "
                             "save the file as UTF-8") from None
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LogFormatError(f"{json_path}: line {exc.lineno}: invalid JSON ({exc.msg}); fix the syntax") from None
    _check_meta(meta, str(json_path))
    return meta


def _check_utf8(data: bytes, first_line: int, where: str) -> None:
    """Raise naming the line (first_line = number of lines before ``data``) of a non-UTF-8 byte."""
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = first_line + data.count(b"\n", 0, exc.start) + 1
        raise LogFormatError(f"{where}: line {line}: not valid UTF-8 (byte {data[exc.start]:#04x}); "
                             "save the file as UTF-8") from None


def _parse_rows(raw: bytes, start: int, end: int, ncols: int):
    """Parse raw[start:end] (one sample per line) with the compiled parser, in two threads when large.

    Returns (status, row, col, values[nrows*ncols], fallback, row_start) with row_start
    relative to ``start``; see :func:`parse_csv_block` for status.
    """
    chunks = []  # (first row, rows, byte from, byte to), relative to start
    mid = raw.find(b"\n", start + (end - start) // 2, end) if end - start > 4_000_000 else -1
    if mid > 0:
        n1 = raw.count(b"\n", start, mid) + 1
        n2 = raw.count(b"\n", mid + 1, end) + 1
        chunks = [(0, n1, 0, mid - start), (n1, n2, mid + 1 - start, end - start)]
    else:
        chunks = [(0, raw.count(b"\n", start, end) + 1, 0, end - start)]
    nrows = sum(c[1] for c in chunks)
    buf = np.frombuffer(raw, dtype=np.uint8, count=end - start, offset=start)
    values = np.empty(nrows * ncols, dtype=np.float64)
    bits = values.view(np.uint64)
    fallback = np.zeros(nrows * ncols, dtype=np.bool_)
    row_start = np.zeros(nrows, dtype=np.int64)

    def work(chunk):
        r0, nr, b0, b1 = chunk
        sl = slice(r0 * ncols, (r0 + nr) * ncols)
        st, row, col = parse_csv_block(buf[b0:b1], nr, ncols, values[sl], bits[sl], fallback[sl],
                                        row_start[r0:r0 + nr], P10_HI, P10_LO, EXACT_P10)
        row_start[r0:r0 + nr] += b0
        return st, (row + r0 if st else -1), col

    if len(chunks) == 1:
        results = [work(chunks[0])]
    else:
        with ThreadPoolExecutor(max_workers=2) as pool:
            results = list(pool.map(work, chunks))
    for st, row, col in results:
        if st:
            return st, row, col, values, fallback, row_start
    return 0, -1, -1, values, fallback, row_start


def _token(line: bytes, col: int) -> str:
    fields = line.rstrip(b"\r").split(b",")
    return fields[col].decode("utf-8", "replace").strip() if col < len(fields) else ""


PIECEWISE_MIN_BYTES = 64 << 20  # larger files are read in pieces (peak memory) [bytes]
PIECE_BYTES = 16 << 20  # one piece of text [bytes]


def _read_piecewise(csv_path: Path, meta: dict, where: str, stem: Path) -> AxisLog | None:
    """A big, plain file read in pieces of whole lines straight into its columns.

    Peak memory: the columns plus one piece, instead of the whole text plus the parsed
    table plus the columns. Plain means: no BOM, no comment line, no CR, every line a
    valid sample; on anything else it returns None and the whole-file path reads the
    file (and words the error) as for any file. Values are bit-identical to that path.
    """
    with open(csv_path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        head = fh.read(min(size, 1 << 16))
        nl = head.find(b"\n")
        if nl < 0 or head.startswith((codecs.BOM_UTF8, b"#")) or b"\r" in head:
            return None
        try:
            names = [n.strip() for n in head[:nl].decode("utf-8").split(",")]
            _check_header(names, where)
        except (UnicodeDecodeError, LogFormatError):
            return None
        ncols = len(names)
        pieces = []  # (byte offset, bytes, rows) of whole lines, the last one's trailing blank space dropped
        off = nl + 1
        while off < size:
            fh.seek(off)
            buf = fh.read(PIECE_BYTES)
            if off + len(buf) < size:
                cut = buf.rfind(b"\n")
                if cut <= 0:
                    return None
                buf = buf[:cut]
                step = cut + 1
            else:
                buf = buf.rstrip(b"\n\t ")
                step = size - off
            if buf:
                if b"\r" in buf:
                    return None
                pieces.append((off, len(buf), buf.count(b"\n") + 1))
            off += step
        nrows = sum(p[2] for p in pieces)
        if nrows == 0:
            return None
        columns = [np.empty(nrows, dtype=np.float64) for _ in names]
        r0 = 0
        for off, length, rows in pieces:
            fh.seek(off)
            buf = fh.read(length)
            status, _, _, values, fallback, row_start = _parse_rows(buf, 0, len(buf), ncols)
            if status or row_start.size != rows:
                return None
            for k in np.flatnonzero(fallback):
                r, c = divmod(int(k), ncols)
                b = buf.find(b"\n", int(row_start[r]))
                try:
                    v = float(_token(buf[int(row_start[r]):len(buf) if b < 0 else b], c))
                except ValueError:
                    return None
                if not math.isfinite(v):
                    return None
                values[k] = v
            table = values.reshape(rows, ncols)
            for j, col in enumerate(columns):
                col[r0:r0 + rows] = table[:, j]
            r0 += rows
            del buf, values, table
    t = columns[0]
    if np.isnan(t).any():
        return None
    cols = dict(zip(names[1:], columns[1:]))
    return _finish(t, cols, meta, where, lambda k: f"line {k + 2}", stem)


def read_axis_log(path: str | os.PathLike) -> AxisLog:
    """Read and validate an axis log.

    Args:
        path: ``NAME.csv``, ``NAME.json`` or the stem ``NAME``.

    Returns:
        The validated :class:`AxisLog`.

    Raises:
        LogFormatError: one message naming file, column/field, line and what to do.
    """
    csv_path, json_path = _pair(path)
    if not csv_path.is_file():
        raise LogFormatError(f"{csv_path}: sample file is missing; an axis log is NAME.csv + NAME.json")
    meta = _read_meta(json_path)
    where = str(csv_path)
    if csv_path.stat().st_size > PIECEWISE_MIN_BYTES:
        log = _read_piecewise(csv_path, meta, where, _stem(path))
        if log is not None:
            return log
    raw = csv_path.read_bytes()
    if raw.startswith(codecs.BOM_UTF8):
        raise LogFormatError(f"{where}: starts with a UTF-8 byte-order mark (BOM); save it as UTF-8 without BOM")
    if not raw or raw.isspace():
        raise LogFormatError(f"{where}: the file is empty; it needs a header row (t,...) and samples")
    if b"\r" in raw:
        raw = raw.replace(b"\r\n", b"\n")
    # Header: first line that is not a comment.
    pos, lineno = 0, 1
    while pos < len(raw) and raw.startswith(b"#", pos):
        nl = raw.find(b"\n", pos)
        pos = len(raw) if nl < 0 else nl + 1
        lineno += 1
    if pos >= len(raw) or raw[pos:pos + 4096].isspace():
        raise LogFormatError(f"{where}: the file holds only comments; it needs a header row (t,...) and samples")
    nl = raw.find(b"\n", pos)
    header_end = len(raw) if nl < 0 else nl
    _check_utf8(raw[:header_end], 0, where)
    names = [n.strip() for n in raw[pos:header_end].decode("utf-8").split(",")]
    header_line = lineno
    _check_header(names, where)
    # Data block raw[start:end] (no copy), trailing blank space dropped.
    start, end = min(header_end + 1, len(raw)), len(raw)
    while end > start and raw[end - 1] in b"\n\t ":
        end -= 1
    if end <= start:
        raise LogFormatError(f"{where}: header only, no samples; record at least one row after the header")
    ncols = len(names)
    line_numbers = None
    status, row, col, values, fallback, row_start = _parse_rows(raw, start, end, ncols)
    if status == 3:
        # Comment lines between samples: drop them, remember the data lines' numbers.
        _check_utf8(raw[start:end], header_line, where)
        lines = raw[start:end].split(b"\n")
        keep = [k for k, ln in enumerate(lines) if not ln.startswith(b"#")]
        line_numbers = np.array(keep, dtype=np.int64) + header_line + 1
        raw = b"\n".join(lines[k] for k in keep).rstrip(b"\n\t ")
        start, end = 0, len(raw)
        if end <= start:
            raise LogFormatError(f"{where}: header only, no samples; record at least one row after the header")
        status, row, col, values, fallback, row_start = _parse_rows(raw, start, end, ncols)
    nrows = row_start.size

    def line_of(k: int) -> int:
        return int(line_numbers[k]) if line_numbers is not None else header_line + 1 + k

    def line_text(r: int) -> bytes:
        a = start + int(row_start[r])
        b = raw.find(b"\n", a, end)
        return raw[a:end if b < 0 else b]

    if status in (1, 2):
        _check_utf8(line_text(row), line_of(row) - 1, where)
    if status == 1:
        is_last = row == nrows - 1
        hint = "the last line looks truncated (the file was cut off?)" if (is_last and col < ncols) else \
            "every row needs one field per header column (leave a field empty for a missing sample)"
        raise LogFormatError(f"{where}: line {line_of(row)}: {col} fields but the header has {ncols}; {hint}")
    if status == 2:
        tok = _token(line_text(row), col)
        low = tok.lower().lstrip("+-")
        if low in ("nan", "inf", "infinity"):
            raise LogFormatError(f"{where}: line {line_of(row)}, column {names[col]!r}: literal {tok!r} is not "
                                 "allowed; values must be finite (leave the field empty for a missing sample)")
        raise LogFormatError(f"{where}: line {line_of(row)}, column {names[col]!r}: {tok!r} is not a number; "
                             "write plain decimal numbers (e.g. 1.5e-3)")
    for k in np.flatnonzero(fallback):
        r, c = divmod(int(k), ncols)
        tok = _token(line_text(r), c)
        v = float(tok)
        if not math.isfinite(v):
            raise LogFormatError(f"{where}: line {line_of(r)}, column {names[c]!r}: {tok!r} overflows to "
                                 f"{v}; values must be finite and in SI units")
        values[k] = v
    del raw, fallback  # the text is no longer needed: free it before the column copies (peak memory)
    table = values.reshape(nrows, ncols)
    t = table[:, 0].copy()
    if np.isnan(t).any():
        k = int(np.flatnonzero(np.isnan(t))[0])
        raise LogFormatError(f"{where}: line {line_of(k)}, column 't' is empty; t must be given in every row")
    cols = {n: table[:, j].copy() for j, n in enumerate(names) if j > 0}
    del table, values
    return _finish(t, cols, meta, where, lambda k: f"line {line_of(k)}", _stem(path))


# ----------------------------------------------------------------------------------------
# Writing.
# ----------------------------------------------------------------------------------------
def _format_column(a: np.ndarray) -> list[str]:
    """Shortest round-trip decimal text per value (numpy's Dragon4, as ``repr``); NaN -> ''."""
    out = a.astype(str).tolist()
    if np.isnan(a).any():
        for k in np.flatnonzero(np.isnan(a)):
            out[k] = ""
    return out


def write_axis_log(log_or_t, path: str | os.PathLike, meta: Mapping[str, Any] | None = None, *,
                   columns: Mapping[str, Any] | None = None) -> Path:
    """Write an axis log atomically (both files, or neither on failure).

    Args:
        log_or_t: An :class:`AxisLog`, or the sample times ``t`` [s] (then give ``columns``).
        path: ``NAME.csv``, ``NAME.json`` or the stem; the folder must exist.
        meta: Metadata; for an AxisLog it updates the log's own meta.
        columns: Column name -> array (SI), when ``log_or_t`` is ``t``.

    Returns:
        The stem written.

    Both files are written to temporary names in the target folder, flushed to disk, and
    then renamed over the targets with ``os.replace`` (JSON first, CSV last). An error
    before the renames leaves any existing pair untouched and no temporary file behind.
    Floats are written with the shortest digits that round-trip exactly (as ``repr``); a NaN
    (missing sample) becomes an empty field.
    """
    if isinstance(log_or_t, AxisLog):
        merged = {**log_or_t.meta, **(meta or {})}
        log = AxisLog.from_arrays(log_or_t.t, log_or_t.columns, merged, path=path)
    else:
        if columns is None:
            raise LogFormatError("write_axis_log(t, path, meta, columns=...) needs the columns when given t")
        log = AxisLog.from_arrays(log_or_t, columns, meta, path=path)
    csv_path, json_path = _pair(path)
    folder = csv_path.parent
    if not folder.is_dir():
        raise LogFormatError(f"{folder}: output folder does not exist; create it first")
    names = ["t", *log.columns]
    strcols = [_format_column(log.t)] + [_format_column(log.columns[n]) for n in names[1:]]
    csv_text = ",".join(names) + "\n" + "\n".join(map(",".join, zip(*strcols))) + "\n"
    temps: list[str] = []

    def write_temp(text: str) -> None:
        fd, tmp = tempfile.mkstemp(prefix=f".{csv_path.stem}.", suffix=".tmp", dir=folder)
        temps.append(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual permissions
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())

    try:
        write_temp(csv_text)
        try:
            json_text = json.dumps(log.meta, indent=2, allow_nan=False) + "\n"
        except (TypeError, ValueError) as exc:
            raise LogFormatError(f"{json_path}: metadata cannot be written as JSON ({exc}); use plain "
                                 "strings, finite numbers, lists and objects") from None
        write_temp(json_text)
        os.replace(temps[1], json_path)
        os.replace(temps[0], csv_path)
        temps.clear()
    except OSError as exc:
        raise LogFormatError(f"{csv_path}: could not write the axis log ({exc}); check the folder and space") from None
    finally:
        for tmp in temps:
            try:
                os.unlink(tmp)
            except OSError:
                pass
    return _stem(path)
