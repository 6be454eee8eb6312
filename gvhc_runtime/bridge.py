"""The bridge contract: how the runtime reaches a robot, real or simulated.

Every bridge (in-process MuJoCo, G1 over DDS or Zenoh, CAN, replay) implements these few members and
nothing else is assumed by the loop, which receives a bridge and never imports one.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from gvhc_runtime.clock import Clock
from gvhc_runtime.records import BasePose, JointCommand, RobotState


@runtime_checkable
class Bridge(Protocol):
    @property
    def clock(self) -> Clock:
        """The clock the loop schedules against: simulation time in lockstep, wall time otherwise."""
        ...

    def read(self) -> RobotState | None:
        """The latest state, or None when no fresh state arrived since the last read."""
        ...

    def write(self, cmd: JointCommand) -> None:
        """Send one command; the motors apply it until the next one (or their own timeout)."""
        ...

    def ground_truth(self) -> BasePose | None:
        """Base pose from a simulator, for evaluation only; None on a real robot."""
        ...

    def close(self) -> None:
        ...
