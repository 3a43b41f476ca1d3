"""The paper's Table 1 (Liu et al. 2023) reproduced: init-IOPI, opt-IOPI, opt-FOPI.

:data:`PAPER_TABLE1` holds the paper's numbers; :func:`fit_init_gains` finds init-IOPI
gains that reproduce its first row, :func:`table1` tunes the two optimized rows on the
``paper`` and ``paper-matched`` plants, :func:`table1_text` and :func:`plot_table1` print
and draw it (``servotwin tune --table1``; docs/table1.md).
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
#: The optimized rows search each gain in [g / 1.3, g * 1.3] around init-IOPI [-].
TABLE1_TRUST_FACTOR = 1.3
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


def table1(*, seed: int = 0, particles: int = 100, iterations: int = 50, callback=None) -> dict:
    """Compute Table 1: init-IOPI, opt-IOPI, opt-FOPI on ``paper`` and ``paper-matched``.

    Scope (one for both optimized rows, both plants): the trust region of factor 1.3
    around the init-IOPI gains (each kp, ki in [g / 1.3, g * 1.3], log search), both
    lambdas in [0.5, 1.5]. opt-IOPI: ITAE by PSO. opt-FOPI: ITAE by PSO seeded with
    opt-IOPI (lambda = 1) with the constraint "not worse than opt-IOPI on overshoot, peak
    and settling time" (``dominate``); the unconstrained ITAE-only FOPI is reported too.
    Same budget (particles x iterations) and seed for every row.
    """
    import numpy as np

    from tuning.tune import evaluate, trust_region_scope, tune_controller, TuningProblem, search_space
    from twin.plants import get_plant

    init, fit = fit_init_gains(rng=np.random.default_rng(seed))
    rows = []
    responses = {}
    for name in TABLE1_PLANTS:
        plant = get_plant(name)
        scope = trust_region_scope(init, TABLE1_TRUST_FACTOR, plant=plant)
        prob = TuningProblem(plant, search_space(scope, "pi"))
        it0, _, m0, r0 = evaluate(prob, init)
        kw = dict(scope=scope, particles=particles, iterations=iterations, callback=callback)
        pi = tune_controller(plant, "pi", rng=np.random.default_rng(seed), **kw)
        fo = tune_controller(plant, "fopi", rng=np.random.default_rng(seed), pi_seed=pi,
                             dominate=pi.metrics, **kw)
        fo_free = tune_controller(plant, "fopi", rng=np.random.default_rng(seed), pi_seed=pi, dominance=False,
                                  **kw)
        probf = TuningProblem(plant, search_space(scope, "fopi"))
        resp = {"init-IOPI": r0}
        entries = [("init-IOPI", init, it0, m0, None)]
        for label, res in (("opt-IOPI", pi), ("opt-FOPI", fo), ("opt-FOPI (ITAE only)", fo_free)):
            _, _, _, r = evaluate(probf if res.kind == "fopi" else prob, res.gains)
            resp[label] = r
            entries.append((label, res.gains, res.itae, res.metrics, res))
        responses[name] = resp
        for label, g, it, m, res in entries:
            rows.append({"plant": name, "row": label, "controller": g.kind, "gains": g.as_dict(),
                         "itae": it, "metrics": m.as_dict(),
                         "evaluations": res.evaluations if res else 0, "wall_s": res.wall_s if res else 0.0,
                         "history": list(res.history) if res else [],
                         "paper": PAPER_TABLE1.get(label)})
    improvement = {}
    for name in TABLE1_PLANTS:
        r = {row["row"]: row["metrics"] for row in rows if row["plant"] == name}
        improvement[name] = {k: 100.0 * (r["init-IOPI"][k] - r["opt-FOPI"][k]) / r["init-IOPI"][k]
                             for k in METRIC_KEYS}
    checks = {}
    for name in TABLE1_PLANTS:
        r = {row["row"]: row for row in rows if row["plant"] == name}
        pi_, fo_ = r["opt-IOPI"], r["opt-FOPI"]
        checks[name] = {"fopi_beats_pi_all_metrics": all(fo_["metrics"][k] < pi_["metrics"][k] for k in METRIC_KEYS),
                        "fopi_beats_pi_itae": fo_["itae"] < pi_["itae"]}
    return {"format": "table1/1", "rows": rows, "paper": {"rows": PAPER_TABLE1, "improvement_pct": PAPER_IMPROVEMENT_PCT},
            "improvement_pct": improvement, "checks": checks, "init_fit": {**fit, "gains": init.as_dict()},
            "scope": {"kind": "trust region around init-IOPI", "factor": TABLE1_TRUST_FACTOR,
                      "lambda": [0.5, 1.5], "params": trust_region_scope(init, TABLE1_TRUST_FACTOR).as_dict()},
            "budget": {"particles": particles, "iterations": iterations, "seed": seed},
            "_responses": responses}


def table1_text(t1: dict) -> str:
    """Table 1 side by side with the paper's numbers (<= 80 columns)."""
    out = ["Table 1 (400 rpm step; 2 % band): twin vs the paper (Liu et al. 2023)"]
    hdr = f"{'row':<21}{'OS %':>7}{'paper':>7}{'Tp s':>8}{'paper':>7}{'Ts s':>8}{'paper':>7}{'ITAE':>10}"
    for name in TABLE1_PLANTS:
        out += ["", f"plant {name}", hdr, "-" * len(hdr)]
        for row in (r for r in t1["rows"] if r["plant"] == name):
            m, p = row["metrics"], row["paper"] or {}

            def pv(k):
                return f"{p[k]:.3g}" if k in p else "-"
            out.append(f"{row['row'][:21]:<21}{m['overshoot_pct']:7.2f}{pv('overshoot_pct'):>7}"
                       f"{m['peak_time_s']:8.4f}{pv('peak_time_s'):>7}{m['settling_time_s']:8.4f}"
                       f"{pv('settling_time_s'):>7}{row['itae']:10.4g}")
        imp = t1["improvement_pct"][name]
        out.append(f"init-IOPI -> opt-FOPI: overshoot -{imp['overshoot_pct']:.1f} %, peak time "
                   f"-{imp['peak_time_s']:.1f} %, settling -{imp['settling_time_s']:.1f} %")
        c = t1["checks"][name]
        out.append(f"opt-FOPI beats opt-IOPI: all 3 metrics {c['fopi_beats_pi_all_metrics']}, "
                   f"ITAE {c['fopi_beats_pi_itae']}")
    pi = PAPER_IMPROVEMENT_PCT
    out.append(f"paper, init-IOPI -> opt-FOPI: overshoot -{pi['overshoot_pct']} %, peak time "
               f"-{pi['peak_time_s']} %, settling -{pi['settling_time_s']} %")
    g = t1["init_fit"]["gains"]
    out.append(f"init-IOPI gains (fit): kp_i {g['kp_i']:.4g}, ki_i {g['ki_i']:.4g}, kp_s {g['kp_s']:.4g}, "
               f"ki_s {g['ki_s']:.4g}"[:80])
    return "\n".join(out)


def plot_table1(path: Path, t1: dict) -> None:
    """The three step responses per plant (like the paper's Figure 12) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    resp = t1["_responses"]
    fig, axes = plt.subplots(1, len(resp), figsize=(6 * len(resp), 4.2), squeeze=False)
    styles = {"init-IOPI": ("tab:blue", "-"), "opt-IOPI": ("tab:orange", "-"), "opt-FOPI": ("tab:green", "-")}
    for ax, (name, rs) in zip(axes[0], resp.items()):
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
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
