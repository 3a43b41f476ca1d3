"""tuning.pareto / tuning.robust: fronts, hypervolume, coverage, constraints, inertia sets, CLI."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from servotwin.cli import main
from tuning.pareto import (Constraints, StepObjectives, compare_fronts, coverage, hypervolume, non_dominated,
                           pareto_front, parse_objectives)
from tuning.robust import inertia_coeffs, parse_inertia_range
from tuning.tune import TuningProblem, search_space, trust_region_scope
from twin.errors import ParameterError
from twin.params import CascadeGains
from twin.plants import get_plant

INIT = CascadeGains.from_list([10.0, 1500.0, 8.56e-3, 8.44e-2], "pi")


def _brute_non_dominated(F: np.ndarray) -> set[int]:
    """O(n^2) reference: i is kept unless some j is <= in every objective and < in one."""
    keep = set()
    for i in range(len(F)):
        if not any(np.all(F[j] <= F[i]) and np.any(F[j] < F[i]) for j in range(len(F)) if j != i):
            keep.add(i)
    return keep


def test_hypervolume_2d_by_hand():
    F = np.array([[1.0, 3.0], [2.0, 2.0], [3.0, 1.0]])
    # ideal (0, 0), nadir (4, 4): normalized points /4, reference 1.1 -> physical (4.4, 4.4).
    # Staircase by hand: (4.4-1)(4.4-3) + (4.4-2)(3-2) + (4.4-3)(2-1) = 4.76 + 2.4 + 1.4 = 8.56,
    # over the normalizing box 4 x 4 = 16. Exact arithmetic up to rounding (1e-12).
    assert hypervolume(F, [0, 0], [4, 4]) == pytest.approx(8.56 / 16, abs=1e-12)
    # reference at the nadir itself: 3 + 2 + 1 = 6 (the classic staircase), /16
    assert hypervolume(F, [0, 0], [4, 4], ref=1.0) == pytest.approx(6 / 16, abs=1e-12)
    # a dominated point adds nothing; a point beyond the reference is ignored
    assert hypervolume(np.vstack([F, [[3, 3], [5, 0.5]]]), [0, 0], [4, 4], ref=1.0) == pytest.approx(6 / 16,
                                                                                                    abs=1e-12)


def test_coverage_by_hand():
    A = np.array([[1.0, 1.0]])
    B = np.array([[1.0, 2.0], [0.5, 3.0], [2.0, 2.0]])
    assert coverage(A, B) == pytest.approx(2 / 3)      # (1,2) and (2,2) weakly dominated, (0.5,3) not
    assert coverage(B, A) == 0.0


def test_non_dominated_equals_brute_force_on_a_gain_grid():
    plant = get_plant("paper")
    scope = trust_region_scope(INIT, 1.5, plant=plant)
    prob = TuningProblem(plant, search_space(scope, "pi"))
    obj = StepObjectives(prob, "pi", ("overshoot", "peak", "settling"))
    kp, ki = np.meshgrid(np.geomspace(8.56e-3 / 1.5, 8.56e-3 * 1.5, 14), np.geomspace(8.44e-2 / 1.5, 8.44e-2 * 1.5, 14))
    g = np.column_stack([np.full(kp.size, 10.0), np.full(kp.size, 1500.0), np.ones(kp.size), kp.ravel(),
                         ki.ravel(), np.ones(kp.size)])
    F, G, _ = obj(g)
    assert set(non_dominated(F).tolist()) == _brute_non_dominated(F)
    # around init-IOPI every margin constraint holds (PM ~72 deg, Ms ~1.01); the slowest
    # integral gains leave the step outside the 2 % band at the tail: the settling constraint bites
    assert np.all(G[:, :3] <= 0) and (G[:, 3] > 0).any() and (G[:, 3] <= 0).any()


def test_front_is_feasible_non_dominated_and_as_good_as_a_grid():
    plant = get_plant("paper")
    scope = trust_region_scope(INIT, 1.5, plant=plant)
    objs = ("overshoot", "settling")
    front = pareto_front(plant, "pi", objectives=objs, scope=scope, pop_size=40, generations=25, seed=3)
    assert front.evaluations == 40 * 25
    assert _brute_non_dominated(front.F) == set(range(len(front.F)))       # mutually non-dominated
    obj = StepObjectives(TuningProblem(plant, search_space(scope, "pi")), "pi", objs)
    F, G, m = obj(front.gains)
    np.testing.assert_array_equal(F, front.F)                               # re-evaluation: same numbers
    assert np.all(G <= 0) and np.all(m[:, 0] >= 45) and np.all(m[:, 2] <= 1.7)
    # brute force over a 4-D grid (5 values per gain over the same box, 625 points): the NSGA-II
    # front (1,000 evaluations) must cover at least 95 % of the grid front's hypervolume
    # (a 5-point grid is coarse; the front is measured above the grid's, 1.5 % margin)
    axes = [np.geomspace(p.lo, p.hi, 5) for p in (scope["kp_i"], scope["ki_i"], scope["kp_s"], scope["ki_s"])]
    mesh = np.meshgrid(*axes, indexing="ij")
    grid = np.column_stack([mesh[0].ravel(), mesh[1].ravel(), np.ones(mesh[0].size), mesh[2].ravel(),
                            mesh[3].ravel(), np.ones(mesh[0].size)])
    Fg, Gg, _ = obj(grid)
    Fg = Fg[np.all(Gg <= 0, axis=1)]
    Fg = Fg[non_dominated(Fg)]
    U = np.vstack([Fg, front.F])
    lo, hi = U.min(axis=0), U.max(axis=0)
    assert hypervolume(front.F, lo, hi) >= 0.95 * hypervolume(Fg, lo, hi)


def test_fopi_front_dominates_pi_front_on_paper_table1_scope():
    plant = get_plant("paper")
    scope = trust_region_scope(INIT, 1.5, plant=plant)
    kw = dict(objectives=("overshoot", "peak", "settling"), scope=scope, pop_size=40, generations=20, seed=0)
    pi, fo = pareto_front(plant, "pi", **kw), pareto_front(plant, "fopi", **kw)
    c = compare_fronts(pi, fo)
    # FOPI contains PI; with the same budget its front covers most of the PI front (measured 100 %
    # at 100 x 51, docs/table1.md) and its hypervolume is larger
    assert c["hypervolume"]["fopi"] > c["hypervolume"]["pi"]
    assert c["coverage"]["fopi_over_pi"] > c["coverage"]["pi_over_fopi"]
    assert c["union_front"]["fopi"]["share"] > 0.5


def test_infeasible_constraints_name_the_binding_one():
    plant = get_plant("paper")
    scope = trust_region_scope(INIT, 1.3, plant=plant)
    with pytest.raises(ParameterError, match="binding: Ms") as exc:
        pareto_front(plant, "pi", scope=scope, constraints=Constraints(None, None, 1.001), pop_size=8,
                     generations=2)
    assert "closest: PM" in str(exc.value)


def test_bad_names_and_limits():
    assert parse_objectives(None) == ("overshoot", "settling", "itae")
    with pytest.raises(ParameterError, match="unknown objective 'rise'"):
        parse_objectives("overshoot,rise")
    with pytest.raises(ParameterError, match="at least 2"):
        parse_objectives("itae")
    with pytest.raises(ParameterError, match="ms_max"):
        Constraints(ms_max=0.9)
    with pytest.raises(ParameterError, match="0 < LO < HI"):
        parse_inertia_range("2,0.5")
    with pytest.raises(ParameterError, match="two factors"):
        parse_inertia_range("0.5")


def test_inertia_set_and_worst_case_cost():
    f = parse_inertia_range("0.5,2")
    assert len(f) == 5 and f[0] == pytest.approx(0.5) and f[-1] == pytest.approx(2.0) and 1.0 in f
    plant = get_plant("er20c-axis4")
    c = inertia_coeffs(plant, [2.0])[0]
    # closed form: J -> 2 J halves a_m = B/J, b_m = Kt/J, g_load = 1/J; the electrical path is unchanged
    m = dataclasses.replace(plant.motor, J=2 * plant.motor.J)
    np.testing.assert_allclose(c, type(plant).from_motor(m).coeffs(), rtol=1e-15)
    # the worst-case cost equals the max of the single-plant costs (independent problems)
    scope = search_space(trust_region_scope(INIT, 1.3, plant=get_plant("paper")), "fopi")
    x = np.random.default_rng(0).uniform(scope.lo, scope.hi, (12, scope.dim))
    paper = get_plant("paper")
    robust = TuningProblem(paper, scope, inertia=(0.5, 1.0, 2.0))(x)
    single = []
    for fac in (0.5, 1.0, 2.0):
        p = dataclasses.replace(paper, a_m=paper.a_m / fac, b_m=paper.b_m / fac, g_load=paper.g_load / fac)
        single.append(TuningProblem(p, scope)(x))
    np.testing.assert_array_equal(robust, np.max(single, axis=0))


def test_cli_pareto_json(tmp_path, capsys):
    out, png = tmp_path / "p.json", tmp_path / "p.png"
    rc = main(["tune", "--pareto", "--plant", "paper", "--particles", "12", "--iterations", "3", "--quiet",
               "--objectives", "overshoot,settling", "--json", str(out), "--plot", str(png)])
    assert rc == 0
    text = capsys.readouterr().out
    assert max(len(line) for line in text.splitlines()) <= 80 and "HV" in text
    d = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert d["format"] == "tune/1" and d["mode"] == "pareto"
    p = d["pareto"]
    assert p["budget"]["evaluations_per_family"] == 12 * 4
    assert set(p["fronts"]) == {"pi", "fopi"} and set(p["comparison"]["hypervolume"]) == {"pi", "fopi"}
    for fr in p["fronts"].values():
        for pt in fr["points"]:
            assert pt["pm_deg"] >= 45 and pt["gm_db"] >= 8 and pt["ms"] <= 1.7
    assert png.stat().st_size > 1000
    # the HTML report shows both fronts (issue 17 part 5): their table and the projections figure
    assert main(["report", "--tune", str(out), "--out", str(tmp_path / "rep")]) == 0
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "Pareto fronts" in html and "hypervolume" in html and html.count("data:image/png") == 1
    for name, fr in p["fronts"].items():  # each family's point count as the JSON has it
        assert f"<td>{name}</td><td>{len(fr['points'])}</td>" in html.replace("\n", "")


@pytest.mark.parametrize("argv, msg", [
    (["--inertia-range", "2,0.5"], "0 < LO < HI"),
    (["--pareto", "--objectives", "overshoot,speed"], "unknown objective 'speed'"),
    (["--pareto", "--ms-max", "0.5"], "ms_max"),
    (["--pareto", "--ms-max", "1.0001", "--pm-min", "89", "--particles", "6", "--iterations", "1"], "binding"),
    (["--table1", "--pareto"], "drop --pareto"),
    (["--variants", "payload=0,5", "--inertia-range", "0.5,2"], "drop --pareto / --inertia-range"),
    (["--pareto", "--max-overshoot", "5"], "--max-overshoot is not used"),
])
def test_cli_bad_input_exit_2_one_line_no_file(argv, msg, tmp_path, capsys):
    out = tmp_path / "x.json"
    rc = main(["tune", *argv, "--json", str(out), "--quiet", "--no-arm"])
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists()
    assert len(err.strip().splitlines()) == 1 and msg in err


@pytest.mark.parametrize("pareto, field", [
    ({"objectives": ["overshoot"]}, "fronts"),  # no fronts
    ({"objectives": ["overshoot"], "fronts": {"pi": {"controller": "pi",
                                                     "points": [{"objectives": {"overshoot": "big"}}]}}}, "overshoot"),
])
def test_report_of_a_malformed_pareto_json_exits_2_and_writes_nothing(tmp_path, capsys, pareto, field):
    src = tmp_path / "p.json"
    src.write_text(json.dumps({"format": "tune/1", "mode": "pareto", "plant": "paper", "pareto": pareto}))
    assert main(["report", "--tune", str(src), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0] and str(src) in err[0]
    assert not (tmp_path / "rep").exists()
