"""The rigid-body side of the dynamics fit: the robot's MuJoCo model without armature, friction or damping,
its inverse dynamics over measured joint motion on the gantry, and the motor torque it leaves over for
fit.fit_dynamics.

Two gantries (``BaseModel``): "held", the pelvis held still (a gantry that carries the robot rigidly: the joints
carry the limbs' weight); "resting", the pelvis put back at rest in its pose after every physics step and free
within it (the virtual G1's gantry, and the replay's: the limbs fall with the base within a step, so their
weight loads no joint)."""

from __future__ import annotations

from typing import Literal

import mujoco
import numpy as np

BaseModel = Literal["held", "resting"]
BASE_MODELS: tuple[str, ...] = ("held", "resting")

from gvhc.probe.controllers import Recording
from gvhc.robot.config import RobotConfig
from gvhc.robot.mujoco_model import SimOptions, build_model


def step_pairs(rec: Recording, use: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(i, i') index pairs of consecutive robot ticks among the fresh samples in ``use``: the torque the robot
    reports at i' is what it applied over the step from state i (how the G1 and MuJoCo both report it)."""
    idx = np.flatnonzero(use & rec.fresh)
    if idx.size < 2:
        return idx[:0], idx[:0]
    a, b = idx[:-1], idx[1:]
    ok = rec.tick[b] == rec.tick[a] + 1
    return a[ok], b[ok]


class RigidModel:
    """The model's inverse dynamics, base held upright where the robot hangs."""

    def __init__(self, robot: RobotConfig, base: BaseModel = "held") -> None:
        self.base = base
        self.model, self.idx = build_model(robot, SimOptions(floor=False))
        m = self.model
        m.dof_armature[:] = 0.0
        m.dof_frictionloss[:] = 0.0
        m.dof_damping[:] = 0.0
        self.data = mujoco.MjData(m)
        from gvhc.bridges.mujoco_bridge import MujocoBridge

        self.hold = MujocoBridge(robot, SimOptions(floor=False)).data.qpos[:7].copy()
        self.act = self.idx.active

    def torques(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, slot: int) -> tuple[np.ndarray, np.ndarray]:
        """(M,) the torque the rigid model needs at joint ``slot`` for each sample (M, n) of q, dq, ddq, and
        (M,) bool: the model's pose has no contact there (a limb touching another: a force the model does not
        know; such samples are left out of the fit)."""
        m, d, a = self.model, self.data, self.act
        qa, va = self.idx.qpos_adr[a], self.idx.dof_adr[a]
        dof = int(self.idx.dof_adr[slot])
        out = np.empty(q.shape[0])
        free = np.ones(q.shape[0], dtype=bool)
        M = np.zeros((m.nv, m.nv))
        for i in range(q.shape[0]):
            d.qpos[:7] = self.hold
            d.qpos[qa] = q[i, a]
            d.qvel[:] = 0.0
            d.qvel[va] = dq[i, a]
            d.qacc[:] = 0.0
            d.qacc[va] = ddq[i, a]
            if self.base == "held":
                mujoco.mj_inverse(m, d)
                out[i], free[i] = d.qfrc_inverse[dof], d.ncon == 0
                continue
            # resting: no wrench on the base; its acceleration is what the joints' motion and gravity make it
            mujoco.mj_fwdPosition(m, d)
            mujoco.mj_fwdVelocity(m, d)
            mujoco.mj_fullM(m, d, M)
            h = d.qfrc_bias
            a_b = np.linalg.solve(M[:6, :6], -h[:6] - M[:6, 6:] @ d.qacc[6:])
            out[i] = M[dof, :6] @ a_b + M[dof, 6:] @ d.qacc[6:] + h[dof]
            free[i] = d.ncon == 0
        return out, free


def dynamics_samples(rigid: RigidModel, rec: Recording, slot: int, use: np.ndarray, dt: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(residual, ddq, dq, dq_next) at joint ``slot`` over the step pairs in ``use`` without a contact in the
    model's pose; dt: the robot's tick."""
    i, j = step_pairs(rec, use)
    ddq = (rec.dq[j] - rec.dq[i]) / dt
    rigid_tau, free = rigid.torques(rec.q[i], rec.dq[i], ddq, slot)
    i, j, ddq = i[free], j[free], ddq[free]
    return rec.tau[j, slot] - rigid_tau[free], ddq[:, slot], rec.dq[i, slot], rec.dq[j, slot]
