"""Command sequences (stand, walk, turn, stop, reverse, and a tour of them) and the operator that plays one.

A sequence is a list of (start, (vx, vy, wz)) segments in seconds of policy time (time since RUN began);
the operator writes the current one into the policy's command array, which the policy reads at each of
its steps, as the G1 remote's sticks do.
"""

from __future__ import annotations

import numpy as np

from gvhc.runtime.errors import ConfigError
from gvhc.runtime.records import RobotState

Velocity = tuple[float, float, float]
WALK: Velocity = (0.5, 0.0, 0.0)
TURN: Velocity = (0.0, 0.0, 1.0)
BACK: Velocity = (-0.3, 0.0, 0.0)
STILL: Velocity = (0.0, 0.0, 0.0)


def in_range(v: Velocity, lo, hi) -> Velocity:
    """v clamped into the policy's command range [lo, hi] (3,) each: a scenario asks what the policy was
    trained for (a policy limited to wz 0.2 rad/s turns at 0.2, not at 1.0; one that never walks backwards
    stands instead)."""
    return tuple(float(min(max(x, a), b)) for x, a, b in zip(v, lo, hi))  # type: ignore[return-value]


def sequence(name: str, run_s: float, lo=(-np.inf,) * 3, hi=(np.inf,) * 3) -> list[tuple[float, Velocity]]:
    """Segments for ``run_s`` seconds of policy time, each command inside the range [lo, hi]."""
    walk, turn, back, still = (in_range(v, lo, hi) for v in (WALK, TURN, BACK, STILL))
    if name == "stand":
        return [(0.0, still)]
    if name == "walk":
        return [(0.0, walk)]
    if name == "turn":
        return [(0.0, turn)]
    if name == "reverse":
        return [(0.0, back)]
    if name == "stop":
        return [(0.0, walk), (0.5 * run_s, still)]
    if name == "tour":
        fr = ((0.0, turn), (0.25, walk), (0.55, still), (0.7, back))
        return [(round(f * run_s, 3), v) for f, v in fr]
    raise ConfigError(f"command sequence {name!r}: expected stand, walk, turn, stop, reverse or tour")


class CommandScript:
    """An operator (polled every tick): sets the policy's velocity command from the segments.

    run_at_s: when the schedule enters RUN (policy time 0). ``current`` is what is commanded now."""

    def __init__(self, segments: list[tuple[float, Velocity]], command, run_at_s: float) -> None:
        self._seg = [(run_at_s + t, np.array(v, dtype=np.float64)) for t, v in segments]
        self._cmd = command
        self._next = 0
        self.current = np.zeros(3)
        self.changes: list[float] = [run_at_s]  # run times at which the command changed (tracking settles)
        self._cmd.reset()

    def poll(self, t: float, machine, state: RobotState | None = None) -> None:
        while self._next < len(self._seg) and self._seg[self._next][0] <= t + 1e-9:
            at, v = self._seg[self._next]
            self._cmd.set(v, "scenario")
            self.current = v
            if at not in self.changes:
                self.changes.append(at)
            self._next += 1
