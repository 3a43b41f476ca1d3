"""The paper's Table 1 (Liu et al. 2023) reproduced: init-IOPI, opt-IOPI, opt-FOPI.

:data:`PAPER_TABLE1` holds the paper's numbers; :func:`fit_init_gains` finds init-IOPI
gains that reproduce its first row, :func:`table1` computes the PI and FOPI Pareto fronts
(NSGA-II, :mod:`tuning.pareto`) on the ``paper`` and ``paper-matched`` plants and picks
the two optimized rows from them by :func:`pick_from_front`, :func:`table1_text` and
:func:`plot_table1` print and draw it (``servotwin tune --table1``; docs/table1.md).
"""

from __future__ import annotations

from pathlib import Path

#: The paper's Table 1 (Liu et al. 2023): overshoot [%], peak time [s], settling time [s].
PAPER_TABLE1 = {
    "init-IOPI": {"overshoot_pct": 13.8, "peak_time_s": 0.157, "settling_time_s": 0.337},
    "opt-IOPI": {"overshoot_pct": 12.3, "peak_time_s": 0.131, "settling_time_s": 0.301},
    "opt-FOPI": {"overshoot_pct": 8.0, "peak_time_s": 0.108, "settling_time_s": 0.229},
}
#: The paper's improvement init-IOPI -> opt-FOPI [%] per metric.
PAPER_IMPROVEMENT_PCT = {"overshoot_pct": 42.0, "peak_time_s": 31.2, "settling_time_s": 32.0}
#: The plants Table 1 is computed on.
TABLE1_PLANTS = ("paper", "paper-matched")
#: The optimized rows search each gain in [g / 1.5, g * 1.5] around init-IOPI [-]
#: (docs/table1.md: at 1.3 no point of the FOPI front reached the paper's opt-FOPI row).
TABLE1_TRUST_FACTOR = 1.5
#: The objectives of the Table-1 fronts (tuning.pareto names), in METRIC_KEYS order.
TABLE1_OBJECTIVES = ("overshoot", "peak", "settling")
#: The three metrics of Table 1.
METRIC_KEYS = ("overshoot_pct", "peak_time_s", "settling_time_s")


INIT_CURRENT_KP = 10.0
"""init-IOPI current-loop kp [V/A]: crossover b_e kp = 2500 rad/s on Fcn1 = 250/(s+150)."""


def fit_init_gains(*, rng, particles: int = 40, iterations: int = 40, target: dict | None = None):
    """PI-PI gains on the ``paper`` plant that reproduce the paper's init-IOPI row.

    The paper does not list them. The current loop is fixed by the textbook rule
    (pole-zero cancellation ki_i = a_e kp_i with a_e = 150 1/s, Fcn1's pole, and
    kp_i = INIT_CURRENT_KP = 10 V/A, i.e. a 2500 rad/s current crossover, a decade above
    the speed loop): the three metrics hardly depend on it. The two speed-loop gains
    (log10 search) minimize the sum of squared relative errors of overshoot, peak time
    and settling time against 13.8 % / 0.157 s / 0.337 s (2 unknowns, 3 metrics: a
    least-squares fit; the residual is reported), by this PSO on full-resolution metrics.

    Returns:
        (CascadeGains, fit dict with the method and residual cost).
    """
    import numpy as np

    from tuning.pso import pso
    from tuning.tune import batch_step_metrics
    from twin.kernel import closed_loop_batch
    from twin.params import CascadeGains
    from twin.plants import get_plant

    target = target or PAPER_TABLE1["init-IOPI"]
    plant = get_plant("paper")
    want = np.array([target[k] for k in METRIC_KEYS])
    dt, n = 1e-4, 5001
    ref = np.full(n, 400.0)  # the paper plant's speed unit is rpm
    kp_i, ki_i = INIT_CURRENT_KP, plant.a_e * INIT_CURRENT_KP

    def gains(x):
        g = 10.0 ** np.atleast_2d(x)
        one = np.ones(len(g))
        return np.column_stack([kp_i * one, ki_i * one, one, g[:, 0], g[:, 1], one])

    def cost(x):
        out = closed_loop_batch(plant.coeffs(), gains(x), ref, dt)
        m = np.column_stack(batch_step_metrics(out.speed, 400.0, dt))
        c = np.sum(((m - want) / want) ** 2, axis=1)
        c[out.diverged | ~np.all(np.isfinite(m), axis=1)] = np.inf
        return c

    res = pso(cost, np.log10([1e-4, 1e-3]), np.log10([1.0, 10.0]), particles=particles,
              iterations=iterations, rng=rng)
    g = gains(res.x)[0]
    init = CascadeGains.from_list([g[0], g[1], g[3], g[4]], "pi")
    return init, {"method": (f"current loop fixed (kp_i = {kp_i:g} V/A, ki_i = a_e kp_i = {ki_i:g}); "
                             f"PSO {particles}x{iterations} of log10(kp_s, ki_s) on the squared relative "
                             "errors of overshoot, peak and settling time"),
                  "cost": res.cost, "evaluations": res.evaluations}


