"""`make demo`, shortened: the whole chain on a tiny video (24 frames, 320x240) with a few seconds of
deployment, through the same module scripts/demo.sh runs (app/demo.py). Then the recovered path
followed in lockstep MuJoCo in the recovered scene, and the demo's log replayed."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import pytest

from gvhc.app.demo import HOST_STALL_EXIT, Demo, DemoOptions, render_video, synth_key
from tests.conftest import ROOT

POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"
ARGS = ["--frames", "24", "--width", "320", "--height", "240", "--gaps", "1,2,4,8,16", "--seed", "2"]


def _run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=ROOT, timeout=timeout,
                          env={**__import__("os").environ, "MUJOCO_GL": "egl"})


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo, run once. Exit 0, or HOST_STALL_EXIT: every step ran and the dry run was ended safe by the
    robot's watchdog on a stall of the host that a process measured (see deploy/host_stall.py): then the
    tests hold what must always hold (ended safe, the reason logged) and say so in a warning."""
    out = tmp_path_factory.mktemp("demo")
    p = _run("-m", "gvhc.app.demo", "--out", str(out), *ARGS)
    assert p.returncode in (0, HOST_STALL_EXIT), p.stdout[-3000:] + p.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert (p.returncode == HOST_STALL_EXIT) == bool(s["deployment"]["host_stall"]), s["deployment"]["host_stall"]
    if s["deployment"]["host_stall"]:
        warnings.warn(f"the demo's dry run: {s['deployment']['host_stall']}")
    return out, s, p.stdout


def test_every_artifact_is_written(demo):
    out, s, stdout = demo
    for key, path in s["artifacts"].items():
        assert Path(path).exists(), (key, path)
    run = out / "run"
    for name in ("scene.stl", "scene.xml", "scene_reference.xml", "motion.npz", "reference.npz", "summary.html"):
        assert (run / name).is_file(), name
    assert sorted(p.name for p in (run / "videos").glob("*.mp4")) == ["depth.mp4", "masks.mp4", "mesh.mp4",
                                                                      "points.mp4"]
    assert (out / "reference.mp4").stat().st_size > 10_000
    html = (out / "report.html").read_text()
    assert html.count("<img") >= 5 and "data:image/png;base64," in html
    assert list(s["steps_s"]) == ["synth", "reconstruct", "estimate_motion", "evaluate", "deploy", "report"]
    for log in ("synth", "reconstruct", "estimate_motion", "eval_motion", "virtual_g1", "runtime", "report"):
        assert (out / "logs" / f"{log}.log").stat().st_size > 0, log
    # progress shown, and where everything is
    assert "[1/6]" in stdout and "[6/6]" in stdout and "== GVHC demo: done in" in stdout
    assert str(out / "report.html") in stdout and str(out / "summary.json") in stdout


def test_the_robot_went_through_the_remote_sequence_and_did_not_fall(demo):
    out, s, _ = demo
    dep, h = s["deployment"], s["headline"]
    if dep["host_stall"]:  # ended safe: the watchdog damped during the stall, and the log says why
        rt = dep["runtime"]
        assert rt["final_mode"] == "DAMP" and any(c in rt["exit_reason"] for c in ("stale_state", "overrun_streak",
                                                                                  "lost the robot")), rt
        assert dep["modes"][0] == "PASSIVE->STAND (remote Start)" and h["fell"] is False, dep
        return
    assert dep["remote_sequence_ok"], dep["modes"]
    assert dep["modes"][:3] == ["PASSIVE->STAND (remote Start)", "STAND->RUN (remote A)", "RUN->DAMP (remote Select)"]
    assert h["fell"] is False and dep["min_base_height_m"] > 0.6, dep
    assert h["ticks"] > 2000 and h["overruns"] is not None and h["safety_events"] is not None
    assert dep["runtime"]["run_time_s"] > 2.0 and dep["virtual_g1"]["dropped_bad_crc"] == 0


def test_the_headline_numbers_are_there_and_sane(demo):
    out, s, _ = demo
    h, f = s["headline"], s["path_following"]
    assert h["reconstruction_ate_m"] < 0.05 and h["reconstruction_scale_err_rel"] < 0.05
    assert h["motion_joint_mae_deg"] < 15 and h["motion_root_pos_err_m"] < 0.15
    assert json.loads((out / "eval_reconstruction.json").read_text())["frames"] == 24
    # no trained tracking policy for this reference under policies/: the path follower, said in one line
    assert s["policy"]["line"].startswith("no trained tracking policy for this reference (sha256 ")
    if s["deployment"]["host_stall"]:  # the dry run was damped part-way: its path figures are partial
        return
    # the recovered path is ~0.4 m (1 s of video). Over DDS on a shared 2-core host the virtual G1 stalls for
    # seconds in all (measured: cross-track max 3-12 cm over runs; one clean-clone run reached only 83 % of
    # the path before the scripted Select because stalls ate its RUN time), so the bounds here are loose;
    # the lockstep test below holds the follower to tight ones
    assert f["progress"] > 0.6 and f["cross_track_m_max"] < 0.25, f


