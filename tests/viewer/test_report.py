"""Tests of ``servotwin report`` (viewer.report, viewer.report_cli): real runs end to end.

Each report is built from what the other commands really wrote (a small tune, Table 1
with a small budget, a match and a diagnosis of short logs, a stored run with twin
samples), then read back like a stranger would: every embedded PNG decoded and checked
not blank, every src / href / url(...) checked to be no external reference, and every
number cell (``data-json``) compared with the JSON value it claims to print, at the
printed precision.
"""

from __future__ import annotations

import io
import json
import math
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from servotwin.cli import main as cli
from viewer import report as rp

# A PNG counts as blank when its pixel standard deviation is below this [0..255 levels]:
# a flat page gives 0, the sparsest figure here (one curve on white axes) about 25,
# a MuJoCo render (floor grid, sky, arm) about 30-40.
MIN_PIXEL_STD = 5.0
FRAMES = 3  # key frames per report here (the default is 6; each costs ~0.5 s of software GL)


class _Page(HTMLParser):
    """Collects every URL-bearing attribute, style text and table cell of a page."""

    def __init__(self):
        super().__init__()
        self.refs: list[str] = []
        self.styles: list[str] = []
        self.cells: list[dict] = []
        self.tags: set[str] = set()
        self._cell = None
        self._in_style = False

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)
        a = dict(attrs)
        for key in ("src", "href", "action", "poster", "data", "srcset", "xlink:href"):
            if key in a:
                self.refs.append(a[key] or "")
        if "style" in a:
            self.styles.append(a["style"] or "")
        if tag == "style":
            self._in_style = True
        if tag == "td":
            self._cell = {"attrs": a, "text": ""}

    def handle_endtag(self, tag):
        if tag == "style":
            self._in_style = False
        if tag == "td" and self._cell is not None:
            self.cells.append(self._cell)
            self._cell = None

    def handle_data(self, data):
        if self._in_style:
            self.styles.append(data)
        if self._cell is not None:
            self._cell["text"] += data


def _parse(index: Path) -> tuple[_Page, str]:
    text = index.read_text(encoding="utf-8")
    page = _Page()
    page.feed(text)
    return page, text


def _check_self_contained(page: _Page, text: str) -> None:
    assert "script" not in page.tags and "link" not in page.tags and "iframe" not in page.tags
    for ref in page.refs:
        assert ref.startswith("data:image/png;base64,"), f"non-embedded reference {ref[:80]!r}"
    for style in page.styles:
        for url in re.findall(r"url\(([^)]*)\)", style):
            assert url.strip("'\" ").startswith("data:"), f"external url() {url!r}"
        assert "@import" not in style
    # no absolute URL anywhere outside the base64 payloads (http, https, ftp, protocol-relative)
    bare = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", text)
    assert not re.search(r"(https?|ftp)://|=\s*[\"']//", bare)


def _check_images(text: str, at_least: int) -> int:
    from PIL import Image

    pngs = rp.report_images(text)
    assert len(pngs) >= at_least
    for data in pngs:
        img = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), dtype=float)
        assert img.std() > MIN_PIXEL_STD, "blank image"
    return len(pngs)


def _last_place(printed: str) -> float:
    """Half a unit of the last printed digit of a %g-formatted number."""
    mant, _, exp = printed.lower().partition("e")
    decimals = len(mant.partition(".")[2])
    return 0.5 * 10.0 ** (int(exp or 0) - decimals)


def _check_numbers(page: _Page, data: dict, required: list[str] = ()) -> int:
    """Every data-json cell prints its JSON value to within half its last printed digit."""
    seen = set()
    for cell in page.cells:
        path = cell["attrs"].get("data-json")
        if path is None:
            continue
        seen.add(path)
        value = rp.lookup(data, path)
        assert isinstance(value, (int, float)) and math.isfinite(value), path
        value *= float(cell["attrs"].get("data-scale", 1.0))
        printed = cell["text"].strip()
        # %g rounding is to the nearest printed digit: half a unit of the last place,
        # plus 1e-12 relative for the binary representation of the value
        assert abs(float(printed) - value) <= _last_place(printed) + 1e-12 * abs(value), (path, printed, value)
    for path in required:
        assert path in seen, f"{path} not in any table"
    return len(seen)


def _report(args: list[str]) -> int:
    return cli(["report", *args])


# ----------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("report")


