"""bench/eval_sources.py: the scorers against hand-computed truth, and one small end-to-end run."""

from __future__ import annotations

import json

import pytest

from bench.eval_sources import drivezoo_path, format_table, main, parse_args, score_match, score_own, score_zoo

ANSWERS = {
    "a": {"effects": ["coulomb_friction"], "visibility": {"coulomb_friction": 0.30}},
    "b": {"effects": ["delay", "cogging"], "visibility": {"delay": 0.02, "cogging": 0.01}},
    "c": {"effects": [], "visibility": {}},
    "d": {"effects": ["saturation"], "visibility": {"saturation": 0.40}},
    "e": {"effects": [], "visibility": {}},
}
OUTCOMES = [
    {"name": "a", "selected": ["stribeck_friction", "coulomb_friction"], "refused": None},  # top-1 miss, found 1/1
    {"name": "b", "selected": ["cogging"], "refused": None},  # top-1 hit (the second effect), found 1/2
    {"name": "c", "selected": [], "refused": None},  # effect-free, clean
    {"name": "d", "selected": None, "refused": "constant speed only"},  # refused: a miss, found 0/1
    {"name": "e", "selected": ["backlash"], "refused": None},  # effect-free: a false alarm
]


def test_zoo_scoring_matches_hand_counts():
    s = score_zoo(ANSWERS, OUTCOMES, vis_min=0.05)
    t = s["totals"]
    # 3 effect logs, one top-1 hit (b: cogging is one of its true effects)
    assert (t["n"], t["hits"]) == (3, 1) and t["top1"] == pytest.approx(1 / 3, abs=1e-12)  # exact counts
    # true effects 1 + 2 + 1 = 4, found: a's coulomb, b's cogging
    assert (t["found"], t["true"]) == (2, 4) and t["recall"] == 0.5
    # visibility >= 5 %: a (0.30) and d (0.40), both missed; b (max 0.02) left out
    assert (t["vis_n"], t["vis_hits"], t["vis_top1"]) == (2, 0, 0.0)
    assert (t["false_alarms"], t["n_none"], t["refused"]) == (1, 2, 1)
    pl = s["per_label"]
    assert list(pl) == ["coulomb_friction", "delay", "saturation", "none"]  # the LABELS order
    assert pl["coulomb_friction"]["named"] == {"stribeck_friction": 1}
    assert pl["delay"]["hits"] == 1 and pl["delay"]["recall"] == 0.5
    assert pl["saturation"]["named"] == {"refused": 1} and pl["saturation"]["refused"] == 1
    assert pl["none"]["false_alarms"] == 1 and pl["none"]["named"] == {"backlash": 1}
    table = format_table(None, s, [], None, 0.05)
    assert all(len(line) <= 100 for line in table.splitlines())  # the brief: fits 100 columns
    assert "1/3" in table and "2/4" in table


def test_own_scoring_reuses_the_benchmark_score_and_names_the_misses():
    res = [{"label": "coulomb_friction", "top1": "coulomb_friction", "reduction": 0.6, "line": ""},
           {"label": "coulomb_friction", "top1": "none", "reduction": 0.0, "line": ""},
           {"label": "delay", "top1": "refused", "reduction": None, "line": "hidden delay -> refused: short"},
           {"label": "none", "top1": "backlash", "reduction": 0.3, "line": ""}]
    s = score_own(res)
    assert s["top1"] == pytest.approx(1 / 3, abs=1e-12)  # 1 hit of 3 effect logs (exact)
    assert s["false_alarms_none"] == 1 and s["refused"] == 1
    assert s["per_effect"]["coulomb_friction"]["hits"] == 1
    assert s["per_effect"]["coulomb_friction"]["named"] == {"none": 1}
    assert s["per_effect"]["delay"]["named"] == {"refused": 1}
    assert s["refused_lines"] == ["hidden delay -> refused: short"]


