"""Tests of twin.store on SQLite and on the real MariaDB and PostgreSQL servers (marked db)."""

from __future__ import annotations

import signal
import sqlite3
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from twin.axislog import AxisLog, read_axis_log
from twin.errors import StoreError
from twin.store import CHUNK, Store

MARIADB = "mysql+pymysql://root@127.0.0.1:3306/test"
POSTGRES = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
WRITER = Path(__file__).with_name("store_writer.py")

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param(MARIADB, id="mariadb", marks=pytest.mark.db),
    pytest.param(POSTGRES, id="postgresql", marks=pytest.mark.db),
]


@pytest.fixture(params=BACKENDS)
def store_url(request, tmp_path):
    """(url, prefix) of a fresh store; its tables are dropped afterwards."""
    url = f"sqlite:///{tmp_path / 'store.sqlite'}" if request.param == "sqlite" else request.param
    prefix = f"t{uuid.uuid4().hex[:10]}_"
    yield url, prefix
    s = Store(url, prefix=prefix)
    s.drop()
    s.close()


@pytest.fixture
def store(store_url):
    s = Store(store_url[0], prefix=store_url[1])
    yield s
    s.close()


def test_runs_params_events(store):
    a = store.create_run("bench A", "recorded", {"axis": 4, "nested": {"x": [1, 2]}}, provenance="file.csv")
    b = store.create_run("live", "live")
    runs = store.runs()
    assert [r["id"] for r in runs] == [a, b]
    assert runs[0]["meta"] == {"axis": 4, "nested": {"x": [1, 2]}} and runs[0]["provenance"] == "file.csv"
    p1 = store.save_params(a, "drive", {"J": 1.2e-4, "B": 3e-5}, "tuning.match", "first", time=100.0)
    p2 = store.save_params(b, "drive", {"J": 1.3e-4}, "tuning.match", time=200.0)
    store.save_params(a, "gains", {"kp": 0.1}, "tuning.tune", time=150.0)
    hist = store.params_history("drive")
    assert [h["id"] for h in hist] == [p1, p2] and hist[0]["values"] == {"J": 1.2e-4, "B": 3e-5}
    assert [h["id"] for h in store.params_history("drive", run_id=b)] == [p2]
    store.log_event(a, "update_sent", {"gains": p1}, time=10.0)
    store.log_event(a, "rolled_back", {"reason": "overshoot"}, time=11.0)
    store.log_event(b, "verified", time=5.0)
    assert [e["kind"] for e in store.events(a)] == ["update_sent", "rolled_back"]
    assert store.events(a)[1]["payload"] == {"reason": "overshoot"}
    with pytest.raises(StoreError, match="'drive', 'gains'|drive, gains"):
        store.save_params(a, "weights", {"x": 1})
    with pytest.raises(StoreError, match="JSON"):
        store.log_event(a, "gap_alarm", {"rms": float("nan")})


def test_samples_round_trip_and_windows(store, rng):
    run = store.create_run("r", "live")
    n = CHUNK + 1000  # spans two chunks
    t = np.arange(n) * 5e-4
    vel = rng.normal(size=n)
    vel[[3, n - 2]] = np.nan  # missing samples survive as NaN
    i_q = rng.normal(size=n)
    assert store.append_samples(run, t, {"vel": vel, "i_q": i_q}) == 0
    t2 = t[-1] + (np.arange(10) + 1) * 5e-4
    assert store.append_samples(run, t2, {"pos": np.ones(10)}) == n  # channels may change between batches
    store.append_samples(run, np.arange(5.0), {"vel": np.zeros(5)}, source="twin")  # separate stream
    tt, cols = store.read_samples(run)
    full_t = np.concatenate([t, t2])
    assert tt.tobytes() == full_t.tobytes()  # bit-exact float64 storage
    assert np.array_equal(cols["vel"][:n], vel, equal_nan=True) and np.isnan(cols["vel"][n:]).all()
    assert np.isnan(cols["pos"][:n]).all() and (cols["pos"][n:] == 1).all()
    assert store.sample_count(run) == n + 10 and store.sample_count(run, "twin") == 5
    tw, cw = store.read_samples(run, t0=1.0, t1=2.0)
    mask = (full_t >= 1.0) & (full_t < 2.0)
    assert tw.tobytes() == full_t[mask].tobytes() and cw["i_q"].tobytes() == i_q[mask[:n]].tobytes()
    ta, _ = store.read_samples(run, after_seq=n - 3)
    assert ta.tobytes() == full_t[n - 2:].tobytes()  # seq is the 0-based sample index
    tl, _ = store.latest_samples(run, 0.0026)
    assert tl.tobytes() == full_t[full_t > full_t[-1] - 0.0026].tobytes()
    assert store.read_samples(run, source="twin")[0].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_sample_errors(store):
    run = store.create_run("r", "live")
    store.append_samples(run, [0.0, 1.0], {"vel": [0.0, 1.0]})
    with pytest.raises(StoreError, match="not after the run's last"):
        store.append_samples(run, [0.5, 2.0], {"vel": [0.0, 1.0]})
    with pytest.raises(StoreError, match="unknown channel 'speed'"):
        store.append_samples(run, [3.0], {"speed": [1.0]})
    with pytest.raises(StoreError, match="'physical', 'twin'|physical, twin"):
        store.append_samples(run, [3.0], {"vel": [1.0]}, source="sim")
    with pytest.raises(StoreError, match="no run with id 9999"):
        store.read_samples(9999)
    assert store.sample_count(run) == 2  # failed batches left nothing behind


