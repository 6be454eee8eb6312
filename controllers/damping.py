"""PASSIVE (zero torque) and DAMP (kd only): the commands every fallback ends in."""

from __future__ import annotations

import numpy as np

from gvhc_runtime.records import JointCommand, RobotState


class PassiveController:
    def __init__(self, n: int) -> None:
        self._cmd = JointCommand.zero_torque(n)

    def reset(self, state: RobotState) -> None:
        pass

    def step(self, state: RobotState) -> JointCommand:
        return self._cmd


class DampingController:
    """kp 0, kd per motor [N m s/rad], no feed-forward: the joints slow down and the robot sinks softly."""

    def __init__(self, kd: np.ndarray) -> None:
        self._kd = np.asarray(kd, dtype=np.float64).copy()

    def reset(self, state: RobotState) -> None:
        pass

    def step(self, state: RobotState) -> JointCommand:
        return JointCommand.damping(state.q, self._kd)
