"""A policy trained and exported by mjlab 1.6.0 itself runs as it is: its metadata is its contract, and the
runtime computes the observation vectors mjlab's own observation manager computed (fixtures made by
`make mjlab-fixtures`; see tests/fixtures/mjlab/README.md)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gvhc.controllers.policy import PolicyController
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.mjlab_metadata import mjlab_policy_config
from gvhc.runtime.observations import ObsContext
from gvhc.runtime.onnx_policy import OnnxPolicy, read_metadata
from gvhc.runtime.records import RobotState
from tests.conftest import ROOT

FIX = ROOT / "tests" / "fixtures" / "mjlab"
POLICY = FIX / "policy.onnx"


@pytest.fixture(scope="module")
def rec() -> dict[str, np.ndarray]:
    with np.load(FIX / "observations.npz") as z:
        return {k: z[k] for k in z.files}


def measured(rec: dict[str, np.ndarray], k: int, cfg) -> RobotState:
    """What the robot measured at recorded policy step k, in motor order (mjlab's joints mapped by name)."""
    n = cfg.n
    state = RobotState(t=0.0, tick=k, q=np.zeros(n), dq=np.zeros(n), tau_est=np.zeros(n),
                       quat_wxyz=rec["pelvis_quat_w"][k].astype(np.float64), gyro=rec["gyro"][k].astype(np.float64),
                       acc=np.array([0.0, 0.0, 9.81]))
    slots = [cfg.index_of(str(name)) for name in rec["joint_names"]]
    state.q[slots] = rec["joint_pos_biased"][k]
    state.dq[slots] = rec["joint_vel"][k]
    return state


def test_the_metadata_alone_is_the_contract():
    meta = read_metadata(POLICY)
    assert "gvhc_policy_config" not in meta
    p = OnnxPolicy(POLICY)
    c = p.cfg
    assert c.joint_names == meta["joint_names"].split(",")
    np.testing.assert_allclose(c.kp, [float(x) for x in meta["joint_stiffness"].split(",")])
    np.testing.assert_allclose(c.kd, [float(x) for x in meta["joint_damping"].split(",")])
    np.testing.assert_allclose(c.default_joint_pos, [float(x) for x in meta["default_joint_pos"].split(",")])
    np.testing.assert_allclose(c.action.scale, [float(x) for x in meta["action_scale"].split(",")])
    assert [t.name for t in c.observations] == ["motion_joint_pos", "motion_joint_vel", "motion_anchor_ori_b",
                                                "base_ang_vel", "joint_pos_rel", "joint_vel", "last_action"]
    assert p.n_obs == 154 and c.policy_dt == 0.02
    bodies = meta["body_names"].split(",")
    assert c.motion is not None and c.motion.anchor_body == "torso_link"
    assert c.motion.anchor_body_index == bodies.index("torso_link")
    # the reference length read from the graph: the reference mjlab was given had 76 frames at 50 Hz
    assert c.motion.n_frames == 76 == p.motion_table.n_frames


def test_the_runtime_computes_the_observations_mjlab_computed(rec, g1_cfg):
    policy = OnnxPolicy(POLICY)
    ctl = PolicyController(g1_cfg, policy, tick_dt=0.002)
    table = policy.motion_table
    last = np.zeros(len(rec["joint_names"]))
    for k in range(len(rec["obs"])):
        state = measured(rec, k, g1_cfg)
        f = int(rec["time_step"][k])
        # mjlab's play starts the robot on the reference's first frame, in the reference's own world: no yaw
        # to align, so the reference anchor is the graph's as it is
        ctx = ObsContext(command=np.zeros(3), last_action=last, motion_joint_pos=table.joint_pos[f],
                         motion_joint_vel=table.joint_vel[f], motion_anchor_quat_wxyz=table.anchor_quat_wxyz[f],
                         robot_anchor_quat_wxyz=ctl._robot_anchor(state))
        obs = ctl.obs_builder.build(state, ctx).copy()
        np.testing.assert_allclose(obs, rec["obs"][k], atol=1e-5, err_msg=f"policy step {k}")
        action = policy.act(obs, f)
        np.testing.assert_allclose(action, rec["action"][k], atol=1e-5, err_msg=f"policy step {k}")
        last = action


def test_gvhc_run_stands_to_the_first_frame_and_plays_the_reference_without_a_yaml(tmp_path):
    summary = tmp_path / "s.json"
    proc = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--policy", str(POLICY), "--lockstep",
                           "--duration", "4", "--schedule", "stand@0,run@2", "--no-status",
                           "--summary-json", str(summary), "--log", str(tmp_path / "run.mcap")],
                          capture_output=True, text=True, cwd=ROOT, timeout=180)
    s = json.loads(summary.read_text())
    assert s["policy_rate_hz_in_run"] == pytest.approx(50.0, rel=0.02)
    # two CPU iterations of training do not track: the robot may fall; then it ended safe, said why, and
    # the exit status says so
    if s["fell"] or s["safety_forced"]:
        assert proc.returncode != 0 and s["final_mode"] in ("DAMP", "ESTOP") and s["exit_reason"]
    else:
        assert proc.returncode == 0, proc.stderr


