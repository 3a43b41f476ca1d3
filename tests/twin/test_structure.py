"""controller.structure: the DriveStructure value, and bad blocks refused by the real CLI."""

import json
import math

import numpy as np
import pytest

from servotwin.cli import main as cli_main
from twin.errors import ParameterError
from twin.structure import TEXTBOOK, DriveStructure, S_DELAY, S_FF_KE, S_SPEED_DIV

GOOD = {"dt": 1e-4, "u_max": 300.0,
        "structure": {"bemf_feedforward": True,
                      "speed_estimate": {"method": "filtered_difference", "encoder_counts": 131072,
                                         "lowpass_hz": 800.0},
                      "speed_loop_dt": 4e-4, "voltage_delay_s": 1.5e-4,
                      "current_integrator_limit_v": 360.0}}


def test_round_trip_and_vector():
    s = DriveStructure.from_meta(GOOD)
    assert s.as_meta() == {"u_max": 300.0, "structure": GOOD["structure"]}
    v = s.vector(1e-4, ke=0.5)
    assert v[S_FF_KE] == 0.5 and v[S_SPEED_DIV] == 4.0 and v[S_DELAY] == 2.0  # 1.5 samples rounds to 2
    assert DriveStructure.from_meta({}).as_meta() == {}
    assert DriveStructure.from_meta(None).is_textbook
    assert np.array_equal(DriveStructure().vector(1e-4), TEXTBOOK)


BAD = [  # (controller patch, the key the message must name)
    ({"structure": {"bemf_feedfoward": True}}, "controller.structure.bemf_feedfoward"),
    ({"structure": {"speed_estimate": {"method": "difference", "count": 4}}},
     "controller.structure.speed_estimate.count"),
    ({"structure": {"speed_estimate": {"method": "kalman"}}}, "controller.structure.speed_estimate.method"),
    ({"structure": {"voltage_delay_s": -1e-4}}, "controller.structure.voltage_delay_s"),
    ({"structure": {"speed_estimate": {"method": "filtered_difference", "lowpass_hz": 6000.0}}},
     "controller.structure.speed_estimate.lowpass_hz"),
    ({"structure": {"speed_loop_dt": 2.5e-4}}, "controller.structure.speed_loop_dt"),
    ({"structure": {"current_integrator_limit_v": 0.0}}, "controller.structure.current_integrator_limit_v"),
    ({"structure": {"bemf_feedforward": "yes"}}, "controller.structure.bemf_feedforward"),
    ({"u_max": -5.0}, "controller.u_max"),
]


def test_unknown_key_lists_the_valid_ones():
    with pytest.raises(ParameterError, match="valid keys: bemf_feedforward, speed_estimate"):
        DriveStructure.from_meta({"structure": {"typo": 1}})


def _write_log(stem, controller):
    t = np.arange(400) * 1e-4
    vel = 10.0 * (1 - np.exp(-t / 0.01))
    rows = "\n".join(f"{a:.6g},{b:.6g},{b:.6g},{0.1:.6g},{1.0:.6g}" for a, b in zip(t, vel))
    stem.with_suffix(".csv").write_text("t,vel,vel_ref,i_q,u_q\n" + rows + "\n")
    meta = {"format": "axis-log/1", "motor": {"kt": 0.5, "ke": 0.5},
            "controller": {"type": "pi-pi", "dt": 1e-4, "speed": {"kp": 0.05, "ki": 1.0, "lambda": 1.0},
                           "current": {"kp": 10.0, "ki": 2000.0, "lambda": 1.0}, **controller}}
    stem.with_suffix(".json").write_text(json.dumps(meta))


@pytest.mark.parametrize("command", ["match", "diagnose"])
@pytest.mark.parametrize("patch,key", BAD, ids=[k.split(".")[-1] for _, k in BAD])
def test_bad_structure_exits_2_naming_the_key(tmp_path, capsys, command, patch, key):
    stem = tmp_path / "bad"
    _write_log(stem, patch)
    out = tmp_path / "out.json"
    assert cli_main([command, str(stem.with_suffix(".csv")), "--json", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0], err          # one line, naming the key
    assert not out.exists()                             # nothing written


def test_nyquist_against_the_log_dt_without_controller_dt(tmp_path):
    from twin.axislog import read_axis_log
    from twin.errors import LogFormatError
    stem = tmp_path / "nodt"
    _write_log(stem, {"structure": {"speed_estimate": {"method": "filtered_difference", "lowpass_hz": 6000.0}}})
    meta = json.loads(stem.with_suffix(".json").read_text())
    del meta["controller"]["dt"]
    stem.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(LogFormatError, match="lowpass_hz"):   # log dt 1e-4 s: Nyquist 5 kHz
        read_axis_log(stem.with_suffix(".csv"))
    assert math.isfinite(DriveStructure.from_meta(meta["controller"]).lowpass_hz)  # no dt: unchecked
