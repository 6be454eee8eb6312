"""PASSIVE (zero torque) and DAMP (kd only): the commands every fallback ends in."""

from __future__ import annotations

import numpy as np

from gvhc.runtime.records import NO_STEP_INFO, JointCommand, RobotState, StepInfo


class PassiveController:
    def __init__(self, n: int) -> None:
        self._cmd = JointCommand.zero_torque(n)

    def reset(self, state: RobotState) -> None:
        pass

    def step(self, state: RobotState, out: JointCommand) -> StepInfo:
        out.assign(self._cmd)
        return NO_STEP_INFO


class DampingController:
    """kp 0, kd per motor [N m s/rad], no feed-forward: the joints slow down and the robot sinks softly.

    q (irrelevant at kp 0) is the measured pose clipped into [q_lo, q_hi], so that the safety layer's
    joint-limit clamp has nothing to report about a command that moves nothing."""

    def __init__(self, kd: np.ndarray, q_lo: np.ndarray, q_hi: np.ndarray) -> None:
        self._kd = np.asarray(kd, dtype=np.float64).copy()
        self._lo = np.asarray(q_lo, dtype=np.float64)
        self._hi = np.asarray(q_hi, dtype=np.float64)

    def reset(self, state: RobotState) -> None:
        pass

    def step(self, state: RobotState, out: JointCommand) -> StepInfo:
        out.set_damping(state.q, self._kd, self._lo, self._hi)
        return NO_STEP_INFO