def test_the_video_is_cached_by_its_parameters(demo):
    out, s, _ = demo
    o = replace(DemoOptions(), out=out, frames=24, width=320, height=240, seed=2)
    d = Demo(o)
    gt, cached = render_video(d)
    assert cached and gt.name == synth_key(o) and d.steps[0].seconds < 5
    assert synth_key(replace(o, frames=25)) != synth_key(o)


def test_the_recovered_path_is_followed_in_lockstep_in_the_recovered_scene(demo, tmp_path):
    out, _, _ = demo
    run = out / "run"
    summary = tmp_path / "s.json"
    p = _run("-m", "gvhc.app.cli", "run", "--scene", str(run / "scene_reference.xml"), "--policy", str(POLICY),
             "--follow", str(run / "reference.npz"), "--lockstep", "--duration", "6", "--no-status",
             "--summary-json", str(summary))
    assert p.returncode == 0, p.stderr
    s = json.loads(summary.read_text())
    f = s["follow"]
    assert not s["fell"] and f["reached_end"], f
    # measured: cross-track mean 1.1 cm, max 4.2 cm on this 0.4 m path
    assert f["cross_track_m_mean"] < 0.05 and f["cross_track_m_max"] < 0.1, f
    assert f["time_to_end_s"] < f["reference_duration_s"] + 3.0, f


def test_the_demo_log_replays_identically(demo):
    out, _, _ = demo
    p = _run("-m", "gvhc.app.cli", "replay", str(out / "run.mcap"), "--mode", "policy")
    assert p.returncode == 0 and "IDENTICAL" in p.stdout + p.stderr, p.stdout + p.stderr


def test_the_remote_is_timed_from_the_reference_and_a_bad_deployment_is_named():
    from gvhc.app.demo import plan, verdict

    pl = plan(DemoOptions(), reference_s=3.0, start=6.0)
    assert (pl.start, pl.a, pl.select, pl.end) == (6.0, 10.0, 15.9, 17.4)
    assert pl.remote == "start@6,a@10,select@15.9"
    ok = {"headline": {"remote_sequence_ok": True, "fell": False}, "deployment": {"modes": []}}
    assert verdict(ok) == ""
    bad = {"headline": {"remote_sequence_ok": False, "fell": True}, "deployment": {"modes": ["PASSIVE->STAND (x)"]}}
    assert "PASSIVE -> STAND -> RUN -> DAMP: PASSIVE->STAND (x)" in verdict(bad) and "fell" in verdict(bad)


def test_the_recovered_reference_loads_in_the_tracking_environment_at_its_start_pose(demo):
    """Issue 6 -> 7: the reference from the video is what training reads; its first frame stands on the
    recovered terrain, where the deployment scene puts the G1."""
    import numpy as np

    from gvhc.robot.scene_file import load_scene
    from gvhc.runtime.spatial import quat_yaw
    from gvhc.offline.train.config import RandomizationConfig, TrainConfig
    from gvhc.offline.train.env import TrackingEnv

    run = demo[0] / "run"
    still = RandomizationConfig(start_pos_m=0.0, start_yaw_rad=0.0, start_joint_rad=0.0, push_velocity_m_s=0.0)
    env = TrackingEnv(run / "reference.npz", TrainConfig(num_envs=2, threads=1, randomization=still),
                      scene=run / "scene_reference.xml")
    try:
        env.frame[:] = 0
        ref_pelvis = env.motion.body_pos_w[0, 0]
        qpos = np.zeros(env.pool.base_model.nq)
        qpos[:3], qpos[3:7] = ref_pelvis, env.motion.body_quat_w[0, 0]
        qpos[env.pool.qpos_adr] = env.motion.joint_pos[0]
        env.pool.reset(0, qpos, np.zeros(env.pool.base_model.nv))
        lift = env.pool.qpos[0, 2] - ref_pelvis[2]
        assert 0.0 <= lift < 0.01, f"the reference's first frame is {100 * lift:.1f} cm inside the terrain"
    finally:
        env.close()
    start = load_scene(run / "scene_reference.xml")
    np.testing.assert_allclose(start.start_pos[:2], ref_pelvis[:2], atol=1e-4)
    assert abs(quat_yaw(start.start_quat) - quat_yaw(env.motion.body_quat_w[0, 0])) < 1e-3


def test_a_host_stall_ending_is_named_apart_from_a_failure():
    from gvhc.deploy.host_stall import host_stall_ending

    damped = {"exit_reason": "safety: stale_state (forced DAMP at t=5.774 s)", "final_mode": "DAMP",
              "skipped_ticks": 0, "overruns": 0, "lateness_us_max": 257}
    vg = {"stalls": 3, "stalled_s": 0.186, "host_steal_s": 0.01}
    report = host_stall_ending(1, damped, vg)
    assert report.startswith("host stall ended the run safely (safety: stale_state") and "3 stalls, 0.186 s" in report
    assert host_stall_ending(1, damped, {"stalls": 0}) is None  # damped for timing with no stall measured: a failure
    assert host_stall_ending(1, {**damped, "exit_reason": "fell after safety: tilt"}, vg) is None
    assert host_stall_ending(0, damped, vg) is None
