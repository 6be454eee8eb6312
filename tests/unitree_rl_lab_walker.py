"""A walking unitree_rl_lab-format export for tests: ``params/deploy.yaml`` + ``exported/policy.onnx``.

The policy inside is unitree_rl_gym's G1 walker (``../shared/third_party/unitree_rl_gym/g1_motion.pt``,
BSD-3, an LSTM over a 47-float observation of the 12 leg joints), wrapped on CPU so that its ONNX takes
exactly what the deploy.yaml describes, as unitree_rl_lab's deploy runs it: one input ``obs`` holding every
term's history (Isaac Lab's order: per term, oldest first, terms concatenated), 29 joints in Isaac Lab's
order through ``joint_ids_map``, and one output, the 29-joint action (the 17 non-leg joints 0: held at their
offset, the default pose).

unitree_rl_lab's ONNX is feed-forward (its deploy feeds ``obs`` and reads the first output; no recurrent
state crosses calls), so the LSTM cannot keep its state between steps. The wrapper re-runs it from a zero
state over the observation history instead: every term keeps ``HISTORY`` steps, from which the 47 floats
rl_gym saw at each of those steps are rebuilt exactly (last_action's history holds the action before each).
The LSTM's memory is thus cut to ``HISTORY`` policy steps. Measured (gvhc run --lockstep, 20 s of RUN, mean
forward speed for vx 0.5 / 0.8): 5 steps 0.90 / -, 10 steps 0.69 / falls, 25 steps 0.55 / 0.94, 50 steps
0.55 / 0.89, 100 steps 0.49 / 0.89; the stateful original 0.47 / 0.76. No fall at 25 steps and more.

Term for term (rl_gym's README and deploy_mujoco_g1.yaml): base_ang_vel x0.25, projected_gravity,
velocity_commands x[2, 2, 0.25], joint_pos_rel, joint_vel_rel x0.05, last_action, and unitree_rl_lab's own
``gait_phase`` term (sin, cos of a clock of ``params.period`` = 0.8 s advanced one step_dt per policy step:
rl_gym's phase). The scales are the deploy.yaml's, applied by the runtime; the ONNX only picks the leg
joints and reorders. Gains, default pose and action scale are those of configs/policies/unitree_rl_gym_g1.yaml
(rl_gym's for the legs; the upper body at 0 with that config's stiff hold gains, the rigid upper body it was
trained with). No file of unitree_rl_lab (no licence) is used: only the format.
"""

from __future__ import annotations

import warnings
from collections import deque
from pathlib import Path

import mujoco
import numpy as np
import torch
import yaml
from torch import nn

from gvhc.offline.torchscript_import import RecurrentPolicy, rebuild_recurrent_policy
from gvhc.robot.assets import mjcf_path
from gvhc.robot.config import RobotConfig
from gvhc.runtime.policy_config import load_policy_config
from tests.conftest import POLICY_YAML

HISTORY = 50  # policy steps of every term's history: the wrapped LSTM's memory (1 s)
GAIT_PERIOD = 0.8  # [s] rl_gym's
# deploy.yaml term -> (scale: one value per dimension, or a scalar for every joint); rl_gym's order
TERMS: dict[str, list[float] | float] = {
    "base_ang_vel": [0.25] * 3, "projected_gravity": [1.0] * 3, "velocity_commands": [2.0, 2.0, 0.25],
    "joint_pos_rel": 1.0, "joint_vel_rel": 0.05, "last_action": 1.0, "gait_phase": [1.0, 1.0]}
JOINT_TERMS = ("joint_pos_rel", "joint_vel_rel", "last_action")
# what rl_gym's velocity command reaches (its real-robot stick scale, the project config's command.max)
COMMAND_RANGES = {"lin_vel_x": [-0.8, 0.8], "lin_vel_y": [-0.5, 0.5], "ang_vel_z": [-1.57, 1.57], "heading": None}


def isaac_order(robot: RobotConfig) -> list[int]:
    """Isaac Lab's (PhysX's) joint order: breadth-first over the MJCF body tree from the base; as motor slots."""
    spec = mujoco.MjSpec.from_file(str(mjcf_path(robot.mjcf)))
    spec.compiler.discardvisual = True
    m = spec.compile()
    kids: dict[int, list[int]] = {}
    for b in range(1, m.nbody):
        kids.setdefault(int(m.body_parentid[b]), []).append(b)
    order: list[str] = []
    queue = deque([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.base_body)])
    while queue:
        for k in kids.get(queue.popleft(), []):
            order += [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
                      for j in range(m.body_jntadr[k], m.body_jntadr[k] + m.body_jntnum[k])]
            queue.append(k)
    return [robot.joint_names.index(n) for n in order]


