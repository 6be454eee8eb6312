"""A holosoma-format locomotion ONNX for tests: a small torch MLP exported here on CPU, with metadata in the
format holosoma's exporter writes (every value JSON text: dof_names, kp, kd, command_ranges,
experiment_config; see gvhc/runtime/holosoma_metadata.py for the files it was read from), and holosoma_inference's
InferenceConfig written out (``inference_config``: what ``--policy-config`` takes beside a shipped-style ONNX, whose
metadata has no experiment_config; gvhc/runtime/holosoma_inference_config.py). The numbers are this project's own
(the G1 config's pose and gains), not holosoma's; no holosoma file is used."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch

# this fixture's observation terms (name -> (func, scale, dim)); holosoma concatenates them sorted by name
LOCO_TERMS = {
    "base_ang_vel": ("base_ang_vel", 0.3, 3),
    "projected_gravity": ("projected_gravity", 1.0, 3),
    "command_lin_vel": ("command_lin_vel", 1.0, 2),
    "command_ang_vel": ("command_ang_vel", 1.0, 1),
    "dof_pos": ("dof_pos", 1.0, 29),
    "dof_vel": ("dof_vel", 0.06, 29),
    "actions": ("actions", 1.0, 29),
    "sin_phase": ("sin_phase", 1.0, 2),
    "cos_phase": ("cos_phase", 1.0, 2),
}
TERM_MODULE = "holosoma.managers.observation.terms.locomotion"
GAIT_PERIOD = 0.8
ACTION_SCALE = 0.3


def experiment_config(robot, *, terms=LOCO_TERMS, history: int = 1, fps: int = 200, decimation: int = 4,
                      clip_observations: float = 50.0) -> dict:
    """The parts of holosoma's ExperimentConfig (as to_serializable_dict writes it) the reader takes."""
    kp, kd = robot.gain_arrays("stand")
    names = list(robot.joint_names)
    return {
        "robot": {
            "dof_names": names,
            "init_state": {"default_joint_angles": {j: float(q) for j, q in zip(names, robot.q_default)}},
            "control": {"control_type": "P", "stiffness": {j: float(k) for j, k in zip(names, kp)},
                        "damping": {j: float(d) for j, d in zip(names, kd)}, "action_scale": ACTION_SCALE,
                        "action_clip_value": 20.0, "clip_actions": True, "clip_torques": True,
                        "action_scales_by_effort_limit_over_p_gain": False},
            "dof_effort_limit_list": robot.effort_limit.tolist(),
            "asset": {"robot_type": "g1_29dof"},
        },
        "simulator": {"config": {"sim": {"fps": fps, "control_decimation": decimation, "substeps": 1}}},
        "observation": {
            "groups": {"actor_obs": {"concatenate": True, "enable_noise": False, "history_length": history,
                                     "terms": {name: {"func": f"{TERM_MODULE}:{func}", "params": {}, "scale": scale,
                                                      "noise": 0.0, "clip": None}
                                               for name, (func, scale, _) in terms.items()}}},
            "clip_observations": clip_observations,
        },
        "action": {"terms": {"joint_control": {
            "func": "holosoma.managers.action.terms.joint_control:JointPositionActionTerm", "params": {},
            "scale": 1.0, "clip": None}}},
        "command": {"setup_terms": {"locomotion_gait": {
            "func": "holosoma.managers.command.terms.locomotion:LocomotionGait",
            "params": {"gait_period": GAIT_PERIOD, "gait_period_randomization_width": 0.0}}}},
    }


def obs_width(terms=LOCO_TERMS, history: int = 1) -> int:
    return sum(dim for _, _, dim in terms.values()) * history


class _Actor(torch.nn.Module):
    def __init__(self, n_obs: int, n_act: int, weight: float, seed: int) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.net = torch.nn.Sequential(torch.nn.Linear(n_obs, 32), torch.nn.ELU(), torch.nn.Linear(32, n_act))
        with torch.no_grad():
            for p in self.net.parameters():
                p.copy_(torch.randn(p.shape, generator=g) * weight)

    def forward(self, actor_obs: torch.Tensor) -> torch.Tensor:
        return self.net(actor_obs)


def write_holosoma_onnx(path: Path, robot, *, weight: float = 0.0, seed: int = 0, history: int = 1,
                        meta_overrides: dict | None = None, drop: tuple[str, ...] = (), **ec_kw) -> Path:
    """path: an ONNX (input actor_obs (1, n), output action (1, 29)) with holosoma's metadata.

    weight: the MLP's parameters are N(0, 1) * weight (0: the policy outputs zeros, holding the default pose).
    meta_overrides: metadata key -> raw text replacing the JSON value; drop: keys left out."""
    terms = ec_kw.pop("terms", LOCO_TERMS)
    n_obs = obs_width(terms, history)
    actor = _Actor(n_obs, robot.n, weight, seed).eval()
    with warnings.catch_warnings():  # the TorchScript exporter, as holosoma's own export uses it (dynamo=False)
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(actor, (torch.zeros(1, n_obs),), str(path), input_names=["actor_obs"],
                          output_names=["action"], opset_version=17, dynamo=False)
    kp, kd = robot.gain_arrays("stand")
    meta = {
        "dof_names": list(robot.joint_names),
        "kp": kp.tolist(),
        "kd": kd.tolist(),
        "command_ranges": {"lin_vel_x": [-0.6, 0.9], "lin_vel_y": [-0.4, 0.4], "ang_vel_yaw": [-0.7, 0.7],
                           "heading": [-3.14, 3.14]},
        "robot_urdf_path": "g1_29dof.urdf",
        "experiment_config": experiment_config(robot, terms=terms, history=history, **ec_kw),
        "iteration": 7,
    }
    model = onnx.load(str(path))
    for k, v in meta.items():
        if k in drop:
            continue
        entry = model.metadata_props.add()
        entry.key = k
        entry.value = (meta_overrides or {}).get(k, json.dumps(v))
    onnx.save(model, str(path))
    return path


