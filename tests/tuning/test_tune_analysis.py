"""The tune/1 JSON carries the frequency analysis of the tuned gains (twin.frequency)."""

from __future__ import annotations

import json

from servotwin.cli import main
from twin.frequency import analyze
from twin.params import CascadeGains
from twin.plants import get_plant


def test_tune_json_holds_the_analysis_of_the_tuned_gains(tmp_path):
    out = tmp_path / "t.json"
    assert main(["tune", "--plant", "paper", "--controller", "pi", "--particles", "6", "--iterations", "3",
                 "--no-arm", "--quiet", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    g = data["gains"]
    gains = CascadeGains.from_list([g["kp_i"], g["ki_i"], g["kp_s"], g["ki_s"]], "pi")
    want = analyze(get_plant("paper"), gains, data["dt"]).as_dict()
    assert data["analysis"]["format"] == "analysis/1"
    assert data["analysis"]["speed_loop"] == want["speed_loop"]        # the same computation, exactly
    assert data["analysis"]["current_loop"] == want["current_loop"]
