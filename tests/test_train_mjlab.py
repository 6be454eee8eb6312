"""The whole mjlab path on the CPU: a run's reference -> `gvhc train --engine mjlab` (mjlab 1.6.0 itself, 2
iterations on 4 environments) -> mjlab's ONNX -> `gvhc run` with no YAML; and on a run with a height field:
the terrain in mjlab's compiled model and the CPU environment's randomisation in its event terms. Needs the
mjlab venv, which `make test` builds (make setup-mjlab); skipped, with the reason, only where it could not
be built. The task file's own tests (what the project writes for mjlab) need no mjlab."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gvhc.offline.train.config import RandomizationConfig
from gvhc.offline.train.easy_reference import stepping_in_place
from gvhc.offline.train.mjlab_engine import VENV_PYTHON
from gvhc.offline.train.mjlab_task import MjlabTaskError, scene_height_fields, write_task
from gvhc.robot.assets import mjcf_path
from gvhc.robot.config import load_robot_config
from gvhc.robot.scene_file import scene_xml, write_hfield
from tests.conftest import ROOT

X0, Y0, RES = -1.0, -1.2, 0.04  # the test height field's corner and cell [m]


def _height_field_scene(d: Path) -> np.ndarray:
    """RUN_DIR/scene_motion.xml + .hfield (the form `gvhc estimate-motion` writes): flat where the robot
    stands, a 10 cm block 0.8 m ahead; returns the heights (rows along y, columns along x)."""
    d.mkdir(parents=True, exist_ok=True)
    H = np.zeros((51, 61))
    H[20:30, 45:55] = 0.1
    write_hfield(d / "scene_motion.hfield", H)
    g1 = mjcf_path(load_robot_config("g1_29dof").mjcf)
    (d / "scene_motion.xml").write_text(scene_xml([], g1, np.zeros(3), np.array([1.0, 0, 0, 0]),
                                                  hfield=(d / "scene_motion.hfield", H, X0, Y0, RES)))
    return H


def _centre(H: np.ndarray) -> list[float]:
    return [X0 + 0.5 * (H.shape[1] - 1) * RES, Y0 + 0.5 * (H.shape[0] - 1) * RES]

FAILED = ROOT / ".venv-mjlab.failed"  # written by the Makefile when scripts/setup-mjlab.sh failed


def _mjlab_or_skip() -> None:
    # the Makefile's stamp, not the interpreter: a venv whose install failed half-way has a python too
    if not (VENV_PYTHON.parents[1] / ".setup-done").is_file():
        why = FAILED.read_text().strip() if FAILED.is_file() else "not built (run make setup-mjlab)"
        pytest.skip(f"the mjlab venv could not be built: {why}")


def test_train_on_mjlab_then_run_its_onnx(tmp_path):
    _mjlab_or_skip()
    run = tmp_path / "run"
    stepping_in_place(run, stand_s=0.3, step_s=0.5)
    out = tmp_path / "mj"
    proc = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "train", str(run), "--engine", "mjlab",
                           "--iterations", "2", "--num-envs", "4", "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "no GPU: training on the CPU" in proc.stderr and "terrain: plane (the run has no scene file" in proc.stderr
    assert "iteration 2/2" in proc.stderr and "steps/s" in proc.stderr
    onnx = out / "policy.onnx"
    assert onnx.is_file() and (out / "mjlab_train.log").is_file() and any((out / "logs").rglob("model_*.pt"))
    # one command from the run directory to a deployable file, evaluated by the project's own evaluation
    ev = json.loads((out / "eval" / "eval.json").read_text())
    assert "evaluated on flat ground" in proc.stdout and ev["frames"] >= 40 and ev["policy_steps_tracked"] >= 1
    summary = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--policy", str(onnx), "--lockstep",
                        "--duration", "4", "--schedule", "stand@0,run@2", "--no-status", "--summary-json", str(summary)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    s = json.loads(summary.read_text())
    assert s["policy_rate_hz_in_run"] == pytest.approx(50.0, rel=0.02), r.stderr
    assert s["final_mode"] == "RUN" or (r.returncode != 0 and s["exit_reason"]), r.stderr


def test_without_the_mjlab_venv_the_message_says_how_to_build_it(tmp_path, monkeypatch):
    monkeypatch.setenv("GVHC_MJLAB_PYTHON", str(tmp_path / "none" / "python"))
    run = tmp_path / "run"
    run.mkdir()
    proc = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "train", str(run), "--engine", "mjlab"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode != 0 and "make setup-mjlab" in proc.stderr and "Traceback" not in proc.stderr


def test_the_task_file_carries_the_scenes_height_field_as_mujoco_compiles_it(tmp_path):
    H = _height_field_scene(tmp_path)
    (hf,) = scene_height_fields(tmp_path / "scene_motion.xml")
    assert hf.elevation.shape == H.shape and hf.pos[:2] == pytest.approx(_centre(H))
    assert np.allclose(hf.heights(), H, atol=1e-6)  # the surface `gvhc run --scene` and the CPU trainer collide with
    task = write_task(tmp_path / "mjlab", tmp_path / "scene_motion.xml")
    t = json.loads(task.path.read_text())
    assert t["randomization"]["friction"] == list(RandomizationConfig().friction)
    assert np.array_equal(np.load(tmp_path / "mjlab" / t["terrain"]["hfields"][0]["data_file"]), hf.elevation)
    assert "terrain: the run's height field" in task.terrain_line() and "51x61 cells" in task.terrain_line()
    assert write_task(tmp_path / "flat", None).terrain_line().startswith("terrain: plane")
    box = tmp_path / "box.xml"
    box.write_text('<mujoco><worldbody><geom name="rock" type="box" size="0.1 0.1 0.1"/></worldbody></mujoco>')
    with pytest.raises(MjlabTaskError, match="rock \\(box\\)"):
        scene_height_fields(box)


def test_train_on_mjlab_over_the_runs_height_field_with_the_cpu_randomisation(tmp_path):
    _mjlab_or_skip()
    run = tmp_path / "run"
    stepping_in_place(run, stand_s=0.3, step_s=0.5)
    H = _height_field_scene(run)
    out = tmp_path / "mj"
    proc = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "train", str(run), "--engine", "mjlab",
                           "--iterations", "1", "--num-envs", "2", "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "terrain: the run's height field" in proc.stderr and "terrain compiled: 1 height field" in proc.stderr
    assert "iteration 1/1" in proc.stderr and "evaluated in" in proc.stdout  # evaluated where it trained
    info = json.loads((out / "mjlab_env.json").read_text())
    # the terrain in mjlab's compiled MjModel: the run's grid, at its world pose, with its heights
    (hf,) = info["terrain"]["hfields"]
    assert (hf["nrow"], hf["ncol"]) == H.shape and hf["pos"][:2] == pytest.approx(_centre(H), abs=1e-6)
    assert hf["size"][:2] == pytest.approx([0.5 * (H.shape[1] - 1) * RES, 0.5 * (H.shape[0] - 1) * RES])
    assert hf["z_min"] == pytest.approx(0.0, abs=1e-6) and hf["z_max"] == pytest.approx(0.1, rel=1e-5)
    assert hf["heights_sum"] == pytest.approx(H.sum(), rel=1e-4)
    assert hf["priority"] == 0  # the feet (priority 1) decide the friction, which foot_friction randomises
    assert info["terrain"]["planes"] == ["terrain"] and info["terrain"]["env_origins"] == [[0.0, 0.0, 0.0]]
    assert info["sim"]["nconmax"] >= 70
    # the CPU environment's randomisation, registered as mjlab event terms with its ranges, and drawn in them
    r, ev = RandomizationConfig(), info["events"]
    assert ev["foot_friction"]["mode"] == "startup" and ev["foot_friction"]["params"]["ranges"] == list(r.friction)
    assert ev["added_mass"]["func"] == "body_mass" and ev["added_mass"]["params"]["operation"] == "add"
    assert ev["added_mass"]["params"]["ranges"] == list(r.added_mass_kg)
    assert ev["added_mass"]["params"]["asset"]["body_names"] == ["torso_link"]
    v = r.push_velocity_m_s
    assert ev["push_robot"]["mode"] == "interval" and ev["push_robot"]["interval_range_s"] == list(r.push_interval_s)
    assert ev["push_robot"]["params"]["velocity_range"] == {"x": [-v, v], "y": [-v, v]}
    mu, dm = np.array(info["sampled"]["foot_friction"]), np.array(info["sampled"]["torso_added_mass_kg"])
    assert mu.shape == (2, 14) and np.ptp(mu, axis=1).max() == 0.0  # one coefficient per env, shared by its feet
    assert (r.friction[0] <= mu).all() and (mu <= r.friction[1]).all()
    assert dm.shape == (2,) and (r.added_mass_kg[0] - 1e-6 <= dm).all() and (dm <= r.added_mass_kg[1] + 1e-6).all()
    ((lo, hi, _),) = info["actuator_delay"]
    assert (lo, hi) == (0, info["sim"]["decimation"])  # 0..one policy step, as the CPU env's delay
    m = info["motion"]
    assert m["pose_range"] == {"x": [-r.start_pos_m, r.start_pos_m], "y": [-r.start_pos_m, r.start_pos_m],
                               "yaw": [-r.start_yaw_rad, r.start_yaw_rad]}
    assert m["velocity_range"] == {} and m["joint_position_range"] == [-r.start_joint_rad, r.start_joint_rad]
    assert info["actor_noise"] == {"base_ang_vel": [-r.noise_ang_vel, r.noise_ang_vel],
                                   "joint_pos": [-r.noise_joint_pos, r.noise_joint_pos],
                                   "joint_vel": [-r.noise_joint_vel, r.noise_joint_vel],
                                   "motion_anchor_ori_b": [-r.noise_anchor_ori, r.noise_anchor_ori]}


def test_mujoco_warps_height_field_overflow_warnings_are_counted_not_logged_one_by_one():
    from gvhc.offline.train.mjlab_engine import OverflowCounter

    c = OverflowCounter()
    warning = ["height field collision overflow, number of collisions >= 50 - please adjust resolution: \n",
               " decrease the number of hfield rows/cols or modify size of colliding geom\n"]
    assert all(c.take(line) for line in warning * 3) and not c.take("iteration 1/2  steps/s 60\n")
    assert c.flush() == "(mujoco_warp: height field collision overflow x3 since the last line)"
    assert c.pending == 0 and c.total == 3
