"""Headless batch tuning: plant variants (arm payload) or a folder of axis logs, in parallel.

Every unit of work is a plain job dict (picklable, JSON-able) run by the pure function
:func:`run_job` (``job dict -> result dict``; no shared state, its own seeded generator),
so the same job list could be handed to a distributed engine unchanged. Here the jobs run
in a ``concurrent.futures.ProcessPoolExecutor`` (2 workers by default, spawn start
method, one numba thread per worker so two workers fill the 2 cores).

Job fields (defaults in :data:`JOB_DEFAULTS`)::

    {"id": "payload=10", "source": "variant", "plant": "arm", "payload_kg": 10.0,
     "controller": "fopi", "particles": 100, "iterations": 50, "seed": 0,
     "method": "pso", "step_rpm": 400.0, "duration": 0.5, "dt": 1e-4,
     "max_overshoot_pct": null, "verify_arm": true}
    {"id": "log:axis4_run3", "source": "log", "log": "/path/axis4_run3.csv", ...,
     "match_particles": 40, "match_iterations": 50}

Variants: ``plant: arm`` with ``payload_kg`` tunes on the coefficient form of
``twin.arm.ArmPlant.build(payload_kg=...)``, whose J is MuJoCo's joint-4 inertia at the
pose (armature and payload included) reflected to the motor, J = M_44 / (N^2 eta); the
gains are then verified on the MuJoCo arm with the same payload. Logs: each log is read
(``twin.axislog.read_axis_log``), matched (``tuning.match.match_log``) and the matched
plant tuned.

Spec file (``servotwin tune --batch SPEC.yaml``)::

    format: tune-batch/1
    defaults: {controller: fopi, particles: 100, iterations: 50, seed: 0}
    variants: {plant: arm, payload_kg: [0, 5, 10, 20]}
    logs: {folder: data/logs, pattern: "*.csv"}
    jobs: [{id: custom, source: variant, plant: er20c-axis4}]

The CLI short forms ``--variants payload=0,5,10,20`` and ``--logs FOLDER`` build the same
jobs. The batch result is one JSON: ``{"format": "tune-batch-result/1", "jobs": [...],
"results": [...], "wall_s"}``; each result has ``status`` ``"ok"`` or ``"error"`` (with
the error message: one bad log does not stop the batch).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from twin.errors import ParameterError, TwinError

FORMAT = "tune-batch/1"
RESULT_FORMAT = "tune-batch-result/1"
JOB_DEFAULTS = {"controller": "fopi", "particles": 100, "iterations": 50, "seed": 0, "method": "pso",
                "step_rpm": 400.0, "duration": 0.5, "dt": 1e-4, "max_overshoot_pct": None,
                "verify_arm": True, "match_particles": 40, "match_iterations": 50}
SOURCES = ("variant", "log")


def make_job(**fields) -> dict:
    """A validated job dict (defaults filled in)."""
    job = {**JOB_DEFAULTS, **fields}
    unknown = set(job) - set(JOB_DEFAULTS) - {"id", "source", "plant", "payload_kg", "log"}
    if unknown:
        raise ParameterError(f"batch job has unknown fields {sorted(unknown)}")
    if job.get("source") not in SOURCES:
        raise ParameterError(f"batch job source = {job.get('source')!r}; valid options: {', '.join(SOURCES)}")
    if job["source"] == "variant" and not job.get("plant"):
        raise ParameterError("a variant job needs a plant name")
    if job["source"] == "log" and not job.get("log"):
        raise ParameterError("a log job needs a log path")
    if job.get("payload_kg") is not None:
        p = float(job["payload_kg"])
        if not (0.0 <= p <= 100.0):
            raise ParameterError(f"payload_kg = {p!r} is outside the valid range [0, 100] kg")
        job["payload_kg"] = p
    for k in ("particles", "iterations"):
        if int(job[k]) < 1:
            raise ParameterError(f"batch job {k} = {job[k]!r} must be >= 1")
    job.setdefault("id", f"{job['source']}:{job.get('plant') or Path(str(job.get('log'))).stem}")
    return job


def variant_jobs(payloads, *, plant: str = "arm", **defaults) -> list[dict]:
    """One job per payload [kg] on ``plant``; job k gets seed ``seed + k``."""
    seed = int(defaults.pop("seed", 0))
    return [make_job(id=f"payload={float(m):g}", source="variant", plant=plant, payload_kg=float(m),
                     seed=seed + k, **defaults) for k, m in enumerate(payloads)]


def log_jobs(folder, *, pattern: str = "*.csv", **defaults) -> list[dict]:
    """One job per axis log in ``folder`` (sorted by name)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ParameterError(f"log folder {folder} not found")
    paths = sorted(folder.glob(pattern))
    if not paths:
        raise ParameterError(f"no axis logs matching {pattern!r} in {folder}")
    seed = int(defaults.pop("seed", 0))
    return [make_job(id=f"log:{p.stem}", source="log", log=str(p), seed=seed + k, **defaults)
            for k, p in enumerate(paths)]


