"""N MuJoCo instances of the G1 stepped in parallel threads (MuJoCo releases the GIL while it steps).

Each instance has its own MjModel copy, so friction and mass can differ per environment. The drive is
the implicit PD of robot/mujoco_model.py with fixed gains: bias [0, -kp, -kd], ctrl = kp q*, the
damping integrated implicitly (``implicitfast``), torque clipped at the motor's effort limit.
"""

from __future__ import annotations

import copy
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import mujoco
import numpy as np

from gvhc.robot.mujoco_model import SimOptions, build_model
from gvhc.robot.config import RobotConfig


class SimPool:
    """qpos (N, nq), qvel (N, nv), body_pos (N, B, 3), body_quat (N, B, 4) wxyz: the state after the last
    ``step``/``reset``, bodies in ``body_names`` order, fresh (kinematics recomputed after integrating)."""

    def __init__(self, robot: RobotConfig, num_envs: int, physics_dt: float, kp: np.ndarray, kd: np.ndarray,
                 body_names: tuple[str, ...], scene: Path | None, threads: int = 2) -> None:
        model, idx = build_model(robot, SimOptions(dt=physics_dt, pd_model="implicit", scene=scene))
        if not idx.active.all():
            raise ValueError("training drives every joint: the robot config must lock none")
        model.actuator_biasprm[idx.act_id, 1] = -kp
        model.actuator_biasprm[idx.act_id, 2] = -kd
        self.base_model = model
        self.idx = idx
        self.qpos_adr, self.dof_adr, self.act_id = idx.qpos_adr, idx.dof_adr, idx.act_id
        self.body_ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in body_names])
        if (self.body_ids < 0).any():
            raise ValueError(f"bodies {[b for b, i in zip(body_names, self.body_ids) if i < 0]} are not in the model")
        self.world_geoms = np.flatnonzero(model.geom_bodyid == 0)
        # the ground's friction decides every robot contact (MuJoCo takes the higher-priority geom's), so
        # randomising it randomises the contact, whatever terrain geoms a scene brings
        model.geom_priority[self.world_geoms] = np.maximum(model.geom_priority[self.world_geoms], 1)
        self.models = [copy.copy(model) for _ in range(num_envs)]
        self.datas = [mujoco.MjData(m) for m in self.models]
        self.n = num_envs
        self.qpos = np.zeros((num_envs, model.nq))
        self.qvel = np.zeros((num_envs, model.nv))
        self.body_pos = np.zeros((num_envs, len(body_names), 3))
        self.body_quat = np.zeros((num_envs, len(body_names), 4))
        self._ctrl = np.zeros((num_envs, model.nu))
        self.diverged = np.zeros(num_envs, dtype=bool)  # MuJoCo reset the instance during the last step
        self._threads = max(1, threads)
        self._pool = ThreadPoolExecutor(self._threads) if self._threads > 1 else None
        bounds = np.linspace(0, num_envs, self._threads + 1).astype(int)
        self._chunks = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        self._nstep = 1

    # -- randomisation ------------------------------------------------------------------------------------
    def set_friction(self, env: int, mu: float) -> None:
        """Sliding friction of the ground (the floor has contact priority, so its coefficient decides)."""
        self.models[env].geom_friction[self.world_geoms, 0] = mu

    def add_mass(self, env: int, body: str, dm_kg: float) -> None:
        b = mujoco.mj_name2id(self.base_model, mujoco.mjtObj.mjOBJ_BODY, body)
        self.models[env].body_mass[b] = self.base_model.body_mass[b] + dm_kg

    # -- stepping -----------------------------------------------------------------------------------------
    def _read(self, i: int, d: mujoco.MjData) -> None:
        self.qpos[i] = d.qpos
        self.qvel[i] = d.qvel
        self.body_pos[i] = d.xpos[self.body_ids]
        self.body_quat[i] = d.xquat[self.body_ids]

    def _run(self, lo: int, hi: int) -> None:
        models, datas, ctrl, nstep = self.models, self.datas, self._ctrl, self._nstep
        for i in range(lo, hi):
            m, d = models[i], datas[i]
            d.ctrl[:] = ctrl[i]
            for _ in range(nstep):
                mujoco.mj_step(m, d)
            mujoco.mj_kinematics(m, d)  # after mj_step xpos/xquat are one step old
            w = d.warning[mujoco.mjtWarning.mjWARN_BADQACC]
            self.diverged[i] = w.number > 0
            w.number = 0
            self._read(i, d)

    def step(self, q_target: np.ndarray, kp: np.ndarray, nstep: int) -> None:
        """Hold joint targets q_target (N, n) [rad] for nstep physics steps."""
        self._ctrl[:, self.act_id] = kp * q_target
        self._nstep = nstep
        if self._pool is None:
            self._run(0, self.n)
        else:
            for f in [self._pool.submit(self._run, a, b) for a, b in self._chunks]:
                f.result()

    def add_root_velocity(self, env: int, dv_w: np.ndarray) -> None:
        """A push: change the root's world linear velocity by dv_w (3,)."""
        self.datas[env].qvel[0:3] += dv_w

    def reset(self, env: int, qpos: np.ndarray, qvel: np.ndarray, clearance_m: float = 0.002) -> None:
        """Put environment env at (qpos, qvel), lifted until no robot geom is inside the terrain."""
        m, d = self.models[env], self.datas[env]
        mujoco.mj_resetData(m, d)
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        mujoco.mj_forward(m, d)
        worst = 0.0
        if d.ncon:
            g, dist = d.contact.geom[: d.ncon], d.contact.dist[: d.ncon]
            with_world = (m.geom_bodyid[g[:, 0]] == 0) | (m.geom_bodyid[g[:, 1]] == 0)
            if with_world.any():
                worst = min(0.0, float(dist[with_world].min()))
        if worst < 0.0:
            d.qpos[2] += -worst + clearance_m
            mujoco.mj_forward(m, d)
        mujoco.mj_kinematics(m, d)
        self._read(env, d)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