def test_axis_log_round_trip(store, tmp_path, rng):
    t = np.arange(500) * 1e-3
    log = AxisLog.from_arrays(t, {"vel": rng.normal(size=500), "i_q": rng.normal(size=500),
                                  "aux": np.zeros(500)}, {"joint_type": "revolute", "side": "motor", "axis": 4})
    run = store.import_axis_log(log, name="bench")
    assert store.runs()[0]["meta"]["dropped_columns"] == ["aux"]
    back = read_axis_log(store.run_to_axis_log(run, tmp_path / "out"))
    assert back.t.tobytes() == t.tobytes() and back.i_q.tobytes() == log.i_q.tobytes()  # bit-exact
    assert back.meta["axis"] == 4 and "aux" not in back.columns


@pytest.mark.parametrize("url", [
    pytest.param("mysql+pymysql://root@127.0.0.1:1/test", id="mariadb-port", marks=pytest.mark.db),
    pytest.param("postgresql+psycopg://postgres@127.0.0.1:1/test", id="postgresql-port", marks=pytest.mark.db),
    pytest.param("oracle://x@y/z", id="unsupported"),
])
def test_unreachable_database_is_one_clear_error(url):
    with pytest.raises(StoreError) as info:
        Store(url, connect_timeout=2)
    msg = str(info.value)
    assert "127.0.0.1:1" in msg or "oracle" in msg
    assert "sqlite:///" in msg  # says which URL forms work


def test_sqlite_runs_in_wal_mode(tmp_path):
    store = Store(tmp_path / "w.sqlite")  # a plain path means SQLite
    with store.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA synchronous").scalar() == 1  # 1 = NORMAL
    store.close()


def test_sqlite_missing_folder_or_not_a_database(tmp_path):
    with pytest.raises(StoreError, match="nowhere"):
        Store(tmp_path / "nowhere" / "x.sqlite")
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not a database" * 100)
    with pytest.raises(StoreError, match="junk.sqlite.*not a database"):
        Store(junk)