def pick_from_front(front, init_metrics: dict) -> int:  # the rule's score: also the rows' history
    """The Table-1 rule: the front point with the largest guaranteed improvement over init-IOPI.

    Minimizes max_m (metric_m / init-IOPI metric_m) over overshoot, peak and settling time
    (a Chebyshev scalarization scaled by the init-IOPI row: < 1 means better than init-IOPI
    on all three); ties broken by the sum of the ratios. The paper's own numbers play no
    part in the choice. Returns the index into ``front.F``.
    """
    import numpy as np

    cols = [front.objectives.index(k) for k in TABLE1_OBJECTIVES]
    r = front.F[:, cols] / np.array([init_metrics[k] for k in METRIC_KEYS])
    return int(np.lexsort((r.sum(axis=1), r.max(axis=1)))[0])


def table1(*, seed: int = 0, particles: int = 100, iterations: int = 50, callback=None) -> dict:
    """Compute Table 1: init-IOPI, opt-IOPI, opt-FOPI on ``paper`` and ``paper-matched``.

    Scope (one for both optimized rows, both plants): the trust region of factor
    TABLE1_TRUST_FACTOR around the init-IOPI gains (each kp, ki in [g / f, g * f], log
    search), both lambdas in [0.5, 1.5]. For each family, the Pareto front of (overshoot,
    peak time, settling time) by NSGA-II (``tuning.pareto``; population ``particles``,
    ``iterations + 1`` generations, the default margin constraints PM >= 45 deg,
    GM >= 8 dB, Ms <= 1.7); opt-IOPI and opt-FOPI are picked from the PI and FOPI
    fronts by :func:`pick_from_front`. Same budget, seed and constraints for both.
    """
    import numpy as np

    from tuning.margins import loop_margins
    from tuning.pareto import Constraints, compare_fronts, pareto_front
    from tuning.tune import TuningProblem, evaluate, search_space, trust_region_scope
    from twin.plants import get_plant

    init, fit = fit_init_gains(rng=np.random.default_rng(seed))
    rows = []
    responses, fronts, comparison = {}, {}, {}
    for name in TABLE1_PLANTS:
        plant = get_plant(name)
        scope = trust_region_scope(init, TABLE1_TRUST_FACTOR, plant=plant)
        probf = TuningProblem(plant, search_space(scope, "fopi"))
        it0, _, m0, r0 = evaluate(probf, init)
        resp = {"init-IOPI": r0}
        entries = [("init-IOPI", init, it0, m0, None)]
        fr = {}
        for label, kind in (("opt-IOPI", "pi"), ("opt-FOPI", "fopi")):
            scale = np.array([m0.as_dict()[k] for k in METRIC_KEYS])
            front = pareto_front(plant, kind, objectives=TABLE1_OBJECTIVES, scope=scope, pop_size=particles,
                                 generations=iterations + 1, seed=seed, callback=callback,
                                 score=lambda F, s=scale: np.max(F / s, axis=1))
            fr[kind] = front
            k = pick_from_front(front, m0.as_dict())
            g = _gains_from_row(front.gains[k], kind)
            it, _, m, r = evaluate(probf, g)
            resp[label] = r
            entries.append((label, g, it, m, front))
        responses[name] = resp
        fronts[name] = fr
        comparison[name] = compare_fronts(fr["pi"], fr["fopi"])
        for label, g, it, m, front in entries:
            mg = loop_margins(plant, g.kind, np.asarray(g.to_vector6()))
            rows.append({"plant": name, "row": label, "controller": g.kind, "gains": g.as_dict(),
                         "itae": it, "metrics": m.as_dict(),
                         "margins": {"pm_deg": _finite(mg.pm_deg[0]), "gm_db": _finite(mg.gm_db[0]),
                                     "ms": _finite(mg.ms[0]), "stable": bool(mg.stable[0])},
                         "evaluations": front.evaluations if front else 0,
                         "wall_s": front.wall_s if front else 0.0,
                         "front_points": len(front.F) if front else 0,
                         "history": list(front.history) if front else [],
                         "paper": PAPER_TABLE1.get(label)})
    improvement = {}
    for name in TABLE1_PLANTS:
        r = {row["row"]: row["metrics"] for row in rows if row["plant"] == name}
        improvement[name] = {k: 100.0 * (r["init-IOPI"][k] - r["opt-FOPI"][k]) / r["init-IOPI"][k]
                             for k in METRIC_KEYS}
    checks = {}
    paper_fo = PAPER_TABLE1["opt-FOPI"]
    for name in TABLE1_PLANTS:
        r = {row["row"]: row for row in rows if row["plant"] == name}
        pi_, fo_ = r["opt-IOPI"], r["opt-FOPI"]
        fm = fo_["metrics"]
        checks[name] = {"fopi_beats_pi_all_metrics": all(fm[k] < pi_["metrics"][k] for k in METRIC_KEYS),
                        "fopi_beats_pi_itae": fo_["itae"] < pi_["itae"],
                        "fopi_at_least_paper_opt_fopi": (all(fm[k] <= paper_fo[k] for k in METRIC_KEYS)
                                                         and any(fm[k] < paper_fo[k] for k in METRIC_KEYS))}
    return {"format": "table1/1", "rows": rows, "paper": {"rows": PAPER_TABLE1, "improvement_pct": PAPER_IMPROVEMENT_PCT},
            "improvement_pct": improvement, "checks": checks, "init_fit": {**fit, "gains": init.as_dict()},
            "scope": {"kind": "trust region around init-IOPI", "factor": TABLE1_TRUST_FACTOR,
                      "lambda": [0.5, 1.5], "params": trust_region_scope(init, TABLE1_TRUST_FACTOR).as_dict()},
            "selection": {"objectives": list(TABLE1_OBJECTIVES), "optimizer": "pymoo NSGA-II",
                          "constraints": Constraints().as_dict(),
                          "rule": "front point minimizing max over the 3 metrics of metric / init-IOPI metric "
                                  "(ties: the sum of the ratios)"},
            "fronts": {name: {kind: f.as_dict() for kind, f in fr.items()} for name, fr in fronts.items()},
            "comparison": comparison,
            "budget": {"particles": particles, "iterations": iterations, "seed": seed,
                       "generations": iterations + 1},
            "_responses": responses, "_fronts": fronts}


