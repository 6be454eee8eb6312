"""A simulated robot's IMU mounted rotated against its model (the robot config's ``sim_wiring.imu_rpy_deg``,
applied by the virtual G1 only): what it reports is its own frame's, the model's site turned by those angles."""

from __future__ import annotations

import mujoco
import numpy as np

from gvhc.robot.config import RobotConfig
from gvhc.runtime.records import RobotState


class ImuMount:
    """``apply(state)`` turns the IMU's readings (attitude, rate, specific force) into the mounted frame, in place."""

    def __init__(self, robot: RobotConfig) -> None:
        rpy = robot.sim_wiring.imu_rpy_deg if robot.sim_wiring is not None else (0.0, 0.0, 0.0)
        self.active = any(v != 0.0 for v in rpy)
        self._q = np.zeros(4)
        mujoco.mju_euler2Quat(self._q, np.radians(np.asarray(rpy, dtype=np.float64)), "xyz")
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, self._q)
        self._Rt = R.reshape(3, 3).T.copy()  # site frame -> mounted frame
        self._tmp = np.zeros(4)

    def apply(self, state: RobotState) -> None:
        if not self.active:
            return
        mujoco.mju_mulQuat(self._tmp, state.quat_wxyz, self._q)
        state.quat_wxyz[:] = self._tmp
        state.gyro[:] = self._Rt @ state.gyro
        state.acc[:] = self._Rt @ state.acc
