"""``servotwin demo``: the paper's whole framework, end to end, on embedded defaults.

1. A new SQLite store in ``--out`` (default ``servotwin-out``); the physical stand-in
   (:mod:`twin.standin`: MuJoCo arm, axis-4 dq PMSM drive with effects the twin does not
   model) starts as its own process in fast mode with the lockstep barrier, so every
   decision of the twin lands on the same cycle on every run (``--realtime``: paced to
   the wall clock, no barrier, the twin keeps up on its own).
2. The twin service (:class:`tuning.loop.TwinLoop`) follows the stream: lockstep twin,
   gap, match (no matched plant yet), tune IOPI (PI-PI) -> verify on the twin -> update ->
   verify on the machine; tune FOPI -> ... ; the payload changes 0 -> 20 kg (the arm picks
   a part during the move of cycle ``--payload-cycle``), the gap jumps, re-match,
   re-tune, update, verify.
3. Results: a table like the paper's Table 1 but from the stand-in's "experimental" data
   (init-IOPI, opt-IOPI, opt-FOPI: overshoot, peak time, settling time (2 % band), rise
   time and measured ITAE of the +400 rpm motor-speed steps), the matched parameters
   before / after the payload change with their 95 % intervals, the event timeline;
   ``--json OUT`` writes the same (format ``demo/1``, documented in :func:`demo_json`);
   the physical run of axis 4 as ``OUT/demo_axis4.csv`` + ``.json`` (axis-log/1), and the
   gap diagnosis of that log on its stationary stretch before the payload change
   (:func:`diagnose_stationary`: what the twin still lacks; the whole log would mix two
   plants, which the diagnosis reports as a plant change instead of blaming an effect).
   ``--monitor`` starts the browser monitor (``servotwin monitor --db URL``, its own
   process) on the demo's store and keeps it open after the demo until Ctrl-C.

Outputs (:func:`plan_outputs`): ``--out`` and ``--json`` are checked before the run (a
bad path fails at once, nothing is created); the run writes into a temporary folder
beside ``--out`` (inside it when it exists) and everything is renamed into place only
when the run succeeded. An earlier demo in ``--out`` is never deleted: this run's store
and log get the next free number (``servotwin-demo-2.sqlite``, ``demo_axis4-2.csv``),
printed at the start; ``--force`` replaces the earlier ones. With ``--monitor`` the
monitor watches the temporary store during the run and is restarted on the final one.

The table rows are the first cycle that ran with each controller and was confirmed on
the machine (``verified_on_physical``), before the payload change. opt-IOPI and
opt-FOPI are a fair comparison (:mod:`tuning.loop`, step 5): both tuned on the same
matched twin, in the same trust region around the initial gains, with the same PSO
budget; the FOPI (PI + lambda of the speed loop; the current loop keeps its gains and
lambda 1) is seeded with the opt-IOPI gains, so any gain over them is the lambdas'.
The FOPI is sent only if the twin predicts it better than the running opt-IOPI, and
kept only if the machine confirms it. A row that never got there is ``n/a`` with the
reason (``verdict``: ``rejected_on_twin`` -- not sent, the twin predicts no gain over
the running gains; ``rolled_back`` -- the machine did not confirm it, the better
running gains were restored; None -- never decided) and the twin's figures for the
candidate (lambdas, predicted ITAE vs the running gains').

Why the FOPI is usually refused here (measured on the demo's matched twin with
:func:`tuning.tune.tune_controller`, 20 x 20 PSO, lambda in [0.5, 1.5]): the
twin's speed path is first order, b / (s + B/J), behind a current loop far faster than
the speed loop. Its ITAE optimum in the trust region is a PI with its zero near the
mechanical pole (ki/kp ~8 vs B/J ~13 rad/s) and kp_s at the region's upper bound; an
integrator of order lambda != 1 only adds a slow power-law tail (lambda < 1) or an
underdamped mode (lambda > 1), so the FOPI swarm stays at its PI seed (lambda_s =
1.000 +- 0.001) and the twin predicts no gain. Unseeded, the same FOPI run ends at
lambda_s 0.87 with twice the ITAE on the twin. On the stand-in that candidate measures
ITAE 0.051 vs the PI's 0.138, but a PI with its ki does as well (0.053): the stand-in's
Coulomb / Stribeck friction (not in the twin) rewards integral action, not lambda.
The twin does prefer a fractional CURRENT loop (lambda_i 1.05, ITAE -28 % vs the PI,
in the full default scope), but the loop keeps the current loop's commissioning
gains: tuning it destabilises the stand-in through delays the twin does not model.

Peak time is the time of the speed maximum. It only describes an overshoot: when the
overshoot is below the settling band (2 %), the maximum lies inside the band and its
time is arbitrary (wherever noise puts the largest sample), so the table prints ``-``
for it (the JSON keeps the measured ``peak_time_s`` and flags ``peak_time_meaningful``);
rise time (10 -> 90 %) and settling time describe such responses.
"""

