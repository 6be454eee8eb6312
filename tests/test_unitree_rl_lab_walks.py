"""A unitree_rl_lab-format export that walks: deploy.yaml + ONNX (tests/unitree_rl_lab_walker.py: unitree_rl_gym's
G1 walker behind unitree_rl_lab's observation layout), run as it is: ``gvhc run --policy DIR --lockstep`` and
``gvhc check DIR``, no YAML of ours, no other flag."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from gvhc.app.cli import main
from gvhc.controllers.policy import PolicyController
from gvhc.deploy.wiring import load_policy
from gvhc.offline.torchscript_import import rebuild_recurrent_policy
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.records import JointCommand, RobotState
from tests.conftest import ROOT
from tests.unitree_rl_lab_walker import GAIT_PERIOD, HISTORY, write_walker_export


@pytest.fixture(scope="module")
def walker(tmp_path_factory, torchscript_path, g1_cfg) -> Path:
    return write_walker_export(tmp_path_factory.mktemp("rl_lab") / "g1_walk", g1_cfg, torchscript_path)


def test_the_gait_phase_term_is_read_with_its_period(walker, g1_cfg):
    c = load_policy(g1_cfg, walker, None).cfg
    assert [(t.name, t.history) for t in c.observations] == [
        ("base_ang_vel", HISTORY), ("projected_gravity", HISTORY), ("velocity_command", HISTORY),
        ("joint_pos_rel", HISTORY), ("joint_vel", HISTORY), ("last_action", HISTORY), ("gait_phase", HISTORY)]
    phase = c.observations[-1]
    assert phase.period == GAIT_PERIOD and phase.scale == 1.0
    assert c.observations[2].scale == [2.0, 2.0, 0.25]
    np.testing.assert_allclose(np.asarray(c.kp)[[c.joint_names.index("left_knee_joint")]], [150.0])


def test_bad_gait_phase_period_is_refused(tmp_path, g1_cfg, walker):
    y = tmp_path / "deploy.yaml"
    data = yaml.safe_load((walker / "params" / "deploy.yaml").read_text())
    for params, says in (({}, "None"), ({"period": 0}, "0"), ({"period": "0.8"}, "'0.8'")):
        data["observations"]["gait_phase"]["params"] = params
        y.write_text(yaml.safe_dump(data))
        with pytest.raises(ConfigError, match=rf"observations.gait_phase.params.period: expected a period > 0 "
                                              rf"\[s\], got {says}"):
            load_policy(g1_cfg, walker / "exported" / "policy.onnx", y)


def _gravity(q: np.ndarray) -> np.ndarray:
    """unitree_rl_gym's projected gravity of a wxyz quaternion (its deploy scripts' formula)."""
    w, x, y, z = q
    return np.array([2 * (-z * x + w * y), -2 * (z * y + w * x), 1 - 2 * (w * w + z * z)])


def test_the_onnx_sees_what_unitree_rl_gym_observes(tmp_path, g1_cfg, torchscript_path):
    """Through deploy.yaml and the runtime's observation, the wrapped LSTM gets, step by step, the 47 floats
    rl_gym's README lays out (built here from the states by that layout), run from zero over the history."""
    history = 3  # shorter than the steps below: the history both fills from its first value and rolls
    d = write_walker_export(tmp_path / "w", g1_cfg, torchscript_path, history=history)
    policy = load_policy(g1_cfg, d, None)
    command = np.array([0.4, -0.2, 0.3])
    ctl = PolicyController(g1_cfg, policy, tick_dt=0.002, command=command)
    legs = [policy.cfg.joint_names.index(j) for j in g1_cfg.joint_names[:12]]  # rl_gym's joints: SDK 0-11
    default = np.array([-0.1, 0.0, 0.0, 0.3, -0.2, 0.0] * 2)
    net = rebuild_recurrent_policy(torchscript_path)
    rng = np.random.default_rng(1)
    n = g1_cfg.n

    def state() -> RobotState:
        quat = rng.normal(size=4)
        return RobotState(t=0.0, tick=0, q=rng.uniform(-0.3, 0.3, n), dq=rng.normal(0, 1, n), tau_est=np.zeros(n),
                          quat_wxyz=quat / np.linalg.norm(quat), gyro=rng.normal(0, 1, 3), acc=np.array([0, 0, 9.81]))

    out = JointCommand.zero_torque(n)
    ctl.reset(state())
    seen: list[np.ndarray] = []
    last = np.zeros(12)
    for k in range(1, 7):
        s = state()
        for _ in range(ctl.decimation):
            ctl.step(s, out)
        a = 2 * np.pi * (k * 0.02 % GAIT_PERIOD) / GAIT_PERIOD
        seen.append(np.concatenate([s.gyro * 0.25, _gravity(s.quat_wxyz), command * [2.0, 2.0, 0.25],
                                    s.q[:12] - default, s.dq[:12] * 0.05, last, [np.sin(a), np.cos(a)]]))
        window = ([seen[0]] * history + seen)[-history:]
        with torch.no_grad():
            h, _ = net.memory(torch.tensor(np.stack(window), dtype=torch.float32).unsqueeze(1))
            want = net.actor(h[-1, 0]).numpy()
        action = np.array(ctl.last_action)
        np.testing.assert_allclose(action[legs], want, atol=2e-5, err_msg=f"step {k}")
        assert not np.delete(action, legs).any()  # the upper body: action 0, held at its offset
        last = action[legs]


def test_gvhc_run_walks_it_with_no_other_flag(walker, tmp_path):
    summary = tmp_path / "s.json"
    proc = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--policy", str(walker), "--lockstep",
                           "--command", "vx=0.5", "--duration", "12", "--no-status", "--summary-json", str(summary)],
                          capture_output=True, text=True, cwd=ROOT, timeout=180)
    assert proc.returncode == 0 and summary.is_file(), proc.stderr
    s = json.loads(summary.read_text())
    assert s["final_mode"] == "RUN" and not s["fell"] and s["run_time_s"] >= 9.99, proc.stderr
    assert s["min_base_height_m"] > 0.6
    # under implicit PD, a deploy.yaml's default (rl_gym trained it with explicit PD): 0.62 measured; under
    # explicit (--pd-model explicit) 0.59; the stateful original 0.47
    assert 0.35 < s["mean_forward_speed_mps"] < 0.7
    assert s["policy_rate_hz_in_run"] == pytest.approx(50.0, rel=0.02)


def test_gvhc_check_passes_its_nominal_scenario(walker, tmp_path, capsys):
    out = tmp_path / "check"
    rc = main(["check", str(walker), "--out", str(out), "--factors", "pd_model", "--scenarios", "0",
               "--duration", "8", "--workers", "1"])
    said = capsys.readouterr()
    assert rc == 0 and "PASS: nominal survived" in said.out, said
    # nominal: a deploy.yaml's implicit PD; explicit (what rl_gym trained it with) is the swept choice
    assert "motor PD model: implicit (the policy's own" in said.err
    nominal = json.loads((out / "check.json").read_text())["nominal"]
    assert nominal["survived"] and nominal["final_mode"] == "RUN" and nominal["values"]["commands"] == "tour"
    assert nominal["vel_error_mps"] < 0.3
