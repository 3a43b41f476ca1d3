"""simulate(): python-control cross-check, instability, axis-log output; the simulate CLI."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest

from servotwin.cli import main
from twin.axislog import read_axis_log
from twin.errors import ParameterError, UnstableError
from twin.metrics import step_metrics
from twin.params import CascadeGains
from twin.plants import get_plant
from twin.simulate import SIGNALS, simulate
from twin.units import RPM_PER_RAD_S


def python_control_step(gains: list[float], duration: float = 0.5):
    """The same PI-PI cascade on the paper plant, continuous time, built in python-control."""
    kp_i, ki_i, kp_s, ki_s = gains
    s = control.tf("s")
    inner = control.feedback((kp_i + ki_i / s) * 250 / (s + 150), 1)
    loop = control.feedback((kp_s + ki_s / s) * inner * 2563.72 / (s + 2.06), 1)
    t = np.arange(0.0, duration + 1e-12, 1e-5)
    y = np.squeeze(control.step_response(400.0 * loop, t).outputs)
    return t, y


@pytest.mark.parametrize("gains", [[1.0, 150.0, 0.01, 0.1], [0.5, 100.0, 0.006, 0.08], [2.0, 200.0, 0.02, 0.3]])
def test_paper_plant_pi_pi_matches_python_control(gains):
    resp = simulate("paper", CascadeGains.from_list(gains, "pi"))
    m = resp.metrics()
    t, y = python_control_step(gains)
    info = control.step_info(y, t, SettlingTimeThreshold=0.02, yfinal=400.0)  # independent metrics
    ref = step_metrics(t, y, 400.0)
    # brief tolerances: 0.05 pp overshoot, 1 ms for times (10 kHz sampling + ZOH: measured 0.005 pp, 0.1 ms)
    assert abs(m.overshoot_pct - info["Overshoot"]) < 0.05
    assert abs(m.peak_time_s - info["PeakTime"]) < 1e-3
    assert abs(m.rise_time_s - info["RiseTime"]) < 1e-3
    assert abs(m.settling_time_s - info["SettlingTime"]) < 1e-3
    assert abs(m.settling_time_s - ref.settling_time_s) < 1e-3   # our interpolated definition too


def test_response_signals_units_and_position():
    plant = get_plant("er20c-axis4")
    g = CascadeGains.from_list([10.0, 2000.0, 1.0, 0.5, 10.0, 0.9], "fopi")
    r = simulate(plant, g, step_rpm=300.0, duration=0.2, load=0.5)
    assert set(r.signals) == set(SIGNALS) and r.units["speed"] == "rad/s"
    assert r.t.size == 2001 and r.t[-1] == pytest.approx(0.2, abs=1e-12)
    assert r.target == pytest.approx(300.0 / RPM_PER_RAD_S, rel=1e-15)
    # position is the trapezoid integral of speed; check the end against numpy's trapezoid
    assert r.signals["position"][-1] == pytest.approx(np.trapezoid(r.signals["speed"], r.t), rel=1e-12)
    assert np.all(r.signals["load_torque"] == 0.5)


def test_unstable_gains_raise_unstable_error():
    with pytest.raises(UnstableError, match="smaller"):
        simulate("paper", CascadeGains.from_list([500.0, 1e5, 5.0, 100.0], "pi"))


def test_bad_simulate_arguments():
    g = CascadeGains.from_list([1.0, 150.0, 0.01, 0.1], "pi")
    with pytest.raises(ParameterError, match="valid plants"):
        simulate("nope", g)
    with pytest.raises(ParameterError, match="dt"):
        simulate("paper", g, dt=-1.0)
    with pytest.raises(ParameterError, match="step_rpm"):
        simulate("paper", g, step_rpm=float("nan"))
    with pytest.raises(ParameterError, match="load"):
        simulate("paper", g, load=np.zeros(3))


def test_to_axis_log_writes_si(tmp_path):
    g = CascadeGains.from_list([1.0, 150.0, 0.01, 0.1], "pi")
    r = simulate("paper", g, duration=0.05)
    stem = r.to_axis_log(tmp_path / "step", notes="test")
    log = read_axis_log(stem)
    # rpm -> rad/s once; written with repr, read back bit-exactly
    np.testing.assert_array_equal(log.columns["vel"], r.signals["speed"] / RPM_PER_RAD_S)
    np.testing.assert_array_equal(log.columns["i_q"], r.signals["i_q"])
    ctl = log.meta["controller"]
    assert ctl["type"] == "pi-pi" and ctl["speed"]["kp"] == pytest.approx(0.01 * RPM_PER_RAD_S, rel=1e-15)
    assert log.meta["notes"] == "test"


# ------------------------------------------------------------------------------- CLI
def test_cli_writes_json_and_log(tmp_path, capsys):
    out = tmp_path / "m.json"
    code = main(["simulate", "--plant", "paper", "--controller", "fopi", "--gains", "1,150,0.9,0.01,0.1,1.1",
                 "--json", str(out), "--log", str(tmp_path / "run.csv")])
    assert code == 0
    table = capsys.readouterr().out
    assert "overshoot" in table and max(len(line) for line in table.splitlines()) <= 80
    data = json.loads(out.read_text())
    for key in ("overshoot_pct", "peak_time_s", "rise_time_s", "settling_time_s", "itae", "iae", "ise",
                "plant", "controller", "gains"):
        assert key in data
    assert data["plant"] == "paper" and data["controller"] == "fopi" and data["gains"]["lambda_s"] == 1.1
    assert (tmp_path / "run.csv").is_file() and (tmp_path / "run.json").is_file()
    assert list(tmp_path.glob(".*tmp")) == []            # no temporary file left behind


def test_cli_not_settled_is_json_null(tmp_path):
    out = tmp_path / "m.json"
    assert main(["simulate", "--plant", "paper", "--controller", "pi", "--gains", "1,150,0.01,0.1",
                 "--duration", "0.1", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["settling_time_s"] is None and math.isinf(float("inf"))


@pytest.mark.parametrize("argv", [
    ["--plant", "paper", "--controller", "pi", "--gains=-1,150,0.01,0.1"],          # negative gain
    ["--plant", "paper", "--controller", "fopi", "--gains", "1,150,2.0,0.01,0.1,1"],  # lambda outside (0, 2)
    ["--plant", "paper", "--controller", "pi", "--gains", "1,nan,0.01,0.1"],         # NaN
    ["--plant", "paper", "--controller", "pi", "--gains", "1,150,0.01"],             # wrong count
    ["--plant", "mars", "--controller", "pi", "--gains", "1,150,0.01,0.1"],          # unknown plant
    ["--plant", "paper", "--controller", "pid", "--gains", "1,150,0.01,0.1"],        # unknown controller
    ["--plant", "paper", "--controller", "pi", "--gains", "1,x,0.01,0.1"],           # not a number
    ["--plant", "paper", "--controller", "pi", "--gains", "500,1e5,5,100"],          # unstable
])
def test_cli_bad_input_exit_2_and_no_file(argv, tmp_path, capsys):
    out = tmp_path / "m.json"
    code = main(["simulate", *argv, "--json", str(out), "--log", str(tmp_path / "r.csv")])
    assert code == 2
    assert "error" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []                # nothing written, not even a partial file


# ------------------------------------------------------------------------------- instability
from twin.metrics import OSCILLATION_ZETA, sustained_oscillation  # noqa: E402

HUGE = [1e9, 1e9, 1e9, 1e9]
# The tuned Table-1 gains (servotwin tune --table1 --seed 0, docs/table1.md; per-rpm speed gains)
TABLE1 = {
    "init-IOPI": ("pi", [10.0, 1500.0, 0.00855976, 0.0844268]),
    "opt-IOPI": ("pi", [10.8731, 1017.02, 0.0127270, 0.126626]),
    "opt-FOPI": ("fopi", [6.92057, 1723.40, 1.21054, 0.0128290, 0.0564730, 0.500281]),
}
# Commissioning / tuned SI gains used across the project on axis 4 (stand-in INIT_GAINS,
# test_arm, test_tune, the example)
AXIS4_GAINS = [[7.0, 1800.0, 0.015, 0.6], [3.5, 900.0, 0.04, 1.0], [10.0, 3000.0, 0.05, 2.0], [2.5, 650.0, 0.08, 2.0]]


def _damped(zeta: float, periods: float = 20.0, amp: float = 0.3):
    """A step's tail ringing at 50 Hz with damping ratio ``zeta`` about target 1."""
    w = 2 * math.pi * 50.0
    t = np.arange(0.0, periods / 50.0, 1e-4)
    return t, 1.0 + amp * np.exp(-zeta * w * t) * np.sin(w * math.sqrt(1 - zeta**2) * t)


