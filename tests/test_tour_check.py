"""``gvhc check --suite tour``: the standard disturbance tour on the shipped policy, end to end (a shortened
tour: 2 waypoints of the published 5 s each), where its punches land, and its bad input."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from gvhc.app.cli import main
from gvhc.robustness.tour import Punch
from tests.conftest import ROOT

POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"


def test_gvhc_check_suite_tour_on_the_shipped_policy(tmp_path, capsys):
    out = tmp_path / "tour"
    rc = main(["check", str(POLICY), "--suite", "tour", "--runs", "2", "--tour-waypoints", "2", "--workers", "1",
               "--min-survival", "0", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    doc = json.loads((out / "check.json").read_text())
    p, s = doc["protocol"], doc["summary"]
    assert (p["waypoints"], p["walk_s"], p["force_max_n"], p["punch_s"]) == (2, 10.0, 600.0, 0.08)
    assert doc["meta"]["published_protocol"]["walk_s"] == 60.0 and doc["meta"]["seeds"] == [0, 1]
    assert s["runs"] == 2 and s["completed"] + s["falls"] + s["lost_control"] == 2
    for r in doc["runs"]:
        sc = r["score"]
        assert len(r["punches"]) == 2 and len(r["goals_w"]) == len(sc["segments"]) >= 1
        if sc["completed"]:  # the shipped walker reaches its waypoints under the first, lighter punches
            assert len(sc["segments"]) == 2 and sc["pos_err_cm"] < 60.0
    assert s["completion_pct"] == 50.0 * s["completed"]
    # the table: this run beside the published rows, in the published units
    assert "unitree_rl_gym_g1.onnx (gvhc, MuJoCo, 2 runs)" in text and "rl_gym (published)" in text
    assert "pos err cm" in text and "yaw err deg" in text
    page = (out / "check.html").read_text()
    assert "How this tour differs from the published one" in page and "data:image/png;base64," in page


def test_a_punch_acts_at_its_joint_anchor_for_its_duration(g1_cfg):
    from gvhc.bridges.mujoco_bridge import MujocoBridge, SimOptions
    from gvhc.robustness.tour_run import PunchBridge

    sim = MujocoBridge(g1_cfg, SimOptions())
    sim.reset("default")
    names = list(g1_cfg.joint_names)
    k = names.index("left_knee_joint")
    punch = Punch(0.01, k, (0.0, 0.6, 0.8), 500.0)
    pb = PunchBridge(sim, names, [punch], walk_t0=0.0, punch_s=0.08)
    j = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_JOINT, "left_knee_joint")
    b = sim.model.jnt_bodyid[j]
    seen = []
    for _ in range(60):  # 0.12 s at 2 ms
        pb.read()
        f = sim.data.xfrc_applied[b].copy()
        on = bool(np.any(f))
        seen.append(on)
        if on:
            assert np.allclose(f[:3], [0.0, 300.0, 400.0])
            r = sim.data.xanchor[j] - sim.data.xipos[b]
            assert np.allclose(f[3:], np.cross(r, f[:3]))
            assert np.count_nonzero(np.abs(sim.data.xfrc_applied).sum(axis=1)) == 1  # that body only
        sim.step()
    assert sum(seen) == 40 and pb.landed  # 0.08 s of 2 ms steps
    assert not np.any(sim.data.xfrc_applied)


@pytest.mark.parametrize("args, says", [
    (["--runs", "0"], "--runs 0"),
    (["--tour-waypoints", "0"], "--tour-waypoints 0"),
    (["--scene", "x.xml"], "drop --scene"),
    (["--ray", "auto"], "drop --ray"),
    (["--workers", "0"], "--workers 0"),
    (["--suite", "tour", "--min-survival", "2"], "--min-survival 2"),
])
def test_bad_tour_input_is_refused_in_one_line(tmp_path, capsys, args, says):
    rc = main(["check", str(POLICY), "--suite", "tour", "--out", str(tmp_path / "x"), *args])
    err = capsys.readouterr().err
    assert rc == 2 and says in err and err.count("\n") == 1, err


def test_a_missing_policy_is_named(tmp_path, capsys):
    rc = main(["check", str(tmp_path / "nope.onnx"), "--suite", "tour", "--out", str(tmp_path / "x")])
    assert rc == 2 and "nope.onnx: policy file not found" in capsys.readouterr().err
