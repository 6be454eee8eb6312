"""STAND: a jerk-limited (ruckig) move from wherever the robot is to a target pose, then hold it."""

from __future__ import annotations

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from gvhc_runtime.records import JointCommand, RobotState
from gvhc_runtime.robot_config import StandConfig


class StandController:
    """q_target: (n,) pose [rad]; kp, kd: (n,) hold gains; dt: tick period [s]."""

    def __init__(self, q_target: np.ndarray, kp: np.ndarray, kd: np.ndarray, limits: StandConfig, dt: float) -> None:
        n = len(q_target)
        self.q_target = np.asarray(q_target, dtype=np.float64).copy()
        self._kp = np.asarray(kp, dtype=np.float64).copy()
        self._kd = np.asarray(kd, dtype=np.float64).copy()
        self._zeros = np.zeros(n)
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
        self._q = self.q_target.copy()
        self._dq = np.zeros(n)

    @property
    def done(self) -> bool:
        """True once the move has reached the target and the pose is being held."""
        return self._done

    def reset(self, state: RobotState) -> None:
        # start from the measured pose at rest: feeding measured velocity back would make the plan chase noise
        self._inp.current_position = state.q.tolist()
        self._inp.current_velocity = [0.0] * len(self._zeros)
        self._inp.current_acceleration = [0.0] * len(self._zeros)
        self._done = False

    def step(self, state: RobotState) -> JointCommand:
        if not self._done:
            res = self._otg.update(self._inp, self._out)
            if res not in (Result.Working, Result.Finished):
                # never jump to the target on a planning failure: the loop turns this into damping
                raise RuntimeError(f"stand: ruckig could not plan the move ({res.name})")
            self._q[:] = self._out.new_position
            self._dq[:] = self._out.new_velocity
            self._out.pass_to_input(self._inp)
            if res == Result.Finished:
                self._done = True
                self._q[:] = self.q_target
                self._dq[:] = 0.0
        return JointCommand(self._q.copy(), self._dq.copy(), self._zeros.copy(), self._kp, self._kd)