def test_sustained_oscillation_rule_on_synthetic_signals():
    t, y = _damped(0.0)
    osc = sustained_oscillation(t, y, 1.0)
    assert osc is not None and osc.periods == 3
    assert osc.period_s == pytest.approx(0.02, rel=0.02)   # 50 Hz; 2 % = the band's effect on the crossings
    assert osc.ratio == pytest.approx(1.0, abs=1e-3)       # constant amplitude: sampled sine peaks within 0.1 %
    assert sustained_oscillation(*_damped(-0.01), 1.0).ratio > 1.0          # growing
    assert sustained_oscillation(*_damped(0.5 * OSCILLATION_ZETA), 1.0) is not None
    # on the other side of the threshold (2 x zeta decays 17 % faster per window than the threshold)
    assert sustained_oscillation(*_damped(2 * OSCILLATION_ZETA), 1.0) is None
    assert sustained_oscillation(*_damped(0.1), 1.0) is None                 # dies out inside the record
    assert sustained_oscillation(*_damped(0.0, amp=0.015), 1.0) is None     # ripple inside the 2 % band
    assert sustained_oscillation(t, 1.0 - np.exp(-t / 0.3), 1.0) is None    # slow monotonic approach
    assert sustained_oscillation(*_damped(0.0, periods=1.5), 1.0) is None    # < 2 periods: cannot judge
    assert sustained_oscillation(t, -y, -1.0) is not None                   # a negative step the same way


