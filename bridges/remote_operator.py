"""The G1 wireless remote as the operator: buttons drive the mode machine, sticks the velocity command.

Start -> STAND, A -> RUN, Select or L2+B -> DAMP (Unitree's own convention). Sticks, scaled by the policy's
command limits: vx = ly, vy = -lx, wz = -rx. A remote lost (all-zero bytes for 3 s) while the robot is
driven forces DAMP: nobody could stop it any more.
"""

from __future__ import annotations

import numpy as np

from gvhc.bridges.remote import RemoteEdges
from gvhc.controllers.velocity_command import VelocityCommand
from gvhc.runtime.contracts import Machine
from gvhc.runtime.records import Mode, RobotState


class RemoteOperator:
    """command: the policy's velocity command (set from the sticks); max_cmd: (3,) stick scale (vx, vy, wz)."""

    def __init__(self, command: VelocityCommand | None, max_cmd: np.ndarray | list[float],
                 lost_after_s: float = 3.0) -> None:
        self.command = command
        self.max_cmd = np.asarray(max_cmd, dtype=np.float64)
        self.edges = RemoteEdges(lost_after_s)
        self._was_alive = False

    def poll(self, t: float, machine: Machine, state: RobotState | None = None) -> None:
        if state is None:
            return
        pressed = self.edges.update(state.remote, t)
        if not self.edges.lost:
            self._was_alive = True
        elif self._was_alive and machine.mode in (Mode.STAND, Mode.RUN):
            machine.force(Mode.DAMP, "remote lost (all-zero for 3 s)")
        if "Start" in pressed:
            machine.request(Mode.STAND, "remote Start")
        if "A" in pressed:
            machine.request(Mode.RUN, "remote A")
        if "Select" in pressed or ("B" in pressed and self.edges.held("L2")):
            machine.request(Mode.DAMP, "remote Select" if "Select" in pressed else "remote L2+B")
        r = self.edges.state
        if self.command is not None and r is not None:
            self.command.set((r.ly * self.max_cmd[0], -r.lx * self.max_cmd[1], -r.rx * self.max_cmd[2]), "remote")
