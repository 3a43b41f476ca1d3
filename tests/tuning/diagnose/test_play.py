"""Tests of backlash's evidence on the forward band (tuning.diagnose.evidence.play) on seeded benchmark logs."""

from __future__ import annotations

import ast
import math

import numpy as np
import pytest

from tuning.diagnose.evidence.play import PlayEvidence, play_evidence


def _evidence(label: str, seed: int, index: int) -> tuple[dict, PlayEvidence]:
    from bench.gap_benchmark import log_rng, make_log
    from tuning.diagnose import command_loop

    log = make_log(label, log_rng(seed, label, index))
    train, held = log.split(0.7)
    loop = command_loop(train)[0].rematched(train)
    cols = [{c: np.asarray(lg.columns[c], dtype=float) for c in ("pos", "i_q", "u_q")} for lg in (train, held)]
    motor = log.meta["motor"]
    kp = log.meta["controller"]["speed"]["kp"] * motor["kt"]
    w_hi = min(0.05 * float(np.ptp(log.columns["pos"])), 0.5)
    # the split from a nominal 2e-4 kg m^2 (the evidence band's low edge only; the diagnosis uses its matched J)
    e = play_evidence(cols[0], cols[1], dt=log.dt, R=loop.R, L=loop.L, ke=motor["ke"], kt=motor["kt"], b=0.0,
                      f_split=3 * kp / (2 * math.pi * 2e-4), widths=np.geomspace(w_hi / 100, w_hi, 16), joined=True)
    src = log.meta["source"]
    return (ast.literal_eval(src[src.index("{"):]) if "{" in src else {}), e


@pytest.mark.slow
def test_play_evidence_finds_the_play_and_nothing_on_effect_free_logs():
    # development seed 1002, 5th backlash log (4 kHz, play 0.143 rad, J_load 5.38e-5 kg m^2):
    # measured width 0.136 rad (5 %), J_load 5.66e-5 (5 %); the play removes 43 % of the
    # held-out output error (rms), 21 % in the median window. Bounds: width 10 % (grid steps 36 %, refined to 1 %), J_load 20 %,
    # rms reduction > 30 %
    truth, e = _evidence("backlash", 1002, 4)
    assert e.width == pytest.approx(truth["width"], rel=0.1)
    assert e.J_load == pytest.approx(truth["J_load"], rel=0.2)
    assert e.J_load_ci is not None and e.J_load_ci[0] > 0
    assert e.rms_reduction > 0.3 and e.reduction > 0.1
    # three effect-free logs of seeds 1001-1003: measured |reduction| <= 1.4 % (median window
    # and rms); the significance rule asks 20 %, bound here 5 %
    for seed, index in ((1002, 0), (1001, 0), (1003, 1)):
        _, e0 = _evidence("none", seed, index)
        assert e0.reduction < 0.05 and e0.rms_reduction < 0.05


def test_median_window_reduction_ignores_one_lost_window():
    # the score is the median of the windows: one window where the load state was lost
    # (reduction -300 %) does not outweigh seven where the play removed 40 % (closed form)
    e = PlayEvidence(0.1, 1e-4, (5e-5, 1.5e-4), 3e-4, (10.0, 200.0), 1.0, 0.5, 100.0, 1.0, 1.2,
                     (0.4,) * 7 + (-3.0,), 16)
    assert e.reduction == pytest.approx(0.4, abs=1e-12)
    assert e.rms_reduction == pytest.approx(-0.2, abs=1e-12)  # 1 - 1.2 / 1.0


def test_rigid_response_is_the_band_of_another_torque_exactly():
    # EvidenceBand.rigid_response(x) must be what a band built on x as its own torque predicts
    # (the play basis is passed through the part's band without filtering the position again):
    # the same filters and FFTs, so equal to rounding (bound 1e-12 relative)
    from tuning.diagnose.evidence.band import EvidenceBand

    rng = np.random.default_rng(0)
    n, dt = 8000, 2.5e-4
    pos, tau, x = np.cumsum(rng.standard_normal(n)) * 1e-3, rng.standard_normal(n), rng.standard_normal(n)
    ref = EvidenceBand(pos, x, dt, 20.0, 400.0, 3.0).q(0.0, 0.0, 0.0)
    got = EvidenceBand(pos, tau, dt, 20.0, 400.0, 3.0).rigid_response(x)
    assert np.max(np.abs(got - ref)) <= 1e-12 * np.max(np.abs(ref))
