"""holosoma's locomotion ONNX read as it is (no YAML): its JSON metadata (dof_names, kp, kd, command_ranges,
experiment_config) is the contract. The fixture is a torch MLP exported here with metadata in holosoma's
format and this project's own numbers (tests/holosoma_fixture.py); the observations are checked against a
reference written here from holosoma's documented processing (scale, clip after scaling, zero-padded
history, terms in sorted name order, the two feet's gait clocks)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gvhc.app.cli import main
from gvhc.controllers.policy import PolicyController
from gvhc.deploy.wiring import RunOptions, build_run, load_policy
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.observations import ObsContext
from gvhc.runtime.records import RobotState
from tests.conftest import ROOT
from tests.holosoma_fixture import ACTION_SCALE, GAIT_PERIOD, LOCO_TERMS, TERM_MODULE, ort_action, reference_obs, write_holosoma_onnx


def test_the_metadata_alone_is_the_contract(tmp_path, g1_cfg):
    path = write_holosoma_onnx(tmp_path / "loco.onnx", g1_cfg, weight=0.3)
    policy = load_policy(g1_cfg, path, None)
    c = policy.cfg
    assert c.source == f"{path}[holosoma metadata]"
    assert c.joint_names == list(g1_cfg.joint_names)
    kp, kd = g1_cfg.gain_arrays("stand")
    np.testing.assert_allclose(c.kp, kp)
    np.testing.assert_allclose(c.kd, kd)
    np.testing.assert_allclose(c.default_joint_pos, g1_cfg.q_default)
    assert c.policy_dt == pytest.approx(4 / 200)
    assert (c.onnx.obs_input, c.onnx.action_output) == ("actor_obs", "action")
    assert c.action.scale == ACTION_SCALE and c.action.clip == 20.0 and c.action.offset is None
    assert (c.command.lo, c.command.max) == ([-0.6, -0.4, -0.7], [0.9, 0.4, 0.7])
    # holosoma concatenates in sorted name order, whatever order its config lists the terms in
    assert [t.name for t in c.observations] == [
        "last_action", "base_ang_vel", "velocity_command_yaw", "velocity_command_lin", "foot_phase_cos",
        "joint_pos_rel", "joint_vel", "projected_gravity", "foot_phase_sin"]
    vel = next(t for t in c.observations if t.name == "joint_vel")
    assert vel.scale == 0.06 and vel.bounds == pytest.approx((-50.0 / 0.06, 50.0 / 0.06))  # clip after scaling
    assert all(t.period == GAIT_PERIOD for t in c.observations if t.name.startswith("foot_phase"))
    assert policy.n_obs == 100


@pytest.mark.parametrize("history", [1, 3])
def test_the_runtime_builds_holosomas_observation(tmp_path, g1_cfg, history):
    path = write_holosoma_onnx(tmp_path / "loco.onnx", g1_cfg, weight=0.3, history=history, clip_observations=5.0)
    policy = load_policy(g1_cfg, path, None)
    ctl = PolicyController(g1_cfg, policy, tick_dt=0.002)
    rng = np.random.default_rng(1)
    n = g1_cfg.n
    # moving, still (both feet at pi), moving again (the clocks restart at (0, pi)), with a command past a clip
    commands = [np.array([0.5, -0.2, 0.3])] * 4 + [np.zeros(3)] * 3 + [np.array([0.0, 0.0, 0.6])] * 3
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
        np.testing.assert_allclose(last, ort_action(path, obs), rtol=1e-5, atol=1e-6)  # onnxruntime as holosoma runs it
    want = reference_obs(states, commands, actions, g1_cfg.q_default, history=history, clip=5.0)
    for k, (got, ref) in enumerate(zip(built, want)):
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5, err_msg=f"step {k}")


def test_gvhc_run_runs_it_in_lockstep_with_no_yaml(tmp_path, g1_cfg):
    path = write_holosoma_onnx(tmp_path / "loco.onnx", g1_cfg)  # outputs zeros: holds the default pose
    summary = tmp_path / "s.json"
    code = main(["run", "--policy", str(path), "--lockstep", "--duration", "3", "--command", "vx=0.4",
                 "--no-status", "--summary-json", str(summary)])
    s = json.loads(summary.read_text())
    assert code == 0 and s["final_mode"] == "RUN" and not s["fell"]
    assert s["policy_rate_hz_in_run"] == pytest.approx(50.0, rel=0.02)
    with pytest.raises(ConfigError, match=r"--command vx=1\.2: outside the policy's range vx \[-0\.6, 0\.9\]"):
        build_run(RunOptions(policy=path, command=(1.2, 0.0, 0.0), status=False))


def test_policy_inspect_says_where_each_value_came_from(tmp_path, g1_cfg):
    path = write_holosoma_onnx(tmp_path / "loco.onnx", g1_cfg)
    out = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "policy", "inspect", str(path)], capture_output=True,
                         text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    for origin in ("holosoma metadata: 'dof_names', 'kp', 'kd'; holosoma experiment_config: "
                   "robot.init_state.default_joint_angles, robot.control (offset = the default pose)",
                   "holosoma experiment_config: simulator.config.sim (control_decimation / fps)",
                   "holosoma experiment_config: observation.groups.actor_obs (sorted by name)",
                   "holosoma metadata: 'command_ranges'", "explicit"):
        assert origin in text, origin
    assert "50 Hz (policy_dt 0.02 s)" in text and "obs width" in text and "vx [-0.6, 0.9]" in text
    assert "obs[4] foot_phase_cos" in text and "period 0.8 s" in text


def _term(func: str, scale: float = 1.0, **kw) -> dict:
    return {"func": f"{TERM_MODULE}:{func}", "params": {}, "scale": scale, "noise": 0.0, "clip": None, **kw}


def _edited(g1_cfg, tmp_path, edit) -> str:
    """The error loading a fixture whose experiment_config ``edit`` changed (in place)."""
    from tests.holosoma_fixture import experiment_config

    ec = experiment_config(g1_cfg)
    edit(ec)
    path = write_holosoma_onnx(tmp_path / "bad.onnx", g1_cfg, meta_overrides={"experiment_config": json.dumps(ec)})
    with pytest.raises(ConfigError) as e:
        load_policy(g1_cfg, path, None)
    return str(e.value)


def test_bad_or_missing_metadata_is_refused_naming_the_key(tmp_path, g1_cfg):
    path = write_holosoma_onnx(tmp_path / "old.onnx", g1_cfg, drop=("experiment_config",))
    with pytest.raises(ConfigError, match=r"holosoma metadata\]: no 'experiment_config' key .*pass --policy-config"):
        load_policy(g1_cfg, path, None)
    path = write_holosoma_onnx(tmp_path / "text.onnx", g1_cfg, meta_overrides={"kp": "40,40,40"})
    with pytest.raises(ConfigError, match=r"metadata 'kp' is not JSON"):
        load_policy(g1_cfg, path, None)
    path = write_holosoma_onnx(tmp_path / "short.onnx", g1_cfg, meta_overrides={"kd": "[1.0, 2.0]"})
    with pytest.raises(ConfigError, match=r"metadata 'kd': expected 29 numbers"):
        load_policy(g1_cfg, path, None)

    def no_knee(ec):
        del ec["robot"]["init_state"]["default_joint_angles"]["left_knee_joint"]

    assert "robot.init_state.default_joint_angles has no angle for ['left_knee_joint']" in _edited(g1_cfg, tmp_path,
                                                                                                   no_knee)
    assert "metadata 'experiment_config' has no simulator" in _edited(g1_cfg, tmp_path, lambda ec: ec.pop("simulator"))
    assert "has no simulator.config.sim" in _edited(g1_cfg, tmp_path, lambda ec: ec["simulator"]["config"].pop("sim"))
    assert "observation.groups.actor_obs.terms.odd: func 'x:foot_contact' is not a term the runtime knows" in \
        _edited(g1_cfg, tmp_path, lambda ec: ec["observation"]["groups"]["actor_obs"]["terms"].update(
            odd={"func": "x:foot_contact", "scale": 1.0}))
    assert "whole-body-tracking export" in _edited(g1_cfg, tmp_path, lambda ec: ec["command"]["setup_terms"].update(
        motion_command={"func": "m:MotionCommand"}))
    assert "control_type 'T'" in _edited(g1_cfg, tmp_path, lambda ec: ec["robot"]["control"].update(control_type="T"))


def test_a_term_the_g1_cannot_measure_is_refused_or_simulation_only(tmp_path, g1_cfg):
    terms = {**LOCO_TERMS, "height_scan": ("height_scan", 1.0, 3)}
    path = write_holosoma_onnx(tmp_path / "scan.onnx", g1_cfg, terms=terms)
    with pytest.raises(ConfigError, match=r"cannot measure: height_scan: a terrain height scan"):
        load_policy(g1_cfg, path, None)
    terms = {**LOCO_TERMS, "base_lin_vel": ("base_lin_vel", 2.0, 3)}
    path = write_holosoma_onnx(tmp_path / "linvel.onnx", g1_cfg, terms=terms)
    with pytest.raises(ConfigError, match=r"observes \['base_lin_vel'\], which a G1 cannot measure"):
        build_run(RunOptions(policy=path, status=False))
    run = build_run(RunOptions(policy=path, sim_privileged=True, duration_s=0.1, status=False))
    run.close()


def test_a_policy_whose_rate_the_runtime_cannot_keep_is_refused_naming_both(tmp_path, g1_cfg):
    path = write_holosoma_onnx(tmp_path / "loco.onnx", g1_cfg)  # 50 Hz
    with pytest.raises(ConfigError, match=r"runs at 50 Hz \(policy_dt 0\.02 s\), the runtime ticks at 120 Hz "
                                          r"\(--rate\): .*not 2\.4; give a --rate that is a multiple of 50"):
        build_run(RunOptions(policy=path, tick_dt=1 / 120, status=False))
    slow = write_holosoma_onnx(tmp_path / "40hz.onnx", g1_cfg, decimation=5)  # 200 fps / 5: 40 Hz
    with pytest.raises(ConfigError, match=r"runs at 40 Hz .* ticks at 500 Hz .*not 12\.5"):
        build_run(RunOptions(policy=slow, status=False))
    # a rate the runtime can keep: 250 Hz ticks, the policy every 5th, on the real simulator
    summary = tmp_path / "s.json"
    assert main(["run", "--policy", str(path), "--lockstep", "--rate", "250", "--duration", "2.5", "--no-status",
                 "--summary-json", str(summary)]) == 0
    s = json.loads(summary.read_text())
    assert s["policy_rate_hz_in_run"] == pytest.approx(50.0, rel=0.02) and s["tick_dt_s"] == pytest.approx(0.004)


def test_on_a_wire_the_policy_is_no_faster_than_the_robots_states(tmp_path, g1_cfg):
    from gvhc.bridges.peers import PEERS
    from gvhc.deploy.wiring import check_policy_rate

    fast = load_policy(g1_cfg, write_holosoma_onnx(tmp_path / "fast.onnx", g1_cfg, fps=500, decimation=2), None)
    assert fast.cfg.policy_dt == pytest.approx(0.004)  # 250 Hz
    peer = PEERS["unitree-mujoco"]
    with pytest.raises(ConfigError, match=rf"runs at 250 Hz, faster than the {peer.state_rate_hz:g} Hz states peer "
                                          rf"unitree-mujoco sends"):
        check_policy_rate(fast.cfg, 0.002, state_rate_hz=peer.state_rate_hz, peer=f"peer {peer.name}")
    check_policy_rate(fast.cfg, 0.002, state_rate_hz=PEERS["g1"].state_rate_hz, peer="peer g1")  # 500 Hz: fine
