"""holosoma_inference's configuration beside a shipped-style holosoma ONNX (metadata dof_names, kp, kd,
command_ranges; no experiment_config): ``--policy-config`` reads its InferenceConfig written out, as it is
(gvhc/runtime/holosoma_inference_config.py). The fixture's numbers are this project's own
(tests/holosoma_fixture.py); the observation is checked against a reference written here from
holosoma_inference's documented processing (terms sorted by name, scaled, no clip, per-term zero-padded history,
the two feet's gait clocks)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gvhc.app.cli import main
from gvhc.controllers.policy import PolicyController
from gvhc.deploy.wiring import load_policy, trained_pd_model
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.observations import ObsContext
from gvhc.runtime.records import RobotState
from tests.conftest import ROOT
from tests.holosoma_fixture import ACTION_SCALE, GAIT_PERIOD, ort_action, reference_obs, write_shipped_style


def test_the_config_and_the_metadata_are_the_contract(tmp_path, g1_cfg):
    onnx, cfg_path = write_shipped_style(tmp_path, g1_cfg, history=2)
    with pytest.raises(ConfigError, match=r"no 'experiment_config' key .*pass --policy-config"):
        load_policy(g1_cfg, onnx, None)  # the ONNX alone is not enough
    policy = load_policy(g1_cfg, onnx, cfg_path)
    c = policy.cfg
    assert c.source == f"{cfg_path} (holosoma_inference config)"
    assert c.joint_names == list(g1_cfg.joint_names) and c.name == "loco_shipped"
    kp, kd = g1_cfg.gain_arrays("stand")
    np.testing.assert_allclose(c.kp, kp)  # the metadata's
    np.testing.assert_allclose(c.kd, kd)
    np.testing.assert_allclose(c.default_joint_pos, g1_cfg.q_default)
    assert c.policy_dt == pytest.approx(0.02)
    assert (c.onnx.obs_input, c.onnx.action_output) == ("actor_obs", "action")
    assert c.action.scale == ACTION_SCALE and c.action.clip == 100.0 and c.action.offset is None
    assert (c.command.lo, c.command.max) == ([-0.6, -0.4, -0.7], [0.9, 0.4, 0.7])
    assert [t.name for t in c.observations] == [
        "last_action", "base_ang_vel", "velocity_command_yaw", "velocity_command_lin", "foot_phase_cos",
        "joint_pos_rel", "joint_vel", "projected_gravity", "foot_phase_sin"]
    assert all(t.history == 2 and t.history_start == "zeros" and t.clip is None for t in c.observations)
    assert next(t for t in c.observations if t.name == "joint_vel").scale == 0.06
    assert all(t.period == GAIT_PERIOD for t in c.observations if t.name.startswith("foot_phase"))
    assert policy.n_obs == 200
    assert trained_pd_model(onnx, cfg_path) == "explicit"
    # robot.motor_kp/kd, when set, override the metadata's (holosoma_inference's own precedence)
    onnx2, cfg2 = write_shipped_style(tmp_path / "gains", g1_cfg, suffix=".yaml",
                                      config_edit=lambda d: d["robot"].update(motor_kp=[10.0] * 29, motor_kd=[1.0] * 29))
    c2 = load_policy(g1_cfg, onnx2, cfg2).cfg
    assert c2.kp == [10.0] * 29 and c2.kd == [1.0] * 29


def test_the_runtime_builds_holosoma_inferences_observation(tmp_path, g1_cfg):
    history = 3
    onnx, cfg_path = write_shipped_style(tmp_path, g1_cfg, weight=0.3, history=history)
    policy = load_policy(g1_cfg, onnx, cfg_path)
    ctl = PolicyController(g1_cfg, policy, tick_dt=0.002)
    rng = np.random.default_rng(2)
    n = g1_cfg.n
    commands = [np.array([0.5, -0.2, 0.3])] * 4 + [np.zeros(3)] * 2 + [np.array([0.0, 0.0, 0.6])] * 2
    states, actions, built = [], [], []
    last = np.zeros(n)
    for cmd in commands:
        quat = rng.normal(size=4)
        s = RobotState(t=0.0, tick=0, q=g1_cfg.q_default + rng.uniform(-0.3, 0.3, n), dq=rng.normal(0, 30, n),
                       tau_est=np.zeros(n), quat_wxyz=quat / np.linalg.norm(quat), gyro=rng.normal(0, 2, 3),
                       acc=np.array([0.0, 0.0, 9.81]))
        states.append(s)
        actions.append(last)
        obs = ctl.obs_builder.build(s, ObsContext(command=cmd, last_action=last)).copy()
        built.append(obs)
        last = policy.act(obs)
        np.testing.assert_allclose(last, ort_action(onnx, obs), rtol=1e-5, atol=1e-6)
    want = reference_obs(states, commands, actions, g1_cfg.q_default, history=history)
    for k, (got, ref) in enumerate(zip(built, want)):
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5, err_msg=f"step {k}")


def test_inspect_names_the_file_and_key_of_each_value(tmp_path, g1_cfg):
    onnx, cfg_path = write_shipped_style(tmp_path, g1_cfg)
    out = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "policy", "inspect", str(onnx), "--policy-config",
                          str(cfg_path)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    rows = {line.split()[0]: line for line in text.splitlines()[1:]}
    f = str(cfg_path)
    assert f"{f}: task.rl_rate (1 / rl_rate)" in rows["rate"] and "50 Hz (policy_dt 0.02 s)" in rows["rate"]
    assert f"{f}: robot.dof_names, robot.default_dof_angles, task.policy_action_scale" in rows["joints"]
    assert "holosoma metadata: 'kp', 'kd'" in rows["joints"]
    assert "clip(a, +-100)" in rows["action"]
    for key in ("observation.obs_dict.actor_obs (sorted by name)", "observation.obs_scales",
                "observation.history_length_dict.actor_obs", "task.gait_period"):
        assert key in text, key
    assert "holosoma metadata: 'command_ranges'" in rows["command"]
    assert rows["pd_model"].split()[1] == "explicit"


def test_gvhc_run_runs_it_in_lockstep(tmp_path, g1_cfg):
    onnx, cfg_path = write_shipped_style(tmp_path, g1_cfg, suffix=".yaml")  # outputs zeros: holds the default pose
    summary = tmp_path / "s.json"
    code = main(["run", "--policy", str(onnx), "--policy-config", str(cfg_path), "--lockstep", "--duration", "3",
                 "--command", "vx=0.4", "--no-status", "--summary-json", str(summary)])
    s = json.loads(summary.read_text())
    assert code == 0 and s["final_mode"] == "RUN" and not s["fell"]
    assert s["policy_rate_hz_in_run"] == pytest.approx(50.0, rel=0.02)


def _refused(tmp_path, g1_cfg, edit, suffix: str = ".json") -> str:
    onnx, cfg_path = write_shipped_style(tmp_path / "bad", g1_cfg, config_edit=edit, suffix=suffix)
    with pytest.raises(ConfigError) as e:
        load_policy(g1_cfg, onnx, cfg_path)
    assert str(cfg_path) in str(e.value)
    return str(e.value)


def test_a_missing_or_wrong_key_is_named(tmp_path, g1_cfg):
    assert "task.rl_rate: missing" in _refused(tmp_path, g1_cfg, lambda d: d["task"].pop("rl_rate"))
    assert "task.policy_action_scale: missing" in _refused(tmp_path, g1_cfg, lambda d: d["task"].pop(
        "policy_action_scale"), suffix=".yaml")
    assert "observation.obs_scales.dof_vel: missing" in _refused(tmp_path, g1_cfg, lambda d: d["observation"][
        "obs_scales"].pop("dof_vel"))
    assert "robot.default_dof_angles: expected 29 numbers" in _refused(tmp_path, g1_cfg, lambda d: d["robot"].update(
        default_dof_angles=[0.0] * 23))
    assert "observation.obs_dims.dof_pos 23: holosoma_inference computes 29" in _refused(
        tmp_path, g1_cfg, lambda d: d["observation"]["obs_dims"].update(dof_pos=23))
    assert "task.use_phase is not true" in _refused(tmp_path, g1_cfg, lambda d: d["task"].update(use_phase=False))
    assert "whole-body-tracking config" in _refused(tmp_path, g1_cfg, lambda d: d["observation"]["obs_dict"][
        "actor_obs"].append("motion_command"))
    assert "robot.dof_names differs from" in _refused(tmp_path, g1_cfg, lambda d: d["robot"].update(
        dof_names=d["robot"]["dof_names"][::-1]))
    assert "robot.joint2motor" in _refused(tmp_path, g1_cfg, lambda d: d["robot"].update(
        joint2motor=list(range(29))[::-1]))
    # holosoma_inference's phase entries in obs_dims size nothing it feeds: not checked
    onnx, cfg_path = write_shipped_style(tmp_path / "dims", g1_cfg, config_edit=lambda d: d["observation"][
        "obs_dims"].update(sin_phase=1, cos_phase=1))
    assert load_policy(g1_cfg, onnx, cfg_path).n_obs == 100
