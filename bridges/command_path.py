"""What a simulated robot does to a command between its arrival and its motors: the robot config's
``command_delay_s`` (the motors apply it that much later) and, on the virtual G1 only, its ``sim_wiring``
(swapped and sign-flipped motors). ``DelayedCommands`` puts the delay in front of the in-process simulator.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from gvhc.runtime.contracts import Bridge, Clock
from gvhc.runtime.records import BasePose, JointCommand, RobotState
from gvhc.robot.config import RobotConfig


def wiring_arrays(robot: RobotConfig) -> tuple[np.ndarray, np.ndarray]:
    """(source, sign): joint i's motor receives slot source[i]'s command times sign[i] (targets and torque;
    gains as they are). Identity and ones without sim_wiring."""
    n = robot.n
    src, sign = np.arange(n), np.ones(n)
    w = robot.sim_wiring
    if w is not None:
        for a, b in w.swap:
            ia, ib = robot.index_of(a), robot.index_of(b)
            src[ia], src[ib] = ib, ia
        for j in w.flip:
            sign[robot.index_of(j)] = -1.0
    return src, sign


class CommandPath:
    """Commands on their way to the motors: rewired (sim_wiring) at once, then held for delay_ticks of the
    caller's ticks. ``push(cmd)`` each time a command is accepted, ``due()`` once per tick: the command the
    motors take now, or None when none became due."""

    def __init__(self, robot: RobotConfig, tick_dt: float, *, wiring: bool = True) -> None:
        self.delay_ticks = int(round(robot.command_delay_s / tick_dt))
        src, sign = wiring_arrays(robot) if wiring else (np.arange(robot.n), np.ones(robot.n))
        self._src, self._sign = src, sign
        self.rewired = not (np.array_equal(src, np.arange(robot.n)) and np.all(sign > 0))
        self._queue: deque[tuple[int, JointCommand]] = deque()
        self._tick = 0
        self._out: JointCommand | None = None

    def _copy(self, cmd: JointCommand) -> JointCommand:
        p = cmd.packed.copy() if cmd.packed is not None else np.stack([cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd])
        if self.rewired:
            p = p[:, self._src]
            p[:3] *= self._sign
        return JointCommand.from_packed(p)

    def passthrough(self) -> bool:
        return self.delay_ticks == 0 and not self.rewired

    def push(self, cmd: JointCommand) -> None:
        self._queue.append((self._tick + self.delay_ticks, self._copy(cmd)))

    def due(self) -> JointCommand | None:
        """The newest command whose time has come (older due ones are superseded); advances one tick."""
        out = None
        while self._queue and self._queue[0][0] <= self._tick:
            out = self._queue.popleft()[1]
        self._tick += 1
        return out

    def clear(self) -> None:
        self._queue.clear()


class DelayedCommands:
    """The bridge contract around the in-process simulator with the robot's command_delay_s: a written
    command reaches the wrapped bridge that many of its ticks later (ticks: one write per tick)."""

    def __init__(self, inner: Bridge, robot: RobotConfig, tick_dt: float) -> None:
        self.inner = inner
        self._path = CommandPath(robot, tick_dt, wiring=False)

    @property
    def clock(self) -> Clock:
        return self.inner.clock

    def read(self) -> RobotState | None:
        return self.inner.read()

    def write(self, cmd: JointCommand) -> None:
        self._path.push(cmd)
        due = self._path.due()
        if due is not None:
            self.inner.write(due)

    def ground_truth(self) -> BasePose | None:
        return self.inner.ground_truth()

    def close(self) -> None:
        self.inner.close()
