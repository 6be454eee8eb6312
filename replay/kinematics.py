"""Where every link of the G1 is, from a tick's joint positions and pelvis pose (forward kinematics), and
the robot's collision shapes to draw there. MuJoCo on the robot's one MJCF, as the simulator loads it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from gvhc.robot.config import RobotConfig


@dataclass(frozen=True, slots=True)
class Shape:
    """A collision geom in its body's frame: kind "capsule" (radius, half length along z) or "sphere"."""

    body: str
    kind: str
    radius: float
    half_length: float
    pos: np.ndarray  # (3,) in the body frame [m]
    quat_wxyz: np.ndarray  # (4,) body <- geom


class BodyPoses:
    """``poses(q_motor, pos_w, quat_wxyz)`` -> world poses of every body of the robot (world body left out)."""

    def __init__(self, robot: RobotConfig) -> None:
        from gvhc.robot.mujoco_model import SimOptions, build_model, standing_height

        self.model, self.idx = build_model(robot, SimOptions(floor=False))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, m.nbody)]
        self._act = self.idx.active
        self._qadr = self.idx.qpos_adr[self._act]
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, robot.imu_site)
        q_imu_base = np.empty(4)
        mujoco.mju_negQuat(q_imu_base, m.site_quat[site])
        self._q_imu_base = q_imu_base
        self._standing = standing_height(m, self.idx, robot.q_default, robot.foot_bodies)

    def poses(self, q_motor: np.ndarray, pos_w: np.ndarray | None, quat_wxyz: np.ndarray | None = None,
              imu_quat_wxyz: np.ndarray | None = None, height_m: float | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """(pos (B, 3) [m], quat (B, 4) wxyz) of each body in ``names``, world frame.

        The pelvis pose: ``pos_w``/``quat_wxyz`` (simulator ground truth) when given, else the IMU
        orientation at ``height_m`` (or the standing height) above the origin (a robot has no position
        estimate in its log)."""
        d = self.data
        if pos_w is not None and quat_wxyz is not None:
            d.qpos[0:3] = pos_w
            d.qpos[3:7] = quat_wxyz
        else:
            d.qpos[0:3] = (0.0, 0.0, height_m if height_m is not None and math.isfinite(height_m) else self._standing)
            quat = np.array([1.0, 0.0, 0.0, 0.0])
            if imu_quat_wxyz is not None and np.all(np.isfinite(imu_quat_wxyz)):
                mujoco.mju_mulQuat(quat, imu_quat_wxyz, self._q_imu_base)  # world <- imu <- base
            d.qpos[3:7] = quat
        d.qpos[self._qadr] = q_motor[self._act]
        mujoco.mj_kinematics(self.model, d)
        return d.xpos[1:].copy(), d.xquat[1:].copy()

    def shapes(self) -> list[Shape]:
        """The collision capsules and spheres of every body (what the safety model checks too)."""
        m = self.model
        out = []
        for g in range(m.ngeom):
            body = int(m.geom_bodyid[g])
            kind = {int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule", int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere"}.get(
                int(m.geom_type[g]))
            if body == 0 or kind is None:
                continue
            size = m.geom_size[g]
            out.append(Shape(self.names[body - 1], kind, float(size[0]), float(size[1]) if kind == "capsule" else 0.0,
                             m.geom_pos[g].copy(), m.geom_quat[g].copy()))
        return out
