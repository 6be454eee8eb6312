"""unitree_rl_lab's deploy.yaml beside its ONNX, read as it is (no YAML of ours): joints through
joint_ids_map, gains in SDK order, asymmetric command ranges, Isaac Lab's per-term history. The deploy.yaml
here is written in unitree_rl_lab's documented format with this project's own numbers (the repository
carries no licence: no file of it is used); the ONNX is exported here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
import yaml
from onnx import TensorProto, helper

from gvhc.controllers.policy import PolicyController
from gvhc.deploy.wiring import RunOptions, load_policy, resolved, trained_pd_model
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.records import JointCommand, RobotState
from tests.conftest import ROOT
from tests.unitree_rl_lab_walker import isaac_order

TERMS = [("base_ang_vel", 3, 0.2), ("projected_gravity", 3, 1.0), ("velocity_commands", 3, 1.0),
         ("joint_pos_rel", 29, 1.0), ("joint_vel_rel", 29, 0.05), ("last_action", 29, 1.0)]
HISTORY = 5


def write_export(d: Path, cfg, *, terms=TERMS, weight: float = 0.0) -> Path:
    """d/params/deploy.yaml and d/exported/policy.onnx, unitree_rl_lab's layout."""
    ids = isaac_order(cfg)
    kp_sdk, kd_sdk = (np.asarray(g) for g in cfg.gain_arrays("stand"))
    default = [float(cfg.q_default[i]) for i in ids]
    data = {
        "joint_ids_map": ids, "step_dt": 0.02, "stiffness": kp_sdk.tolist(), "damping": kd_sdk.tolist(),
        "default_joint_pos": default,
        "commands": {"base_velocity": {"ranges": {"lin_vel_x": [-0.5, 1.0], "lin_vel_y": [-0.3, 0.3],
                                                  "ang_vel_z": [-0.2, 0.2], "heading": None}}},
        "actions": {"JointPositionAction": {"clip": None, "joint_names": [".*"], "scale": [0.25] * 29,
                                            "offset": default, "joint_ids": None}},
        "observations": {name: {"params": {}, "clip": None, "scale": [s] * dim, "history_length": HISTORY}
                         for name, dim, s in terms},
    }
    (d / "params").mkdir(parents=True, exist_ok=True)
    (d / "params" / "deploy.yaml").write_text(yaml.dump(data, default_flow_style=None, sort_keys=False))
    n_obs = sum(dim for _, dim, _ in terms) * HISTORY
    x = helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, n_obs])
    y = helper.make_tensor_value_info("actions", TensorProto.FLOAT, [1, 29])
    w = helper.make_tensor("w", TensorProto.FLOAT, [n_obs, 29], np.full(n_obs * 29, weight, np.float32).tolist())
    model = helper.make_model(helper.make_graph([helper.make_node("MatMul", ["obs", "w"], ["actions"])], "mlp", [x],
                                                [y], [w]), opset_imports=[helper.make_opsetid("", 17)])
    (d / "exported").mkdir(exist_ok=True)
    onnx.save(model, str(d / "exported" / "policy.onnx"))
    return d


def test_the_deploy_yaml_is_the_contract(tmp_path, g1_cfg):
    d = write_export(tmp_path / "g1_velocity", g1_cfg)
    policy = load_policy(g1_cfg, d, None)
    c = policy.cfg
    ids = isaac_order(g1_cfg)
    assert ids[:6] == [0, 6, 12, 1, 7, 13]  # left hip pitch, right hip pitch, waist yaw, left hip roll, ...
    assert c.joint_names == [g1_cfg.joint_names[i] for i in ids]
    kp_sdk, kd_sdk = g1_cfg.gain_arrays("stand")
    np.testing.assert_allclose(c.kp, np.asarray(kp_sdk)[ids])  # SDK order in the file, read through the map
    np.testing.assert_allclose(c.kd, np.asarray(kd_sdk)[ids])
    assert (c.command.lo, c.command.max) == ([-0.5, -0.3, -0.2], [1.0, 0.3, 0.2])
    assert policy.n_obs == 480 and c.policy_dt == 0.02
    assert [(t.name, t.history) for t in c.observations] == [
        ("base_ang_vel", 5), ("projected_gravity", 5), ("velocity_command", 5), ("joint_pos_rel", 5),
        ("joint_vel", 5), ("last_action", 5)]


