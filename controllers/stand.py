"""STAND: a jerk-limited (ruckig) move from wherever the robot is to a target pose, then hold it."""

from __future__ import annotations

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from gvhc.runtime.records import NO_STEP_INFO, JointCommand, RobotState, StepInfo
from gvhc.robot.config import StandConfig


class StandController:
    """q_target: (n,) pose [rad]; kp, kd: (n,) hold gains; dt: tick period [s]."""

    def __init__(self, q_target: np.ndarray, kp: np.ndarray, kd: np.ndarray, limits: StandConfig, dt: float) -> None:
        n = len(q_target)
        self.q_target = np.asarray(q_target, dtype=np.float64).copy()
        self._kp = np.asarray(kp, dtype=np.float64).copy()
        self._kd = np.asarray(kd, dtype=np.float64).copy()
        self._n = n
        self._otg = Ruckig(n, dt)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        self._inp.max_velocity = [limits.max_velocity] * n
        self._inp.max_acceleration = [limits.max_acceleration] * n
        self._inp.max_jerk = [limits.max_jerk] * n
        self._inp.target_position = self.q_target.tolist()
        self._inp.target_velocity = [0.0] * n
        self._inp.target_acceleration = [0.0] * n
        self._inp.minimum_duration = limits.min_duration_s
        self._done = True
        self._cmd = JointCommand.from_packed(np.zeros((5, n)))  # rows q, dq, tau, kp, kd
        self._cmd.q[:] = self.q_target
        self._cmd.kp[:] = self._kp
        self._cmd.kd[:] = self._kd

    @property
    def done(self) -> bool:
        """True once the move has reached the target and the pose is being held."""
        return self._done

    def reset(self, state: RobotState) -> None:
        # start from the measured pose at rest: feeding measured velocity back would make the plan chase noise
        self._inp.current_position = state.q.tolist()
        self._inp.current_velocity = [0.0] * self._n
        self._inp.current_acceleration = [0.0] * self._n
        self._done = False

    def step(self, state: RobotState, out: JointCommand) -> StepInfo:
        if not self._done:
            res = self._otg.update(self._inp, self._out)
            if res not in (Result.Working, Result.Finished):
                # never jump to the target on a planning failure: the loop turns this into damping
                raise RuntimeError(f"stand: ruckig could not plan the move ({res.name})")
            self._cmd.q[:] = self._out.new_position
            self._cmd.dq[:] = self._out.new_velocity
            self._out.pass_to_input(self._inp)
            if res == Result.Finished:
                self._done = True
                self._cmd.q[:] = self.q_target
                self._cmd.dq[:] = 0.0
        out.assign(self._cmd)
        return NO_STEP_INFO