def test_a_policy_that_observes_what_the_g1_cannot_measure_is_refused_with_the_terms():
    meta = read_metadata(POLICY)
    meta["observation_names"] = "command,motion_anchor_pos_b,motion_anchor_ori_b,base_lin_vel,base_ang_vel," \
                                "joint_pos,joint_vel,actions"
    for key in ("observation_terms_scale", "observation_terms_clip", "observation_terms_history_length",
                "observation_terms_flatten_history_dim"):
        meta[key] = ",".join([meta[key].split(",")[0]] * 8)
    with pytest.raises(ConfigError, match=r"cannot measure: motion_anchor_pos_b: .*state estimation.*"
                                          r"-No-State-Estimation"):
        mjlab_policy_config(POLICY, meta, n_frames=76)


def _gvhc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gvhc.app.cli", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)


def test_policy_inspect_names_where_each_value_came_from():
    out = _gvhc("policy", "inspect", str(POLICY))
    assert out.returncode == 0, out.stderr
    text = out.stdout
    for key in ("joint_stiffness", "joint_damping", "default_joint_pos", "action_scale", "observation_names",
                "anchor_body_name"):
        assert f"'{key}'" in text, key
    assert "pd_model" in text and "implicit" in text and "mjlab's implicitfast integrator" in text
    assert "obs[2] motion_anchor_ori_b" in text and "[58:64] dim 6" in text and "obs width" in text
    assert "76 frames (1.52 s); anchor torso_link" in text
    yaml = ROOT / "configs" / "policies" / "unitree_rl_gym_g1.yaml"
    out = _gvhc("policy", "inspect", str(ROOT / "policies" / "unitree_rl_gym_g1.onnx"), "--policy-config", str(yaml))
    assert out.returncode == 0, out.stderr
    rows = {line.split("<-")[0].split()[0]: line.split("<-")[1].strip() for line in out.stdout.splitlines()[1:]}
    assert rows["joints"].startswith(f"{yaml}: joint_names")
    assert rows["pd_model"].startswith("default")


def test_policy_diff_lists_what_differs_and_says_so_in_its_exit_status():
    same = _gvhc("policy", "diff", str(POLICY), str(POLICY))
    assert (same.returncode, same.stdout.strip()) == (0, "same contract")
    other = _gvhc("policy", "diff", str(POLICY), str(ROOT / "policies" / "unitree_rl_gym_g1.onnx"))
    assert other.returncode == 1
    assert "pd_model" in other.stdout and "A implicit" in other.stdout and "B explicit" in other.stdout
    assert "obs width" in other.stdout and "A 154" in other.stdout


VELOCITY = FIX / "velocity_policy.onnx"


def test_an_mjlab_velocity_policy_reads_its_metadata_and_its_observations_equal_mjlab(g1_cfg):
    with np.load(FIX / "velocity_observations.npz") as z:
        rec = {k: z[k] for k in z.files}
    policy = OnnxPolicy(VELOCITY)
    c = policy.cfg
    assert c.motion is None and policy.n_obs == 99
    assert [t.name for t in c.observations] == ["base_lin_vel", "base_ang_vel", "projected_gravity", "joint_pos_rel",
                                                "joint_vel", "last_action", "velocity_command"]
    ctl = PolicyController(g1_cfg, policy, tick_dt=0.002)
    last = np.zeros(len(rec["joint_names"]))
    for k in range(len(rec["obs"])):
        state = measured(rec, k, g1_cfg)
        state.base_lin_vel_b = rec["lin_vel"][k].astype(np.float64)  # privileged: what mjlab's velocimeter read
        ctx = ObsContext(command=rec["command"][k].astype(np.float64), last_action=last)
        obs = ctl.obs_builder.build(state, ctx).copy()
        np.testing.assert_allclose(obs, rec["obs"][k], atol=1e-5, err_msg=f"policy step {k}")
        action = policy.act(obs)
        np.testing.assert_allclose(action, rec["action"][k], atol=1e-5, err_msg=f"policy step {k}")
        last = action


def test_a_policy_observing_base_lin_vel_runs_only_in_simulation_with_sim_privileged(tmp_path):
    refused = _gvhc("run", "--policy", str(VELOCITY), "--lockstep", "--duration", "1", "--no-status")
    assert refused.returncode == 2 and "observes ['base_lin_vel'], which a G1 cannot measure" in refused.stderr
    assert "--sim-privileged" in refused.stderr and "Traceback" not in refused.stderr
    wire = _gvhc("run", "--policy", str(VELOCITY), "--bridge", "dds", "--sim-privileged", "--duration", "1")
    assert wire.returncode == 2 and "only the in-process simulator has ground truth" in wire.stderr
    summary = tmp_path / "s.json"
    ran = _gvhc("run", "--policy", str(VELOCITY), "--lockstep", "--sim-privileged", "--command", "vx=0.3",
                "--duration", "4", "--schedule", "stand@0,run@2", "--no-status", "--summary-json", str(summary))
    s = json.loads(summary.read_text())
    assert s["policy_rate_hz_in_run"] == pytest.approx(50.0, rel=0.02), ran.stderr
    assert s["final_mode"] == "RUN" or (ran.returncode != 0 and s["exit_reason"]), ran.stderr


