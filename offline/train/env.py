"""The tracking environment: N G1s in MuJoCo following one reference, behind rsl-rl's VecEnv.

Per policy step (``step``): the action (delayed one step in some environments) becomes joint targets
default + scale * action, held for ``decimation`` physics steps; then rewards, terminations, resets and
the next observations. The actor's observation is laid out by the same PolicyConfig the export writes
into the ONNX and the runtime reads, from the same term functions (gvhc_runtime/observations.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from gvhc.runtime.observations import anchor_ori_b, assemble
from gvhc.runtime.spatial import quat_conj, quat_mul, quat_to_matrix, yaw_rotate
from gvhc.runtime.policy_config import PolicyConfig
from gvhc.robot.config import load_robot_config
from gvhc.offline.train.config import TrainConfig
from gvhc.offline.train.gains import tracking_drive
from gvhc.offline.reference import Reference
from gvhc.offline.train.motion import file_sha256, load_motion
from gvhc.offline.train.policy_spec import policy_config_for
from gvhc.offline.train.sim_pool import SimPool
from gvhc.offline.train.tracking import Frame, privileged, rewards, terminated


def angular_velocity_fd(q_prev: np.ndarray, q_now: np.ndarray, dt: float) -> np.ndarray:
    """(..., 3) world angular velocity [rad/s] taking q_prev to q_now (wxyz) in dt."""
    d = quat_mul(q_now, quat_conj(q_prev))
    d = np.where(d[..., :1] < 0, -d, d)
    v = d[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, d[..., :1])
    return np.where(s > 1e-12, v / np.maximum(s, 1e-12) * angle, 2.0 * v) / dt


class TrackingEnv(VecEnv):
    def __init__(self, reference: Path, cfg: TrainConfig = TrainConfig(), scene: Path | None = None,
                 device: str = "cpu") -> None:
        self.train_cfg = cfg
        self.cfg = {"train": cfg.to_json()}
        self.device = device
        self.robot = robot = load_robot_config(cfg.robot)
        self.kp, self.kd, self.action_scale = tracking_drive(robot, cfg.natural_freq_hz, cfg.damping_ratio,
                                                             cfg.action_scale_factor, cfg.gains)
        self.default_q = robot.q_default.copy()
        self.motion: Reference = load_motion(reference, robot.joint_names, cfg.tracked_bodies, cfg.anchor_body,
                                             1.0 / cfg.policy_dt)
        self.anchor = cfg.tracked_bodies.index(cfg.anchor_body)  # index into the motion's body_names
        self.motion_sha256 = file_sha256(reference)
        if cfg.tracked_bodies[0] != robot.base_body:
            raise ValueError(f"the first tracked body must be the base body {robot.base_body!r} (the root)")
        self.policy_config: PolicyConfig = policy_config_for(robot, cfg, self.motion, self.kp, self.kd,
                                                             self.action_scale)
        self.reference_path, self.scene_path = Path(reference), scene
        n, N = robot.n, cfg.num_envs
        self.num_envs, self.num_actions = N, n
        self.pool = SimPool(robot, N, cfg.physics_dt, self.kp, self.kd, cfg.tracked_bodies, scene, cfg.threads)
        self.ee = np.array([cfg.tracked_bodies.index(b) for b in cfg.end_effectors])
        T = self.motion.n_frames
        self.max_episode_length = int(min(round(cfg.episode_s / cfg.policy_dt), T - 1))
        self.episode_length_buf = torch.zeros(N, dtype=torch.long)
        self.rng = np.random.default_rng(cfg.seed)
        torch.manual_seed(cfg.seed)
        mid = 0.5 * (robot.q_lower + robot.q_upper)
        half = 0.5 * (robot.q_upper - robot.q_lower) * cfg.rewards.soft_limit_factor
        self.q_soft_lo, self.q_soft_hi = mid - half, mid + half
        self.frame = np.zeros(N, dtype=np.int64)
        self.action = np.zeros((N, n))
        self.last_action = np.zeros((N, n))
        self.delayed = np.zeros(N, dtype=bool)
        self.next_push = np.zeros(N, dtype=np.int64)
        self.prev_pos = np.zeros_like(self.pool.body_pos)
        self.prev_quat = np.zeros_like(self.pool.body_quat)
        self.lin_vel = np.zeros_like(self.pool.body_pos)
        self.ang_vel = np.zeros_like(self.pool.body_pos)
        self._randomize_models()
        self._reset(np.arange(N))
        self._obs = self._observations()

    # -- episodes -----------------------------------------------------------------------------------------
    def _randomize_models(self) -> None:
        r = self.train_cfg.randomization
        for i in range(self.num_envs):
            self.pool.set_friction(i, self.rng.uniform(*r.friction))
            self.pool.add_mass(i, "torso_link", self.rng.uniform(*r.added_mass_kg))

    def _push_interval(self, k: int) -> np.ndarray:
        lo, hi = self.train_cfg.randomization.push_interval_s
        return np.round(self.rng.uniform(lo, hi, k) / self.train_cfg.policy_dt).astype(np.int64)

    def _reset(self, envs: np.ndarray) -> None:
        if len(envs) == 0:
            return
        m, r, rng, k = self.motion, self.train_cfg.randomization, self.rng, len(envs)
        frames = rng.integers(0, m.n_frames - 1, k)
        self.frame[envs] = frames
        root_pos = m.body_pos_w[frames, 0].copy()
        root_pos[:, :2] += rng.uniform(-r.start_pos_m, r.start_pos_m, (k, 2))
        dyaw = rng.uniform(-r.start_yaw_rad, r.start_yaw_rad, k)
        root_quat = yaw_rotate(m.body_quat_w[frames, 0], dyaw)
        q = m.joint_pos[frames] + rng.uniform(-r.start_joint_rad, r.start_joint_rad, (k, self.num_actions))
        q = np.clip(q, self.robot.q_lower, self.robot.q_upper)
        # the whole motion turned by dyaw: the body-axes rate is the reference's, the world velocity turns
        R_ref = quat_to_matrix(m.body_quat_w[frames, 0])
        ang_b = np.einsum("nji,nj->ni", R_ref, m.body_ang_vel_w[frames, 0])  # free joint: rate in body axes
        v = m.body_lin_vel_w[frames, 0]
        c, s_ = np.cos(dyaw), np.sin(dyaw)
        lin_w = np.stack([c * v[:, 0] - s_ * v[:, 1], s_ * v[:, 0] + c * v[:, 1], v[:, 2]], axis=-1)
        p = self.pool
        for j, e in enumerate(envs):
            qpos = np.zeros(p.base_model.nq)
            qvel = np.zeros(p.base_model.nv)
            qpos[0:3], qpos[3:7] = root_pos[j], root_quat[j]
            qpos[p.qpos_adr] = q[j]
            qvel[0:3], qvel[3:6] = lin_w[j], ang_b[j]
            qvel[p.dof_adr] = m.joint_vel[frames[j]]
            p.reset(int(e), qpos, qvel)
        self.action[envs] = 0.0
        self.last_action[envs] = 0.0
        self.delayed[envs] = rng.random(k) < r.action_delay_prob
        self.next_push[envs] = self._push_interval(k)
        self.episode_length_buf[torch.as_tensor(envs)] = 0
        self.prev_pos[envs] = p.body_pos[envs]
        self.prev_quat[envs] = p.body_quat[envs]
        self.lin_vel[envs] = m.body_lin_vel_w[frames]
        self.ang_vel[envs] = m.body_ang_vel_w[frames]

    # -- frames -------------------------------------------------------------------------------------------
    def reference_frame(self) -> Frame:
        m, f = self.motion, self.frame
        return Frame(m.body_pos_w[f], m.body_quat_w[f], m.body_lin_vel_w[f], m.body_ang_vel_w[f])

    def robot_frame(self) -> Frame:
        return Frame(self.pool.body_pos, self.pool.body_quat, self.lin_vel, self.ang_vel)

    # -- observations -------------------------------------------------------------------------------------
    def actor_terms(self, noise: bool = True) -> dict[str, np.ndarray]:
        """Each actor observation term (N, dim), before clip and scale, by PolicyConfig term name."""
        p, m, f, r = self.pool, self.motion, self.frame, self.train_cfg.randomization
        N, n = self.num_envs, self.num_actions
        u = (lambda a, shape: self.rng.uniform(-a, a, shape)) if noise else (lambda a, shape: 0.0)
        return {
            "motion_joint_pos": m.joint_pos[f],
            "motion_joint_vel": m.joint_vel[f],
            "motion_anchor_ori_b": anchor_ori_b(p.qpos[:, 3:7], m.body_quat_w[f, self.anchor]) + u(r.noise_anchor_ori, (N, 6)),
            "base_ang_vel": p.qvel[:, 3:6] + u(r.noise_ang_vel, (N, 3)),
            "joint_pos_rel": p.qpos[:, p.qpos_adr] - self.default_q + u(r.noise_joint_pos, (N, n)),
            "joint_vel": p.qvel[:, p.dof_adr] + u(r.noise_joint_vel, (N, n)),
            "last_action": self.action,
        }

    def _layout(self, terms: dict[str, np.ndarray]) -> np.ndarray:
        return assemble(self.policy_config, terms, self.num_actions)

    def _observations(self) -> TensorDict:
        actor = self._layout(self.actor_terms(noise=True))
        clean = self._layout(self.actor_terms(noise=False))
        R = quat_to_matrix(self.pool.qpos[:, 3:7])
        lin_b = np.einsum("nji,nj->ni", R, self.pool.qvel[:, 0:3])
        priv = privileged(self.reference_frame(), self.robot_frame(), self.anchor, lin_b)
        f32 = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
        return TensorDict({"actor": f32(actor), "critic": f32(np.concatenate([clean, priv], axis=-1))},
                          batch_size=[self.num_envs])

    def get_observations(self) -> TensorDict:
        return self._obs

    # -- stepping -----------------------------------------------------------------------------------------
    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        cfg = self.train_cfg
        a = actions.detach().cpu().numpy().astype(np.float64)
        applied = np.where(self.delayed[:, None], self.action, a)
        self.last_action, self.action = self.action, a
        pushed = np.flatnonzero(self.episode_length_buf.numpy() >= self.next_push)
        if len(pushed) and cfg.randomization.push_velocity_m_s > 0:
            v = cfg.randomization.push_velocity_m_s
            for e in pushed:
                self.pool.add_root_velocity(int(e), np.array([*self.rng.uniform(-v, v, 2), 0.0]))
            self.next_push[pushed] += self._push_interval(len(pushed))
        self.prev_pos[:] = self.pool.body_pos
        self.prev_quat[:] = self.pool.body_quat
        self.pool.step(self.default_q + self.action_scale * applied, self.kp, cfg.decimation)
        dt = cfg.policy_dt
        self.lin_vel = (self.pool.body_pos - self.prev_pos) / dt
        self.ang_vel = angular_velocity_fd(self.prev_quat, self.pool.body_quat, dt)
        self.frame += 1
        self.episode_length_buf += 1
        ref, rob = self.reference_frame(), self.robot_frame()
        q = self.pool.qpos[:, self.pool.qpos_adr]
        terms = rewards(ref, rob, self.anchor, self.action, self.last_action, q, self.q_soft_lo,
                        self.q_soft_hi, cfg.rewards)
        reward = sum(terms.values()) * dt  # Isaac Lab's manager-based convention: weights are per second
        # MuJoCo resets a diverged simulation itself (finite, but teleported): its warning counts too
        finite = (np.isfinite(self.pool.qpos).all(axis=1) & np.isfinite(self.pool.qvel).all(axis=1)
                  & ~self.pool.diverged)
        term = terminated(ref, rob, self.anchor, self.ee, cfg.terminations) | ~finite
        reward = np.where(finite, reward, 0.0)
        timeout = (self.frame >= self.motion.n_frames - 1) | (self.episode_length_buf.numpy() >= self.max_episode_length)
        done = term | timeout
        err_anchor = np.linalg.norm(ref.body_pos[:, self.anchor] - rob.body_pos[:, self.anchor], axis=-1)
        err_joint = np.abs(q - self.motion.joint_pos[self.frame]).mean(axis=-1)
        log = {f"/reward/{k}": float(v.mean()) for k, v in terms.items()}
        log.update({"/metrics/anchor_pos_error_m": float(err_anchor.mean()),
                    "/metrics/joint_error_rad": float(err_joint.mean()),
                    "/metrics/terminated": float(term.mean())})
        self._reset(np.flatnonzero(done))
        self._obs = self._observations()
        extras = {"time_outs": torch.as_tensor(timeout & ~term), "log": log}
        return (self._obs, torch.as_tensor(reward, dtype=torch.float32), torch.as_tensor(done, dtype=torch.long),
                extras)

    def close(self) -> None:
        self.pool.close()
