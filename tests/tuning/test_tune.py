"""tuning.tune / table1 / tune_cli: ITAE cost, penalties, scopes, PI-seeded FOPI, CLI, Table 1."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from servotwin.cli import main
from tuning.space import ParamSpace
from tuning.tune import (GAIN_NAMES, TuningProblem, batch_step_metrics, default_scope, search_space,
                         trust_region_scope, tune_controller, verify_on_arm)
from twin.errors import ParameterError
from twin.kernel import closed_loop_batch
from twin.metrics import StepMetrics, itae, step_metrics
from twin.params import CascadeGains
from twin.plants import get_plant
from twin.simulate import simulate

# PI-PI gains near the paper's init-IOPI row (fit by tuning.table1.fit_init_gains, rounded)
INIT = CascadeGains.from_list([10.0, 1500.0, 8.56e-3, 8.44e-2], "pi")


def test_batch_metrics_equal_twin_metrics():
    plant = get_plant("paper")
    g = np.array([[10.0, 1500.0, 1.0, 8.56e-3, 8.44e-2, 1.0],
                  [10.0, 1500.0, 0.8, 2e-2, 0.02, 0.6],      # nearly monotone
                  [1.0, 100.0, 1.0, 2e-3, 0.5, 1.0]])         # slow, oscillating, unsettled
    ref = np.full(5001, 400.0)
    y = closed_loop_batch(plant.coeffs(), g, ref, 1e-4).speed
    os_, pk, st = batch_step_metrics(y, 400.0, 1e-4)
    t = np.arange(5001) * 1e-4
    for k in range(3):
        m = step_metrics(t, y[k], 400.0)
        # same definitions on the same samples: equal to rounding (1e-9 relative)
        assert os_[k] == pytest.approx(m.overshoot_pct, rel=1e-9, abs=1e-12)
        assert pk[k] == pytest.approx(m.peak_time_s, rel=1e-12)
        assert st[k] == pytest.approx(m.settling_time_s, rel=1e-9) or (math.isinf(st[k]) and math.isinf(m.settling_time_s))


def test_default_scope_closed_form_and_pi_freezes_lambda():
    s = default_scope(get_plant("paper"))
    # kp_i = w_c / b_e with w_c in [100, 1e4] rad/s and b_e = 250: [0.4, 40] (exact arithmetic)
    assert s["kp_i"].lo == pytest.approx(0.4, rel=1e-15) and s["kp_i"].hi == pytest.approx(40.0, rel=1e-15)
    assert s["kp_s"].lo == pytest.approx(1 / 2563.72, rel=1e-15)
    assert s["lam_s"].lo <= 1.0 <= s["lam_s"].hi
    pi = search_space(s, "pi")
    assert pi.free_names == ["kp_i", "ki_i", "kp_s", "ki_s"]
    assert search_space(s, "fopi").dim == 6


def test_cost_is_kernel_itae_and_fopi_at_lambda_one_equals_pi():
    plant = get_plant("paper")
    scope = trust_region_scope(INIT, 1.3, plant=plant)
    p_pi = TuningProblem(plant, search_space(scope, "pi"))
    p_fo = TuningProblem(plant, search_space(scope, "fopi"))
    x_pi = p_pi.space.to_vector(dict(zip(GAIN_NAMES, INIT.to_vector6())))
    x_fo = np.r_[x_pi[:2], 1.0, x_pi[2:], 1.0]
    c_pi, c_fo = p_pi(x_pi[None])[0], p_fo(x_fo[None])[0]
    assert c_pi == c_fo  # lambda = 1 is exactly the integer PI in the kernel (bitwise)
    r = simulate(plant, INIT)
    ref_itae = itae(r.t, r.signals["speed_ref"] - r.signals["speed"])
    # settled response -> no penalty; kernel and twin.metrics use the same trapezoid: 1e-9
    assert c_pi == pytest.approx(ref_itae, rel=1e-9)


def test_penalties_diverging_and_unsettled():
    plant = get_plant("paper")
    space = search_space(default_scope(plant), "fopi")
    prob = TuningProblem(plant, space)
    good = [10.0, 1500.0, 1.0, 8.56e-3, 8.44e-2, 1.0]
    unsettled = [1.0, 100.0, 1.0, 2e-3, 0.5, 1.0]   # lightly damped: still swinging at 0.4-0.5 s
    unstable = [1e4, 0.0, 1.0, 1e3, 1e3, 1.0]       # far too high gains: diverges
    f = prob.penalty(np.array([good, unsettled, unstable]))
    assert f[0] == 1.0  # settled within 2 % over the last 20 %
    assert 1.0 < f[1] < math.inf
    assert f[2] == math.inf


def test_one_pass_cost_equals_two_pass_reference(rng):
    """The one-pass cost (twin.kernel.step_cost_batch) against the same penalties written
    out on stored full-rate responses (closed_loop_batch + batch_step_metrics + itae)."""
    plant = get_plant("paper")
    scope = trust_region_scope(INIT, 2.0, plant=plant)
    dom = StepMetrics(8.0, 0.16, 0.05, 0.3)
    prob = TuningProblem(plant, search_space(scope, "fopi"), max_overshoot_pct=12.0, dominate=dom)
    x = rng.uniform(prob.space.lo, prob.space.hi, size=(30, prob.space.dim))
    got = prob(x)
    g = prob.gains_matrix(x)
    out = closed_loop_batch(prob.coeffs, g, prob.ref, prob.dt)
    t = np.arange(prob.ref.size) * prob.dt
    os_, pk, st = batch_step_metrics(out.speed, prob.target, prob.dt)
    r = abs(prob.target)
    k_tail = int(0.8 * prob.ref.size)
    for k in range(len(g)):
        if out.diverged[k]:
            assert got[k] == math.inf
            continue
        e_tail = np.max(np.abs(out.speed[k, k_tail:] - prob.target)) / r
        f = 1.0 + 10.0 * max(0.0, e_tail - 0.02) / 0.02
        f *= 1.0 + 10.0 * max(0.0, os_[k] - 12.0)
        ex = (max(0.0, os_[k] - 8.0) / 8.0 + max(0.0, pk[k] - 0.16) / 0.16
              + (max(0.0, st[k] - 0.3) if math.isfinite(st[k]) else math.inf) / 0.3)
        f *= 1.0 + 100.0 * ex
        want = itae(t, prob.ref - out.speed[k]) * f
        # same definitions on the same samples; only summation order and the interpolation
        # arithmetic differ: 1e-9 relative (the factors are continuous in the metrics)
        assert got[k] == pytest.approx(want, rel=1e-9), k
    assert np.isfinite(got).sum() >= 10 and len(set(np.round(got[np.isfinite(got)], 12))) > 5


def test_tune_pi_improves_and_fopi_never_worse_than_pi(rng):
    plant = get_plant("paper")
    scope = trust_region_scope(INIT, 1.3, plant=plant)
    pi = tune_controller(plant, "pi", scope=scope, particles=20, iterations=10, rng=rng)
    init_itae = itae(*(lambda r: (r.t, r.signals["speed_ref"] - r.signals["speed"]))(simulate(plant, INIT)))
    assert pi.itae < init_itae  # the init gains sit inside the scope; PSO must beat them
    assert pi.evaluations == 20 * 11 and len(pi.history) == 11
    fo = tune_controller(plant, "fopi", scope=scope, particles=20, iterations=10, rng=rng, pi_seed=pi)
    assert fo.cost <= pi.cost  # seeded with the PI at lambda = 1: never worse (exact)
    for lam in (fo.gains.current.lam, fo.gains.speed.lam):
        assert scope["lam_i"].lo <= lam <= scope["lam_i"].hi
    for name, v in fo.gains.as_dict().items():
        key = {"lambda_i": "lam_i", "lambda_s": "lam_s"}.get(name, name)
        assert scope[key].lo <= v <= scope[key].hi, name


@pytest.mark.slow
def test_auto_pi_seed_and_alternative_optimizers(rng):
    plant = get_plant("paper")
    scope = trust_region_scope(INIT, 1.3, plant=plant)
    fo = tune_controller(plant, "fopi", scope=scope, particles=10, iterations=4, rng=rng)
    assert fo.seed is not None and fo.cost <= fo.seed.cost
    assert fo.evaluations == 2 * 10 * 5
    for method in ("de", "cmaes"):
        r = tune_controller(plant, "pi", scope=scope, particles=10, iterations=9, method=method, rng=rng)
        assert r.evaluations <= 100 and math.isfinite(r.itae) and r.method == method


def test_overshoot_constraint(rng):
    plant = get_plant("paper")
    scope = trust_region_scope(INIT, 1.3, plant=plant)
    free = tune_controller(plant, "pi", scope=scope, particles=20, iterations=15, rng=rng)
    assert free.metrics.overshoot_pct > 11.0  # unconstrained ITAE optimum overshoots ~12 %
    capped = tune_controller(plant, "pi", scope=scope, particles=20, iterations=15, rng=rng,
                             max_overshoot_pct=10.0)
    # the penalty is x11 per pp of excess: the optimum sits on the limit, within 0.05 pp
    assert capped.metrics.overshoot_pct <= 10.05


def test_arm_verification_reports_or_skips_clearly():
    out = verify_on_arm(INIT, get_plant("paper"), duration=0.2)
    assert set(out) >= {"available", "note", "metrics", "gains"}
    assert out["gains"]["kp_s"] == pytest.approx(8.56e-3 * 60 / (2 * math.pi), rel=1e-12)  # A/rpm -> A/(rad/s)
    if not out["available"]:
        assert "twin.arm" in out["note"] and out["metrics"] is None


@pytest.mark.parametrize("kwargs, match", [
    (dict(plant="nope"), "unknown plant"),
    (dict(kind="pid"), "valid options: pi, fopi"),
    (dict(method="ga"), "valid options: pso, de, cmaes"),
    (dict(particles=0), "particles"),
    (dict(iterations=0), "iterations"),
    (dict(dt=math.nan), "dt"),
])
def test_bad_input(kwargs, match, rng):
    args = dict(plant="paper", kind="pi", particles=4, iterations=1, rng=rng)
    args.update(kwargs)
    plant = args.pop("plant")
    with pytest.raises(ParameterError, match=match):
        tune_controller(plant, **args)


def test_bad_scope():
    s = default_scope(get_plant("paper"))
    d = s.as_dict()
    d["params"][5].update(lo=1.1, hi=1.5, value=None)
    with pytest.raises(ParameterError, match="must contain 1"):
        search_space(ParamSpace.from_dict(d), "fopi")
    with pytest.raises(ParameterError, match="inverted"):
        d["params"][0]["lo"], d["params"][0]["hi"] = 5.0, 1.0
        ParamSpace.from_dict(d)
    with pytest.raises(ParameterError, match="factor"):
        trust_region_scope(INIT, 0.9)


def test_cli_single_run_json(tmp_path, capsys):
    out = tmp_path / "tune.json"
    png = tmp_path / "tune.png"
    rc = main(["tune", "--plant", "paper", "--controller", "fopi", "--particles", "8", "--iterations", "3",
               "--seed", "1", "--json", str(out), "--plot", str(png), "--no-arm", "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert max(len(line) for line in text.splitlines()) <= 80
    data = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert set(data) >= {"gains", "itae", "metrics", "evaluations", "wall_s", "history", "plant",
                         "controller", "arm_verification"}
    assert set(data["metrics"]) == {"overshoot_pct", "peak_time_s", "settling_time_s", "rise_time_s"}
    assert data["evaluations"] == 2 * 8 * 4 and len(data["history"]) == 4
    assert png.stat().st_size > 1000


@pytest.mark.parametrize("argv", [
    ["--plant", "nope"],
    ["--particles", "0"],
    ["--optimizer", "ga"],
    ["--step", "nan"],
    ["--scope", "TMP/inverted.yaml"],
    ["--scope", "TMP/missing.yaml"],
])
def test_cli_bad_input_exit_2_no_file(argv, tmp_path, capsys):
    out = tmp_path / "x.json"
    (tmp_path / "inverted.yaml").write_text(
        "format: paramspace/1\nparams:\n- {name: kp_i, lo: 5, hi: 1}\n")
    argv = [a.replace("TMP", str(tmp_path)) for a in argv]
    rc = main(["tune", *argv, "--iterations", "1", "--json", str(out), "--quiet", "--no-arm"])
    assert rc == 2 and not out.exists()
    assert "error" in capsys.readouterr().err


@pytest.mark.slow
def test_table1_reduced_budget(tmp_path):
    from tuning.table1 import PAPER_TABLE1, plot_table1, table1

    t1 = table1(seed=0, particles=40, iterations=25)
    rows = {(r["plant"], r["row"]): r for r in t1["rows"]}
    init = rows[("paper", "init-IOPI")]["metrics"]
    want = PAPER_TABLE1["init-IOPI"]
    # 2 speed gains fit to 3 metrics (least squares): its residual is ~1.5 % (3-5 ms), so 0.2 pp / 6 ms
    assert abs(init["overshoot_pct"] - want["overshoot_pct"]) < 0.2
    assert abs(init["peak_time_s"] - want["peak_time_s"]) < 0.006
    assert abs(init["settling_time_s"] - want["settling_time_s"]) < 0.006
    # the paper plant's opt-FOPI row, picked from the front: at least the paper's on every metric
    # and better on one (issue 17), from the full-resolution re-simulation of the picked gains
    fo = rows[("paper", "opt-FOPI")]["metrics"]
    paper = PAPER_TABLE1["opt-FOPI"]
    assert all(fo[k] <= paper[k] for k in paper) and any(fo[k] < paper[k] for k in paper)
    assert t1["checks"]["paper"]["fopi_at_least_paper_opt_fopi"]
    for plant in ("paper", "paper-matched"):
        assert t1["checks"][plant]["fopi_beats_pi_all_metrics"], plant
        for row in ("init-IOPI", "opt-IOPI", "opt-FOPI"):
            mg = rows[(plant, row)]["margins"]
            assert mg["stable"] and mg["pm_deg"] >= 45 and mg["gm_db"] >= 8 and mg["ms"] <= 1.7, (plant, row)
        assert t1["comparison"][plant]["hypervolume"]["fopi"] > t1["comparison"][plant]["hypervolume"]["pi"]
    png = tmp_path / "fig12.png"
    plot_table1(png, t1)
    assert png.stat().st_size > 1000


def test_fopi_never_worse_than_pi_on_itae_and_overshoot(rng):
    # plain tuning (ITAE alone) in the default scope: before issue 17 the FOPI could end with more
    # overshoot than the PI; the dominance rule makes "not worse on both" hold (same kernel numbers)
    for seed in (1, 2):
        fo = tune_controller("paper", "fopi", particles=20, iterations=8, rng=np.random.default_rng(seed))
        pi = fo.seed
        assert fo.itae <= pi.itae
        assert fo.metrics.overshoot_pct <= pi.metrics.overshoot_pct + 1e-9  # kernel vs twin.metrics: 1e-9
        free = tune_controller("paper", "fopi", particles=20, iterations=8, rng=np.random.default_rng(seed),
                               pi_seed=pi, dominance=False)
        assert free.itae <= pi.itae * (1 + 1e-12)   # seeded: ITAE never worse, overshoot unconstrained


def test_fopi_says_when_lambda_stays_at_one(rng):
    plant = get_plant("paper")
    scope = trust_region_scope(INIT, 1.3, plant=plant)
    pi = tune_controller(plant, "pi", scope=scope, particles=20, iterations=15, rng=np.random.default_rng(0))
    # 2-particle, 1-iteration FOPI swarms (the seed + one random point): some beat the PI, some not
    said = []
    for seed in range(8):
        fo = tune_controller(plant, "fopi", scope=scope, particles=2, iterations=1,
                             rng=np.random.default_rng(seed), pi_seed=pi)
        at_one = fo.gains.current.lam == 1.0 and fo.gains.speed.lam == 1.0
        assert at_one == ("lambda stays at 1" in fo.message), fo.message
        if at_one:
            assert fo.itae == pytest.approx(pi.itae, rel=1e-12)   # exactly the PI's gains, same kernel
        said.append(at_one)
    assert any(said) and not all(said)   # both branches exercised (measured: seeds 2-4, 6, 7 stay at 1)


def test_cli_inertia_range_side_by_side(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(["tune", "--plant", "paper", "--controller", "fopi", "--particles", "8", "--iterations", "2",
               "--inertia-range", "0.5,2", "--json", str(out), "--no-arm", "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "inertia sweep" in text and max(len(line) for line in text.splitlines()) <= 80
    d = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    sw = d["robust"]["sweep"]
    assert len(sw["factors"]) == 5 and set(sw) == {"factors", "PI", "FOPI"}
    assert d["margins"]["loop"] == "speed" and d["margins"]["stable"] is True
    # the reported worst case is the largest per-factor ITAE of the FOPI (same kernel pass)
    assert max(sw["FOPI"]["itae"]) == pytest.approx(d["cost"], rel=1e-9) or d["cost"] > max(sw["FOPI"]["itae"])
    # the HTML report shows the sweep (issue 17 part 5): one row per gain set and factor, one figure
    assert main(["report", "--tune", str(out), "--out", str(tmp_path / "rep")]) == 0
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "Robustness over inertia" in html and html.count("<td>FOPI</td>") == 5 and html.count("<td>PI</td>") == 5


# ----------------------------------------------------------------------------- batch

def test_run_job_matches_log_then_tunes(tmp_path):
    from tuning.batch import log_jobs, run_job
    from twin.jsonio import clean_json
    from twin.plants import ER20C_AXIS4

    r = simulate("er20c-axis4", CascadeGains.from_list([10.0, 3000.0, 0.05, 2.0], "pi"), step_rpm=300, duration=0.3)
    r.to_axis_log(tmp_path / "ax4")
    jobs = log_jobs(tmp_path, controller="pi", particles=8, iterations=2, match_particles=10,
                    match_iterations=5, verify_arm=False)
    assert len(jobs) == 1 and jobs[0]["id"] == "log:ax4"
    out = run_job(jobs[0])
    assert out["status"] == "ok", out.get("error")
    # noise-free log of the same model: matching recovers J to 1 % (the matcher reaches ~1e-6)
    assert out["match"]["params"]["J"] == pytest.approx(ER20C_AXIS4.J, rel=0.01)
    json.dumps(clean_json(out), allow_nan=False)  # the result is plain JSON


def test_jobs_from_spec_and_errors(tmp_path):
    from tuning.batch import jobs_from_spec, make_job, run_job

    jobs = jobs_from_spec({"format": "tune-batch/1", "defaults": {"controller": "pi", "seed": 3},
                           "variants": {"plant": "arm", "payload_kg": [0, 20]},
                           "jobs": [{"id": "ax4", "source": "variant", "plant": "er20c-axis4"}]})
    assert [j["id"] for j in jobs] == ["payload=0", "payload=20", "ax4"]
    assert [j["seed"] for j in jobs[:2]] == [3, 4]  # one seed per job: order-independent results
    with pytest.raises(ParameterError, match="valid options: variant, log"):
        make_job(source="db")
    with pytest.raises(ParameterError, match="format: tune-batch/1"):
        jobs_from_spec({"jobs": []})
    with pytest.raises(ParameterError, match="payload_kg"):
        make_job(source="variant", plant="arm", payload_kg=-1)
    bad = run_job(make_job(source="variant", plant="nope", particles=2, iterations=1))
    assert bad["status"] == "error" and "unknown plant" in bad["error"]


@pytest.mark.slow
def test_batch_two_workers_equals_in_process():
    from tuning.batch import make_job, run_batch, run_job

    jobs = [make_job(id=f"j{k}", source="variant", plant="er20c-axis4", controller="pi", particles=6,
                     iterations=2, seed=k, verify_arm=False) for k in range(2)]
    par = run_batch(jobs, workers=2, progress=False)
    assert [r["id"] for r in par["results"]] == ["j0", "j1"]
    for k, job in enumerate(jobs):
        local = run_job(job)
        assert par["results"][k]["gains"] == local["gains"]  # pure job: same seed, same result (exact)


@pytest.mark.slow
def test_arm_payload_variant_verified_on_mujoco():
    from tuning.batch import run_job, variant_jobs

    out = [run_job(j) for j in variant_jobs([0.0, 20.0], controller="pi", particles=6, iterations=2,
                                            duration=0.2)]
    assert all(o["status"] == "ok" for o in out), [o.get("error") for o in out]
    assert out[1]["plant_params"]["J"] > out[0]["plant_params"]["J"]  # payload adds reflected inertia
    assert all(o["arm_verification"]["available"] for o in out)


def test_cli_variants_bad_input_exit_2(capsys):
    assert main(["tune", "--variants", "mass=1,2", "--quiet"]) == 2
    assert "payload=0,5,10,20" in capsys.readouterr().err


def test_cli_batch_spec_in_process(tmp_path, capsys):
    spec = tmp_path / "spec.yaml"
    spec.write_text("format: tune-batch/1\ndefaults: {controller: pi, particles: 4, iterations: 1}\n"
                    "jobs:\n- {id: ax4, source: variant, plant: er20c-axis4}\n"
                    "- {id: bad, source: variant, plant: nope}\n")
    out = tmp_path / "batch.json"
    rc = main(["tune", "--batch", str(spec), "--workers", "0", "--no-arm", "--quiet", "--json", str(out)])
    assert rc == 1  # one job failed: the batch finishes, reports it, and says so in the exit code
    text = capsys.readouterr().out
    assert "ax4" in text and "unknown plant" in text and max(map(len, text.splitlines())) <= 80
    data = json.loads(out.read_text())
    assert data["format"] == "tune-batch-result/1" and [r["status"] for r in data["results"]] == ["ok", "error"]
