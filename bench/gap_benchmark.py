"""Gap-diagnosis benchmark: withheld-effect logs and the scorer.

Generator (:func:`make_log`): one closed-loop run of a servo axis simulated by
``twin.effects.simulate_with_effects`` with ONE hidden effect of the gap-report
vocabulary (or none), drawn by the effect's own ``random(rng, scale)`` with a random
magnitude scale, at a random sample rate (2, 4 or 8 kHz), on a random trajectory (smoothed random speed steps with reversals and
standstills, random amplitude), random nominal parameters (J and B spread over a factor
4 around the ER20C axis-4 values, Kt +-20 %), random PI-PI gains (bandwidths drawn), and
sensor models on (encoder quantization, current noise of random size). The log carries
``pos``, ``vel``, ``i_q`` (measured), ``i_q_ref``, the motor constants (R, L nominal
+-10 % off the truth) and the controller gains, so the diagnosis can use the current
reference through the drive's own current loop as its channel.

Scorer (:func:`score`): top-1 accuracy per effect (the first effect forward selection
keeps, or ``none``), false alarms on ``none``, mean held-out reduction.

Run: ``PYTHONPATH=. python bench/gap_benchmark.py [--per-effect N] [--seed S] [--verbose] [--jobs 2]``.
Each log has its own generator (:func:`log_rng`: seed, label, index), so the logs of a seed
do not change with the diagnosis and can be run in parallel.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np

from twin.axislog import AxisLog
from twin.errors import DataError, UnstableError
from twin.effects import (EFFECT_NAMES, CurrentNoise, EncoderQuantization, Saturation, effect_class,
                          random_effect,
                          simulate_with_effects)
from twin.params import CascadeGains, FOPIGains
from twin.plants import ER20C_AXIS4

LABELS = EFFECT_NAMES + ("none",)
DROPPABLE = ("u_q", "i_q_ref", "vel", "vel_ref")  # columns a drive may not log


def _trajectory(rng: np.random.Generator, T: int, dt: float) -> np.ndarray:
    """Random speed reference [rad/s]: smoothed steps (reversals, standstills), random amplitude."""
    v_max = rng.uniform(30.0, 250.0)
    n_seg = int(rng.integers(6, 14))
    levels = rng.uniform(-1.0, 1.0, n_seg) * v_max
    levels[rng.random(n_seg) < 0.15] = 0.0  # standstills
    cuts = np.sort(rng.choice(np.arange(1, T), n_seg - 1, replace=False))
    ref = np.repeat(levels, np.diff(np.concatenate([[0], cuts, [T]])))
    tau = rng.uniform(0.02, 0.15)  # smoothing time constant [s]
    a = 1.0 - math.exp(-dt / tau)
    out = np.empty(T)
    y = 0.0
    for k in range(T):  # reference shaping only (not a hot loop of the diagnosis)
        y += a * (ref[k] - y)
        out[k] = y
    return out


def _hidden(effect: str, rng: np.random.Generator, motor, gains, ref, dt, sensors):
    """The hidden effect, magnitude drawn by its own ``random`` (times a random scale).

    Saturation is drawn as a VOLTAGE limit below the peak voltage of the same run without
    it (a limit never reached is no effect); a current limit clips the logged reference
    itself and leaves no trace an inverse model can see (docs/diagnosis.md).
    """
    if effect == "saturation":
        free = simulate_with_effects(motor, gains, ref, dt, sensors, rng=np.random.default_rng(0))
        u_peak = float(np.max(np.abs(free.signals["u_q"])))
        return Saturation(u_max=u_peak * rng.uniform(0.55, 0.85), i_max=math.inf)
    scale = rng.uniform(0.7, 2.0)
    if effect in ("backlash", "flexibility"):  # the load beyond the gear: 30-70 % of the inertia
        return effect_class(effect).random(rng, scale, J_load=motor.J * rng.uniform(0.3, 0.7))
    return random_effect(effect, rng, scale)


def make_log(effect: str, rng: np.random.Generator, *, duration: float = 4.0, dt: float | None = None) -> AxisLog:
    """One withheld-effect log (``effect`` in EFFECT_NAMES or ``"none"``).

    Args:
        effect: The hidden effect.
        rng: Seeded generator (everything random comes from it).
        duration: Log length [s].
        dt: Sample (and control) period [s]; default: drawn from 1/2, 1/4, 1/8 ms.
    """
    if dt is None:
        dt = float(rng.choice([5e-4, 2.5e-4, 1.25e-4]))
    m0 = ER20C_AXIS4
    motor = replace(m0, J=m0.J * rng.uniform(0.5, 2.0), B=m0.B * rng.uniform(0.5, 2.0) + rng.uniform(0, 2e-3),
                    Kt=m0.Kt * rng.uniform(0.8, 1.2), R=m0.R * rng.uniform(0.7, 1.4), L=m0.L * rng.uniform(0.8, 1.25),
                    i_max=math.inf, u_max=math.inf)
    # PI-PI by pole-zero cancellation: current loop at 4-10 % of the control rate (it runs at
    # the log rate here: 80-200 Hz at 2 kHz), speed loop 8-25 Hz.
    wc = 2 * math.pi * rng.uniform(0.04, 0.1) / dt
    ws = 2 * math.pi * rng.uniform(8.0, 25.0)
    T = int(round(duration / dt))
    ref = _trajectory(rng, T, dt)
    sensors = [EncoderQuantization(float(rng.choice([16384, 65536, 262144]))),
               CurrentNoise(rng.uniform(0.005, 0.03))]
    for _ in range(4):  # a drive is commissioned stable: lower the speed loop until it is
        kp_s = ws * motor.J / motor.Kt
        gains = CascadeGains(FOPIGains(wc * motor.L, wc * motor.R), FOPIGains(kp_s, kp_s * ws / 5), "pi")
        hidden = None if effect == "none" else _hidden(effect, rng, motor, gains, ref, dt, sensors)
        try:
            resp = simulate_with_effects(motor, gains, ref, dt, sensors + ([hidden] if hidden else []), rng=rng)
            if np.max(np.abs(resp.signals["speed"])) < 3.0 * np.max(np.abs(ref)) + 10.0:
                break  # a commissioned drive follows its reference; anything wilder is unstable
        except UnstableError:
            pass
        ws = ws / 2
    else:
        raise UnstableError(f"gap benchmark: no stable drive found for hidden {effect}")
    s = resp.signals
    meta = {"joint_type": "revolute", "side": "motor", "axis": 4, "gear_ratio": 80.0,
            # datasheet values: +-10 % off the truth
            "motor": {"kt": motor.Kt, "ke": motor.Ke, "R_nominal": motor.R * rng.uniform(0.9, 1.1),
                      "L_nominal": motor.L * rng.uniform(0.9, 1.1), "J_rotor": m0.J},
            "controller": {"type": "pi-pi", "dt": dt,
                           "current": {"kp": gains.current.kp, "ki": gains.current.ki, "lambda": 1.0},
                           "speed": {"kp": gains.speed.kp, "ki": gains.speed.ki, "lambda": 1.0}},
            "source": f"gap benchmark: hidden {effect}" + (f" {hidden.as_dict()}" if hidden else ""),
            "hidden": effect}
    return AxisLog.from_arrays(resp.t, {"pos": s["position"], "vel": s["speed"], "i_q": s["i_q"],
                                        "i_q_ref": s["i_q_ref"], "u_q": s["u_q"], "vel_ref": ref}, meta)


def score(results: list[tuple[str, str, float | None]]) -> dict:
    """Top-1 accuracy per effect, false alarms on none, mean reduction.

    Args:
        results: (hidden, top1 or "none", final reduction) per log; top1 "refused" when the
            diagnosis refused the log as unsuitable (counted as a miss, not as a false alarm).
    """
    table = {}
    for lab in LABELS:
        rows = [r for r in results if r[0] == lab]
        if not rows:
            continue
        hits = sum(r[1] == lab for r in rows)
        reds = [r[2] for r in rows if r[2] is not None]
        table[lab] = {"n": len(rows), "top1": hits / len(rows),
                      "mean_reduction": float(np.mean(reds)) if reds else None}
    n = len(results)
    eff = [r for r in results if r[0] != "none"]
    none = [r for r in results if r[0] == "none"]
    return {"per_effect": table, "top1": sum(r[0] == r[1] for r in eff) / len(eff) if eff else None,
            "false_alarms_none": sum(r[1] not in ("none", "refused") for r in none), "n_none": len(none), "n": n,
            "refused": sum(r[1] == "refused" for r in results)}


def log_rng(seed: int, label: str, index: int) -> np.random.Generator:
    """The generator of the ``index``-th log of ``label`` under ``seed``: each log has its own,
    so a log does not depend on the diagnosis of the logs before it (nor on their order)."""
    return np.random.default_rng([seed, LABELS.index(label), index])


def diagnose_one(job: tuple[int, str, int], verbose: bool = False, duration: float = 4.0,
                 dt: float | None = None, drop: tuple = ()) -> tuple[tuple, str]:
    """Generate and diagnose one benchmark log (``make_log``'s duration [s] and dt [s]; the
    columns in ``drop`` removed, as a drive that does not log them); returns
    ((hidden, top-1, reduction), printed line)."""
    from tuning.diagnose import diagnose

    seed, lab, i = job
    rng = log_rng(seed, lab, i)
    for _attempt in range(5):  # a drive that cannot be made stable is not a log: draw another
        try:
            log = make_log(lab, rng, duration=duration, dt=dt)
            break
        except UnstableError:
            continue
    if drop:
        log = AxisLog.from_arrays(log.t, {c: v for c, v in log.columns.items() if c not in drop}, log.meta)
    try:
        d = diagnose(log, None, rng=np.random.default_rng([seed, LABELS.index(lab), i, 1]))
    except DataError as exc:  # the diagnosis refuses a log that lacks what it needs: a miss
        return (lab, "refused", None), f"  hidden {lab:<18} -> refused: {exc}"
    top = d.selected[0] if d.selected else "none"
    line = f"  hidden {lab:<18} -> {top:<18} reduction {100 * (d.final['reduction'] or 0):5.1f} %  [{lab} #{i}]"
    if verbose:  # first round: every candidate's judged held-out reduction (``strength``), * = significant
        line += "\n      " + " ".join(f"{c.effect[:5]}:{100 * (c.strength or 0):.0f}{'*' if c.significant else ''}"
                                     for c in d.candidates)
    return (lab, top, d.final["reduction"]), line


def run(per_effect: int, seed: int, effects=LABELS, verbose: bool = False, jobs: int = 1, duration: float = 4.0,
        dt: float | None = None, drop: tuple = ()) -> dict:
    """Generate and diagnose ``per_effect`` logs per label; ``jobs`` worker processes; log
    ``duration`` [s] and sample time ``dt`` [s] (None: drawn per log, as ``make_log``)."""
    todo = [(seed, lab, i) for lab in effects for i in range(per_effect)]
    results = []
    if jobs <= 1:
        outs = (diagnose_one(j, verbose, duration, dt, drop) for j in todo)
    else:
        from concurrent.futures import ProcessPoolExecutor
        from functools import partial

        pool = ProcessPoolExecutor(jobs)
        outs = pool.map(partial(diagnose_one, verbose=verbose, duration=duration, dt=dt, drop=drop), todo)
    for res, line in outs:
        results.append(res)
        print(line, flush=True)
    return score(results)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-effect", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--verbose", action="store_true", help="print every candidate's first-round reduction")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (logs are independent)")
    ap.add_argument("--duration", type=float, default=4.0, help="log length [s] (default 4)")
    ap.add_argument("--rate", type=float, default=None,
                    help="log (and control) rate [Hz]; default: drawn per log from 2, 4, 8 kHz")
    ap.add_argument("--drop", default="", help="comma-separated columns to remove from every log, as a drive "
                    f"that does not log them (of {', '.join(DROPPABLE)})")
    ap.add_argument("--effects", default=",".join(LABELS),
                    help=f"comma-separated labels to generate (default all: {','.join(LABELS)})")
    a = ap.parse_args()
    effects = tuple(e.strip() for e in a.effects.split(",") if e.strip())
    unknown = [e for e in effects if e not in LABELS]
    if unknown:
        ap.error(f"unknown label(s) {', '.join(unknown)}; valid: {', '.join(LABELS)}")
    drop = tuple(c.strip() for c in a.drop.split(",") if c.strip())
    if any(c not in DROPPABLE for c in drop):
        ap.error(f"--drop: only {', '.join(DROPPABLE)} can be dropped (pos and i_q are what a diagnosis needs)")
    if not (a.jobs >= 1 and 1.0 <= a.duration <= 600.0 and (a.rate is None or 250.0 <= a.rate <= 100e3)):
        ap.error("--jobs must be >= 1, --duration within 1-600 s, --rate within 250-100000 Hz")
    t0 = time.perf_counter()
    res = run(a.per_effect, a.seed, effects, verbose=a.verbose, jobs=a.jobs, duration=a.duration,
              dt=None if a.rate is None else 1.0 / a.rate, drop=drop)
    print(f"\n{'effect':<20}{'n':>4}{'top-1':>8}{'mean red.':>11}")
    for lab, row in res["per_effect"].items():
        mr = row["mean_reduction"]
        print(f"{lab:<20}{row['n']:>4}{100 * row['top1']:>7.0f}%{'' if mr is None else f'{100 * mr:>10.1f}%'}")
    print(f"overall top-1 (effects) {100 * res['top1']:.1f} %, false alarms on none "
          f"{res['false_alarms_none']}/{res['n_none']}, {res['n']} logs ({res['refused']} refused as unsuitable), "
          f"{time.perf_counter() - t0:.0f} s wall")


if __name__ == "__main__":
    main()