def jobs_from_spec(spec: dict, base: Path | None = None) -> list[dict]:
    """Jobs from a ``tune-batch/1`` spec mapping (see module docstring)."""
    if not isinstance(spec, dict) or spec.get("format") != FORMAT:
        raise ParameterError(f"batch spec must be a mapping with format: {FORMAT}")
    d = dict(spec.get("defaults") or {})
    jobs: list[dict] = []
    if spec.get("variants"):
        v = dict(spec["variants"])
        jobs += variant_jobs(v.get("payload_kg", [0.0]), plant=v.get("plant", "arm"), **d)
    if spec.get("logs"):
        lg = dict(spec["logs"])
        folder = Path(lg["folder"])
        if base is not None and not folder.is_absolute():
            folder = base / folder
        jobs += log_jobs(folder, pattern=lg.get("pattern", "*.csv"), **d)
    for j in spec.get("jobs") or []:
        jobs.append(make_job(**{**d, **j}))
    if not jobs:
        raise ParameterError("batch spec defines no jobs (variants, logs or jobs)")
    return jobs


def _plant_for(job: dict):
    from twin.plants import get_plant

    if job["source"] == "variant":
        if job["plant"] == "arm":
            from twin.arm import ArmPlant

            return ArmPlant.build(payload_kg=job.get("payload_kg") or 0.0), None
        if job.get("payload_kg"):
            raise ParameterError(f"payload_kg applies to the arm plant only, not {job['plant']!r}")
        return get_plant(job["plant"]), None
    import numpy as np

    from tuning.match import match_log
    from twin.axislog import read_axis_log

    log = read_axis_log(job["log"])
    m = match_log(log, particles=int(job["match_particles"]), iterations=int(job["match_iterations"]),
                  rng=np.random.default_rng(int(job["seed"])))
    return m.plant, {"params": dict(m.params), "validation": getattr(m, "validation", None)}


