"""`gvhc export CHECKPOINT --out policy.onnx`: one ONNX file with everything the runtime needs.

The graph follows mjlab's tracking convention: inputs ``obs`` (1, n_obs) and ``time_step`` (1, 1); outputs
``actions`` and the reference at frame clamp(time_step, 0, T-1): ``joint_pos``, ``joint_vel`` (1, n),
``body_pos_w``, ``body_quat_w``, ``body_lin_vel_w``, ``body_ang_vel_w`` (1, B, .). The observation
normaliser is inside the graph. Metadata: ``gvhc_policy_config`` (the PolicyConfig JSON `gvhc run` reads)
and mjlab's keys (joint_names, joint_stiffness, joint_damping, default_joint_pos, action_scale,
observation_names, command_names, anchor_body_name, body_names) plus observation_history_lengths,
decimation and reference_sha256 — numbers at full float64 precision (repr), not rounded.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import torch
from rsl_rl.models import MLPModel
from tensordict import TensorDict

from gvhc.runtime.errors import GvhcError
from gvhc.runtime.policy_config import PolicyConfig

REFERENCE_OUTPUTS = ("joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w")
# our observation terms under mjlab's names (mjlab's "command" is the reference's joint_pos and joint_vel)
MJLAB_OBS_NAMES = {"motion_joint_pos": "command", "motion_joint_vel": None, "motion_anchor_ori_b": "motion_anchor_ori_b",
                   "base_ang_vel": "base_ang_vel", "joint_pos_rel": "joint_pos", "joint_vel": "joint_vel",
                   "last_action": "actions", "projected_gravity": "projected_gravity"}


class ExportError(GvhcError, ValueError):
    """A checkpoint that cannot be exported (not a gvhc tracking checkpoint)."""


class _TrackingGraph(torch.nn.Module):
    def __init__(self, actor: torch.nn.Module, reference: dict[str, np.ndarray]) -> None:
        super().__init__()
        self.actor = actor
        for k in REFERENCE_OUTPUTS:
            self.register_buffer(k, torch.as_tensor(np.asarray(reference[k]), dtype=torch.float32))
        self.last = int(np.asarray(reference["joint_pos"]).shape[0]) - 1

    def forward(self, obs: torch.Tensor, time_step: torch.Tensor):
        i = torch.clamp(time_step, 0, self.last).long().squeeze(-1)  # (1,)
        return (self.actor(obs), self.joint_pos[i], self.joint_vel[i], self.body_pos_w[i], self.body_quat_w[i],
                self.body_lin_vel_w[i], self.body_ang_vel_w[i])


def _csv(values) -> str:
    def one(v) -> str:
        if isinstance(v, (bool, int, np.integer)):
            return str(int(v))
        return repr(float(v)) if isinstance(v, (float, np.floating)) else str(v)

    return ",".join(one(v) for v in values)


def load_checkpoint(path: Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ExportError(f"{path}: no such checkpoint")
    try:
        ck = torch.load(path, weights_only=False, map_location="cpu")
    except Exception as e:  # torch raises pickle/zip errors of many kinds
        raise ExportError(f"{path}: not a torch checkpoint ({type(e).__name__}: {str(e)[:200]})") from None
    infos = ck.get("infos") if isinstance(ck, dict) else None
    if not infos or infos.get("format") != "gvhc-tracking-checkpoint/1" or "actor_state_dict" not in ck:
        raise ExportError(f"{path}: not a gvhc tracking checkpoint (written by gvhc train)")
    return ck


def actor_from_checkpoint(ck: dict) -> MLPModel:
    infos = ck["infos"]
    dims = infos["obs_dims"]
    obs = TensorDict({g: torch.zeros(1, d) for g, d in dims.items()}, batch_size=[1])
    cfg = dict(infos["rsl_rl"]["actor"])
    cfg.pop("class_name")
    n_action = len(infos["reference"]["joint_names"])
    actor = MLPModel(obs, {"actor": ["actor"], "critic": ["critic"]}, "actor", n_action, **cfg)
    actor.load_state_dict(ck["actor_state_dict"])
    actor.eval()
    return actor


def export_policy(checkpoint: Path, out: Path) -> Path:
    ck = load_checkpoint(checkpoint)
    infos = ck["infos"]
    pcfg = PolicyConfig.model_validate(json.loads(infos["policy_config"]))
    ref = infos["reference"]
    actor = actor_from_checkpoint(ck)
    graph = _TrackingGraph(actor.as_onnx(verbose=False), ref).eval()
    n_obs = infos["obs_dims"]["actor"]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    args = (torch.zeros(1, n_obs), torch.zeros(1, 1))
    with torch.no_grad():
        # the TorchScript-based exporter: one self-contained file (the dynamo one writes weights beside it)
        torch.onnx.export(graph, args, str(out), input_names=["obs", "time_step"],
                          output_names=["actions", *REFERENCE_OUTPUTS], opset_version=17, dynamo=False)
    model = onnx.load(str(out))
    tc = infos["train_config"]
    names = [MJLAB_OBS_NAMES.get(t.name, t.name) for t in pcfg.observations]
    meta = {
        "gvhc_policy_config": pcfg.to_json(),
        "run_path": str(Path(checkpoint).resolve()),
        "joint_names": _csv(pcfg.joint_names),
        "joint_stiffness": _csv(pcfg.kp),
        "joint_damping": _csv(pcfg.kd),
        "default_joint_pos": _csv(pcfg.default_joint_pos),
        "action_scale": _csv(pcfg.action.scale if isinstance(pcfg.action.scale, list) else [pcfg.action.scale]),
        "command_names": "motion",
        "observation_names": _csv([n for n in names if n is not None]),
        "observation_history_lengths": _csv([t.history for t, n in zip(pcfg.observations, names) if n is not None]),
        "anchor_body_name": pcfg.motion.anchor_body if pcfg.motion else "",
        "body_names": _csv(ref["body_names"]),
        "decimation": str(tc["decimation"]),
        "physics_dt": repr(float(tc["physics_dt"])),
        "policy_dt": repr(float(pcfg.policy_dt)),
        "reference_sha256": ref["sha256"],
        "reference_frames": str(len(ref["joint_pos"])),
        "pd_model": "implicit",
    }
    del model.metadata_props[:]
    for k, v in meta.items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.checker.check_model(model)
    onnx.save(model, str(out), save_as_external_data=False)
    return out
