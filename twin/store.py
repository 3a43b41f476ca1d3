"""The twin's database: runs, samples, parameter sets and events (SQLAlchemy 2 Core).

One schema on three backends: SQLite (embedded default; WAL journal, synchronous=NORMAL),
MySQL/MariaDB (``mysql+pymysql://``) and PostgreSQL (``postgresql+psycopg://``). Tables
(names carry an optional ``prefix``, e.g. one per test):

* ``runs(id, name, kind, created, meta JSON, provenance)``
* ``samples(run_id, source, seq, n, t0, t1, t, pos, vel, ..., q6)``: a time series is
  stored in CHUNKS: one row holds ``n`` consecutive samples (``seq`` = index of its first
  sample in the run's stream, 0-based; ``t0``/``t1`` = its first/last time [s]) and, per
  channel, the little-endian float64 bytes of the values (NULL = channel absent; NaN =
  missing sample). One ``append_samples`` call is one transaction; a chunk never spans
  two calls. This layout writes and reads millions of samples per second from Python
  (a row per sample costs a Python tuple per sample and is ~20x slower, see
  ``bench/bench_store.py``) and keeps whole batches whole after a crash.
* ``param_sets(id, run_id, time, kind "drive"|"gains", values JSON, produced_by, notes)``
* ``events(id, run_id, time, kind, payload JSON)`` (``update_sent``, ``verified``,
  ``rolled_back``, ``gap_alarm``, ...).

Times ``created``/``time`` are UNIX seconds [s] (UTC). ``source`` is ``physical`` (the
machine or its stand-in) or ``twin`` (the simulation following it).
"""

from __future__ import annotations

import json
import os
import time as _time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Sequence, Iterator, Mapping

import numpy as np
import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.dialects import mysql
from sqlalchemy.exc import SQLAlchemyError

from twin.axislog import KNOWN_COLUMNS, AxisLog, write_axis_log
from twin.errors import StoreError

CHANNELS: tuple[str, ...] = tuple(c for c in KNOWN_COLUMNS if c != "t")
SOURCES = ("physical", "twin")
PARAM_KINDS = ("drive", "gains")
CHUNK = 65536  # samples per stored chunk at most (512 KiB per channel: below MySQL packet limits)
_URL_HELP = ("sqlite:///PATH, mysql+pymysql://USER@HOST:3306/DB or postgresql+psycopg://USER@HOST:5432/DB")


def _blob() -> sa.types.TypeEngine:
    return sa.LargeBinary().with_variant(mysql.LONGBLOB(), "mysql", "mariadb")


def _json() -> sa.types.TypeEngine:
    return sa.JSON()