@pytest.mark.parametrize("plant", ["er20c-axis4", "arm"])
def test_limit_cycle_at_the_limits_is_unstable(plant, tmp_path, capsys):
    # 1e9 gains on plants with current / voltage limits: no divergence, a limit cycle
    # (measured: speed 23-56 rad/s about 41.9 on er20c-axis4, u_q at +-179 V)
    code = main(["simulate", "--plant", plant, "--controller", "pi", "--gains", "1e9,1e9,1e9,1e9",
                 "--json", str(tmp_path / "m.json"), "--log", str(tmp_path / "r.csv")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "unstable" in err and "limit cycle" in err and "u_q at its limit" in err
    assert list(tmp_path.iterdir()) == []


def test_paper_huge_gains_still_diverge():
    with pytest.raises(UnstableError, match="diverged"):
        simulate("paper", CascadeGains.from_list(HUGE, "pi"))


@pytest.mark.parametrize("plant", ["paper", "paper-matched"])
@pytest.mark.parametrize("row", sorted(TABLE1))
def test_table1_gains_are_not_flagged(plant, row):
    kind, g = TABLE1[row]
    m = simulate(plant, CascadeGains.from_list(g, kind)).metrics()
    assert math.isfinite(m.settling_time_s)           # they settle (docs/table1.md: 0.11-0.35 s)


@pytest.mark.parametrize("gains", AXIS4_GAINS)
def test_axis4_commissioning_gains_are_not_flagged(gains):
    g = CascadeGains.from_list(gains, "pi")
    assert math.isfinite(simulate("er20c-axis4", g).metrics().settling_time_s)


@pytest.mark.parametrize("gains", [AXIS4_GAINS[0], AXIS4_GAINS[3]])
def test_arm_commissioning_gains_are_not_flagged(gains):
    from twin.arm import simulate_arm_step

    assert math.isfinite(simulate_arm_step(CascadeGains.from_list(gains, "pi"), duration=0.3).metrics().settling_time_s)


def test_slow_and_limited_responses_are_not_flagged():
    # slow: paper, weak speed loop, 65 % overshoot, not settled within 1 s (a slow, damped swing)
    r = simulate("paper", CascadeGains.from_list([10.0, 1500.0, 0.001, 0.1], "pi"), duration=1.0)
    assert math.isinf(r.metrics().settling_time_s)
    # a 6000 rpm step beyond what the 179 V limit reaches (back-EMF): stuck at 463 rad/s, limits held
    r = simulate("er20c-axis4", CascadeGains.from_list(AXIS4_GAINS[2], "pi"), step_rpm=6000.0)
    assert np.all(np.abs(r.signals["u_q"][-1000:]) >= 178.9) and r.signals["speed"][-1] < 0.75 * r.target


def _min_zeta_and_freq(gains):
    """Least damping ratio of the oscillatory closed-loop poles (continuous, python-control) and its frequency [Hz]."""
    kp_i, ki_i, kp_s, ki_s = gains
    s = control.tf("s")
    inner = control.feedback((kp_i + ki_i / s) * 250 / (s + 150), 1)
    p = control.poles(control.feedback((kp_s + ki_s / s) * inner * 2563.72 / (s + 2.06), 1))
    p = p[np.abs(p.imag) > 1e-6]
    if p.size == 0:
        return math.inf, 0.0
    k = int(np.argmin(-p.real / np.abs(p)))
    return float(-p[k].real / abs(p[k])), float(abs(p[k].imag) / (2 * math.pi))


def test_instability_agrees_with_the_closed_loop_poles():
    """Independent check on the linear paper plant: unstable poles <=> UnstableError.

    Random gains over four decades; python-control's continuous closed loop gives the
    truth. Unstable (zeta < 0) with at least 3 periods in the 0.5 s record must raise;
    zeta > 0.02 must not (between 0 and 0.02 the 10 kHz discretization and the 1 %
    threshold decide; measured 0 disagreements in 300 draws).
    """
    rng = np.random.default_rng(1)
    checked = {"unstable": 0, "stable": 0}
    for _ in range(120):
        g = [10 ** rng.uniform(-1, 1.5), 10 ** rng.uniform(1, 4), 10 ** rng.uniform(-3.5, -1), 10 ** rng.uniform(-2, 1.7)]
        zeta, f = _min_zeta_and_freq(g)
        try:
            simulate("paper", CascadeGains.from_list(g, "pi"))
            flagged = False
        except UnstableError:
            flagged = True
        if zeta < 0 and f * 0.5 >= 3:
            assert flagged, (g, zeta, f)
            checked["unstable"] += 1
        elif zeta > 0.02:
            assert not flagged, (g, zeta, f)
            checked["stable"] += 1
    assert min(checked.values()) >= 20                     # both sides really exercised


# ------------------------------------------------------------------------------- log metadata per plant
def test_arm_log_has_gear_ratio_and_joint_angles_and_replays(tmp_path):
    """The issue's case: simulate --plant arm --log, then the monitor's replay loader."""
    from twin.arm import joint4_gear_ratio
    from viewer.monitor import JOINT_ANGLES, MonitorConfig, build_monitor

    csv = tmp_path / "run.csv"
    assert main(["simulate", "--plant", "arm", "--controller", "pi", "--gains", "2.5,650,0.08,2.0",
                 "--duration", "0.1", "--log", str(csv)]) == 0
    log = read_axis_log(csv)
    n = joint4_gear_ratio()
    assert log.meta["gear_ratio"] == n and log.meta["axis"] == 4
    q = np.column_stack([log.columns[f"q{j}"] for j in range(1, 7)])
    # motor position = N (q4 - q4(0)); same arithmetic in the writer, rounding of the subtraction only
    np.testing.assert_allclose(log.pos, n * (q[:, 3] - q[0, 3]), rtol=0, atol=1e-12 * n)
    # the other joints are held by their servos at the pose: they move by far less than a degree
    assert np.max(np.abs(q[:, [0, 1, 2, 4, 5]] - q[0, [0, 1, 2, 4, 5]])) < np.radians(1.0)
    rows = build_monitor(MonitorConfig(port=0), replay=str(csv)).recording.rows
    np.testing.assert_array_equal(rows[:, JOINT_ANGLES], q)   # shown as written


@pytest.mark.parametrize("plant, gear", [("er20c-axis4", 80.0), ("paper", 1.0)])
def test_plant_logs_declare_their_axis(plant, gear, tmp_path):
    g = CascadeGains.from_list([7.0, 1800.0, 0.015, 0.6] if plant == "er20c-axis4" else [10.0, 1500.0, 0.00856, 0.0844], "pi")
    log = read_axis_log(simulate(plant, g, duration=0.05).to_axis_log(tmp_path / "s"))
    assert log.meta["gear_ratio"] == gear and log.meta["side"] == "motor"   # params.toml: joint_4 80:1
    assert log.meta["motor"]["kt"] == (0.58 if plant == "er20c-axis4" else 1.0)