from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import asdict
from pathlib import Path

from twin.errors import ParameterError, TwinError

FORMAT = "demo/1"
RUN_NAME = "demo-standin"
BAND = 0.02  # settling band of the table [-]
ROWS = (("init-IOPI", None), ("opt-IOPI", "pi"), ("opt-FOPI", "fopi"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--out", type=Path, default=Path("servotwin-out"), help="output folder (default: %(default)s)")
    parser.add_argument("--json", type=Path, default=None, metavar="OUT", help="write the results as JSON (demo/1)")
    parser.add_argument("--force", action="store_true",
                        help="replace an earlier demo's store and log in --out (default: keep them; this run's "
                             "files get the next free number, servotwin-demo-2.sqlite, demo_axis4-2.csv)")
    parser.add_argument("--monitor", action="store_true", help="open the browser monitor on the demo's store")
    parser.add_argument("--port", type=int, default=8080, help="monitor port with --monitor (default 8080)")
    parser.add_argument("--cycles", type=int, default=8, help="motion cycles of the stand-in (default 8, >= 4)")
    parser.add_argument("--payload-cycle", type=int, default=4,
                        help="cycle during whose move the 20 kg payload is picked (default 4)")
    parser.add_argument("--particles", type=int, default=20, help="PSO particles for matching and tuning (default 20)")
    parser.add_argument("--iterations", type=int, default=20, help="PSO iterations for tuning (default 20)")
    parser.add_argument("--match-iterations", type=int, default=15, help="PSO iterations for matching (default 15)")
    parser.add_argument("--realtime", action="store_true",
                        help="pace the stand-in to the wall clock with no lockstep barrier: the twin must keep up "
                             "(decisions land one cycle later; needs --cycles >= 8)")
    parser.add_argument("--seed", type=int, default=0, help="seed of noise, matching and tuning (default 0)")
    parser.add_argument("--transport", choices=("store", "opcua"), default="store",
                        help="how gains reach the stand-in: store (default) or opcua: the stand-in serves OPC UA on "
                             "loopback (Basic256Sha256, a temporary PKI and operator), the twin sends gains only "
                             "through ApplyGains (needs pip install -e \".[opcua]\")")
    parser.add_argument("--timeout", type=float, default=500.0, help="give up after this wall time [s] (default 500)")


def _check(args) -> None:
    for name, lo, hi in (("cycles", 4, 200), ("payload_cycle", 1, 199), ("particles", 2, 1000),
                         ("iterations", 1, 1000), ("match_iterations", 1, 1000)):
        v = getattr(args, name)
        if not (isinstance(v, int) and lo <= v <= hi):
            raise ParameterError(f"--{name.replace('_', '-')} = {v!r} must be a whole number in [{lo}, {hi}]")
    if args.payload_cycle > args.cycles - 3:
        raise ParameterError(f"--payload-cycle = {args.payload_cycle} must leave 3 cycles after it "
                             f"(re-match, update, verify): at most --cycles - 3 = {args.cycles - 3}")
    if not args.timeout > 0:
        raise ParameterError(f"--timeout = {args.timeout!r} must be > 0 [s]")
    if getattr(args, "transport", "store") == "opcua":
        try:
            import asyncua  # noqa: F401
        except ImportError:
            raise ParameterError("--transport opcua needs the asyncua library: pip install -e \".[opcua]\"") from None


class _Progress:
    """Timestamped progress lines, one per step of the loop."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()

    def __call__(self, line: str) -> None:
        print(f"[{time.monotonic() - self.t0:6.1f} s] {line}", flush=True)


def run(args: argparse.Namespace) -> int:
    """Run the demo (module docstring); returns 0, or 1 if the loop did not get through."""
    from twin.demo import DB_NAME

    _check(args)
    force = bool(getattr(args, "force", False))
    plan, names = plan_outputs(args.out, args.json, force=force)
    out = Path(args.out)
    final_url = f"sqlite:///{(out / names['db']).resolve()}"
    if names["db"] != DB_NAME:
        print(f"demo: {out} holds an earlier demo; kept. This run writes {names['db']} and {names['log']}.csv/.json "
              "(--force replaces the earlier one)", flush=True)
    with plan.staging() as stage:  # everything appears in --out only when the whole run succeeded
        ok, monitor = _run_staged(args, stage.path("--out"), names, final_url, stage)
        if force:
            _drop_sqlite_companions(out / names["db"])
    print(f"\naxis-4 log: {out / names['log']}.csv + {out / names['log']}.json")
    print(f"store: {final_url}")
    if args.json is not None:
        print(f"results: {args.json}")
    if monitor is not None:
        _serve_until_interrupt(_start_monitor(final_url, args.port, _Progress()))
    return 0 if ok else 1


def plan_outputs(out: Path, json_out: Path | None, *, force: bool = False) -> tuple:
    """The demo's outputs, checked before the run: the ``--out`` folder and ``--json``.

    The demo never deletes an earlier demo: when ``out`` holds one (``servotwin-demo.sqlite``
    or ``demo_axis4.csv``), this run's files get the first free number, ``servotwin-demo-2.sqlite``
    and ``demo_axis4-2.csv/.json``; ``force`` replaces the earlier files instead (after the
    run succeeded). Returns (the checked :class:`twin.outputs.OutputPlan`, {"db": file name,
    "log": log stem name}).
    """
    from twin.demo import DB_NAME as DB, LOG_STEM
    from twin.outputs import OutputPlan

    out = Path(out)
    plan = OutputPlan().folder("--out", out).file("--json", json_out).check()

    def taken(db: str, log: str) -> bool:
        return any((out / n).exists() for n in (db, f"{log}.csv", f"{log}.json"))

    names = {"db": DB, "log": LOG_STEM}
    if out.is_dir() and not force and taken(DB, LOG_STEM):
        n = 2
        while taken(f"{Path(DB).stem}-{n}.sqlite", f"{LOG_STEM}-{n}"):
            n += 1
        names = {"db": f"{Path(DB).stem}-{n}.sqlite", "log": f"{LOG_STEM}-{n}"}
    return plan, names


def _drop_sqlite_companions(db: Path) -> None:
    """Remove the -wal / -shm files of an earlier store about to be replaced (--force)."""
    for suffix in ("-wal", "-shm"):
        Path(f"{db}{suffix}").unlink(missing_ok=True)


def _run_staged(args, staged: Path, names: dict, final_url: str, stage) -> tuple:
    """The run itself, writing into the staged folder; returns (ok, monitor process or None)."""
    from tuning.loop import LoopConfig, TwinLoop
    from twin.demo import standin_command, start_process
    from twin.standin import Program
    from twin.store import Store

    url = f"sqlite:///{(staged / names['db']).resolve()}"
    say = _Progress()
    prog = Program()
    duration = args.cycles * prog.cycle_s
    payload_at = args.payload_cycle * prog.cycle_s + 2 * (prog.hold_s + prog.rest_s) + 0.5 * prog.move_s
    say(f"demo: store {final_url}; stand-in: {args.cycles} cycles of {prog.cycle_s:g} s (+-{prog.step_rpm:g} rpm "
        f"steps on axis 4, pick-and-place), payload 0 -> 20 kg at t = {payload_at:g} s")
    Store(url).close()  # create the schema before other processes open it
    monitor = _start_monitor(url, args.port, say) if args.monitor else None
    opcua = getattr(args, "transport", "store") == "opcua"
    tmp = tempfile.TemporaryDirectory(prefix="servotwin-opcua-") if opcua else None
    machine = None
    try:
        lb = None
        if opcua:
            from twin.opcua_loopback import loopback_setup

            lb = loopback_setup(Path(tmp.name))
            say(f"demo: OPC UA on loopback: the stand-in serves {lb.url} (Basic256Sha256 SignAndEncrypt, temporary "
                f"PKI {lb.pki}, operator {lb.user!r}); gains go only through ApplyGains")
        cmd = standin_command(url, RUN_NAME, duration_s=duration, payload_change_at_s=payload_at,
                              fast=not args.realtime, sync_timeout_s=0.0 if args.realtime else 120.0, seed=args.seed,
                              extra=lb.server_args() if lb is not None else ())
        proc = start_process(cmd, on_line=say)
        if lb is not None:
            from twin.opcua_loopback import connect_when_up

            machine = connect_when_up(lb, 60.0, alive=lambda: proc.poll() is None)
            say(f"demo: twin connected to {lb.url} as {lb.user!r} (SignAndEncrypt)")
        cfg = LoopConfig(match_particles=args.particles, match_iterations=args.match_iterations,
                         tune_particles=args.particles, tune_iterations=args.iterations, seed=args.seed,
                         stale_after_s=30.0)
        loop = TwinLoop(url, RUN_NAME, cfg, log=lambda line: say(line), machine=machine)
        t_start = time.monotonic()
        try:
            loop.run(until=lambda lp: proc.poll() is not None and _all_done(lp), timeout_s=args.timeout)
        finally:
            if machine is not None:
                machine.close()
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
        wall = time.monotonic() - t_start
        if loop.s.run_id is None:
            raise TwinError(f"the stand-in never published a run (exit status {proc.returncode}); see its lines above")
        store = loop._connect()
        try:
            stem = store.run_to_axis_log(loop.s.run_id, staged / names["log"], "physical")
            final_stem = Path(args.out) / names["log"]
            doc = demo_json(loop, store, url=final_url, wall_s=wall, payload_at=payload_at, axis_log=str(final_stem))
            doc["transport"] = "opcua" if opcua else "store"
        finally:
            store.close()  # the store is renamed into place at the end: no connection may stay open
        say(f"demo: gap diagnosis of the stand-in's axis-4 log, t < {payload_at:g} s (before the payload change)")
        diag, diag_lines = diagnose_stationary(stem, payload_at, args.seed, name=final_stem)
        doc["diagnosis"] = diag
        print()
        for line in report_lines(doc) + [""] + diag_lines:
            print(line)
        if args.json is not None:
            stage.json("--json", doc)
    finally:
        if monitor is not None:  # it has the staged store open; restarted on the final store after the commit
            _stop(monitor)
        if tmp is not None:
            tmp.cleanup()
    ok = all(r["available"] or r.get("verdict") in ("rejected_on_twin", "rolled_back")
             for r in doc["table"]["rows"])  # a FOPI the twin or the machine refused is an honest result
    return ok, monitor


def diagnose_stationary(stem: Path, payload_at: float, seed: int, *, name: Path | None = None) -> tuple[dict, list[str]]:
    """Gap diagnosis (:func:`tuning.diagnose.diagnose`) of the stand-in's axis-4 log on the
    stretch before the payload change, t < ``payload_at`` [s]: one plant (the same arm and
    load; the speed-loop gain updates do not change the plant, and the channel is the
    logged current reference through the unchanged current loop). Over the whole log the
    payload change at ``payload_at`` falls between the training part and the held-out part,
    which the diagnosis refuses to blame on an effect (its stationarity check).
    ``name``: the log's final stem when ``stem`` is a staged copy (recorded as ``log``).
    Returns (the ``gap-diagnosis/1`` dict plus ``stretch_s``, the printed lines).
    """
    import numpy as np

    from tuning.diagnose import diagnose, format_summary
    from twin.axislog import read_axis_log

    log = read_axis_log(Path(f"{stem}.csv")).slice_time(None, payload_at)
    d = diagnose(log, None, rng=np.random.default_rng(seed))
    doc = d.as_dict()
    if name is not None:
        doc["log"] = f"{name}.csv"
    doc["stretch_s"] = [float(log.t[0]), float(log.t[-1])]
    lines = [f"Gap diagnosis of the stand-in's axis-4 log, stationary stretch t = {log.t[0]:g}-{log.t[-1]:.4g} s "
             f"(before the payload change)"] + format_summary(d, 100).splitlines()[1:]
    return doc, lines


def _all_done(loop) -> bool:
    """True when the twin processed the stand-in's last cycle."""
    try:
        evs = loop.store.events(loop.s.run_id) if loop.s.run_id is not None else []
    except TwinError:
        return False
    ends = [int(e["payload"]["cycle"]) for e in evs if e["kind"] == "cycle_end"]
    return bool(ends) and loop.s.done_cycles >= max(ends)


# ----------------------------------------------------------------------------- results
def demo_json(loop, store, *, url: str, wall_s: float, payload_at: float, axis_log: str) -> dict:
    """The ``demo/1`` document.

    Fields: ``format``; ``db_url``, ``run_id``, ``run_name``, ``axis_log`` (stem);
    ``wall_s``; ``program`` (step_rpm, hold_s, rest_s, move_s, cycle_s); ``payload``
    {t_change_s, kg_before, kg_after, cycle}; ``table`` {rows: [{name, available, note,
    verdict (module docstring), kind, cycle, gains (SI), overshoot_pct, peak_time_s,
    peak_time_meaningful, settling_time_s, rise_time_s, itae (measured, rad/s s^2), twin
    {cycle, itae, itae_running, lambda_i, lambda_s, itae_pi_seed, region, metrics} (the
    twin's prediction for the tuned candidate; None for init-IOPI), step {t [s], vel
    [rad/s], vel_twin [rad/s], target [rad/s]}}]; an unavailable row has name,
    available, note, verdict, kind, twin], band, units, paper {rows: the paper's Table 1,
    note}}; ``matched``
    {before_payload, after_payload, all: [{cycle, params, ci95, validation, history,
    wall_s, gap_before, gap_after}]}; ``tuning``
    [{cycle, kind, gains, itae, itae_running, history, wall_s, ...}]; ``cycles`` [{cycle,
    gap, gap_i_q, itae, metrics, gains, plant}]; ``timeline`` [{t_s (wall, from the run's
    start), kind, payload}]; ``diagnosis`` (added by :func:`run`: the ``gap-diagnosis/1``
    of the axis-4 log before the payload change, :func:`diagnose_stationary`, plus
    ``stretch_s`` [t0, t1]); ``transport`` (added by :func:`run`: ``store`` or ``opcua``,
    how the gains reached the stand-in). Non-finite numbers are null.
    """
    from twin.jsonio import clean_json
    from tuning.table1 import PAPER_TABLE1

    s = loop.s
    prog = s.program
    events = store.events(s.run_id)
    t_run = min((e["time"] for e in events), default=0.0)
    pay_cycle = int(payload_at // prog.cycle_s)
    verified = {}
    for e in events:
        if e["kind"] == "verified_on_physical":
            p = e["payload"]
            verified.setdefault(p.get("kind"), int(p["cycle"]))
    by_cycle = {c["cycle"]: c for c in loop.cycles}
    rows = []
    for name, kind in ROWS:
        cyc = 0 if kind is None else verified.get(kind)
        rec = by_cycle.get(cyc) if cyc is not None else None
        tuned = _stage_tune(loop.tunes, kind, pay_cycle)
        if rec is None or cyc > pay_cycle:
            row = {"name": name, "available": False, "kind": kind or "pi", "verdict": None,
                   "note": "the twin never processed cycle 0" if kind is None else
                   f"no {kind.upper()} update confirmed before the payload"}
            if kind is not None:
                row.update(_not_confirmed(kind, events, pay_cycle, tuned))
            rows.append(row)
            continue
        m = rec["metrics"]
        rows.append({"name": name, "available": True, "note": "", "verdict": "verified_on_physical" if kind else None,
                     "kind": rec["gains"]["kind"], "cycle": cyc, "gains": rec["gains"], **m,
                     "peak_time_meaningful": _peak_meaningful(m["overshoot_pct"]), "itae": rec["itae"],
                     "twin": _twin_figures(tuned),
                     "step": {"t": rec["step"]["t"], "vel": rec["step"]["vel"], "vel_twin": rec["step"]["vel_twin"],
                              "target": prog.step_rad_s}})
    before = [m for m in loop.matches if m["cycle"] <= pay_cycle]
    after = [m for m in loop.matches if m["cycle"] > pay_cycle]
    doc = {
        "format": FORMAT, "db_url": url, "run_id": s.run_id, "run_name": loop.run_name, "axis_log": axis_log,
        "wall_s": wall_s,
        "program": {**asdict(prog), "cycle_s": prog.cycle_s},
        "payload": {"t_change_s": payload_at, "kg_before": 0.0, "kg_after": 20.0, "cycle": pay_cycle},
        "table": {"rows": rows, "band": BAND, "paper": {"rows": PAPER_TABLE1, "note": "the paper's Table 1 "
                                                         "(simulation of its identified plant), for comparison"},
                  "units": {"overshoot_pct": "%", "peak_time_s": "s",
                                                        "settling_time_s": "s", "rise_time_s": "s",
                                                        "itae": "rad/s s^2", "vel": "rad/s (motor)"}},
        "matched": {"before_payload": before[-1] if before else None, "after_payload": after[0] if after else None,
                    "all": loop.matches},
        "tuning": loop.tunes,
        "cycles": [{k: v for k, v in c.items() if k != "step"} for c in loop.cycles],
        "timeline": [{"t_s": e["time"] - t_run, "kind": e["kind"], "payload": e["payload"]} for e in events
                     if e["kind"] not in ("twin_sync", "cycle_start")],
    }
    return clean_json(doc)


def _peak_meaningful(overshoot_pct) -> bool:
    """Peak time describes an overshoot only above the settling band (module docstring)."""
    return overshoot_pct is not None and math.isfinite(overshoot_pct) and overshoot_pct >= 100.0 * BAND


def _stage_tune(tunes: list, kind: str | None, pay_cycle: int) -> dict | None:
    """The first tuning of ``kind`` before the payload change (its comparison stage), or None."""
    return next((t for t in tunes if kind is not None and t["kind"] == kind and t["cycle"] <= pay_cycle), None)


def _twin_figures(tuned: dict | None) -> dict | None:
    """What the twin predicted for a tuned candidate: ITAE vs the running gains', lambdas, PI seed."""
    if tuned is None:
        return None
    g = tuned["gains"]
    seed = tuned.get("pi_seed")
    return {"cycle": tuned["cycle"], "itae": tuned["itae"], "itae_running": tuned["itae_running"],
            "lambda_i": g.get("lambda_i", 1.0), "lambda_s": g.get("lambda_s", 1.0),
            "itae_pi_seed": None if seed is None else seed["itae"], "region": tuned.get("region"),
            "metrics": tuned["metrics"]}


def _not_confirmed(kind: str, events: list, pay_cycle: int, tuned: dict | None) -> dict:
    """Verdict and note of a stage that never got confirmed on the machine before the payload."""
    twin = _twin_figures(tuned)
    decided = [e for e in events if e["kind"] in ("rejected", "rolled_back")
               and e["payload"].get("kind") == kind and int(e["payload"].get("cycle", 1 << 30)) <= pay_cycle]
    out = {"twin": twin}
    if not decided:
        return out
    e = decided[0]
    lam = ("" if twin is None or kind != "fopi" else
           f"; its lambda_s = {twin['lambda_s']:.4f}, lambda_i = {twin['lambda_i']:.4f}")
    if e["kind"] == "rejected":
        out.update(verdict="rejected_on_twin", note=f"not sent: {e['payload'].get('reason', '')}{lam}")
    else:
        out.update(verdict="rolled_back",
                   note=f"rolled back on cycle {e['payload'].get('cycle')}: {e['payload'].get('reason', '')}; "
                        f"the better running gains were restored{lam}")
    return out


def _fmt(v, spec: str) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def report_lines(doc: dict) -> list[str]:
    """The printed results: Table 1 from the stand-in, matched parameters, timeline."""
    prog = doc["program"]
    lines = [f"Table 1 from the stand-in's data (+{prog['step_rpm']:g} rpm motor-speed step, 2 % band)",
             f"{'controller':<11}{'overshoot':>10}{'peak time':>11}{'settling':>10}{'rise':>8}{'ITAE':>9}  cycle",
             f"{'':<11}{'[%]':>10}{'[s]':>11}{'[s]':>10}{'[s]':>8}{'':>9}"]
    notes = []
    for r in doc["table"]["rows"]:
        if not r["available"]:
            notes.append(f"{r['name']}: {r['note']}")
            lines.append(f"{r['name']:<11}{'n/a':>10}  (note {len(notes)})")
            continue
        peak = _fmt(r["peak_time_s"], ".3f") if _peak_meaningful(r["overshoot_pct"]) else "-"
        lines.append(f"{r['name']:<11}{_fmt(r['overshoot_pct'], '.1f'):>10}{peak:>11}"
                     f"{_fmt(r['settling_time_s'], '.3f'):>10}{_fmt(r['rise_time_s'], '.3f'):>8}"
                     f"{_fmt(r['itae'], '.4f'):>9}  {r['cycle']}")
    lines.append(f"peak time '-': overshoot below the {100 * doc['table']['band']:g} % band, the maximum has no "
                 "meaningful time")
    twin = [(r["name"], r["twin"]) for r in doc["table"]["rows"] if r.get("twin")]
    if twin:
        lines.append("on the twin (same region and budget; ITAE vs the running gains'): " + "; ".join(
            f"{n} {_fmt(t['itae_running'], '.3g')} -> {_fmt(t['itae'], '.3g')}"
            + (f" (lambda_s {_fmt(t['lambda_s'], '.3f')})" if n.endswith("FOPI") else "") for n, t in twin))
    lines += [textwrap.fill(f"note {i}: {n}", 100, subsequent_indent="  ") for i, n in enumerate(notes, 1)]
    lines.append("")
    t_pay = doc["payload"]["t_change_s"]
    lines.append(f"Matched drive parameters (95 % interval), payload 0 -> 20 kg at t = {t_pay:g} s")
    names = ("J", "B", "R", "L")
    units = {"J": "kg m^2", "B": "N m s/rad", "R": "ohm", "L": "H"}
    for label, key in (("before", "before_payload"), ("after", "after_payload")):
        m = doc["matched"][key]
        if m is None:
            lines.append(f"  {label:<7}n/a (no match {'before' if label == 'before' else 'after'} the change)")
            continue
        parts = []
        for n in names:
            if n in m["params"] and m["params"][n] is not None:
                ci = (m.get("ci95") or {}).get(n)
                rng = f" [{_fmt(ci[0], '.3g')}, {_fmt(ci[1], '.3g')}]" if ci else ""
                parts.append(f"{n} = {m['params'][n]:.4g}{rng} {units[n]}")
        lines.append(f"  {label:<7}(cycle {m['cycle']}): " + "; ".join(parts))
    lines.append("")
    lines.append("Timeline (wall time from the stand-in's start)")
    keep = ("standin_started", "gap_alarm", "matched", "match_rejected", "tuned", "verified_on_twin", "rejected",
            "update_sent", "update_applied", "verified_on_physical", "rolled_back", "payload_changed",
            "window_rejected", "source_stale", "source_resumed", "standin_stopped")
    for e in doc["timeline"]:
        if e["kind"] in keep:
            lines.append(f"  {e['t_s']:7.2f} s  {e['kind']:<21}{_event_note(e['kind'], e['payload'] or {})}")
    return lines


def _event_note(kind: str, p: dict) -> str:
    if kind == "gap_alarm":
        return f"cycle {p.get('cycle')}: {p.get('reason')}"
    if kind == "matched":
        return f"cycle {p.get('cycle')}: " + ", ".join(f"{k} {v:.3g}" for k, v in (p.get("params") or {}).items()
                                                      if v is not None)
    if kind in ("tuned",):
        before, after = _fmt(p.get("itae_running"), ".3g"), _fmt(p.get("itae"), ".3g")
        g = p.get("gains") or {}
        lam = f" (lambda_s {_fmt(g.get('lambda_s'), '.3f')})" if "lambda_s" in g else ""
        return f"{str(p.get('kind')).upper()}: twin ITAE {before} -> {after}{lam}"
    if kind in ("verified_on_twin", "rejected", "match_rejected", "window_rejected"):
        return str(p.get("reason", ""))[:70]
    if kind == "update_sent":
        return f"{str(p.get('kind')).upper()} param set {p.get('param_id')} ({p.get('reason')})"[:70]
    if kind == "update_applied":
        return f"at t = {p.get('t'):.2f} s (cycle {p.get('cycle')})"
    if kind in ("verified_on_physical", "rolled_back"):
        return (f"measured ITAE {_fmt(p.get('itae_before'), '.3g')} -> {_fmt(p.get('itae_after'), '.3g')} "
                f"(cycle {p.get('cycle')})")
    if kind == "payload_changed":
        return f"{p.get('payload_kg'):g} kg at t = {p.get('t'):.2f} s"
    return ""


# ----------------------------------------------------------------------------- monitor
def _start_monitor(url: str, port: int, say) -> subprocess.Popen:
    """``servotwin monitor --db URL`` as its own process (viewer sits above tuning)."""
    from twin.demo import start_process

    cmd = [sys.executable, "-m", "servotwin.cli", "monitor", "--db", url, "--port", str(int(port))]
    say(f"demo: starting the monitor: {' '.join(cmd[1:])}")
    return start_process(cmd, on_line=lambda line: say(f"monitor: {line}"))


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def _serve_until_interrupt(proc: subprocess.Popen) -> None:
    print("monitor: running on the demo's store; press Ctrl-C to stop", flush=True)
    try:
        while proc.poll() is None:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        _stop(proc)


__all__ = ["FORMAT", "add_arguments", "demo_json", "diagnose_stationary", "report_lines", "run"]