def _finite(v):
    v = float(v)
    return v if v == v and abs(v) != float("inf") else None


def _gains_from_row(v, kind: str):
    from twin.params import CascadeGains

    v = [float(x) for x in v]
    return CascadeGains.from_list([v[0], v[1], v[3], v[4]] if kind == "pi" else v, kind)


def table1_text(t1: dict) -> str:
    """Table 1 side by side with the paper's numbers and the speed-loop margins (<= 80 columns)."""
    out = ["Table 1 (400 rpm step; 2 % band): twin vs the paper (Liu et al. 2023)"]
    hdr = (f"{'row':<10}{'OS %':>7}{'paper':>6}{'Tp s':>7}{'paper':>6}{'Ts s':>7}{'paper':>6}{'ITAE':>8}"
           f"{'PM':>6}{'GM dB':>6}{'Ms':>6}")

    def f(v, spec):
        return "-" if v is None else format(v, spec)
    for name in TABLE1_PLANTS:
        out += ["", f"plant {name}", hdr, "-" * len(hdr)]
        for row in (r for r in t1["rows"] if r["plant"] == name):
            m, p = row["metrics"], row["paper"] or {}
            mg = row.get("margins") or {}

            def pv(k):
                return f"{p[k]:.3g}" if k in p else "-"
            out.append(f"{row['row'][:10]:<10}{m['overshoot_pct']:7.2f}{pv('overshoot_pct'):>6}"
                       f"{m['peak_time_s']:7.4f}{pv('peak_time_s'):>6}{m['settling_time_s']:7.4f}"
                       f"{pv('settling_time_s'):>6}{row['itae']:8.4g}{f(mg.get('pm_deg'), '6.1f')}"
                       f"{f(mg.get('gm_db'), '6.1f')}{f(mg.get('ms'), '6.2f')}")
        imp = t1["improvement_pct"][name]
        out.append(f"init-IOPI -> opt-FOPI: overshoot -{imp['overshoot_pct']:.1f} %, peak time "
                   f"-{imp['peak_time_s']:.1f} %, settling -{imp['settling_time_s']:.1f} %")
        c = t1["checks"][name]
        out.append(f"opt-FOPI beats opt-IOPI on all 3 metrics {c['fopi_beats_pi_all_metrics']}, ITAE "
                   f"{c['fopi_beats_pi_itae']}; paper's opt-FOPI row met {c['fopi_at_least_paper_opt_fopi']}")
        cmp_ = (t1.get("comparison") or {}).get(name)
        if cmp_:
            hv, cov = cmp_["hypervolume"], cmp_["coverage"]
            out.append(f"fronts: HV PI {hv['pi']:.3f}, FOPI {hv['fopi']:.3f}; FOPI covers "
                       f"{100 * cov['fopi_over_pi']:.0f} % of PI, PI {100 * cov['pi_over_fopi']:.0f} % of FOPI")
    pi = PAPER_IMPROVEMENT_PCT
    out.append(f"paper, init-IOPI -> opt-FOPI: overshoot -{pi['overshoot_pct']} %, peak time "
               f"-{pi['peak_time_s']} %, settling -{pi['settling_time_s']} %")
    out.append("rows picked from the NSGA-II fronts: min over the front of max(metric / init-IOPI)")
    g = t1["init_fit"]["gains"]
    out.append(f"init-IOPI gains (fit): kp_i {g['kp_i']:.4g}, ki_i {g['ki_i']:.4g}, kp_s {g['kp_s']:.4g}, "
               f"ki_s {g['ki_s']:.4g}"[:80])
    return "\n".join(out)