@pytest.fixture(scope="module")
def tune_json(work) -> Path:
    out = work / "tune.json"
    assert cli(["tune", "--plant", "paper", "--controller", "pi", "--particles", "6", "--iterations", "3",
                "--no-arm", "--quiet", "--json", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def sim_log(work) -> Path:
    log = work / "step.csv"
    assert cli(["simulate", "--plant", "er20c-axis4", "--controller", "pi", "--gains", "10,2000,0.05,1.0",
                "--duration", "0.3", "--log", str(log)]) == 0
    return log


@pytest.fixture(scope="module")
def arm_log(work) -> Path:
    """A 3 s axis-4 log (link side) of a rigid axis with Coulomb friction, with the arm's q1..q6.

    effort = J acc + B vel + tau_c tanh(vel / 0.05) + noise, along a closed-form motion
    (J = 1.2 kg m^2, B = 0.8 N m s/rad, tau_c = 3 N m), joints 1 and 2 swinging too.
    """
    from twin.axislog import write_axis_log

    rng = np.random.default_rng(7)
    t = np.arange(3000) * 1e-3
    w = 2 * np.pi * 0.8
    pos, vel, acc = 0.8 * np.sin(w * t), 0.8 * w * np.cos(w * t), -0.8 * w * w * np.sin(w * t)
    effort = 1.2 * acc + 0.8 * vel + 3.0 * np.tanh(vel / 0.05) + 0.05 * rng.standard_normal(t.size)
    cols = {"pos": pos, "vel": vel, "effort": effort, "q1": 0.6 * np.sin(0.5 * w * t), "q2": 0.35 + 0.2 * np.sin(w * t),
            "q3": np.full(t.size, -0.35), "q4": pos, "q5": np.zeros(t.size), "q6": np.zeros(t.size)}
    meta = {"format": "axis-log/1", "joint_type": "revolute", "side": "link", "axis": 4, "gear_ratio": 80.0,
            "source": "tests/viewer/test_report.py: closed-form rigid axis with Coulomb friction"}
    return Path(f"{write_axis_log(t, work / 'arm_axis4', meta, columns=cols)}.csv")


# ----------------------------------------------------------------------------- reports

def test_tune_report_end_to_end(work, tune_json):
    data = json.loads(tune_json.read_text())
    out = work / "r_tune"
    assert _report(["--tune", str(tune_json), "--out", str(out)]) == 0
    page, text = _parse(out / "index.html")
    _check_self_contained(page, text)
    # step response + convergence + Bode plots; a tune result holds no motion to render
    assert _check_images(text, 3) == 3
    margins = [f"analysis.{lp}.{k}" for lp in ("speed_loop", "current_loop")
               for k in ("gain_margin_db", "phase_margin_deg", "gain_crossover_rad_s", "ms")]
    _check_numbers(page, data, ["itae", "metrics.overshoot_pct", "metrics.peak_time_s", "metrics.settling_time_s",
                                "gains.kp_s", "gains.ki_s", "evaluations"] + margins)
    assert "Bode plots of the open loops" in text
    assert (out / rp.MARKER).is_file()


@pytest.mark.slow
def test_table1_report_holds_the_paper_beside_the_twin(work):
    t1 = work / "table1.json"
    assert cli(["tune", "--table1", "--particles", "6", "--iterations", "3", "--quiet", "--json", str(t1),
                "--plot", str(work / "table1.png")]) == 0
    data = json.loads(t1.read_text())
    out = work / "r_table1"
    assert _report(["--tune", str(t1), "--out", str(out)]) == 0
    page, text = _parse(out / "index.html")
    _check_self_contained(page, text)
    _check_images(text, 10)  # per plant: step responses, bars vs paper, convergence, Bode of opt-IOPI and opt-FOPI
    assert "margins of the Table 1 rows on paper" in text
    rows = data["rows"]
    required = [f"rows.{i}.metrics.{k}" for i in range(len(rows))
                for k in ("overshoot_pct", "peak_time_s", "settling_time_s")]
    required += [f"rows.{i}.paper.{k}" for i, r in enumerate(rows) if r["paper"]
                 for k in ("overshoot_pct", "peak_time_s", "settling_time_s")]
    _check_numbers(page, data, required)
    printed = {c["text"].strip() for c in page.cells}
    # the paper's Table 1 itself (Liu et al. 2023), printed as %.4g
    assert {"13.8", "0.157", "0.337", "12.3", "0.131", "0.301", "8", "0.108", "0.229"} <= printed


def test_match_report_end_to_end(work, sim_log):
    mj = work / "match.json"
    assert cli(["match", str(sim_log), "--particles", "8", "--iterations", "4", "--quiet", "--json", str(mj)]) == 0
    data = json.loads(mj.read_text())
    out = work / "r_match"
    assert _report(["--match", str(mj), "--out", str(out), "--no-render"]) == 0
    page, text = _parse(out / "index.html")
    _check_self_contained(page, text)
    _check_images(text, 3)  # intervals, convergence, the log's signals
    req = [f"params.{k}" for k in data["params"]] + [f"ci95.{k}.{j}" for k in data["ci95"] if data["ci95"][k]
                                                     for j in (0, 1)]
    _check_numbers(page, data, req + ["validation.rms", "train.rms"])
    printed = {c["text"].strip() for c in page.cells}
    assert set(data["methods"].values()) <= printed  # the method that gave each parameter is shown


@pytest.mark.requires_system("gl")
@pytest.mark.slow
def test_diagnose_report_with_renders(work, arm_log):
    dj = work / "diag.json"
    assert cli(["diagnose", str(arm_log), "--effects", "coulomb_friction,delay", "--json", str(dj)]) == 0
    data = json.loads(dj.read_text())
    assert data["selected"][:1] == ["coulomb_friction"]  # the log's one unmodelled effect
    out = work / "r_diag"
    assert _report(["--diagnose", str(dj), "--out", str(out), "--frames", str(FRAMES)]) == 0
    page, text = _parse(out / "index.html")
    _check_self_contained(page, text)
    _check_images(text, 4 + 1 + FRAMES)  # residual figures, log signals, key frames
    assert text.count('class="render"') == FRAMES
    req = ["baseline.rms", "final.rms", "final.reduction"]
    req += [f"where.{i}.{k}" for i in range(len(data["where"])) for k in ("time_share", "gap_share")]
    req += [f"candidates.{i}.reduction" for i, c in enumerate(data["candidates"]) if c["reduction"] is not None]
    _check_numbers(page, data, req)


@pytest.mark.requires_system("gl")
@pytest.mark.slow
def test_stored_run_report_draws_the_twin_ghost(work, arm_log):
    from twin.axislog import read_axis_log
    from twin.store import Store

    log = read_axis_log(arm_log)
    db = work / "store.sqlite"
    with Store(f"sqlite:///{db}") as store:
        rid = store.import_axis_log(log, name="demo", kind="recorded")
        # the twin runs 10 % fast on axis 4: its ghost drifts ahead of the physical arm
        store.append_samples(rid, log.t, {"vel": 1.1 * log.columns["vel"]}, "twin")
        store.save_params(rid, "drive", {"J": 1.2, "B": 0.8}, produced_by="test")
        store.log_event(rid, "gap_alarm", {"rms": 0.1})
    out = work / "r_run"
    assert _report([str(rid), "--db", f"sqlite:///{db}", "--out", str(out), "--frames", str(FRAMES)]) == 0
    page, text = _parse(out / "index.html")
    _check_self_contained(page, text)
    _check_images(text, 1 + FRAMES)
    assert "twin (blue ghost) differs by up to" in text  # frames after the start show both arms
    cells = [c["text"] for c in page.cells]
    assert "gap_alarm" in cells and "drive" in cells
    assert str(len(log.t)) in cells  # physical sample count printed as stored


def _run_demo(out: Path, json_out: Path) -> None:
    """The demo (tuning.demo) with the smallest budget it accepts."""
    demo = pytest.importorskip("tuning.demo", reason="servotwin demo (tuning.demo) is not in this tree yet")
    import argparse

    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    args = parser.parse_args(["--out", str(out), "--json", str(json_out), "--cycles", "4", "--payload-cycle", "1",
                              "--particles", "10", "--iterations", "5", "--match-iterations", "5"])
    try:
        demo.run(args)  # 1 when a row never got verified: the JSON is written either way
    except Exception as exc:  # the demo's own failure is tests/tuning's to catch; this file tests the report
        pytest.skip(f"servotwin demo failed before writing its JSON ({type(exc).__name__}: {exc})")
    assert json_out.is_file()


@pytest.mark.requires_system("gl", "chromium")  # renders, --pdf
@pytest.mark.slow
def test_demo_report_end_to_end(work):
    dj = work / "demo.json"
    _run_demo(work / "demo_out", dj)
    data = json.loads(dj.read_text())
    out = work / "r_demo"
    assert _report(["--demo", str(dj), "--out", str(out), "--frames", str(FRAMES), "--pdf"]) == 0
    page, text = _parse(out / "index.html")
    _check_self_contained(page, text)
    _check_images(text, 2 + FRAMES)
    rows = data["table"]["rows"]
    req = [f"table.rows.{i}.{k}" for i, r in enumerate(rows) if r["available"]
           for k in ("overshoot_pct", "peak_time_s")]
    _check_numbers(page, data, req + ["wall_s", "payload.kg_after"])
    assert text.count('class="render"') == FRAMES
    pdf = (out / "report.pdf").read_bytes()
    assert pdf.startswith(b"%PDF-") and pdf.count(b"/Type /Page") >= 2  # a multi-page document


# ----------------------------------------------------------------------------- bad input

def _no_partial(out: Path) -> None:
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]  # no temp folder left


def test_bad_input_exits_2_without_a_folder(work, tune_json, capsys):
    out = work / "r_bad"
    assert _report(["--tune", str(work / "missing.json"), "--out", str(out)]) == 2
    assert "no such file" in capsys.readouterr().err
    _no_partial(out)
    wrong = work / "wrong.json"
    wrong.write_text(json.dumps({"format": "match/1", "params": {}}))
    assert _report(["--diagnose", str(wrong), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "'match/1'" in err and "gap-diagnosis/1" in err
    _no_partial(out)
    (work / "notjson.json").write_text("{nope")
    assert _report(["--match", str(work / "notjson.json"), "--out", str(out)]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    _no_partial(out)
    assert _report(["--out", str(out)]) == 2  # nothing to report
    _no_partial(out)
    (work / "incomplete.json").write_text(json.dumps({"format": "gap-diagnosis/1", "baseline": {}}))
    assert _report(["--diagnose", str(work / "incomplete.json"), "--out", str(out)]) == 2
    assert "needs the field(s) where, candidates, final" in capsys.readouterr().err
    _no_partial(out)
    (work / "badshape.json").write_text(json.dumps({"format": "match/1", "params": [1, 2]}))
    assert _report(["--match", str(work / "badshape.json"), "--out", str(out), "--no-render"]) == 2
    assert "wrong type" in capsys.readouterr().err
    _no_partial(out)


def test_unknown_run_id_and_missing_store(work, capsys):
    from twin.store import Store

    db = work / "empty.sqlite"
    with Store(f"sqlite:///{db}") as store:
        store.create_run("only", "recorded")
    out = work / "r_norun"
    assert _report(["999", "--db", f"sqlite:///{db}", "--out", str(out), "--no-render"]) == 2
    assert "no run with id 999" in capsys.readouterr().err
    _no_partial(out)
    assert _report(["1", "--db", f"sqlite:///{work / 'nope.sqlite'}", "--out", str(out)]) == 2
    assert "no such SQLite file" in capsys.readouterr().err
    assert not (work / "nope.sqlite").exists()  # not created as a side effect
    _no_partial(out)


def test_existing_folder_is_kept_and_old_report_replaced(work, tune_json, capsys):
    other = work / "user_folder"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    assert _report(["--tune", str(tune_json), "--out", str(other)]) == 2
    assert "not a servotwin report folder" in capsys.readouterr().err
    assert (other / "keep.txt").read_text() == "mine" and not (other / "index.html").exists()
    out = work / "r_again"
    small = rp.Report("first", "s", (rp.Section("x", ("one",)),))
    rp.write_report(small, out)
    (out / "stale.txt").write_text("from the first report")
    rp.write_report(rp.Report("second", "s", (rp.Section("x", ("two",)),)), out)
    assert "<title>second</title>" in (out / "index.html").read_text()
    assert not (out / "stale.txt").exists()  # the folder was replaced as a whole
    assert not [p for p in work.iterdir() if p.name.startswith(".r_again.")]


def test_failure_while_writing_leaves_nothing(work):
    out = work / "r_fail"
    bad = rp.Report("t", "s", (rp.Section("x", (object(),)),))
    with pytest.raises(TypeError):
        rp.write_report(bad, out)
    _no_partial(out)


def test_number_cells_and_lookup():
    data = {"a": {"b": [1.23456, None, 0.5]}}
    c = rp.num(data, "a.b.0")
    assert (c.text, c.path) == ("1.235", "a.b.0")  # 4 significant digits, rounded half-even by %g
    assert rp.num(data, "a.b.1").path is None and rp.num(data, "a.b.1").text == "-"  # null: printed '-'
    pct = rp.num(data, "a.b.2", 3, 100.0)
    assert (pct.text, pct.scale) == ("50", 100.0)
    assert rp.lookup(data, "a.x.0") is None and rp.lookup(data, "a.b.7") is None