class LabFormatWalker(nn.Module):
    """obs (1, history * sum(dims)) in the deploy.yaml's layout -> actions (1, n_joints), Isaac Lab order."""

    def __init__(self, net: RecurrentPolicy, dims: list[int], legs: list[int], n_joints: int, history: int) -> None:
        super().__init__()
        self.net, self.dims, self.history = net, dims, history
        self.register_buffer("legs", torch.tensor(legs, dtype=torch.long))
        scatter = torch.zeros(len(legs), n_joints)
        scatter[torch.arange(len(legs)), torch.tensor(legs)] = 1.0
        self.register_buffer("scatter", scatter)  # (12, n_joints): the leg actions into their policy slots

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        blocks = torch.split(obs[0], [d * self.history for d in self.dims])
        ang, grav, cmd, q, dq, act, phase = (b.reshape(self.history, d) for b, d in zip(blocks, self.dims))
        seq = torch.cat([ang, grav, cmd, q[:, self.legs], dq[:, self.legs], act[:, self.legs], phase], dim=1)
        out, _ = self.net.memory(seq.unsqueeze(1))  # (history, 1, hidden), from a zero state
        return self.net.actor(out[-1]) @ self.scatter


def deploy_yaml(robot: RobotConfig, *, history: int = HISTORY) -> dict:
    """The deploy.yaml, in unitree_rl_lab's keys, of rl_gym's walker on ``robot`` (29 motors)."""
    gym = load_policy_config(POLICY_YAML)
    if gym.hold is None:
        raise ValueError(f"{POLICY_YAML}: expected a hold section (the upper body's gains)")
    n = robot.n
    q0, kp, kd = np.zeros(n), np.zeros(n), np.zeros(n)
    for names, q, p, d in ((gym.joint_names, gym.default_joint_pos, gym.kp, gym.kd),
                           (gym.hold.joint_names, gym.hold.q, gym.hold.kp, gym.hold.kd)):
        slots = [robot.joint_names.index(j) for j in names]
        q0[slots], kp[slots], kd[slots] = q, p, d
    missing = [robot.joint_names[i] for i in np.flatnonzero(kp == 0)]
    if missing:
        raise ValueError(f"{POLICY_YAML}: no gains for {missing}")
    ids = isaac_order(robot)
    default = [float(q0[i]) for i in ids]
    if isinstance(gym.action.scale, list):
        raise ValueError(f"{POLICY_YAML}: expected one action scale, got {gym.action.scale}")
    scale = float(gym.action.scale)

    def term(name: str, s: list[float] | float) -> dict:
        t: dict = {"params": {}, "clip": None, "scale": s if isinstance(s, list) else [s] * n,
                   "history_length": history}
        if name == "velocity_commands":
            t["params"] = {"command_name": "base_velocity"}
        if name == "gait_phase":
            t["params"] = {"period": GAIT_PERIOD}
        return t

    return {
        "joint_ids_map": ids, "step_dt": gym.policy_dt, "stiffness": kp.tolist(), "damping": kd.tolist(),
        "default_joint_pos": default,
        "commands": {"base_velocity": {"ranges": COMMAND_RANGES}},
        "actions": {"JointPositionAction": {"clip": None, "joint_names": [".*"], "scale": [scale] * n,
                                            "offset": default, "joint_ids": None}},
        "observations": {name: term(name, s) for name, s in TERMS.items()},
    }


def write_walker_export(d: Path, robot: RobotConfig, pt_path: Path, *, history: int = HISTORY) -> Path:
    """d/params/deploy.yaml and d/exported/policy.onnx (unitree_rl_lab's layout) of rl_gym's walker."""
    data = deploy_yaml(robot, history=history)
    ids = data["joint_ids_map"]
    gym = load_policy_config(POLICY_YAML)
    legs = [ids.index(robot.joint_names.index(j)) for j in gym.joint_names]  # rl_gym joint -> policy slot
    dims = [len(t["scale"]) for t in data["observations"].values()]
    net = rebuild_recurrent_policy(pt_path)
    if net.memory.input_size != sum(dims) - 3 * (robot.n - len(legs)):
        raise ValueError(f"{pt_path}: the LSTM takes {net.memory.input_size} floats, the terms give "
                         f"{sum(dims) - 3 * (robot.n - len(legs))} for the legs")
    walker = LabFormatWalker(net, dims, legs, robot.n, history).eval()
    (d / "params").mkdir(parents=True, exist_ok=True)
    (d / "params" / "deploy.yaml").write_text(yaml.safe_dump(data, default_flow_style=None, sort_keys=False))
    (d / "exported").mkdir(exist_ok=True)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporter's own deprecation and batch-size notes
        torch.onnx.export(walker, (torch.zeros(1, sum(dims) * history),), str(d / "exported" / "policy.onnx"),
                          dynamo=False, opset_version=17, input_names=["obs"], output_names=["actions"])
    return d