def test_observations_are_isaac_lab_histories_in_the_policy_joint_order(tmp_path, g1_cfg):
    d = write_export(tmp_path / "g1_velocity", g1_cfg)
    policy = load_policy(g1_cfg, d, None)
    ctl = PolicyController(g1_cfg, policy, tick_dt=0.002)
    ids = isaac_order(g1_cfg)
    default = np.asarray(policy.cfg.default_joint_pos)
    rng = np.random.default_rng(0)
    n = g1_cfg.n

    def state() -> RobotState:
        return RobotState(t=0.0, tick=0, q=rng.uniform(-0.3, 0.3, n), dq=rng.normal(0, 1, n), tau_est=np.zeros(n),
                          quat_wxyz=np.array([1.0, 0, 0, 0]), gyro=rng.normal(0, 1, 3), acc=np.array([0, 0, 9.81]))

    out = JointCommand.zero_torque(n)
    states = []
    first = state()
    ctl.reset(first)
    for _ in range(3):  # three policy steps
        s = state()
        states.append(s)
        for _ in range(ctl.decimation):
            ctl.step(s, out)
    obs = ctl.last_obs.astype(np.float64)
    at = 0
    for name, dim, scale in TERMS:
        block = obs[at : at + dim * HISTORY].reshape(HISTORY, dim)
        at += dim * HISTORY
        if name == "base_ang_vel":
            want = [s.gyro * scale for s in states]
        elif name == "joint_pos_rel":
            want = [s.q[ids] - default for s in states]
        elif name == "joint_vel_rel":
            want = [s.dq[ids] * scale for s in states]
        else:
            continue
        # oldest first; a fresh history starts full of its first value
        np.testing.assert_allclose(block, np.stack([want[0]] * 3 + want[1:]), atol=1e-5, err_msg=name)


def test_gvhc_run_takes_the_export_directory_with_no_other_flag(tmp_path, g1_cfg):
    d = write_export(tmp_path / "g1_velocity", g1_cfg)
    summary = tmp_path / "s.json"
    proc = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--policy", str(d), "--lockstep",
                           "--duration", "3", "--no-status", "--summary-json", str(summary)],
                          capture_output=True, text=True, cwd=ROOT, timeout=180)
    assert summary.is_file(), proc.stderr
    s = json.loads(summary.read_text())
    assert s["policy_rate_hz_in_run"] == pytest.approx(50.0, rel=0.02)
    assert s["final_mode"] == "RUN" and not s["fell"], proc.stderr  # a zero policy holds the offset pose
    inspect = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "policy", "inspect", str(d)],
                             capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert inspect.returncode == 0, inspect.stderr
    assert "deploy.yaml stiffness (SDK order, read through joint_ids_map)" in inspect.stdout
    assert "vx [-0.5, 1]  vy [-0.3, 0.3]  wz [-0.2, 0.2]" in inspect.stdout
    pd = next(line for line in inspect.stdout.splitlines() if line.split()[:1] == ["pd_model"])
    assert pd.split()[1] == "implicit" and "unitree_rl_lab trains in Isaac Lab, whose G1 actuators are implicit PD" in pd
    assert "--pd-model explicit overrides" in pd


def test_a_deploy_yaml_policy_simulates_implicit_pd_unless_told_otherwise(tmp_path, g1_cfg):
    """unitree_rl_lab's G1 trains under Isaac Lab's implicit actuators: the simulator's default for a deploy.yaml;
    --pd-model (RunOptions.pd_model) and an ONNX metadata 'pd_model' still override it."""
    d = write_export(tmp_path / "g1_velocity", g1_cfg)
    onnx_path = d / "exported" / "policy.onnx"
    assert trained_pd_model(d) == "implicit"  # the directory: its params/deploy.yaml
    assert trained_pd_model(onnx_path, d / "params" / "deploy.yaml") == "implicit"
    assert trained_pd_model(onnx_path) == "explicit"  # the bare ONNX says nothing
    assert resolved(RunOptions(policy=d)).pd_model == "implicit"
    assert resolved(RunOptions(policy=d, pd_model="explicit")).pd_model == "explicit"
    model = onnx.load(str(onnx_path))
    entry = model.metadata_props.add()
    entry.key, entry.value = "pd_model", "explicit"
    onnx.save(model, str(onnx_path))
    assert trained_pd_model(d) == "explicit"


def test_unmeasurable_terms_and_bad_slots_are_refused_with_the_reason(tmp_path, g1_cfg):
    d = write_export(tmp_path / "scan", g1_cfg, terms=[("height_scan", 3, 1.0)] + TERMS)
    with pytest.raises(ConfigError, match=r"cannot measure: height_scan: a terrain height scan"):
        load_policy(g1_cfg, d, None)
    d = write_export(tmp_path / "slots", g1_cfg)
    y = d / "params" / "deploy.yaml"
    data = yaml.safe_load(y.read_text())
    data["joint_ids_map"][3] = 40
    y.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"joint_ids_map: slots \[40\]; the robot has 29 motors"):
        load_policy(g1_cfg, d, None)