def test_match_scoring_matches_hand_computed_errors_and_coverage():
    answers = {"x": {"truth": {"R": 1.0, "L": 0.01, "J": 0.001, "B": 1e-4}},
               "y": {"truth": {"R": 2.0, "L": 0.02, "J_m": 0.001, "J_l": 0.001, "B": 2e-4}}}  # J = J_m + J_l
    results = [
        {"name": "x", "method": "auto", "refused": None,
         "params": {"R": 1.01, "L": 0.0103, "J": 0.00101, "B": 1.5e-4},
         "ci95": {"R": [0.99, 1.03], "L": [0.0101, 0.0105], "J": None, "B": [1e-4, 2e-4]}},
        {"name": "y", "method": "auto", "refused": None,
         "params": {"R": 2.1, "L": 0.0202, "J": 0.002, "B": 2.1e-4},
         "ci95": {"R": [1.9, 2.2], "L": [0.019, 0.021], "J": [0.0019, 0.0021], "B": [2e-4, 2.2e-4]}},
        {"name": "x", "method": "inverse", "refused": "no i_q"},
        {"name": "y", "method": "inverse", "refused": None, "params": {"R": None, "L": None, "J": 0.0021, "B": 2e-4},
         "ci95": {"J": [0.0020, 0.0022], "B": None}},
    ]
    s = score_match(answers, results)
    a = s["auto"]
    # relative errors: R .01, .05; L .03, .01; J .01, 0; B .5, .05 (rounding of the floats: 1e-9)
    for p, med, within, cov in (("R", 0.03, 0.5, 1.0), ("L", 0.02, 0.5, 0.5), ("J", 0.005, 1.0, 0.5),
                                ("B", 0.275, 0.5, 1.0)):
        assert a[p]["n"] == 2
        assert a[p]["median_abs_err"] == pytest.approx(med, abs=1e-9)
        assert (a[p]["within"], a[p]["covered"]) == (within, cov)
    inv = s["inverse"]
    assert (inv["n"], inv["refused"]) == (2, 1)
    assert inv["R"]["n"] == 0 and inv["R"]["median_abs_err"] is None  # not identified: not counted
    assert inv["J"]["median_abs_err"] == pytest.approx(0.05, abs=1e-9) and inv["J"]["covered"] == 1.0
    assert inv["B"]["covered"] == 0.0  # no interval: does not cover
    table = format_table(None, None, [], s, 0.05)
    assert all(len(line) <= 100 for line in table.splitlines())


def test_bad_arguments_exit_2():
    for argv in (["--jobs", "0"], ["--labels", "friction"], ["--vis-min", "1.5"]):
        with pytest.raises(SystemExit) as exc:
            parse_args(argv)
        assert exc.value.code == 2


@pytest.mark.slow
def test_two_drivezoo_logs_end_to_end(tmp_path, capsys, drivezoo):
    assert drivezoo_path() == drivezoo  # the script runs the one the fixture found
    out = tmp_path / "eval.json"
    doc = main(["--per-label", "1", "--labels", "none,coulomb_friction", "--per-effect", "0", "--no-real",
                "--quiet", "--json", str(out), "--out", str(tmp_path / "zoo")])
    printed = capsys.readouterr().out
    assert "total (effects)" in printed and all(len(line) <= 100 for line in printed.splitlines())
    saved = json.loads(out.read_text())
    assert saved["zoo"]["totals"]["n"] == 1 and saved["zoo"]["totals"]["n_none"] == 1  # one log per label
    assert len(doc["zoo_logs"]) == 2 and (tmp_path / "zoo" / "answers.json").is_file()
    none_log = next(o for o in doc["zoo_logs"] if not o["truth_effects"])
    if not {"u_q", "i_q"} & set(none_log["dropped_columns"]):  # matched by both methods
        assert set(saved["match"]) == {"auto", "inverse"} and saved["match"]["auto"]["n"] == 1


def test_run_tasks_keeps_each_result_as_it_comes_and_reports_progress(tmp_path, monkeypatch, capsys):
    import bench.eval_sources as es

    def fake(task):  # one finished job; the third one dies, as a crashed worker would
        kind, (name,) = task
        if name == "c":
            raise RuntimeError("worker died")
        return kind, {"name": name}
    monkeypatch.setattr(es, "_call", fake)
    part = tmp_path / "partial.jsonl"
    with pytest.raises(RuntimeError):
        es.run_tasks([("zoo", ("a",)), ("own", ("b",)), ("zoo", ("c",))], jobs=1, partial=str(part))
    lines = [json.loads(x) for x in part.read_text().splitlines()]
    assert lines == [{"kind": "zoo", "result": {"name": "a"}}, {"kind": "own", "result": {"name": "b"}}]
    # stderr is no terminal under pytest: a plain line per finished step (every 5 %, here each)
    assert "eval sources: 2/3 done" in capsys.readouterr().err
