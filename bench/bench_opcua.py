"""Benchmark: OPC UA subscription latency, a stand-in value change -> the twin's callback (issue 20).

Target: <= 100 ms at a 50 ms publishing interval on loopback. The stand-in's OPC UA server
(:class:`twin.opcua_server.StandinServer`, Basic256Sha256 SignAndEncrypt, an operator
session) and the twin's client (:class:`twin.opcua_client.OpcuaLink`) run in this
process, each in its own thread and event loop, so both ends read the same clock: the
latency of one change is from :meth:`StandinServer.publish` (what the stand-in calls
after each published batch) to the client's data-change callback. Changes come at random
phases of the publishing interval (every 60-140 ms), so the figures sample it whole: a
change waits on average half an interval for the next publish.

Baseline, same process, same change times: the store path the twin uses today, a new
sample batch appended to SQLite (:meth:`twin.store.Store.append_samples`) -> a poller
that checks :meth:`twin.store.Store.sample_count` every 50 ms (the twin loop's ``poll_s``).

Run: ``PYTHONPATH=. python bench/bench_opcua.py [--changes 100]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from twin.opcua_loopback import connect_when_up, loopback_setup  # noqa: E402
from twin.opcua_server import StandinServer  # noqa: E402
from twin.standin import INIT_GAINS  # noqa: E402
from twin.store import Store  # noqa: E402

PUBLISHING_MS = 50.0


def _stats(lat_s: list[float]) -> dict:
    a = np.sort(np.asarray(lat_s)) * 1e3
    return {"n": a.size, "median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)),
            "max_ms": float(a[-1]), "mean_ms": float(a.mean())}


def bench_opcua(folder: Path, changes: int, rng: np.random.Generator, gaps: np.ndarray) -> dict:
    lb = loopback_setup(folder)
    srv = StandinServer(lb.url, lb.pki, lb.users, gains=INIT_GAINS).start()
    seen: dict[float, float] = {}
    got = threading.Condition()

    def on_change(name, value):
        now = time.perf_counter()
        with got:
            seen.setdefault(float(value), now)
            got.notify_all()

    link = connect_when_up(lb, 30.0)
    try:
        link.subscribe(["Speed"], on_change, publishing_ms=PUBLISHING_MS)
        time.sleep(0.5)  # the initial value's notification
        lat = []
        for k in range(changes):
            v = 1000.0 + k  # a new value each time [rad/s]
            time.sleep(gaps[k])
            t0 = time.perf_counter()
            srv.publish({"vel": v, "t": 0.001 * k})
            with got:
                if not got.wait_for(lambda: v in seen, timeout=2.0):
                    raise RuntimeError(f"change {k} never reached the client")
            lat.append(seen[v] - t0)
    finally:
        link.close()
        srv.stop()
    return _stats(lat)


def bench_store_poll(folder: Path, changes: int, gaps: np.ndarray) -> dict:
    url = f"sqlite:///{folder / 'poll.sqlite'}"
    writer = Store(url)
    run = writer.create_run("poll", "live")
    stop = threading.Event()
    seen: dict[int, float] = {}
    got = threading.Condition()

    def poller():
        reader = Store(url)
        try:
            last = 0
            while not stop.is_set():
                n = reader.sample_count(run)
                if n > last:
                    now = time.perf_counter()
                    with got:
                        seen[n] = now
                        got.notify_all()
                    last = n
                time.sleep(PUBLISHING_MS / 1e3)
        finally:
            reader.close()

    th = threading.Thread(target=poller, daemon=True)
    th.start()
    lat = []
    try:
        for k in range(changes):
            time.sleep(gaps[k])
            t0 = time.perf_counter()
            writer.append_samples(run, np.array([0.001 * k]), {"vel": np.array([1000.0 + k])})
            with got:
                if not got.wait_for(lambda: (k + 1) in seen, timeout=2.0):
                    raise RuntimeError(f"batch {k} never seen by the poller")
            lat.append(seen[k + 1] - t0)
    finally:
        stop.set()
        th.join(2.0)
        writer.close()
    return _stats(lat)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--changes", type=int, default=100, help="value changes per path (default 100)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    gaps = rng.uniform(0.06, 0.14, a.changes)  # [s] random phases of the 50 ms interval
    with tempfile.TemporaryDirectory() as d:
        ua = bench_opcua(Path(d), a.changes, rng, gaps)
        st = bench_store_poll(Path(d), a.changes, gaps)
    print(f"subscription latency, stand-in value change -> twin callback, {a.changes} changes, "
          f"publishing interval {PUBLISHING_MS:g} ms, loopback, Basic256Sha256 SignAndEncrypt")
    print(f"{'path':<34} {'median':>8} {'mean':>8} {'p95':>8} {'max':>8}  [ms]")
    for name, s in (("OPC UA subscription", ua), ("baseline: store poll every 50 ms", st)):
        print(f"{name:<34} {s['median_ms']:8.1f} {s['mean_ms']:8.1f} {s['p95_ms']:8.1f} {s['max_ms']:8.1f}")
    print(f"ratio OPC UA / store poll: median {ua['median_ms'] / st['median_ms']:.2f}, "
          f"p95 {ua['p95_ms'] / st['p95_ms']:.2f}")
    ok = ua["max_ms"] <= 100.0
    print(f"target <= 100 ms: {'met' if ok else 'MISSED'} (worst {ua['max_ms']:.1f} ms, p95 {ua['p95_ms']:.1f} ms)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
