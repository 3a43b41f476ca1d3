"""Benchmark: a 10,000-evaluation Pareto run and a robust (5-inertia) FOPI tuning, beside baselines.

Prints, asserts nothing (issue 17 targets: Pareto run of 10,000 evaluations <= 3 s; robust
FOPI tuning 100 x 50 with 5 inertias <= 2 s, both on 2 cores):

1. ``tuning.pareto.pareto_front`` FOPI on ``paper`` (default scope, objectives overshoot,
   settling, itae, default margin constraints), population 100 x 100 generations = 10,000
   evaluations; beside it, in the same process, the two floors it is made of: the same
   10,000 FOPI candidates through the kernel alone (``TuningProblem.step_cost``, 100 per
   call) and through ``tuning.margins.loop_margins`` alone; and a PSO ITAE tuning with the
   same 10,000 evaluations (``tune_controller``, no margins);
2. ``tune_controller(kind="fopi", inertia=5 factors 0.5..2, pi_seed=None)`` 100 x 50
   (5,100 candidates x 5 plants = 25,500 kernel rows) beside the nominal FOPI tuning
   (5,100 rows), and the product default (PI seeding run first).

    PYTHONPATH=. python bench/bench_pareto.py [--repeats 1]

The machine may be shared: best of --repeats; CPU seconds are printed so contention shows
as wall >> CPU / threads.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from tuning.margins import loop_margins
    from tuning.pareto import pareto_front
    from tuning.robust import parse_inertia_range
    from tuning.tune import TuningProblem, default_scope, search_space, tune_controller
    from twin.kernel import n_threads
    from twin.plants import get_plant

    plant = get_plant("paper")
    space = search_space(default_scope(plant), "fopi")
    inertia = parse_inertia_range("0.5,2")
    # warm-up: JIT compile of the kernel and the margin sections, pymoo imports
    pareto_front(plant, "fopi", pop_size=8, generations=2, seed=0)
    tune_controller(plant, "fopi", particles=4, iterations=1, rng=np.random.default_rng(0), pi_seed=None,
                    inertia=inertia)
    print(f"numba threads: {n_threads()}")

    rng = np.random.default_rng(args.seed)
    batches = [space.physical_matrix(rng.uniform(space.lo, space.hi, (100, space.dim))) for _ in range(100)]
    prob = TuningProblem(plant, space)
    best = {}
    for _ in range(args.repeats):
        runs = {
            "pareto": lambda: pareto_front(plant, "fopi", pop_size=100, generations=100, seed=args.seed),
            "kernel": lambda: [prob.step_cost(g) for g in batches],
            "margins": lambda: [loop_margins(plant, "fopi", g) for g in batches],
            "pso": lambda: tune_controller(plant, "fopi", particles=100, iterations=99,
                                           rng=np.random.default_rng(args.seed), pi_seed=None),
            "robust": lambda: tune_controller(plant, "fopi", rng=np.random.default_rng(args.seed), pi_seed=None,
                                              inertia=inertia),
            "nominal": lambda: tune_controller(plant, "fopi", rng=np.random.default_rng(args.seed), pi_seed=None),
            "robust_default": lambda: tune_controller(plant, "fopi", rng=np.random.default_rng(args.seed),
                                                      inertia=inertia),
        }
        for name, fn in runs.items():
            _, wall, cpu = _timed(fn)
            if name not in best or wall < best[name][0]:
                best[name] = (wall, cpu)

    def line(label, key, ref=None):
        w, c = best[key]
        r = f"   {w / best[ref][0]:5.2f} x {ref}" if ref else ""
        print(f"  {label:<50}{w:7.2f} s wall {c:7.2f} s CPU{r}")
    print("1. Pareto run, FOPI on paper, 10,000 evaluations (target <= 3 s)")
    line("NSGA-II 100 x 100 (kernel + margins + pymoo)", "pareto", "kernel")
    line("baseline: the kernel alone, 10,000 FOPI rows", "kernel")
    line("baseline: loop_margins alone, 10,000 gain sets", "margins")
    line("baseline: PSO ITAE tuning, 10,000 evaluations", "pso", "kernel")
    print(f"   kernel rate: {10000 / best['kernel'][0]:,.0f} FOPI evaluations/s")
    print("2. robust FOPI tuning 100 x 50 over 5 inertias 0.5..2 (target <= 2 s)")
    line("robust (25,500 kernel rows)", "robust", "nominal")
    line("baseline: nominal FOPI tuning 100 x 50 (5,100 rows)", "nominal")
    line("robust, product default (PI seeding run first)", "robust_default", "nominal")


if __name__ == "__main__":
    main()
