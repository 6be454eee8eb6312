"""Clocks the loop schedules against: the wall clock (sleep, then spin) and simulation time (lockstep).

A clock returns time in seconds since its start. ``wait_until(t)`` returns the lateness [s] at which it
returned (0 when it was on time). Scheduling is absolute (``t_k = t_0 + k * period``) so it never drifts.
"""

from __future__ import annotations

import time


class WallClock:
    """Monotonic wall time. Sleeps until ``spin_s`` before the deadline, then busy-waits.

    ``time.sleep`` alone wakes 50-150 us late on this kind of machine (and far later under load); the
    final spin buys sub-10 us wake-ups for the cost of ``spin_s`` of one core per tick. The spin releases
    the GIL on each turn (``sleep(0)``), so a transport thread delivering a sample is never held up by it.
    """

    def __init__(self, spin_s: float = 0.0002) -> None:
        self._t0 = time.perf_counter()
        self._spin_s = spin_s

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def wait_until(self, t: float) -> float:
        deadline = self._t0 + t
        remaining = deadline - time.perf_counter()
        if remaining > self._spin_s:
            time.sleep(remaining - self._spin_s)
        while True:
            now = time.perf_counter()
            if now >= deadline:
                return now - deadline
            time.sleep(0)