def run_job(job: dict) -> dict:
    """Run one job (pure: everything it needs is in ``job``). Errors become a result."""
    import numpy as np

    from tuning.tune import tune_controller, verify_on_arm

    t0 = time.perf_counter()
    out = {"id": job.get("id"), "job": job}
    try:
        plant, match = _plant_for(job)
        res = tune_controller(plant, job["controller"], step_rpm=job["step_rpm"], duration=job["duration"],
                              dt=job["dt"], particles=int(job["particles"]), iterations=int(job["iterations"]),
                              method=job["method"], rng=np.random.default_rng(int(job["seed"])),
                              max_overshoot_pct=job["max_overshoot_pct"])
        out.update(status="ok", **res.as_dict())
        motor = getattr(plant, "motor", None)
        out["plant_params"] = motor.as_dict() if motor is not None else {"coeffs": plant.coeffs().tolist()}
        out["match"] = match
        arm = None
        if job.get("verify_arm") and job["source"] == "variant" and job["plant"] == "arm":
            from twin.arm import simulate_arm_step

            try:
                r = simulate_arm_step(res.gains, step_rpm=job["step_rpm"], duration=job["duration"], plant=plant)
                arm = {"available": True, "payload_kg": job.get("payload_kg"), **{"metrics": r.metrics().as_dict()}}
            except TwinError as exc:
                arm = {"available": True, "note": f"unstable on the arm: {exc}", "metrics": None}
        elif job.get("verify_arm"):
            arm = verify_on_arm(res.gains, plant, step_rpm=job["step_rpm"], duration=job["duration"])
        out["arm_verification"] = arm
    except TwinError as exc:
        out.update(status="error", error=f"{type(exc).__name__}: {exc}")
    out["job_wall_s"] = time.perf_counter() - t0
    return out


def _init_worker() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import numba

    numba.set_num_threads(1)  # 2 workers x 1 thread on 2 cores


def run_batch(jobs: list[dict], *, workers: int = 2, progress: bool = True) -> dict:
    """Run jobs in worker processes (``workers`` = 0: in this process), in job order.

    Returns:
        ``{"format": "tune-batch-result/1", "jobs", "results", "wall_s", "workers"}``.
    """
    from tuning.progress import ProgressBar

    if int(workers) < 0:
        raise ParameterError(f"workers = {workers!r} must be >= 0")
    t0 = time.perf_counter()
    results: list[dict | None] = [None] * len(jobs)
    bar = ProgressBar(len(jobs), "batch", quiet=not progress, leave=True)
    if int(workers) == 0:
        for k, j in enumerate(jobs):
            results[k] = run_job(j)
            bar.update()
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=int(workers), mp_context=mp.get_context("spawn"),
                                 initializer=_init_worker) as pool:
            futs = {pool.submit(run_job, j): k for k, j in enumerate(jobs)}
            for f in as_completed(futs):
                results[futs[f]] = f.result()
                bar.update()
    bar.close()
    return {"format": RESULT_FORMAT, "jobs": jobs, "results": results,
            "wall_s": time.perf_counter() - t0, "workers": int(workers)}


def summary_table(batch: dict) -> str:
    """One line per job (<= 80 columns)."""
    hdr = f"{'job':<18}{'status':<7}{'ITAE':>11}{'OS %':>7}{'Tp s':>8}{'Ts s':>8}{'arm OS%':>9}{'arm Ts':>8}"
    lines = [f"servotwin tune --batch: {len(batch['results'])} jobs, {batch['workers']} workers, "
             f"{batch['wall_s']:.1f} s", hdr, "-" * len(hdr)]
    for r in batch["results"]:
        if r["status"] != "ok":
            lines.append(f"{str(r['id'])[:18]:<18}{'error':<7} {r['error']}"[:80])
            continue
        m = r["metrics"]
        am = ((r.get("arm_verification") or {}).get("metrics")) or {}

        def f(v, spec):
            return format(v, spec) if v is not None and v == v and abs(v) != float("inf") else "-"
        lines.append(f"{str(r['id'])[:18]:<18}{'ok':<7}{r['itae']:11.4g}{f(m['overshoot_pct'], '7.2f'):>7}"
                     f"{f(m['peak_time_s'], '8.4f'):>8}{f(m['settling_time_s'], '8.4f'):>8}"
                     f"{f(am.get('overshoot_pct'), '9.2f'):>9}{f(am.get('settling_time_s'), '8.4f'):>8}")
    return "\n".join(lines)


__all__ = ["run_job", "run_batch", "make_job", "variant_jobs", "log_jobs", "jobs_from_spec", "summary_table",
           "JOB_DEFAULTS", "FORMAT", "RESULT_FORMAT"]