class Store:
    """The data store.

    Args:
        url: SQLAlchemy URL or a file path (then SQLite). Default ``sqlite:///servotwin.sqlite``.
        prefix: Table-name prefix (lets several stores share one database).
        connect_timeout: Seconds to wait for a server database [s].
        create: Create the SQLite file and the tables when they are missing (a writer).
            False (every command that only reads a store): the store must exist (the
            SQLite file, this prefix's tables); nothing is created.

    Raises:
        StoreError: the database cannot be reached or opened, or (``create=False``) holds
            no store (names the URL, says what to do).
    """

    def __init__(self, url: str | os.PathLike = "sqlite:///servotwin.sqlite", *, prefix: str = "",
                 connect_timeout: float = 5.0, create: bool = True):
        text = str(url)
        if "://" not in text:
            text = f"sqlite:///{Path(text)}"
        if prefix and not prefix.replace("_", "").isalnum():
            raise StoreError(f"table prefix {prefix!r} may hold only letters, digits and '_'")
        self.prefix = prefix
        try:
            parsed = sa.engine.make_url(text)
        except (SQLAlchemyError, ValueError) as exc:  # ValueError: e.g. a port that is not a number
            raise StoreError(f"store URL {text!r} is not valid ({exc}); use {_URL_HELP}") from None
        self.url = parsed.render_as_string(hide_password=True)
        self.backend = parsed.get_backend_name()
        if not create and self.backend == "sqlite":
            name = parsed.database or ""
            if name in ("", ":memory:") or not Path(name).is_file():
                raise StoreError(f"store {url}: no such SQLite file {name or '(none named)'}; "
                                 "give the store the data were written to")
        kwargs: dict[str, Any] = {}
        if self.backend == "sqlite":
            kwargs["connect_args"] = {"timeout": 30.0}
        elif self.backend in ("mysql", "mariadb"):
            kwargs["connect_args"] = {"connect_timeout": int(max(1, connect_timeout))}
            kwargs["pool_pre_ping"] = True
        elif self.backend == "postgresql":
            kwargs["connect_args"] = {"connect_timeout": int(max(1, connect_timeout))}
            kwargs["pool_pre_ping"] = True
        else:
            raise StoreError(f"store URL {self.url}: backend {self.backend!r} is not supported; use {_URL_HELP}")
        try:
            self.engine = sa.create_engine(parsed, **kwargs)
        except Exception as exc:  # missing driver module, bad arguments
            raise StoreError(f"cannot use the store at {self.url} ({exc}); install the driver or fix the URL "
                             f"({_URL_HELP})") from None
        if self.backend == "sqlite":
            # A reader does not switch the journal mode: that writes to the file (a store is WAL since its creation).
            event.listen(self.engine, "connect", _sqlite_pragmas if create else _sqlite_session_pragmas)
        self._define_tables()
        with self._guard("open"):
            if create:
                self.meta.create_all(self.engine)
            else:
                inspector = sa.inspect(self.engine)
                missing = [t.name for t in self.meta.sorted_tables if not inspector.has_table(t.name)]
        if not create and missing:
            self.engine.dispose()
            raise StoreError(f"store {self.url} holds no servotwin store (no table {', '.join(missing)}); "
                             "give the store the data were written to")

    # -- schema -------------------------------------------------------------------------
    def _define_tables(self) -> None:
        p = self.prefix
        self.meta = sa.MetaData()
        self.t_runs = sa.Table(
            f"{p}runs", self.meta,
            sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
            sa.Column("name", sa.String(200), nullable=False),
            sa.Column("kind", sa.String(50), nullable=False),
            sa.Column("created", sa.Double, nullable=False),
            sa.Column("meta", _json()),
            sa.Column("provenance", sa.Text),
        )
        self.t_samples = sa.Table(
            f"{p}samples", self.meta,
            sa.Column("run_id", sa.Integer, sa.ForeignKey(f"{p}runs.id", ondelete="CASCADE"), primary_key=True),
            sa.Column("source", sa.String(8), primary_key=True),
            sa.Column("seq", sa.BigInteger, primary_key=True, autoincrement=False),
            sa.Column("n", sa.Integer, nullable=False),
            sa.Column("t0", sa.Double, nullable=False),
            sa.Column("t1", sa.Double, nullable=False),
            sa.Column("t", _blob(), nullable=False),
            *[sa.Column(c, _blob()) for c in CHANNELS],
        )
        self.t_params = sa.Table(
            f"{p}param_sets", self.meta,
            sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
            sa.Column("run_id", sa.Integer, sa.ForeignKey(f"{p}runs.id", ondelete="CASCADE"), nullable=True),
            sa.Column("time", sa.Double, nullable=False),
            sa.Column("kind", sa.String(16), nullable=False),
            sa.Column("values", _json(), nullable=False),
            sa.Column("produced_by", sa.String(200)),
            sa.Column("notes", sa.Text),
            sa.Index(f"{p}ix_param_kind_time", "kind", "time"),
        )
        self.t_events = sa.Table(
            f"{p}events", self.meta,
            sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
            sa.Column("run_id", sa.Integer, sa.ForeignKey(f"{p}runs.id", ondelete="CASCADE"), nullable=True),
            sa.Column("time", sa.Double, nullable=False),
            sa.Column("kind", sa.String(32), nullable=False),
            sa.Column("payload", _json()),
            sa.Index(f"{p}ix_event_run_time", "run_id", "time"),
        )

    @contextmanager
    def _guard(self, what: str) -> Iterator[None]:
        try:
            yield
        except SQLAlchemyError as exc:
            reason = str(getattr(exc, "orig", None) or exc).splitlines()[0]
            raise StoreError(f"store at {self.url}: {what} failed ({reason}); check that the database is running "
                             f"and reachable and the URL is right ({_URL_HELP})") from None

    # -- runs ---------------------------------------------------------------------------
    def create_run(self, name: str, kind: str, meta: Mapping[str, Any] | None = None, *,
                   provenance: str = "") -> int:
        """Create a run and return its id.

        Args:
            name: Human name of the run.
            kind: What it is, e.g. ``recorded``, ``live``, ``simulated``.
            meta: JSON-able metadata (for a recorded axis log: its axis-log JSON).
            provenance: Where the data came from (file, machine, program and version).
        """
        if not name or not kind:
            raise StoreError("create_run needs a non-empty name and kind")
        _check_json("run meta", meta)
        with self._guard("create_run"), self.engine.begin() as conn:
            res = conn.execute(sa.insert(self.t_runs).values(
                name=str(name)[:200], kind=str(kind)[:50], created=_time.time(),
                meta=dict(meta or {}), provenance=provenance))
            return int(res.inserted_primary_key[0])

    def runs(self) -> list[dict[str, Any]]:
        """All runs, oldest first: dicts with id, name, kind, created [s], meta, provenance."""
        with self._guard("runs"), self.engine.connect() as conn:
            rows = conn.execute(sa.select(self.t_runs).order_by(self.t_runs.c.id)).mappings().all()
        return [dict(r) for r in rows]

    def _run(self, conn, run_id: int) -> dict[str, Any]:
        row = conn.execute(sa.select(self.t_runs).where(self.t_runs.c.id == int(run_id))).mappings().first()
        if row is None:
            raise StoreError(f"store at {self.url}: no run with id {run_id}; list them with Store.runs()")
        return dict(row)

    # -- samples ------------------------------------------------------------------------
    def append_samples(self, run_id: int, t, columns: Mapping[str, Any], source: str = "physical") -> int:
        """Append a batch of samples (one transaction) and return the seq of its first sample.

        Args:
            run_id: The run.
            t: Sample times [s], strictly increasing and after the run's last stored sample.
            columns: Channel name -> values (SI, len(t); NaN = missing). Names from
                :data:`CHANNELS`.
            source: ``physical`` or ``twin``.
        """
        _check_source(source)
        t = np.ascontiguousarray(t, dtype="<f8").reshape(-1)
        n = t.size
        if n == 0:
            raise StoreError("append_samples got no samples; pass at least one")
        if not np.isfinite(t).all() or (n > 1 and not (np.diff(t) > 0).all()):
            raise StoreError("append_samples: t must be finite and strictly increasing within the batch")
        data = {}
        for name, values in columns.items():
            if name not in CHANNELS:
                raise StoreError(f"append_samples: unknown channel {name!r}; valid: {', '.join(CHANNELS)}")
            arr = np.ascontiguousarray(values, dtype="<f8").reshape(-1)
            if arr.size != n:
                raise StoreError(f"append_samples: channel {name!r} has {arr.size} values, t has {n}")
            data[name] = arr
        c = self.t_samples.c
        with self._guard("append_samples"), self.engine.begin() as conn:
            self._run(conn, run_id)
            last = conn.execute(sa.select(c.seq + c.n, c.t1).where(c.run_id == run_id, c.source == source)
                                .order_by(c.seq.desc()).limit(1)).first()
            seq0, t_last = (0, None) if last is None else (int(last[0]), float(last[1]))
            if t_last is not None and t[0] <= t_last:
                raise StoreError(f"append_samples: batch starts at t = {t[0]!r} s, not after the run's last "
                                 f"stored sample ({t_last!r} s); samples are appended in time order")
            rows = []
            for a in range(0, n, CHUNK):
                b = min(n, a + CHUNK)
                row = {"run_id": int(run_id), "source": source, "seq": seq0 + a, "n": b - a,
                       "t0": float(t[a]), "t1": float(t[b - 1]), "t": t[a:b].tobytes()}
                for name in CHANNELS:
                    row[name] = data[name][a:b].tobytes() if name in data else None
                rows.append(row)
            conn.execute(sa.insert(self.t_samples), rows)
        return seq0

    def read_samples(self, run_id: int, source: str = "physical", t0: float | None = None,
                     t1: float | None = None, after_seq: int | None = None) -> tuple[np.ndarray, dict]:
        """Samples of a run as numpy arrays.

        Args:
            run_id: The run.
            source: ``physical`` or ``twin``.
            t0, t1: Keep t0 <= t < t1 [s] (None = open).
            after_seq: Keep samples whose seq (0-based index in the stream) is > after_seq;
                after reading n samples from ``a``, continue with ``a + n``.

        Returns:
            (t [s], {channel: values}) with the channels present in the selected samples
            (NaN where a sample or a chunk lacks the channel).
        """
        _check_source(source)
        c = self.t_samples.c
        q = sa.select(self.t_samples).where(c.run_id == run_id, c.source == source)
        if t0 is not None:
            q = q.where(c.t1 >= float(t0))
        if t1 is not None:
            q = q.where(c.t0 < float(t1))
        if after_seq is not None:
            q = q.where(c.seq + c.n > int(after_seq) + 1)
        with self._guard("read_samples"), self.engine.connect() as conn:
            self._run(conn, run_id)
            rows = conn.execute(q.order_by(c.seq)).mappings().all()
        return _decode(rows, t0, t1, after_seq)

    def latest_samples(self, run_id: int, seconds: float, source: str = "physical") -> tuple[np.ndarray, dict]:
        """The last ``seconds`` [s] of a run's samples (t > t_last - seconds)."""
        c = self.t_samples.c
        with self._guard("latest_samples"), self.engine.connect() as conn:
            t_last = conn.execute(sa.select(sa.func.max(c.t1)).where(c.run_id == run_id, c.source == source)).scalar()
        if t_last is None:
            return np.empty(0), {}
        t, cols = self.read_samples(run_id, source, t0=float(t_last) - float(seconds))
        keep = t > float(t_last) - float(seconds)
        return t[keep], {k: v[keep] for k, v in cols.items()}

    def sample_count(self, run_id: int, source: str = "physical") -> int:
        """Number of stored samples of a run's stream (= seq of the next sample)."""
        c = self.t_samples.c
        with self._guard("sample_count"), self.engine.connect() as conn:
            v = conn.execute(sa.select(sa.func.max(c.seq + c.n)).where(c.run_id == run_id, c.source == source)).scalar()
        return int(v or 0)

    # -- axis logs ----------------------------------------------------------------------
    def import_axis_log(self, log: AxisLog, *, name: str | None = None, kind: str = "recorded",
                        source: str = "physical") -> int:
        """Store an axis log as a new run (its JSON as run meta) and return the run id.

        Columns other than :data:`CHANNELS` are not stored; their names are kept in
        ``meta["dropped_columns"]``.
        """
        dropped = [c for c in log.columns if c not in CHANNELS]
        meta = dict(log.meta)
        if dropped:
            meta["dropped_columns"] = dropped
        run_id = self.create_run(name or (log.path.name if log.path else "axis log"), kind, meta,
                                 provenance=str(log.path) if log.path else "in-memory axis log")
        self.append_samples(run_id, log.t, {c: v for c, v in log.columns.items() if c in CHANNELS}, source)
        return run_id

    def run_to_axis_log(self, run_id: int, path: str | os.PathLike, source: str = "physical") -> Path:
        """Write a run's samples as an axis log (its meta as the JSON); returns the stem."""
        with self._guard("run_to_axis_log"), self.engine.connect() as conn:
            run = self._run(conn, run_id)
        t, cols = self.read_samples(run_id, source)
        if t.size == 0:
            raise StoreError(f"store at {self.url}: run {run_id} has no {source} samples to write")
        meta = {k: v for k, v in (run["meta"] or {}).items() if k != "dropped_columns"}
        meta.setdefault("format", "axis-log/1")
        meta.setdefault("source", f"servotwin store run {run_id} ({run['name']}), {source} samples")
        return write_axis_log(t, path, meta, columns=cols)

    # -- parameter sets and events ------------------------------------------------------
    def save_params(self, run_id: int | None, kind: str, values: Mapping[str, Any], produced_by: str = "",
                    notes: str = "", *, time: float | None = None) -> int:
        """Store a parameter set (``drive``: J, B, R, L...; ``gains``: controller gains); returns its id."""
        if kind not in PARAM_KINDS:
            raise StoreError(f"parameter-set kind {kind!r} is not valid; use one of {', '.join(PARAM_KINDS)}")
        _check_json("parameter values", values)
        with self._guard("save_params"), self.engine.begin() as conn:
            res = conn.execute(sa.insert(self.t_params).values(
                run_id=run_id, time=_time.time() if time is None else float(time), kind=kind,
                values=dict(values), produced_by=produced_by, notes=notes))
            return int(res.inserted_primary_key[0])

    def params_history(self, kind: str, run_id: int | None = None) -> list[dict[str, Any]]:
        """Parameter sets of a kind (optionally of one run), oldest first."""
        c = self.t_params.c
        q = sa.select(self.t_params).where(c.kind == kind)
        if run_id is not None:
            q = q.where(c.run_id == run_id)
        with self._guard("params_history"), self.engine.connect() as conn:
            return [dict(r) for r in conn.execute(q.order_by(c.time, c.id)).mappings().all()]

    def log_event(self, run_id: int | None, kind: str, payload: Mapping[str, Any] | None = None, *,
                  time: float | None = None) -> int:
        """Record an event (e.g. ``update_sent``, ``verified``, ``rolled_back``, ``gap_alarm``); returns its id."""
        if not kind or len(kind) > 32:
            raise StoreError(f"event kind {kind!r} must be 1..32 characters, e.g. 'update_sent'")
        _check_json("event payload", payload)
        with self._guard("log_event"), self.engine.begin() as conn:
            res = conn.execute(sa.insert(self.t_events).values(
                run_id=run_id, time=_time.time() if time is None else float(time), kind=kind,
                payload=dict(payload or {})))
            return int(res.inserted_primary_key[0])

    def events(self, run_id: int | None = None, *, after_id: int | None = None,
               kinds: Sequence[str] | None = None) -> list[dict[str, Any]]:
        """Events (of one run, or all), in time order.

        Args:
            run_id: Only this run's events (None: all runs).
            after_id: Only events with a larger id (for cheap polling of new events).
            kinds: Only events of these kinds.
        """
        c = self.t_events.c
        q = sa.select(self.t_events)
        if run_id is not None:
            q = q.where(c.run_id == run_id)
        if after_id is not None:
            q = q.where(c.id > int(after_id))
        if kinds is not None:
            q = q.where(c.kind.in_(list(kinds)))
        with self._guard("events"), self.engine.connect() as conn:
            return [dict(r) for r in conn.execute(q.order_by(c.time, c.id)).mappings().all()]

    # -- lifecycle ----------------------------------------------------------------------
    def drop(self) -> None:
        """Drop this store's tables (with everything in them)."""
        with self._guard("drop"):
            self.meta.drop_all(self.engine)

    def close(self) -> None:
        """Release all connections."""
        self.engine.dispose()

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _sqlite_pragmas(dbapi_conn, _record) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.close()
    _sqlite_session_pragmas(dbapi_conn, _record)


