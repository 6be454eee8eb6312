"""The controller contract: what decides the next command in one mode."""

from __future__ import annotations

from typing import Protocol

from gvhc_runtime.records import JointCommand, RobotState, StepInfo


class Controller(Protocol):
    def reset(self, state: RobotState) -> None:
        """Called on entering the controller's mode, with the state at that tick."""
        ...

    def step(self, state: RobotState, out: JointCommand) -> StepInfo:
        """Fill every field of ``out`` (the loop's one command buffer, owned by the loop: safety may change
        it afterwards, so write all of it each tick and keep no reference to it) with this tick's command.
        Returns what the log needs to know (``NO_STEP_INFO`` when no policy ran)."""
        ...