def test_the_simulator_privileged_velocity_is_what_mujoco_velocimeter_reads(g1_cfg):
    import mujoco

    from gvhc.bridges.mujoco_bridge import MujocoBridge

    bridge = MujocoBridge(g1_cfg, privileged=True)
    d = bridge.data
    rng = np.random.default_rng(5)
    sensor = mujoco.mj_name2id(bridge.model, mujoco.mjtObj.mjOBJ_SENSOR, "imu_lin_vel")  # the MJCF's own
    adr = bridge.model.sensor_adr[sensor]
    for _ in range(10):
        d.qvel[:] = rng.normal(0.0, 1.0, bridge.model.nv)
        d.qpos[3:7] = rng.normal(size=4)
        d.qpos[3:7] /= np.linalg.norm(d.qpos[3:7])
        mujoco.mj_forward(bridge.model, d)  # sensors of this very state
        st = bridge.read()
        np.testing.assert_allclose(st.base_lin_vel_b, d.sensordata[adr:adr + 3], atol=1e-9)
    assert MujocoBridge(g1_cfg).read().base_lin_vel_b is None  # not privileged: nothing a robot lacks


def test_a_beyondmimic_export_reads_the_same_way(tmp_path, g1_cfg):
    """whole_body_tracking's exporter: mjlab's keys without observation_terms_*, observation_history_lengths
    instead, values with three decimals, Isaac Lab's term names, the torso anchor."""
    import onnx

    from tests.onnx_helpers import motion_policy

    rng = np.random.default_rng(0)
    n = g1_cfg.n
    jp, jv = rng.uniform(-0.3, 0.3, (12, n)), rng.normal(0, 1, (12, n))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (12, 3, 1))
    path = motion_policy(tmp_path, jp, jv, quat, anchor_body="torso_link", anchor_body_index=1, name="bm")
    model = onnx.load(str(path))
    del model.metadata_props[:]
    kp, kd = g1_cfg.gain_arrays("stand")
    f3 = lambda a: ",".join(f"{x:.3f}" for x in a)  # noqa: E731
    for k, v in {"run_path": "wandb/run", "joint_names": ",".join(g1_cfg.joint_names), "joint_stiffness": f3(kp),
                 "joint_damping": f3(kd), "default_joint_pos": f3(g1_cfg.q_default), "command_names": "motion",
                 "observation_names": "command,motion_anchor_ori_b,base_ang_vel,joint_pos,joint_vel,actions",
                 "observation_history_lengths": f3([1] * 6), "action_scale": f3([0.25] * n),
                 "anchor_body_name": "torso_link", "body_names": "pelvis,torso_link,left_wrist_yaw_link"}.items():
        model.metadata_props.add(key=k, value=v)
    onnx.save(model, str(path))
    policy = OnnxPolicy(path)
    c = policy.cfg
    assert [t.name for t in c.observations] == ["motion_joint_pos", "motion_joint_vel", "motion_anchor_ori_b",
                                                "base_ang_vel", "joint_pos_rel", "joint_vel", "last_action"]
    assert all(t.history == 1 and t.scale == 1.0 for t in c.observations)
    assert c.motion.anchor_body == "torso_link" and c.motion.anchor_body_index == 1 and c.motion.n_frames == 12
    np.testing.assert_allclose(c.kp, np.round(kp, 3))
    PolicyController(g1_cfg, policy, tick_dt=0.002)  # the torso anchor through the waist: it builds


def test_the_virtual_g1_simulates_the_pd_model_the_policy_was_trained_with(tmp_path):
    from tests.wire_helpers import domain_for, start_server, stop

    p = start_server("dds", domain_for("mjlab-pd"), 0, tmp_path / "vg.json", "--policy", str(POLICY), duration=1.0)
    try:
        _, err = p.communicate(timeout=60)
    finally:
        stop(p)
    assert "virtual G1 (g1_29dof, implicit PD)" in err, err
    p = start_server("dds", domain_for("gym-pd"), 0, tmp_path / "vg2.json", duration=1.0)
    try:
        _, err = p.communicate(timeout=60)
    finally:
        stop(p)
    assert "virtual G1 (g1_29dof, explicit PD)" in err, err


def test_a_policy_for_another_dof_variant_is_refused_with_the_joints():
    from gvhc.deploy.wiring import load_policy
    from gvhc.robot.config import load_robot_config

    with pytest.raises(ConfigError, match=r"drives \['waist_roll_joint', 'waist_pitch_joint', .*which robot g1_23dof "
                                          r"locks \(23 DoF\): a policy for another DoF variant"):
        load_policy(load_robot_config("g1_23dof"), POLICY, None)
