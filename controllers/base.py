"""The controller contract: what decides the next command in one mode."""

from __future__ import annotations

from typing import Protocol

from gvhc_runtime.records import JointCommand, RobotState


class Controller(Protocol):
    def reset(self, state: RobotState) -> None:
        """Called on entering the controller's mode, with the state at that tick."""
        ...

    def step(self, state: RobotState) -> JointCommand:
        """The command for this tick."""
        ...
