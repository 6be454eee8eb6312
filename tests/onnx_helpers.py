"""Small real ONNX policies for tests: constant ones with the walking policy's config minus its recurrent
tensors, and motion-tracking ones in mjlab's/BeyondMimic's ONNX convention."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import onnx.numpy_helper
import yaml
from onnx import TensorProto, helper

from gvhc.runtime.policy_config import METADATA_KEY
from tests.conftest import POLICY_YAML


def constant_policy(tmp_path: Path, action: np.ndarray, n_obs: int = 47) -> tuple[Path, Path]:
    """(onnx, yaml): a policy taking (1, n_obs) that always outputs `action` (12,)."""
    x = helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, n_obs])
    y = helper.make_tensor_value_info("actions", TensorProto.FLOAT, [1, 12])
    zero = helper.make_tensor("zero", TensorProto.FLOAT, [n_obs, 12], [0.0] * (n_obs * 12))
    bias = helper.make_tensor("bias", TensorProto.FLOAT, [1, 12], np.asarray(action, np.float32).tolist())
    nodes = [helper.make_node("MatMul", ["obs", "zero"], ["z"]), helper.make_node("Add", ["z", "bias"], ["actions"])]
    model = helper.make_model(helper.make_graph(nodes, "const", [x], [y], [zero, bias]),
                              opset_imports=[helper.make_opsetid("", 17)])
    path = tmp_path / f"const{n_obs}.onnx"
    onnx.save(model, str(path))
    cfg = yaml.safe_load(POLICY_YAML.read_text())
    cfg["onnx"]["recurrent"] = []
    cfg_path = tmp_path / f"const{n_obs}.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    return path, cfg_path


MOTION_OBS = ["motion_joint_pos", "motion_joint_vel", "motion_anchor_ori_b", "base_ang_vel", "joint_pos_rel",
              "joint_vel", "last_action"]


def motion_policy(tmp_path: Path, joint_pos: np.ndarray, joint_vel: np.ndarray, body_quat_w: np.ndarray,
                  body_pos_w: np.ndarray | None = None, *, robot: str = "g1_29dof", anchor_body: str = "pelvis",
                  anchor_body_index: int = 0, weight_scale: float = 0.0, seed: int = 0,
                  motion: dict | None = None, observations: list[dict] | None = None,
                  name: str = "motion") -> Path:
    """A motion-tracking ONNX in mjlab's/BeyondMimic's convention, its config in the metadata.

    joint_pos, joint_vel: (T, n) reference for all of the robot's joints, motor order (the policy's joint
    order); body_quat_w: (T, B, 4) wxyz; body_pos_w: (T, B, 3) (default zeros). Inputs obs (1, n_obs),
    time_step (1, 1) float; outputs actions = obs @ W (W random * weight_scale: zero by default) and the
    reference at frame clamp(floor(time_step), 0, T-1). motion: overrides of the config's motion entry (the
    graph keeps the standard tensor names); observations: the config's terms (default MOTION_OBS)."""
    from gvhc.robot.config import load_robot_config

    rb = load_robot_config(robot)
    jp, jv, bq = (np.asarray(a, np.float32) for a in (joint_pos, joint_vel, body_quat_w))
    t_n, n = jp.shape
    n_b = bq.shape[1]
    bp = np.zeros((t_n, n_b, 3), np.float32) if body_pos_w is None else np.asarray(body_pos_w, np.float32)
    obs_terms = observations if observations is not None else [{"name": t} for t in MOTION_OBS]
    dims = {"motion_joint_pos": n, "motion_joint_vel": n, "motion_anchor_ori_b": 6, "base_ang_vel": 3,
            "projected_gravity": 3, "joint_pos_rel": n, "joint_vel": n, "last_action": n}
    n_obs = sum(dims[t["name"]] * t.get("history", 1) for t in obs_terms)
    kp, kd = rb.gain_arrays("stand")
    cfg = {
        "name": name, "joint_names": list(rb.joint_names)[:n], "default_joint_pos": rb.q_default[:n].tolist(),
        "kp": kp[:n].tolist(), "kd": kd[:n].tolist(), "policy_dt": 0.02, "observations": obs_terms,
        "action": {"scale": 0.25},
        "motion": {"anchor_body": anchor_body, "anchor_body_index": anchor_body_index, "n_frames": t_n,
                   **(motion or {})},
    }
    w = (np.random.default_rng(seed).normal(size=(n_obs, n)) * weight_scale).astype(np.float32)

    def const(key: str, a: np.ndarray) -> onnx.TensorProto:
        return onnx.numpy_helper.from_array(np.asarray(a), key)

    inits = [const("W", w), const("lo", np.array(0.0, np.float32)), const("hi", np.array(t_n - 1, np.float32)),
             const("flat", np.array([1], np.int64))]
    nodes = [helper.make_node("MatMul", ["obs", "W"], ["actions"]),
             helper.make_node("Clip", ["time_step", "lo", "hi"], ["ts_c"]),
             helper.make_node("Floor", ["ts_c"], ["ts_f"]),
             helper.make_node("Cast", ["ts_f"], ["ts_i"], to=TensorProto.INT64),
             helper.make_node("Reshape", ["ts_i", "flat"], ["idx"])]  # (1,): Gather keeps the leading 1
    outs = [helper.make_tensor_value_info("actions", TensorProto.FLOAT, [1, n])]
    for out, table in (("joint_pos", jp), ("joint_vel", jv), ("body_pos_w", bp), ("body_quat_w", bq),
                       ("body_lin_vel_w", np.zeros_like(bp)), ("body_ang_vel_w", np.zeros_like(bp))):
        inits.append(const(f"{out}_table", table))
        nodes.append(helper.make_node("Gather", [f"{out}_table", "idx"], [out], axis=0))
        outs.append(helper.make_tensor_value_info(out, TensorProto.FLOAT, [1, *table.shape[1:]]))
    ins = [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, n_obs]),
           helper.make_tensor_value_info("time_step", TensorProto.FLOAT, [1, 1])]
    model = helper.make_model(helper.make_graph(nodes, name, ins, outs, inits),
                              opset_imports=[helper.make_opsetid("", 17)])
    meta = {METADATA_KEY: json.dumps(cfg), "joint_names": ",".join(cfg["joint_names"]),  # + some of mjlab's keys
            "anchor_body_name": anchor_body, "run_path": "test/motion"}
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    path = tmp_path / f"{name}.onnx"
    onnx.save(model, str(path))
    return path
