"""The reference for `gvhc run`'s overhead: a bare loop in the style of unitree_rl_gym's MuJoCo deploy script.

Physics and PD every step, the policy every 10th step, nothing else: no smoothing, no checks, no log.
Same model (the project's G1 build), same policy, same rates.
"""

from __future__ import annotations

import time
from pathlib import Path

import mujoco
import numpy as np
import onnxruntime as ort

from gvhc.robot.mujoco_model import SimOptions, build_model, standing_height
from gvhc.robot.config import load_robot_config


def bare_walk(policy_path: Path, seconds: float = 20.0) -> dict:
    cfg = load_robot_config("g1_29dof")
    model, idx = build_model(cfg, SimOptions())
    data = mujoco.MjData(model)
    qa, va, aid = idx.qpos_adr, idx.dof_adr, idx.act_id
    default = np.zeros(29)
    default[:12] = [-0.1, 0.0, 0.0, 0.3, -0.2, 0.0] * 2
    data.qpos[3] = 1.0
    data.qpos[qa] = default
    data.qpos[2] = standing_height(model, idx, default, cfg.foot_bodies)
    kp = np.array([100, 100, 100, 150, 40, 40] * 2 + [300] * 3 + [500, 500, 250, 250, 100, 100, 100] * 2, float)
    kd = np.array([2, 2, 2, 4, 2, 2] * 2 + [3] * 3 + [6, 6, 6, 6, 3, 3, 3] * 2, float)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(policy_path), so, providers=["CPUExecutionProvider"])
    h = np.zeros((1, 1, 64), np.float32)
    c = np.zeros((1, 1, 64), np.float32)
    action = np.zeros(12)
    target = default.copy()
    cmd = np.array([0.5, 0.0, 0.0])
    effort = cfg.effort_limit
    steps = int(round(seconds / model.opt.timestep))
    t0 = time.perf_counter()
    for counter in range(1, steps + 1):
        tau = kp * (target - data.qpos[qa]) - kd * data.qvel[va]
        data.ctrl[aid] = np.clip(tau, -effort, effort)
        mujoco.mj_step(model, data)
        if counter % 10 == 0:
            w, x, y, z = data.qpos[3:7]
            g = np.array([2 * (-z * x + w * y), -2 * (z * y + w * x), 1 - 2 * (w * w + z * z)])
            phase = (counter * 0.002) % 0.8 / 0.8
            obs = np.concatenate([data.qvel[3:6] * 0.25, g, cmd * [2.0, 2.0, 0.25], data.qpos[qa][:12] - default[:12],
                                  data.qvel[va][:12] * 0.05, action,
                                  [np.sin(2 * np.pi * phase), np.cos(2 * np.pi * phase)]]).astype(np.float32)[None]
            a, h, c = sess.run(None, {"obs": obs, "h_in": h, "c_in": c})
            action = a[0].astype(np.float64)
            target[:12] = action * 0.25 + default[:12]
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "real_time_factor": seconds / wall, "base_z": float(data.qpos[2])}