def _start_writer(url, prefix, run, batch):
    return subprocess.Popen([sys.executable, str(WRITER), url, prefix, str(run), str(batch)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_batches(proc, k):
    """Read the writer's progress lines until it reports k committed batches."""
    done = 0
    while done < k:
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(f"writer exited early: {proc.stderr.read()}")
        done = int(line)
    return done


def _check_whole_batches(t, cols, batch, at_least):
    n = t.size
    assert n % batch == 0 and n >= at_least * batch  # whole batches only; nothing committed was lost
    seq = np.arange(n, dtype=np.float64)
    assert np.array_equal(cols["pos"], seq) and np.array_equal(cols["vel"], -seq)  # every value in place
    assert np.array_equal(t, seq * 5e-4)


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_sigkill_mid_run_loses_at_most_the_open_batch(backend, tmp_path):
    url = f"sqlite:///{tmp_path / 'crash.sqlite'}" if backend == "sqlite" else backend
    prefix = f"c{uuid.uuid4().hex[:10]}_"
    store = Store(url, prefix=prefix)
    try:
        run = store.create_run("crash", "live")
        batch = 2000
        proc = _start_writer(url, prefix, run, batch)
        try:
            committed = _wait_batches(proc, 8)
        finally:
            proc.send_signal(signal.SIGKILL)  # mid-run: the writer is inside its loop
            proc.communicate()  # reap it and close its pipes
        reopened = Store(url, prefix=prefix)
        t, cols = reopened.read_samples(run)
        _check_whole_batches(t, cols, batch, committed)
        reopened.append_samples(run, [t[-1] + 1.0], {"pos": [0.0]})  # still writable after the crash
        reopened.close()
        if backend == "sqlite":
            with sqlite3.connect(tmp_path / "crash.sqlite") as con:
                assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    finally:
        store.drop()
        store.close()


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_reader_reads_while_writer_appends(backend, tmp_path):
    url = f"sqlite:///{tmp_path / 'live.sqlite'}" if backend == "sqlite" else backend
    prefix = f"r{uuid.uuid4().hex[:10]}_"
    store = Store(url, prefix=prefix)
    run = store.create_run("live", "live")
    batch = 500
    proc = _start_writer(url, prefix, run, batch)
    try:
        _wait_batches(proc, 1)
        counts = []
        got = 0
        for _ in range(30):  # the monitor's pattern: incremental reads by seq
            t, cols = store.read_samples(run, after_seq=got - 1)
            assert t.size % batch == 0  # never half a batch
            if t.size:
                assert np.array_equal(cols["pos"], np.arange(got, got + t.size, dtype=np.float64))
            got += t.size
            counts.append(got)
            time.sleep(0.02)
        assert counts == sorted(counts) and counts[-1] > counts[0]  # it saw the writer progress
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate()  # reap it and close its pipes
        store.drop()
        store.close()


def test_events_filter_by_kind_and_after_id(tmp_path):
    from twin.store import Store

    with Store(f"sqlite:///{tmp_path / 'ev.sqlite'}") as st:
        rid = st.create_run("r", "test")
        ids = [st.log_event(rid, k, {"i": i}) for i, k in enumerate(["a", "b", "a", "c"])]
        assert [e["payload"]["i"] for e in st.events(rid, kinds=("a",))] == [0, 2]
        assert [e["id"] for e in st.events(rid, after_id=ids[1])] == ids[2:]
        assert [e["kind"] for e in st.events(rid, after_id=ids[0], kinds=("a", "c"))] == ["a", "c"]


# A command that only reads a store opens it with create=False: a missing or unusable
# store is one StoreError and nothing appears on disk.
READER_URLS = [
    pytest.param("sqlite:///{tmp}/NEW.sqlite", id="missing-sqlite-url"),
    pytest.param("{tmp}/NEW.sqlite", id="missing-sqlite-path"),
    pytest.param("::::", id="colons"),
    pytest.param("sqlite://", id="in-memory"),
    pytest.param("postgresql://h:abc/x", id="bad-port"),
    pytest.param("postgresql+psycopg://root@127.0.0.1:1/x", id="dead-server"),
]


@pytest.mark.parametrize("url", READER_URLS)
def test_reader_never_creates_a_store(url, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # "::::" is a relative file name
    with pytest.raises(StoreError) as info:
        Store(url.format(tmp=tmp_path), create=False, connect_timeout=2)
    assert "\n" not in str(info.value)
    assert list(tmp_path.iterdir()) == []  # no file, no -wal / -shm


def test_reader_opens_an_existing_store_and_changes_no_file(tmp_path):
    path = tmp_path / "s.sqlite"
    with Store(path) as writer:
        run = writer.create_run("a", "recorded")
    empty = tmp_path / "empty.sqlite"
    empty.write_bytes(b"")  # SQLite reads a 0-byte file as an empty database
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with Store(path, create=False) as reader:
        assert [r["id"] for r in reader.runs()] == [run]
    with pytest.raises(StoreError, match="holds no servotwin store"):
        Store(empty, create=False)
    with pytest.raises(StoreError, match="holds no servotwin store"):
        Store(path, prefix="other_", create=False)  # the tables of another prefix are absent
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # no byte changed, nothing added


@pytest.mark.parametrize("command", [
    pytest.param(["monitor", "--replay", "1", "--port", "0"], id="monitor-replay"),
    pytest.param(["monitor", "--port", "0"], id="monitor-follow"),
    pytest.param(["report", "1", "--no-render", "--out", "{tmp}/rep"], id="report"),
])
@pytest.mark.parametrize("url", READER_URLS)
def test_store_reading_commands_exit_2_and_create_nothing(command, url, tmp_path, monkeypatch, capsys):
    """Every command that only reads a store: exit 2, one line on stderr, no traceback, nothing on disk."""
    from servotwin.cli import main

    monkeypatch.chdir(tmp_path)
    argv = [a.format(tmp=tmp_path) for a in command] + ["--db", url.format(tmp=tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "Traceback" not in err and "error:" in err, err
    assert list(tmp_path.iterdir()) == []


def test_reader_opens_only_a_store_that_exists(store, store_url):
    """On every backend: this prefix's tables are found, another prefix's are not (and stay absent)."""
    url, prefix = store_url
    run = store.create_run("a", "recorded")
    with Store(url, prefix=prefix, create=False) as reader:
        assert [r["id"] for r in reader.runs()] == [run]
    other = f"x{uuid.uuid4().hex[:10]}_"
    with pytest.raises(StoreError, match="holds no servotwin store"):
        Store(url, prefix=other, create=False)
    import sqlalchemy as sa

    assert not any(name.startswith(other) for name in sa.inspect(store.engine).get_table_names())
