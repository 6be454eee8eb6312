"""Fault injection around any bridge, for dry runs and tests: lose state, corrupt it, push the robot.

The wrapper implements the bridge contract itself, so the loop cannot tell it from the real thing.
Times are seconds on the wrapped bridge's clock.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from gvhc.runtime.contracts import Bridge, SimBridge
from gvhc.runtime.contracts import Clock
from gvhc.runtime.records import BasePose, JointCommand, RobotState


@dataclass(frozen=True, slots=True)
class StateDropout:
    """No state is delivered from start_s until end_s (forever when None)."""

    start_s: float
    end_s: float | None = None

    def active(self, t: float) -> bool:
        return t >= self.start_s and (self.end_s is None or t < self.end_s)


@dataclass(frozen=True, slots=True)
class StateCorruption:
    """From at_s on, field (q, dq, quat_wxyz, gyro) element index reads value (NaN by default)."""

    at_s: float
    field: str = "q"
    index: int = 0
    value: float = float("nan")


@dataclass(frozen=True, slots=True)
class Push:
    """A force [N] on a body, world frame, for duration_s from at_s (simulators with apply_force only)."""

    at_s: float
    force_w: tuple[float, float, float]
    duration_s: float = 0.1
    body: str = "pelvis"


class FaultyBridge:
    """The bridge contract around another bridge, with faults injected. It is a Bridge and nothing more: a
    tool that needs the simulator's extras keeps the simulator itself (a SimBridge); pushes need one."""

    def __init__(self, inner: Bridge | SimBridge, *, dropouts: list[StateDropout] | None = None,
                 corruptions: list[StateCorruption] | None = None, pushes: list[Push] | None = None) -> None:
        self.inner = inner
        self.dropouts = list(dropouts or [])
        self.corruptions = list(corruptions or [])
        self.pushes = list(pushes or [])
        self.pushed_at: list[float] = []  # times at which each push started, for tests

    @property
    def clock(self) -> Clock:
        return self.inner.clock

    def _apply_pushes(self, t: float) -> None:
        total: dict[str, np.ndarray] = {}  # summed per body: an idle later push must not cancel an active one
        for p in self.pushes:
            on = p.at_s <= t < p.at_s + p.duration_s
            if on and len(self.pushed_at) < len(self.pushes) and p.at_s not in self.pushed_at:
                self.pushed_at.append(t)
            f = total.setdefault(p.body, np.zeros(3))
            if on:
                f += np.asarray(p.force_w, dtype=np.float64)
        for body, force in total.items():
            self.inner.apply_force(body, force)  # type: ignore[union-attr]

    def read(self) -> RobotState | None:
        t = self.inner.clock.now()
        if self.pushes:
            self._apply_pushes(t)
        state = self.inner.read()
        if state is None or any(d.active(t) for d in self.dropouts):
            return None
        for c in self.corruptions:
            if t >= c.at_s:
                arr = getattr(state, c.field).copy()
                arr[c.index] = c.value
                state = replace(state, **{c.field: arr})
        return state

    def write(self, cmd: JointCommand) -> None:
        self.inner.write(cmd)

    def ground_truth(self) -> BasePose | None:
        return self.inner.ground_truth()

    def close(self) -> None:
        self.inner.close()
