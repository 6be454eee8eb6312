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
        """The latest state, or None when no fresh state arrived since the last read.

        A bridge may return the same RobotState object at every read, refilled in place (the hot path
        allocates nothing): it is valid until the next read that returns a state; copy it to keep it."""
        ...

    def write(self, cmd: JointCommand) -> None:
        """Send one command; the motors apply it until the next one (or their own timeout).

        ``cmd`` is the caller's buffer, reused next tick: the bridge copies or encodes what it needs now
        and keeps no reference to it."""
        ...

    def ground_truth(self) -> BasePose | None:
        """Base pose from a simulator, for evaluation only; None on a real robot. Like read(), the
        returned object may be refilled at the next call."""
        ...

    def close(self) -> None:
        ...
