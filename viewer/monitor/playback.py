"""The clocks: the replay's position on its timeline, and the render thread's schedule."""

from __future__ import annotations

import threading

PLAYBACK_SPEEDS = ("0.1x", "0.25x", "0.5x", "1x", "2x", "5x")


class Playback:
    """The replay clock: position on the timeline, play / pause, speed; loops at the end.

    Args:
        start: First sample time [s].
        end: Last sample time [s].
    """

    def __init__(self, start: float, end: float) -> None:
        self.start, self.end = float(start), float(end)
        self.position = self.start
        self.playing = True
        self.speed = 1.0
        self._lock = threading.Lock()

    def advance(self, wall_dt: float) -> float:
        """Move on by wall_dt [s] x speed when playing; return the position [s]."""
        with self._lock:
            if self.playing:
                self.position += wall_dt * self.speed
                if self.position > self.end:
                    self.position = self.start
            return self.position

    def seek(self, position: float) -> None:
        """Jump to a time [s] (clipped to the timeline)."""
        with self._lock:
            self.position = min(max(float(position), self.start), self.end)


def next_deadline(deadline: float, now: float, period: float) -> float:
    """The render thread's next wake-up on its fixed schedule [s, monotonic clock].

    Deadlines are ``deadline + period``, so a late wake-up (a loaded machine wakes a
    sleeping thread milliseconds late) shortens the next wait instead of stretching every
    period: the mean rate stays ``1 / period``. (The loop that slept a full period after
    each frame's work sent 24.5 frames/s at 40 Hz, measured with the load average near 10
    on this 2-core machine.) More than one period behind (a stall), the
    schedule restarts from ``now``: no burst of back-to-back frames, which the browser
    would only draw as one.

    Args:
        deadline: The deadline just served [s].
        now: The clock after the frame's work [s].
        period: 1 / rate [s].
    """
    deadline += period
    return now if deadline < now - period else deadline
