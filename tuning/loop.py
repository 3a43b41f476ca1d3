"""The real-time twin loop: follow the physical stream, track the gap, re-match, re-tune, update safely.

The twin service (:class:`TwinLoop`) talks to the physical system (or its stand-in,
:mod:`twin.standin`) only through the data store (:class:`twin.store.Store`), with the
protocol documented in :mod:`twin.standin` (cycle events, ``update_sent`` /
``update_applied``, optional ``twin_sync`` barrier). Per completed motion cycle (a WINDOW
of samples between ``cycle_start`` and ``cycle_end``):

1. **Check the window**: enough samples, finite ``vel``/``i_q``/``vel_ref``, signals not
   frozen (``frozen_samples``) -> else ``window_rejected`` (nothing is decided on it).
2. **Lockstep twin**: :func:`twin.kernel.closed_loop_batch` with the current plant and
   the gains that ran in the cycle, on the same ``vel_ref`` (held over the 100 us drive
   period), from rest. Its samples go to the store (source ``twin``); the gap is the speed
   NRMSE ``rms(vel - vel_twin) / rms(vel_ref)`` and the current RMS error [A] over the
   cycle's speed steps (event ``gap``).
3. **Physical check of a pending update** (first cycle that ran with it): measured ITAE of
   the cycle's speed steps vs the last cycle with the old gains: improved ->
   ``verified_on_physical`` (the new gains become the last good ones) if it did not also
   overshoot beyond ``max_overshoot_pct`` (or the old overshoot); else ``rolled_back``
   (the last good gains are sent again). Not judged while the twin itself no longer
   fits (``verification_deferred``): the state changed under it.
4. **Alarm**: speed gap above ``gap_threshold`` for ``persist`` windows, or a jump of the
   speed or current gap above ``jump_factor`` x its baseline (the best fit since the last
   match or gains change: operating state changed, e.g. payload, R drift), or no matched
   plant yet -> ``gap_alarm`` -> **re-match** on the window's step segment
   (:func:`tuning.match.match_log`, closed-loop replay, starting from the current plant,
   J and B by default) -> ``matched`` (kept only if it fits the window better: else
   ``match_rejected``).
5. **Re-tune** (after a match, or for the next stage of ``stages``, e.g. PI then FOPI):
   :func:`tuning.tune.tune_controller` on the matched plant in a trust region of factor
   ``trust_factor`` around the running gains (the paper's real-time re-tuning) -> ``tuned``.
   The stages are a fair comparison: every stage after the first is tuned in the SAME
   region as the first (around the gains that ran before it, not around the previous
   stage's result), on the same plant, with the same budget; a FOPI stage (PI + lambda
   per loop; the lambdas of loops whose gains are frozen stay 1) is seeded with the PI
   tuned there, so on the twin it is never worse than that PI and any gain over it is
   the lambdas' (a later FOPI re-tune seeds with a PI tuned in its own region). A
   re-match clears the comparison. After the stages, re-tuning uses the kind that runs
   (the winner of the comparison).
6. **Verify on the twin**: stable on the matched plant and on J x/ ``robust_j``, current
   reference below ``current_margin`` x i_max and voltage below u_max (no saturation on
   the step), predicted ITAE at least ``min_predicted_improvement`` below the running
   gains' -> ``verified_on_twin``; else ``rejected`` (never sent).
7. **Send**: a ``gains`` parameter set + ``update_sent`` {param_id, gains, kind, reason}.
   The controller applies it at its next cycle boundary (``update_applied``). With a
   machine link (``machine``, :class:`twin.opcua_client.OpcuaLink`) the gains go ONLY
   through its ``ApplyGains`` method (OPC UA); ``update_sent`` then records the call
   (``via`` "opcua", ``accepted``, the server's ``status``); a refused or failed call
   leaves nothing pending (the running gains stay). The link's slow-state subscription
   (controller state, running gains) is kept in :attr:`TwinLoop.machine_state` and its
   GainsApplied / GainsRefused events are recorded as ``machine_event``. Samples and
   cycle events still come through the store: OPC UA does not carry servo-rate data.

Faults: no new samples for ``stale_after_s`` -> ``source_stale`` (wait; a newer run with
the same name is taken as the restarted source: ``source_restarted``; samples again ->
``source_resumed``); :class:`twin.errors.StoreError` -> a clear log line, reconnect with
exponential backoff (``backoff_s`` .. ``backoff_max_s``), never a crash (a window cut
short by a failure is processed again from its start); bad windows are rejected; a
candidate that is not better than the running gains is never sent.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


from twin.errors import DataError, LogFormatError, ParameterError, StoreError, UnstableError
from twin.jsonio import clean_json
from twin.kernel import closed_loop_batch, closed_loop_record
from twin.metrics import rms
from twin.params import CascadeGains, MotorParams
from twin.plants import Plant
from twin.standin import DRIVE_DT, Program, controller_meta, gains_from_json, gains_to_json

__all__ = ["LoopConfig", "TwinLoop", "nominal_plant", "physical_itae", "window_metrics"]


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class LoopConfig:
    """Settings of the twin loop (see module docstring).

    Args:
        gap_threshold: Speed NRMSE above which the twin no longer fits [-].
        persist: Windows above the threshold before an alarm.
        jump_factor: Jump of the speed gap or of the current gap (x their best values since
            the last match) that means "state changed" [-]. A stiff speed loop hides an
            inertia change in the speed; the current it takes shows it.
        stages: Controller kinds to tune in turn (``pi``, ``fopi``), all in the first
            stage's region (module docstring, step 5); after the last one, re-tuning uses
            the kind of the last good gains (the last stage's kind if that is not a stage).
        trust_factor: Trust region around the running gains [-] (> 1).
        tune_current_loop: Also re-tune the current loop (default: only the speed loop;
            the current loop keeps its commissioning gains: its crossover, thousands of
            rad/s, is where the delays the twin does not model bite).
        match_particles, match_iterations: Matching PSO budget.
        match_span: Matching bounds, current value / span .. x span [-].
        match_params: Parameters to match (J, B only when the window cannot determine them
            all). Default J, B: on speed steps behind a fast closed current loop the
            electrical R, L barely change speed or current (R i_q is ~2 % of u_q, the
            back-EMF dominates; the current integrator hides both), so a closed-loop replay
            cannot determine them (their 95 % intervals span decades); they stay nominal.
        i_q_floor: Current-gap jumps below this RMS error [A] are not a state change.
        tune_particles, tune_iterations: Tuning PSO budget.
        min_predicted_improvement: Required relative ITAE drop on the twin [-].
        min_physical_improvement: Required relative ITAE drop measured on the machine [-]
            (0: any drop; a rise means roll back).
        max_overshoot_pct: Overshoot limit of the tuning (on the twin) and of the
            machine check (measured, or the running gains' overshoot if that was higher) [%].
        current_margin: Peak |i_q_ref| on the twin step must stay below this x i_max [-].
        robust_j: The candidate must also be stable with J / robust_j and J x robust_j [-].
        poll_s: Polling period [s].
        stale_after_s: No new samples for this long -> ``source_stale`` [s].
        frozen_samples: A window where vel AND i_q repeat bit-identically for this many
            consecutive samples is stale data (a live sensor with noise never does).
        backoff_s, backoff_max_s: Store retry backoff, first and largest [s].
        seed: Seed of the matching / tuning generators.
    """

    gap_threshold: float = 0.06
    persist: int = 2
    jump_factor: float = 1.5
    i_q_floor: float = 0.1
    stages: tuple = ("pi", "fopi")
    trust_factor: float = 3.0
    tune_current_loop: bool = False
    match_particles: int = 20
    match_iterations: int = 15
    match_span: float = 30.0
    match_params: tuple = ("J", "B")
    tune_particles: int = 20
    tune_iterations: int = 20
    min_predicted_improvement: float = 0.05
    min_physical_improvement: float = 0.0
    max_overshoot_pct: float = 10.0
    current_margin: float = 0.95
    robust_j: float = 1.3
    poll_s: float = 0.05
    stale_after_s: float = 2.0
    frozen_samples: int = 50
    backoff_s: float = 0.1
    backoff_max_s: float = 5.0
    seed: int = 0

    def __post_init__(self) -> None:
        def bad(name, rng):
            raise ParameterError(f"LoopConfig.{name} = {getattr(self, name)!r} must be {rng}")
        if not self.gap_threshold > 0:
            bad("gap_threshold", "> 0")
        if int(self.persist) != self.persist or self.persist < 1:
            bad("persist", "a whole number >= 1")
        if not self.jump_factor > 1:
            bad("jump_factor", "> 1")
        if not self.stages or any(k not in ("pi", "fopi") for k in self.stages):
            bad("stages", "a non-empty sequence of 'pi' / 'fopi'")
        if not self.trust_factor > 1:
            bad("trust_factor", "> 1")
        for name in ("match_particles", "match_iterations", "tune_particles", "tune_iterations"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                bad(name, "a whole number >= 1")
        if int(self.frozen_samples) != self.frozen_samples or self.frozen_samples < 2:
            bad("frozen_samples", "a whole number >= 2")
        if not self.match_span > 1:
            bad("match_span", "> 1")
        if not 0 <= self.min_predicted_improvement < 1:
            bad("min_predicted_improvement", "in [0, 1)")
        if not -1 < self.min_physical_improvement < 1:
            bad("min_physical_improvement", "in (-1, 1)")
        if not 0 < self.current_margin <= 1:
            bad("current_margin", "in (0, 1]")
        if not self.robust_j >= 1:
            bad("robust_j", ">= 1")
        for name in ("poll_s", "stale_after_s", "backoff_s", "backoff_max_s"):
            if not getattr(self, name) > 0:
                bad(name, "> 0 [s]")


# ----------------------------------------------------------------------------- helpers
def nominal_plant(meta: dict) -> Plant:
    """The datasheet twin of a run: R, L, Kt, Ke, J_rotor of its axis-log ``motor`` block.

    B is the motor class value 1e-4 N m s/rad (estimate) when the block has no ``B_nominal``.
    """
    m = dict(meta.get("motor") or {})
    c = dict(meta.get("controller") or {})
    try:
        motor = MotorParams(R=m["R_nominal"], L=m["L_nominal"], Kt=m["kt"], Ke=m["ke"], J=m["J_rotor"],
                            B=m.get("B_nominal", 1e-4), i_max=c.get("i_max", math.inf),
                            pole_pairs=m.get("pole_pairs", 4))
    except KeyError as exc:
        raise LogFormatError(f"run meta motor block lacks {exc}; the twin needs R_nominal, L_nominal, kt, ke, "
                             "J_rotor") from None
    return Plant.from_motor(motor, name="nominal")


def _plant_with(plant: Plant, values: dict, name: str) -> Plant:
    m = plant.motor
    kw = {k: float(values.get(k, getattr(m, k))) for k in ("R", "L", "Kt", "Ke", "J", "B")}
    return Plant.from_motor(MotorParams(**kw, i_max=m.i_max, u_max=m.u_max, pole_pairs=m.pole_pairs), name=name)


def physical_itae(t: np.ndarray, vel: np.ndarray, program: Program, t0: float) -> float:
    """Measured ITAE [rad/s s^2] of a cycle's speed steps: sum over steps of int (t - t_s) |r - w| dt."""
    total = 0.0
    for start, sign in program.steps():
        a = t0 + start
        m = (t >= a - 1e-9) & (t < a + program.hold_s - 1e-9)
        tt = t[m] - a
        e = np.abs(sign * program.step_rad_s - vel[m])
        if tt.size >= 2:
            total += float(np.trapezoid(tt * e, tt))
    return total


def window_metrics(t: np.ndarray, vel: np.ndarray, program: Program, t0: float) -> dict:
    """Step metrics (2 % band) of the cycle's positive step + arrays for plots."""
    from twin.metrics import step_metrics

    m = (t >= t0 - 1e-9) & (t < t0 + program.hold_s - 1e-9)
    tt = t[m] - t0
    sm = step_metrics(tt, vel[m], program.step_rad_s, 0.02)
    return {"overshoot_pct": sm.overshoot_pct, "peak_time_s": sm.peak_time_s,
            "settling_time_s": sm.settling_time_s, "rise_time_s": sm.rise_time_s,
            "t": tt, "vel": vel[m]}


def _longest_run(flags: np.ndarray) -> int:
    """Length of the longest run of True in a boolean array."""
    if not flags.any():
        return 0
    edges = np.diff(np.concatenate(([0], flags.astype(np.int8), [0])))
    return int(np.max(np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)))


# ----------------------------------------------------------------------------- the loop
@dataclass
class _Pending:
    param_id: int
    gains: CascadeGains
    kind: str
    reason: str
    sent_after_cycle: int
    reference_itae: float
    reference_overshoot: float = 0.0
    rollback: bool = False


@dataclass
class _State:
    run_id: int | None = None
    meta: dict = field(default_factory=dict)
    program: Program | None = None
    plant: Plant | None = None
    matched: bool = False
    last_good: CascadeGains | None = None
    last_itae: float | None = None          # measured ITAE of the last cycle (running gains)
    baseline_gap: float | None = None
    baseline_i: float | None = None
    above: int = 0
    stage: int = 0
    stage_scope: object = None              # the comparison's region (ParamSpace) once its first stage ran
    stage_pi: object = None                 # the PI TuneResult of that region (seeds a FOPI stage)
    pending: _Pending | None = None
    done_cycles: int = -1
    last_sample_wall: float = 0.0
    stale: bool = False
    twin_t_last: float = -math.inf
    samples_seen: int = 0


class TwinLoop:
    """The twin service following one run of the physical system (see module docstring).

    Args:
        store: A ``twin.store.Store``, or its URL (then it is opened, and re-opened after a
            failure; with a URL the store may also be unreachable at the start).
        run_name: Name of the physical run to follow (the newest run of that name).
        config: Loop settings.
        log: ``log(line)`` for progress lines (default: print).
        on_event: Optional ``on_event(kind, payload)`` called after every stored event.
        machine: Optional machine link (:class:`twin.opcua_client.OpcuaLink`, connected):
            gains are sent only through its ``apply_gains``; its ``follow()`` subscription
            is started here.
    """

    def __init__(self, store, run_name: str = "standin", config: LoopConfig | None = None, *,
                 log: Callable[[str], None] | None = None,
                 on_event: Callable[[str, dict], None] | None = None, machine=None) -> None:
        self.machine = machine
        self.machine_state: dict = {}
        if machine is not None:
            machine.follow()
        self.url = store if isinstance(store, str) else None
        self.store = None if isinstance(store, str) else store
        self.run_name = run_name
        self.cfg = config or LoopConfig()
        self.log = log or (lambda line: print(line, flush=True))
        self.on_event = on_event
        self.rng = np.random.default_rng(self.cfg.seed)
        self.s = _State()
        self.cycles: list[dict] = []     # per processed window (for reports)
        self.matches: list[dict] = []
        self.tunes: list[dict] = []
        self._backoff = self.cfg.backoff_s
        self.store_failures = 0

    # -- store access -------------------------------------------------------------------
    def _connect(self):
        if self.store is None:
            from twin.store import Store

            self.store = Store(self.url)
        return self.store

    def _event(self, kind: str, payload: dict) -> None:
        payload = clean_json(payload)
        self.store.log_event(self.s.run_id, kind, payload)
        if self.on_event is not None:
            self.on_event(kind, payload)

    def _find_run(self) -> dict | None:
        runs = [r for r in self._connect().runs() if r["name"] == self.run_name]
        return runs[-1] if runs else None

    def _attach(self, run: dict) -> None:
        meta = dict(run["meta"] or {})
        prog = dict((meta.get("standin") or {}).get("program") or {})
        prog["move_deg"] = tuple(prog.get("move_deg", Program().move_deg))
        s = _State(run_id=int(run["id"]), meta=meta, program=Program(**prog), plant=nominal_plant(meta),
                   last_sample_wall=time.monotonic())
        ctrl = meta.get("controller") or {}
        try:
            s.last_good = gains_from_json({"kp_i": ctrl["current"]["kp"], "ki_i": ctrl["current"]["ki"],
                                           "lambda_i": ctrl["current"].get("lambda", 1.0),
                                           "kp_s": ctrl["speed"]["kp"], "ki_s": ctrl["speed"]["ki"],
                                           "lambda_s": ctrl["speed"].get("lambda", 1.0),
                                           "kind": "pi" if ctrl.get("type") == "pi-pi" else "fopi"})
        except (KeyError, TypeError) as exc:
            raise LogFormatError(f"run {run['id']} ({run['name']}): its meta has no usable 'controller' block "
                                 f"(missing {exc}); the twin needs the running gains (axis-log/1 controller)") from None
        self.s = s
        self.log(f"twin: following run {s.run_id} ({run['name']}), nominal plant J = {s.plant.motor.J:.3g} kg m^2")

    # -- public -------------------------------------------------------------------------
    def poll(self) -> int:
        """One polling step: process every newly completed cycle. Returns how many.

        Raises:
            StoreError: the store failed (``run`` catches it and retries).
        """
        self._connect()
        if self.s.run_id is None:
            run = self._find_run()
            if run is None:
                return 0
            self._attach(run)
        self._machine_events()
        events = self.store.events(self.s.run_id)
        ends = {int(e["payload"]["cycle"]): e["payload"] for e in events if e["kind"] == "cycle_end"}
        starts = {int(e["payload"]["cycle"]): e["payload"] for e in events if e["kind"] == "cycle_start"}
        stopped = any(e["kind"] == "standin_stopped" for e in events)
        todo = sorted(c for c in ends if c > self.s.done_cycles)
        count = self.store.sample_count(self.s.run_id, "physical")
        now = time.monotonic()
        if count > self.s.samples_seen:
            self.s.samples_seen = count
            if self.s.stale:
                self._event("source_resumed", {"after_s": now - self.s.last_sample_wall})
                self.log("twin: source resumed")
            self.s.stale = False
            self.s.last_sample_wall = now
        elif not self.s.stale and now - self.s.last_sample_wall > self.cfg.stale_after_s:
            self.s.stale = True
            self._event("source_stale", {"since_s": now - self.s.last_sample_wall, "stopped": stopped})
            self.log(f"twin: source stale: no new samples for {now - self.s.last_sample_wall:.1f} s"
                     f"{' (it reported a stop)' if stopped else ''}; waiting")
        if self.s.stale:
            newest = self._find_run()
            if newest is not None and int(newest["id"]) != self.s.run_id:
                old = self.s.run_id
                self._attach(newest)
                self._event("source_restarted", {"old_run_id": old, "run_id": self.s.run_id})
                self.log(f"twin: source restarted as run {self.s.run_id}; following it from its start")
                return self.poll()
        for c in todo:
            self._process(c, starts.get(c, {}), ends[c])
            self.s.done_cycles = c
        if todo:  # time spent deciding is not the source's silence
            self.s.last_sample_wall = time.monotonic()
        return len(todo)

    def _machine_events(self) -> None:
        """Record the machine link's gain events; copy its slow state."""
        if self.machine is None:
            return
        self.machine_state = dict(self.machine.state)
        for kind, payload in self.machine.drain():
            self._event("machine_event", {"kind": kind, **payload})
            self.log(f"twin: machine: {payload.get('Message', kind)}")

    def finished(self) -> bool:
        """True when the followed run reported ``standin_stopped`` and every one of its cycles was processed."""
        if self.s.run_id is None or self.store is None:
            return False
        try:
            evs = self.store.events(self.s.run_id, kinds=("cycle_end", "standin_stopped"))
        except StoreError:
            return False
        ends = [int(e["payload"]["cycle"]) for e in evs if e["kind"] == "cycle_end"]
        return any(e["kind"] == "standin_stopped" for e in evs) and (not ends or self.s.done_cycles >= max(ends))

    def run(self, *, until: Callable[[TwinLoop], bool] | None = None, timeout_s: float = math.inf) -> None:
        """Poll until ``until(self)`` is true or ``timeout_s`` [s] passed; store failures are retried.

        Never raises StoreError: it logs one line per failure and retries with backoff
        (reconnecting when the loop was given a URL).
        """
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            try:
                n = self.poll()
                self._backoff = self.cfg.backoff_s
            except StoreError as exc:
                self.store_failures += 1
                self.log(f"twin: store unavailable ({exc}); retrying in {self._backoff:.2g} s")
                time.sleep(min(self._backoff, max(0.0, t_end - time.monotonic())))
                self._backoff = min(self.cfg.backoff_max_s, 2 * self._backoff)
                if self.url is not None:
                    try:
                        self.store.close()
                    except Exception:  # noqa: BLE001 - a broken store may fail to close too
                        pass
                    self.store = None
                continue
            if until is not None and until(self):
                return
            if n == 0:
                time.sleep(self.cfg.poll_s)

    # -- one window ---------------------------------------------------------------------
    def _process(self, cycle: int, start: dict, end: dict) -> None:
        s, prog = self.s, self.s.program
        t0, t1 = float(end["t0"]), float(end["t1"])
        gains = gains_from_json(start["gains"]) if start.get("gains") else s.last_good
        t, cols = self.store.read_samples(s.run_id, "physical", t0=t0 - 1e-9, t1=t1 - 1e-9)
        reason = self._window_problem(t, cols, t0, t1)
        if reason is not None:
            self._event("window_rejected", {"cycle": cycle, "reason": reason})
            self.log(f"twin: cycle {cycle} window rejected: {reason}")
            self._sync(cycle)
            return
        vel, ref = cols["vel"], cols["vel_ref"]
        sim = self._lockstep(s.plant, gains, t, ref)
        seg = t < t0 + 2 * (prog.hold_s + prog.rest_s) - 1e-9  # the speed steps (what is matched and scored)
        gap = rms(vel[seg] - sim.speed[0][seg]) / max(rms(ref[seg]), 1e-9)
        gap_i = rms(cols["i_q"][seg] - sim.i_q[0][seg])
        self._write_twin(t, sim, ref)
        itae = physical_itae(t, vel, prog, t0)
        wm = window_metrics(t, vel, prog, t0)
        rec = {"cycle": cycle, "t0": t0, "t1": t1, "gains": gains_to_json(gains), "gap": gap, "gap_i_q": gap_i,
               "itae": itae, "metrics": {k: wm[k] for k in ("overshoot_pct", "peak_time_s", "settling_time_s",
                                                          "rise_time_s")},
               "step": {"t": wm["t"], "vel": wm["vel"], "vel_twin": sim.speed[0][(t >= t0 - 1e-9)
                                                                               & (t < t0 + prog.hold_s - 1e-9)]},
               "plant": {k: getattr(s.plant.motor, k) for k in ("J", "B", "R", "L")}}
        self.cycles.append(rec)
        self._event("gap", {"cycle": cycle, "speed_nrmse": gap, "i_q_rms": gap_i, "itae": itae,
                            "baseline": s.baseline_gap})
        self.log(f"twin: cycle {cycle}: gap {gap:.3f} (i_q {gap_i:.2f} A), measured ITAE {itae:.4g}, "
                 f"overshoot {wm['overshoot_pct']:.1f} %")
        if s.pending is not None and gains_to_json(gains) == gains_to_json(s.pending.gains):
            self._check_physical(cycle, itae, wm["overshoot_pct"])
            if s.baseline_gap is not None:  # new gains, new normal: the gaps are measured afresh
                s.baseline_gap, s.baseline_i = gap, gap_i
        alarm = self._alarm(gap, gap_i)
        if alarm and s.pending is None:
            self._event("gap_alarm", {"cycle": cycle, "gap": gap, "reason": alarm,
                                      "threshold": self.cfg.gap_threshold, "baseline": s.baseline_gap})
            self.log(f"twin: gap alarm ({alarm}) on cycle {cycle}: re-matching")
            if self._rematch(cycle, t, cols, t0, gains, gap):
                kind = self._retune_kind()
                self._retune(cycle, kind, gains, itae, reason=f"re-tune after {alarm}",
                             overshoot_phys=wm["overshoot_pct"])
        elif s.pending is None and s.matched and s.stage < len(self.cfg.stages):
            self._retune(cycle, self.cfg.stages[s.stage], gains, itae, reason=f"stage {self.cfg.stages[s.stage]}",
                         overshoot_phys=wm["overshoot_pct"])
        s.last_itae = itae
        self._sync(cycle)

    def _window_problem(self, t, cols, t0, t1) -> str | None:
        expected = (t1 - t0) * self.s.meta.get("standin", {}).get("rate_hz", 1000.0)
        if t.size < 0.9 * expected or t.size < 20:
            return f"{t.size} samples, expected {expected:.0f} (samples lost)"
        for c in ("vel", "i_q", "vel_ref"):
            if c not in cols:
                return f"channel {c!r} missing"
            bad = int(np.count_nonzero(~np.isfinite(cols[c])))
            if bad:
                return f"{bad} NaN/inf samples in {c!r}"
        same = (np.diff(cols["vel"]) == 0.0) & (np.diff(cols["i_q"]) == 0.0)
        run = _longest_run(same)
        if run + 1 >= self.cfg.frozen_samples:
            return (f"vel and i_q frozen (bit-identical) for {run + 1} consecutive samples "
                    f"(>= {self.cfg.frozen_samples}): stale sensor data")
        return None

    def _lockstep(self, plant: Plant, gains: CascadeGains, t, ref):
        stride = int(round(float(np.median(np.diff(t))) / DRIVE_DT))
        return closed_loop_batch(plant.coeffs(), np.asarray(gains.to_vector6()), np.repeat(ref, stride), DRIVE_DT,
                                 stride=stride)

    def _write_twin(self, t, sim, ref) -> None:
        if t[0] <= self.s.twin_t_last:
            return
        self.store.append_samples(self.s.run_id, t, {"vel": sim.speed[0], "i_q": sim.i_q[0], "u_q": sim.u_q[0],
                                                     "vel_ref": ref}, "twin")
        self.s.twin_t_last = float(t[-1])

    def _sync(self, cycle: int) -> None:
        self._event("twin_sync", {"cycle": cycle})

    # -- decisions ----------------------------------------------------------------------
    def _alarm(self, gap: float, gap_i: float) -> str | None:
        s, c = self.s, self.cfg
        s.above = s.above + 1 if gap > c.gap_threshold else 0
        if not s.matched:
            return "no matched plant yet"
        if s.baseline_gap is not None and gap > c.jump_factor * s.baseline_gap and gap > 0.5 * c.gap_threshold:
            return (f"operating state changed: speed gap {gap:.3f} > {c.jump_factor:g} x {s.baseline_gap:.3f} "
                    "(best since the last match)")
        if s.baseline_i is not None and gap_i > c.jump_factor * s.baseline_i and gap_i > c.i_q_floor:
            return (f"operating state changed: current gap {gap_i:.3f} A > {c.jump_factor:g} x {s.baseline_i:.3f} A "
                    "(best since the last match)")
        if s.above >= c.persist:
            return f"gap above {c.gap_threshold:g} for {s.above} windows"
        if s.baseline_gap is not None:  # the best fit since the last match
            s.baseline_gap = min(s.baseline_gap, gap)
            s.baseline_i = min(s.baseline_i, gap_i)
        return None

    def _retune_kind(self) -> str:
        """The kind of the next stage, else the kind that runs (the comparison's winner)."""
        st = self.cfg.stages
        if self.s.stage < len(st):
            return st[self.s.stage]
        good = self.s.last_good.kind if self.s.last_good is not None else None
        return good if good in st else st[-1]

    def _rematch(self, cycle, t, cols, t0, gains, gap_old) -> bool:
        from tuning.match import match_log
        from twin.axislog import AxisLog

        s, prog = self.s, self.s.program
        seg = 2 * (prog.hold_s + prog.rest_s)
        m = (t >= t0 - 1e-9) & (t < t0 + seg - 1e-9)
        tt = t[m] - t[m][0]
        log_cols = {"pos": cols["pos"][m] - cols["pos"][m][0], "vel": cols["vel"][m], "vel_ref": cols["vel_ref"][m],
                    "i_q": cols["i_q"][m], "u_q": cols["u_q"][m]}
        meta = {k: v for k, v in s.meta.items() if k != "standin"}
        meta["controller"] = controller_meta(gains, s.plant.motor.i_max)
        cur = s.plant.motor
        try:
            log = AxisLog.from_arrays(tt, log_cols, meta)
            kw = dict(method="closed_loop", plant=s.plant, span=self.cfg.match_span,
                      nominal={k: getattr(cur, k) for k in ("J", "B", "R", "L")},
                      particles=self.cfg.match_particles, iterations=self.cfg.match_iterations, rng=self.rng)
            try:
                res = match_log(log, params=self.cfg.match_params, **kw)
            except ArithmeticError as exc:  # a parameter the window cannot determine (its interval overflows)
                self.log(f"twin: matching {', '.join(self.cfg.match_params)} failed numerically ({exc}); "
                         "matching the mechanics J, B only")
                res = match_log(log, params=("J", "B"), **kw)
        except (DataError, LogFormatError, ParameterError, ArithmeticError, ValueError) as exc:
            # ArithmeticError / ValueError: a numerical failure inside matching (e.g. an
            # interval overflowing on a degenerate window) must not stop the service.
            self._event("match_rejected", {"cycle": cycle, "reason": f"{type(exc).__name__}: {exc}"})
            self.log(f"twin: matching failed on cycle {cycle}: {exc}")
            return False
        new_plant = _plant_with(s.plant, res.params, f"matched@{cycle}")
        sim = self._lockstep(new_plant, gains, t, cols["vel_ref"])
        gap_new = rms(cols["vel"][m] - sim.speed[0][m]) / max(rms(cols["vel_ref"][m]), 1e-9)
        gap_i_new = rms(cols["i_q"][m] - sim.i_q[0][m])
        doc = res.as_dict()
        rec = {"cycle": cycle, "params": res.params, "ci95": res.ci95, "train": res.train,
               "validation": res.validation, "history": list(res.history), "wall_s": res.wall_s,
               "gap_before": gap_old, "gap_after": gap_new, "nominal": res.nominal}
        if not gap_new < gap_old:
            self._event("match_rejected", {"cycle": cycle, "reason": f"matched plant fits no better "
                                           f"({gap_new:.3f} vs {gap_old:.3f})", "params": doc["params"]})
            self.log(f"twin: matched plant rejected on cycle {cycle} (gap {gap_new:.3f} >= {gap_old:.3f})")
            return False
        s.plant, s.matched, s.baseline_gap, s.baseline_i, s.above = new_plant, True, gap_new, gap_i_new, 0
        s.stage_scope = s.stage_pi = None  # a new plant: a comparison in progress starts afresh
        self.matches.append(rec)
        self._event("matched", {"cycle": cycle, "params": doc["params"], "ci95": doc["ci95"],
                                "validation": doc["validation"], "gap_before": gap_old, "gap_after": gap_new,
                                "wall_s": res.wall_s})
        self.log(f"twin: matched on cycle {cycle} in {res.wall_s:.2f} s: "
                 + ", ".join(f"{k} = {v:.4g}" for k, v in res.params.items())
                 + f"; gap {gap_old:.3f} -> {gap_new:.3f}")
        return True

    def _retune(self, cycle: int, kind: str, running: CascadeGains, itae_phys: float, *, reason: str,
                overshoot_phys: float = 0.0) -> None:
        from tuning.tune import TuningProblem, evaluate, search_space, tune_controller

        s, c, prog = self.s, self.cfg, self.s.program
        plant = s.plant
        staged = s.stage < len(c.stages) and c.stages[s.stage] == kind
        if staged and s.stage_scope is not None:  # a later stage: the first stage's region (fair comparison)
            scope, region = s.stage_scope, "the first stage's region"
        else:
            scope, region = self._trust_scope(running), "around the running gains"
        seed = s.stage_pi if (kind == "fopi" and staged and s.stage_pi is not None) else "auto"
        try:
            res = tune_controller(plant, kind, step_rpm=prog.step_rpm, duration=prog.hold_s, dt=DRIVE_DT,
                                  particles=c.tune_particles, iterations=c.tune_iterations, rng=self.rng,
                                  scope=scope, pi_seed=seed,
                                  max_overshoot_pct=c.max_overshoot_pct)
        except ParameterError as exc:
            self._event("rejected", {"cycle": cycle, "kind": kind, "reason": f"tuning failed: {exc}"})
            self.log(f"twin: tuning {kind} failed: {exc}")
            s.stage += 1
            return
        if staged:
            if s.stage_scope is None:
                s.stage_scope = scope
            if kind == "pi":
                s.stage_pi = res
            s.stage += 1
            if s.stage >= len(c.stages):
                s.stage_scope = s.stage_pi = None
        cur_problem = TuningProblem(plant, search_space(scope, kind), prog.step_rpm, prog.hold_s, DRIVE_DT)
        try:
            itae_cur = evaluate(cur_problem, running)[0]
        except UnstableError as exc:  # the running gains limit-cycle on the twin: any stable candidate is better
            itae_cur = math.inf
            self.log(f"twin: the running gains are unstable on the twin ({exc})")
        pi_seed = None if res.seed is None else {"gains": gains_to_json(res.seed.gains), "itae": res.seed.itae}
        self.tunes.append({"cycle": cycle, "kind": kind, **res.as_dict(), "itae_running": itae_cur,
                           "scope": scope.as_dict(), "region": region})
        self._event("tuned", {"cycle": cycle, "kind": kind, "gains": gains_to_json(res.gains), "itae": res.itae,
                              "itae_running": itae_cur, "wall_s": res.wall_s, "evaluations": res.evaluations,
                              "region": region, "pi_seed": pi_seed})
        lam = f" (lambda_i {res.gains.current.lam:.4f}, lambda_s {res.gains.speed.lam:.4f})" if kind == "fopi" else ""
        self.log(f"twin: tuned {kind.upper()} ({region}) in {res.wall_s:.2f} s: predicted ITAE "
                 f"{itae_cur:.4g} -> {res.itae:.4g}{lam}"
                 + (f"; its PI seed {res.seed.itae:.4g}" if res.seed is not None else ""))
        verdict = self.verify_on_twin(res.gains, running, plant)
        if verdict["ok"]:
            self._event("verified_on_twin", {"cycle": cycle, **verdict})
            self.send(res.gains, kind, reason, cycle, itae_phys, reference_overshoot=overshoot_phys,
                      predicted=verdict)
        else:
            self._event("rejected", {"cycle": cycle, "kind": kind, "gains": gains_to_json(res.gains), **verdict})
            self.log(f"twin: candidate {kind.upper()} rejected, not sent: {verdict['reason']}")

    def _trust_scope(self, running: CascadeGains):
        """Trust region of ``trust_factor`` around the running gains; the current loop frozen unless tuned."""
        from tuning.tune import trust_region_scope

        scope = trust_region_scope(running, self.cfg.trust_factor, plant=self.s.plant)
        if not self.cfg.tune_current_loop:  # the current loop keeps its commissioning gains (and lambda)
            for name, v in zip(("kp_i", "ki_i", "lam_i"), running.to_vector6()[:3]):
                scope = scope.replace(name, frozen=True, value=v)
        return scope

    def verify_on_twin(self, cand: CascadeGains, running: CascadeGains, plant: Plant) -> dict:
        """Check a candidate on the twin before sending it (module docstring, step 6).

        Returns:
            ``{"ok", "reason", "itae_candidate", "itae_running", "improvement", "peak_i_ref", "peak_u"}``.
        """
        prog, c = self.s.program, self.cfg
        n = int(round(prog.hold_s / DRIVE_DT)) + 1
        ref = np.full(n, prog.step_rad_s)
        j = plant.motor.J
        rows = [plant] + [_plant_with(plant, {"J": j * f}, "robust") for f in (1 / c.robust_j, c.robust_j)]
        coeffs = np.vstack([p.coeffs() for p in rows])
        out, i_ref = closed_loop_record(coeffs, np.asarray(cand.to_vector6()), ref, DRIVE_DT)
        base = closed_loop_batch(plant.coeffs(), np.asarray(running.to_vector6()), ref, DRIVE_DT)
        tt = np.arange(n) * DRIVE_DT

        def itae(y):
            return float(np.trapezoid(tt * np.abs(prog.step_rad_s - y), tt))

        it_c, it_r = itae(out.speed[0]), itae(base.speed[0])
        peak_i = float(np.max(np.abs(i_ref[0])))
        peak_u = float(np.max(np.abs(out.u_q[0])))
        imp = 1.0 - it_c / it_r if it_r > 0 else 0.0
        d = {"itae_candidate": it_c, "itae_running": it_r, "improvement": imp, "peak_i_ref": peak_i, "peak_u": peak_u}
        tail = np.abs(out.speed[:, int(0.8 * n):] - prog.step_rad_s).max(axis=1) / abs(prog.step_rad_s)
        if out.diverged.any() or not np.all(tail < 0.05):
            why = "unstable or not settling on the twin" + (f" with J x/ {c.robust_j:g}" if not out.diverged[0] else "")
            return {"ok": False, "reason": why, **d}
        if peak_i >= c.current_margin * plant.i_max:
            return {"ok": False, "reason": f"current reference {peak_i:.3g} A reaches the limit "
                                           f"{c.current_margin:g} x {plant.i_max:.3g} A", **d}
        if peak_u >= plant.u_max:
            return {"ok": False, "reason": f"voltage {peak_u:.3g} V reaches u_max {plant.u_max:.3g} V", **d}
        if imp < c.min_predicted_improvement:
            return {"ok": False, "reason": f"predicted ITAE improvement {100 * imp:.1f} % is below the required "
                                           f"{100 * c.min_predicted_improvement:.1f} % (worse or no better than "
                                           "the running gains)", **d}
        return {"ok": True, "reason": f"stable (J x/ {c.robust_j:g}), within limits, ITAE -{100 * imp:.1f} %", **d}

    def send(self, gains: CascadeGains, kind: str, reason: str, cycle: int, reference_itae: float, *,
             reference_overshoot: float = 0.0, predicted: dict | None = None, rollback: bool = False) -> int:
        """Send gains to the controller (a ``gains`` parameter set + ``update_sent``); returns the param id."""
        s = self.s
        values = gains_to_json(gains)
        pid = self.store.save_params(s.run_id, "gains", values, produced_by="tuning.loop", notes=reason)
        sent = {"param_id": pid, "gains": values, "kind": kind, "reason": reason, "after_cycle": cycle,
                "rollback": rollback, "predicted": predicted or {}}
        if self.machine is not None:
            from twin.opcua_client import OpcuaError

            try:
                accepted, status = self.machine.apply_gains(pid, gains)
            except OpcuaError as exc:
                accepted, status = False, f"call failed: {exc}"
            self._event("update_sent", {**sent, "via": "opcua", "accepted": accepted, "status": status})
            if not accepted:
                self.log(f"twin: ApplyGains {pid} not accepted ({status}); the running gains stay")
                return pid
            self.log(f"twin: ApplyGains {pid}: {status}")
        else:
            self._event("update_sent", sent)
        s.pending = _Pending(pid, gains, kind, reason, cycle, reference_itae, reference_overshoot, rollback)
        self.log(f"twin: update sent ({reason}): {values}")
        return pid

    def _check_physical(self, cycle: int, itae: float, overshoot: float) -> None:
        s, c = self.s, self.cfg
        p = s.pending
        s.pending = None
        if p.rollback:
            s.last_good = p.gains
            self._event("rollback_done", {"cycle": cycle, "itae": itae, "gains": gains_to_json(p.gains)})
            self.log(f"twin: rollback in effect on cycle {cycle}")
            return
        imp = 1.0 - itae / p.reference_itae if p.reference_itae > 0 else 0.0
        limit = max(c.max_overshoot_pct, p.reference_overshoot)
        payload = {"cycle": cycle, "param_id": p.param_id, "itae_before": p.reference_itae, "itae_after": itae,
                   "improvement": imp, "kind": p.kind, "overshoot_before": p.reference_overshoot,
                   "overshoot_after": overshoot, "overshoot_limit": limit}
        if imp > c.min_physical_improvement and overshoot <= limit:
            s.last_good = p.gains
            self._event("verified_on_physical", payload)
            self.log(f"twin: verified on the machine: measured ITAE {p.reference_itae:.4g} -> {itae:.4g} "
                     f"(-{100 * imp:.1f} %)")
        else:
            why = (f"measured ITAE {p.reference_itae:.4g} -> {itae:.4g} did not improve"
                   if imp <= c.min_physical_improvement
                   else f"measured overshoot {overshoot:.1f} % exceeds {limit:.1f} %")
            self._event("rolled_back", {**payload, "reason": why, "to": gains_to_json(s.last_good)})
            self.log(f"twin: {why}: rolling back")
            self.send(s.last_good, s.last_good.kind, "rollback to the last good gains", cycle, itae, rollback=True)