def _sqlite_session_pragmas(dbapi_conn, _record) -> None:
    """The per-connection settings (they write nothing to the file)."""
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA synchronous=NORMAL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.close()


def _check_source(source: str) -> None:
    if source not in SOURCES:
        raise StoreError(f"sample source {source!r} is not valid; use one of {', '.join(SOURCES)}")


def _check_json(what: str, value) -> None:
    if value is None:
        return
    if not isinstance(value, Mapping):
        raise StoreError(f"{what} must be a dict, got {type(value).__name__}")
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise StoreError(f"{what} cannot be stored as JSON ({exc}); use strings, finite numbers, lists, dicts") from None


def _decode(rows, t0, t1, after_seq) -> tuple[np.ndarray, dict]:
    """Chunks (ordered by seq) -> (t, columns), each chunk trimmed to the requested window."""
    present = [c for c in CHANNELS if any(r[c] is not None for r in rows)]
    parts_t: list[np.ndarray] = []
    parts: dict[str, list[np.ndarray]] = {c: [] for c in present}
    for r in rows:
        tt = np.frombuffer(r["t"], dtype="<f8")
        lo, hi = 0, tt.size
        if t0 is not None:
            lo = max(lo, int(np.searchsorted(tt, t0, side="left")))
        if t1 is not None:
            hi = min(hi, int(np.searchsorted(tt, t1, side="left")))
        if after_seq is not None:
            lo = max(lo, int(after_seq) + 1 - int(r["seq"]))
        if hi <= lo:
            continue
        parts_t.append(tt[lo:hi])
        for c in present:
            blob = r[c]
            parts[c].append(np.frombuffer(blob, dtype="<f8")[lo:hi] if blob is not None else np.full(hi - lo, np.nan))
    if not parts_t:
        return np.empty(0), {}
    return np.concatenate(parts_t), {c: np.concatenate(v) for c, v in parts.items()}
