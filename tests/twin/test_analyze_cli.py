"""``servotwin analyze``: the table, the analysis/1 JSON and the Bode plot; unstable is a result
(exit 0), bad input exits 2 with one line and writes nothing."""

from __future__ import annotations

import json

import pytest

from servotwin.cli import main
from twin.frequency import analyze
from twin.params import CascadeGains
from twin.plants import get_plant

PI = ["analyze", "--plant", "paper", "--controller", "pi", "--gains", "10,1500,0.0086,0.084"]
LOOP_KEYS = {"stable", "gain_margin_db", "phase_margin_deg", "gain_crossover_rad_s", "phase_crossover_rad_s", "ms",
             "bandwidth_rad_s", "phase_slope_deg_per_decade", "notes"}


def _no_nan(text: str) -> dict:
    def bad(c):
        raise AssertionError(f"non-JSON constant {c} in the output")
    return json.loads(text, parse_constant=bad)


def test_writes_the_json_and_the_bode_plot(tmp_path, capsys):
    j, png = tmp_path / "a.json", tmp_path / "bode.png"
    assert main(["analyze", "--plant", "paper", "--controller", "fopi", "--gains", "10,1500,0.9,0.011,0.11,0.5",
                 "--json", str(j), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "phase margin [deg]" in out and "speed loop" in out
    data = _no_nan(j.read_text())
    assert data["format"] == "analysis/1" and data["plant"] == "paper" and data["controller"] == "fopi"
    assert data["gains"] == {"kp_i": 10.0, "ki_i": 1500.0, "kp_s": 0.011, "ki_s": 0.11, "lambda_i": 0.9,
                             "lambda_s": 0.5}
    for loop in ("speed_loop", "current_loop"):
        assert LOOP_KEYS <= set(data[loop]), loop
    # the CLI writes what twin.frequency computes (same numbers, JSON round trip exact)
    ref = analyze(get_plant("paper"), CascadeGains.from_list([10, 1500, 0.9, 0.011, 0.11, 0.5], "fopi")).as_dict()
    assert data["speed_loop"] == ref["speed_loop"] and data["current_loop"] == ref["current_loop"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "bode.png"]   # no temporary file left


def test_an_unstable_loop_exits_0_and_says_unstable(tmp_path, capsys):
    j = tmp_path / "u.json"
    assert main(["analyze", "--plant", "paper", "--controller", "pi", "--gains", "10,1500,0.0086,30",
                 "--json", str(j)]) == 0
    assert "UNSTABLE" in capsys.readouterr().out
    text = j.read_text()
    assert "unstable" in text
    sp = _no_nan(text)["speed_loop"]
    assert sp["stable"] is False and sp["gain_margin_db"] is None and sp["phase_margin_deg"] is None


@pytest.mark.parametrize("argv, word", [
    (["--plant", "paper", "--controller", "pi", "--gains", "10,1500,0.0086"], "4 gains"),
    (["--plant", "paper", "--controller", "pi", "--gains", "10,1500,a,0.084"], "numbers"),
    (["--plant", "paper", "--controller", "pid", "--gains", "10,1500,0.0086,0.084"], "pi, fopi"),
    (["--plant", "moon", "--controller", "pi", "--gains", "10,1500,0.0086,0.084"], "valid plants"),
    (["--plant", "paper", "--controller", "fopi", "--gains", "10,1500,2.5,0.01,0.1,0.5"], "lam"),
    (["--plant", "paper", "--controller", "pi", "--gains", "10,1500,0.0086,0.084", "--dt", "0"], "--dt"),
    (["--plant", "paper", "--controller", "pi", "--gains", "10,1500,0.0086,0.084", "--plot", "nope/b.png"],
     "does not exist"),
], ids=["count", "not-a-number", "controller", "plant", "lambda", "dt", "plot-folder"])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch, argv, word):
    monkeypatch.chdir(tmp_path)
    assert main(["analyze", *argv, "--json", "a.json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_a_declared_structure_is_analysed_and_reported(tmp_path, capsys):
    j = tmp_path / "s.json"
    st = '{"speed_loop_dt": 0.0004, "voltage_delay_s": 0.0002, "speed_estimate": {"encoder_counts": 4096}}'
    assert main(["analyze", "--plant", "er20c-axis4", "--controller", "pi", "--gains", "10,1500,0.5,5",
                 "--structure", st, "--u-max", "300", "--json", str(j)]) == 0
    data = _no_nan(j.read_text())
    assert data["timing"]["speed_loop_divider"] == 4 and data["timing"]["voltage_delay_samples"] == 2
    notes = " ".join(data["speed_loop"]["notes"])
    assert "quantization" in notes and "inverter limit" in notes       # what the linear model leaves out


@pytest.mark.parametrize("structure, word", [
    ('{"speed_loop_dt": 0.00045}', "whole multiple"),
    ('{"speed_loop": 1}', "unknown key"),
    ("{not json", "not valid JSON"),
], ids=["rate", "key", "json"])
def test_bad_structure_exits_2_and_writes_nothing(tmp_path, capsys, monkeypatch, structure, word):
    monkeypatch.chdir(tmp_path)
    assert main(["analyze", "--plant", "er20c-axis4", "--controller", "pi", "--gains", "10,1500,0.5,5",
                 "--structure", structure, "--json", "a.json", "--plot", "b.png"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_a_structure_on_an_rpm_plant_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["analyze", "--plant", "paper", "--controller", "pi", "--gains", "10,1500,0.0086,0.084",
                 "--structure", '{"speed_loop_dt": 0.0004}', "--json", "a.json"]) == 2
    assert "rad/s" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
