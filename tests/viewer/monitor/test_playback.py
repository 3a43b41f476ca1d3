"""Tests of viewer.monitor.playback: the replay clock, the render schedule."""

from __future__ import annotations

import numpy as np
import pytest

from viewer.monitor import Playback, next_deadline


def test_playback_clock_advances_loops_and_seeks():
    clock = Playback(1.0, 3.0)
    assert clock.advance(0.5) == pytest.approx(1.5)
    clock.speed = 2.0
    assert clock.advance(0.5) == pytest.approx(2.5)
    assert clock.advance(0.5) == pytest.approx(1.0)  # past the end: back to the start
    clock.playing = False
    assert clock.advance(10.0) == pytest.approx(1.0)
    clock.seek(99.0)
    assert clock.position == 3.0  # clipped to the timeline


def test_render_schedule_keeps_its_rate_when_wake_ups_are_late():
    """Deadlines are k x period: late wake-ups shorten the next wait, they do not add up."""
    period = 0.025
    rng = np.random.default_rng(7)
    deadline = clock = 0.0
    wakes = []
    for _ in range(400):
        clock = max(clock, deadline) + rng.uniform(0.0, 0.8 * period)  # woken late, then the frame's work
        wakes.append(clock)
        deadline = next_deadline(deadline, clock, period)
    # 400 frames in 400 periods plus at most the last lateness (< 1 period): exact schedule,
    # whereas sleeping a full period after each frame would take ~1.4 x as long here.
    assert wakes[-1] == pytest.approx(399 * period, abs=period)
    # A stall of several periods restarts the schedule at once (no burst of catch-up frames).
    assert next_deadline(0.0, 10 * period, period) == 10 * period
    assert next_deadline(0.0, 1.5 * period, period) == period  # less than a period behind: keep the schedule