def plot_table1(path: Path, t1: dict) -> None:
    """Per plant: the three step responses (like the paper's Figure 12) and the fronts' projections."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    resp = t1["_responses"]
    fronts = t1.get("_fronts") or {}
    nrow = 2 if fronts else 1
    fig, axes = plt.subplots(nrow, len(resp), figsize=(6 * len(resp), 4.2 * nrow), squeeze=False)
    styles = {"init-IOPI": ("tab:blue", "-"), "opt-IOPI": ("tab:orange", "-"), "opt-FOPI": ("tab:green", "-")}
    for col, (name, rs) in enumerate(resp.items()):
        ax = axes[0][col]
        r0 = rs["init-IOPI"]
        ax.plot(r0.t, r0.signals["speed_ref"], "k--", lw=1, label="reference")
        for label, (color, ls) in styles.items():
            r = rs[label]
            ax.plot(r.t, r.signals["speed"], color=color, ls=ls, lw=1.6, label=label)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("speed [rpm]")
        ax.set_title(f"400 rpm step, plant {name}")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
        if name in fronts:
            ax = axes[1][col]
            rows = {r["row"]: r["metrics"] for r in t1["rows"] if r["plant"] == name}
            for kind, color in (("pi", "tab:orange"), ("fopi", "tab:green")):
                F = fronts[name][kind].F
                ax.scatter(F[:, 0], F[:, 2], s=10, color=color, alpha=0.6, label=f"{kind} front ({len(F)})")
            for label, (color, _) in styles.items():
                m = rows[label]
                ax.scatter([m["overshoot_pct"]], [m["settling_time_s"]], marker="*", s=160, color=color,
                           edgecolor="k", label=label)
            for label, p in PAPER_TABLE1.items():
                ax.scatter([p["overshoot_pct"]], [p["settling_time_s"]], marker="x", s=60, color="grey")
            ax.scatter([], [], marker="x", color="grey", label="paper rows")
            ax.set_xlabel("overshoot [%]")
            ax.set_ylabel("settling time [s]")
            ax.set_title(f"fronts (overshoot, peak, settling) on {name}: projection")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