def ort_action(path: Path, obs: np.ndarray) -> np.ndarray:
    """The exported graph run by onnxruntime directly (what holosoma_inference does)."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return sess.run(["action"], {"actor_obs": obs.reshape(1, -1).astype(np.float32)})[0][0]


INFERENCE_RATE = 50.0  # this fixture's task.rl_rate [Hz]


def inference_config(robot, *, terms=LOCO_TERMS, history: int = 1, gains: bool = False) -> dict:
    """holosoma_inference's InferenceConfig (robot, observation, task) as ``dataclasses.asdict`` writes it, with
    this project's numbers; fields the reader ignores are there as a full dump has them. gains: set
    robot.motor_kp/kd (holosoma_inference's override of the metadata's) to 1.5 x the stand gains."""
    names = list(robot.joint_names)
    kp, kd = robot.gain_arrays("stand")
    n = len(names)
    return {
        "robot": {
            "robot_type": "g1_29dof", "robot": "g1", "default_dof_angles": [float(q) for q in robot.q_default],
            "default_motor_angles": [float(q) for q in robot.q_default], "motor2joint": list(range(n)),
            "joint2motor": list(range(n)), "dof_names": names, "dof_names_upper_body": names[15:],
            "dof_names_lower_body": names[:15], "motor_kp": (1.5 * kp).tolist() if gains else None,
            "motor_kd": (1.5 * kd).tolist() if gains else None, "stiff_startup_pos": None, "sdk_type": "unitree",
            "motor_type": "serial", "message_type": "HG", "num_motors": n, "num_joints": n,
            "torso_link_name": "torso_link", "unitree_legged_const": {"LOWLEVEL": 255}, "use_sensor": False,
        },
        "observation": {
            "obs_dict": {"actor_obs": list(terms), "critic_obs": list(terms) + ["base_lin_vel"]},
            "obs_dims": {name: dim for name, (_, _, dim) in terms.items()} | {"base_lin_vel": 3},
            "obs_scales": {name: scale for name, (_, scale, _) in terms.items()} | {"base_lin_vel": 1.5},
            "history_length_dict": {"actor_obs": history, "critic_obs": 1},
        },
        "task": {"model_path": "", "rl_rate": INFERENCE_RATE, "policy_action_scale": ACTION_SCALE, "use_phase": True,
                 "gait_period": GAIT_PERIOD, "domain_id": 0, "interface": "lo", "use_joystick": False},
    }


def write_shipped_style(dir: Path, robot, *, weight: float = 0.0, history: int = 1, config_edit=None,
                        suffix: str = ".json") -> tuple[Path, Path]:
    """(ONNX, config): an ONNX with the metadata holosoma_inference's shipped models carry (dof_names, kp, kd,
    command_ranges; no experiment_config) and its InferenceConfig as JSON (suffix ".json") or YAML;
    config_edit(dict) changes the config in place first."""
    import yaml

    dir.mkdir(parents=True, exist_ok=True)
    onnx_path = write_holosoma_onnx(dir / "loco_shipped.onnx", robot, weight=weight, history=history,
                                    drop=("experiment_config", "robot_urdf_path", "iteration"))
    cfg = inference_config(robot, history=history)
    if config_edit is not None:
        config_edit(cfg)
    path = dir / f"g1_29dof_loco{suffix}"
    path.write_text(json.dumps(cfg, indent=1) if suffix == ".json" else yaml.safe_dump(cfg, sort_keys=False))
    return onnx_path, path


def reference_obs(states, commands, actions, default, *, history: int, clip: float | None = None) -> list[np.ndarray]:
    """holosoma's actor_obs for each step at 50 Hz, written from its documented processing (not the runtime's
    code): each term scaled, then clipped to +-clip (the export's training side; holosoma_inference, clip None,
    never clips)."""
    step = 2 * math.pi * 0.02 / GAIT_PERIOD
    phase, still = np.array([0.0, math.pi]), False
    buffers: dict[str, list[np.ndarray]] = {name: [] for name in LOCO_TERMS}
    out = []
    for s, cmd, last in zip(states, commands, actions):
        phase = np.fmod(phase + step + math.pi, 2 * math.pi) - math.pi
        if np.linalg.norm(cmd[:2]) < 0.01 and abs(cmd[2]) < 0.01:
            phase, still = np.full(2, math.pi), True
        elif still:
            phase, still = np.array([0.0, math.pi]), False
        w, x, y, z = s.quat_wxyz
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        raw = {"base_ang_vel": s.gyro, "projected_gravity": rot.T @ np.array([0.0, 0.0, -1.0]),
               "command_lin_vel": cmd[:2], "command_ang_vel": cmd[2:3], "dof_pos": s.q - default, "dof_vel": s.dq,
               "actions": last, "sin_phase": np.sin(phase), "cos_phase": np.cos(phase)}
        parts = []
        for name in sorted(LOCO_TERMS):
            buf = buffers[name]
            scaled = raw[name] * LOCO_TERMS[name][1]
            buf.append(scaled if clip is None else np.clip(scaled, -clip, clip))
            del buf[:-history]
            pad = [np.zeros_like(buf[0])] * (history - len(buf))
            parts.append(np.concatenate(pad + buf))
        out.append(np.concatenate(parts))
    return out
