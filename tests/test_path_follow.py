"""The path follower (controllers/path_follow.py): its maths without a simulator, then the walking policy
steered along a curved path in lockstep MuJoCo (`gvhc run --follow --lockstep`), error measured and bounded."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gvhc.controllers.path_follow import FollowConfig, FollowOperator, RootPath, clamp_command, distance_to_path, \
    follow_command, load_root_path, path_from_samples, project, smooth, wrap  # fmt: skip
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.records import BasePose, Mode
from gvhc.runtime.spatial import quat_yaw
from gvhc.controllers.velocity_command import VelocityCommand

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"


def _quat_yaw(yaw: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1)


def _line(length: float = 2.0, speed: float = 0.5, fps: float = 50.0, yaw: float = 0.0) -> RootPath:
    n = int(round(length / speed * fps)) + 1
    d = np.linspace(0.0, length, n)
    xy = np.stack([d * math.cos(yaw), d * math.sin(yaw)], axis=1)
    return path_from_samples(xy, np.full(n, yaw), fps)


def write_reference(path: Path, xy: np.ndarray, yaw: np.ndarray, fps: float = 50.0, z: float = 0.78) -> Path:
    """A minimal reference file (the fields --follow reads): the pelvis and one other body."""
    T = len(xy)
    pos = np.zeros((T, 2, 3))
    pos[:, 0, :2], pos[:, 0, 2] = xy, z
    quat = np.zeros((T, 2, 4))
    quat[:, 0], quat[:, 1, 0] = _quat_yaw(yaw), 1.0
    np.savez(path, fps=np.array(fps), body_names=np.array(["pelvis", "torso_link"]), body_pos_w=pos, body_quat_w=quat)
    return path


def arc_samples(radius: float = 2.0, speed: float = 0.45, duration: float = 8.0, sway: float = 0.03,
                fps: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
    """A left turn on a circle through the origin, heading along it, with the gait's lateral sway."""
    t = np.arange(int(duration * fps)) / fps
    th = speed * t / radius
    side = sway * np.sin(2 * np.pi * t / 0.8)
    xy = np.stack([radius * np.sin(th) - np.sin(th) * side, radius * (1 - np.cos(th)) + np.cos(th) * side], axis=1)
    return xy, th


# ------------------------------------------------------------------------------------------------ maths


def test_yaw_and_wrap():
    yaw = np.array([-3.0, -1.0, 0.0, 0.5, 3.0])
    assert np.allclose(quat_yaw(_quat_yaw(yaw)), yaw)
    # a pitched pelvis keeps its heading
    pitch = np.array([math.cos(0.2), 0.0, math.sin(0.2), 0.0])
    q = np.array([math.cos(0.35), 0, 0, math.sin(0.35)])
    w1, v1, w2, v2 = q[0], q[1:], pitch[0], pitch[1:]
    qp = np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])
    assert quat_yaw(qp) == pytest.approx(0.7)
    assert wrap(3 * math.pi) == pytest.approx(-math.pi) and wrap(0.5) == pytest.approx(0.5)


def test_smooth_keeps_lines_and_removes_a_full_period():
    t = np.arange(200) / 50.0
    line = np.stack([0.5 * t, -0.2 * t], axis=1)
    assert np.allclose(smooth(line, 41), line)  # point reflection at the ends keeps a constant velocity
    sway = 0.03 * np.sin(2 * np.pi * t / 0.8)
    assert np.abs(smooth(sway, 41)[20:-20]).max() < 0.03 * 0.05  # one period averages out
    short = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert np.allclose(smooth(short, 41), short)


def test_path_from_samples_drops_standstill_and_measures_the_reference_speed():
    xy = np.concatenate([np.zeros((25, 2)), np.stack([np.linspace(0, 1, 101), np.zeros(101)], axis=1)])
    path = path_from_samples(xy, np.zeros(len(xy)), 50.0, smooth_s=0.0)
    assert np.all(np.diff(path.s) > 0) and path.length == pytest.approx(1.0)
    assert path.speed_at(0.5) == pytest.approx(0.5, rel=1e-6)  # 0.01 m per 1/50 s
    still = path_from_samples(np.zeros((10, 2)), np.full(10, 0.3), 50.0)
    assert len(still.s) == 1 and still.length == 0.0 and still.heading(1.0) == pytest.approx(0.3)


def test_project_finds_the_nearest_point_inside_the_window():
    # an out-and-back path: the window decides which leg the robot is on
    d = np.linspace(0, 1, 51)
    xy = np.concatenate([np.stack([d, np.zeros(51)], 1), np.stack([d[::-1][1:], np.full(50, 0.2)], 1)])
    path = path_from_samples(xy, np.zeros(len(xy)), 50.0, smooth_s=0.0)
    s, dist = project(path, np.array([0.3, 0.05]), 0.0, 0.6)
    assert s == pytest.approx(0.3, abs=1e-9) and dist == pytest.approx(0.05)
    s, dist = project(path, np.array([0.3, 0.15]), path.length - 1.0, path.length)
    assert dist == pytest.approx(0.05) and s > 1.2
    assert distance_to_path(path, np.array([[0.3, 0.1], [1.5, 0.0]])) == pytest.approx([0.1, 0.5])


def test_clamp_keeps_the_direction():
    v = clamp_command(np.array([1.6, 0.4]), 2.0, (0.8, 0.4, 1.0))
    assert v == pytest.approx([0.8, 0.2, 1.0])
    v = clamp_command(np.array([0.2, -0.8]), -0.3, (0.8, 0.4, 1.0))
    assert v == pytest.approx([0.1, -0.4, -0.3])


def test_on_the_path_the_command_is_the_reference_speed_straight_ahead():
    path = _line(speed=0.5, yaw=0.7)
    p = path.point(0.8)
    st = follow_command(path, FollowConfig(), p, 0.7, 0.7)
    assert st.s == pytest.approx(0.8, abs=1e-6) and st.cross_track_m < 1e-9 and not st.done
    assert st.cmd == pytest.approx([0.5, 0.0, 0.0], abs=1e-6)


def test_off_the_path_it_steers_back_and_turns_to_the_reference_heading():
    path = _line(speed=0.5)
    st = follow_command(path, FollowConfig(), np.array([0.5, 0.2]), 0.3, 0.4)  # left of the path, turned left
    assert st.cross_track_m == pytest.approx(0.2, abs=1e-6)
    vx, vy, wz = st.cmd
    assert vx > 0.2 and vy < -0.1 and wz < -0.3  # forward, to the right, turning right
    assert math.hypot(vx, vy) == pytest.approx(0.5, rel=1e-6)


def test_a_turn_is_fed_forward_and_commands_stay_in_the_trained_range():
    xy, th = arc_samples(radius=1.0, speed=0.6, sway=0.0)
    path = path_from_samples(xy, th, 50.0)
    s = 1.0
    st = follow_command(path, FollowConfig(), path.point(s), path.heading(s), s)
    assert st.cmd[2] == pytest.approx(0.6 / 1.0, rel=0.1)  # yaw rate = speed / radius
    fast = path_from_samples(xy * 4, th, 50.0)  # 2.4 m/s: beyond the walker
    st = follow_command(fast, FollowConfig(), fast.point(s) + [0.0, 1.0], fast.heading(s) + 2.0, s)
    vx, vy, wz = st.cmd
    assert abs(vx) <= 0.8 + 1e-12 and abs(vy) <= 0.4 + 1e-12 and abs(wz) <= 1.0 + 1e-12


def test_progress_never_goes_back_and_the_end_is_held():
    path = _line(length=1.0)
    st = follow_command(path, FollowConfig(), np.array([0.1, 0.0]), 0.0, 0.5)
    assert st.s == 0.5
    cfg = FollowConfig()
    end = follow_command(path, cfg, np.array([1.0 - 0.01, 0.0]), 0.0, 0.99)
    assert end.done and np.allclose(end.cmd[:2], end.hold_i)  # inside the dead band: only the integral's bit
    near = follow_command(path, cfg, np.array([0.85, 0.0]), 0.0, 0.8)
    assert not near.done and near.cmd[0] - near.hold_i[0] == pytest.approx(cfg.k_arrive * 0.15)  # slowing into the end
    past = follow_command(path, cfg, np.array([1.1, 0.0]), 0.0, 1.0)
    assert past.cmd[0] < 0  # overshot: back to the end point
    # still short of the end but walking at it fast: it brakes for where it will be when it answers
    late = follow_command(path, cfg, np.array([0.8, 0.0]), 0.0, 0.75, v_xy=np.array([0.5, 0.0]))
    assert late.cmd[0] < 0 and follow_command(path, cfg, np.array([0.8, 0.0]), 0.0, 0.75).cmd[0] > 0
    # a steady push past the end winds the integral up against it (the walker's drift), bounded
    i = np.zeros(2)
    for _ in range(500):
        i = follow_command(path, cfg, np.array([1.1, 0.0]), 0.0, 1.0, i, 0.02).hold_i
    assert i[0] == pytest.approx(-cfg.hold_i_max_mps) and i[1] == pytest.approx(0.0)


class _Machine:
    def __init__(self, mode: Mode) -> None:
        self.mode = mode


def test_the_operator_steers_only_in_run_at_its_own_rate_and_reports():
    path = _line(length=1.0, speed=0.5)
    pose = BasePose(np.array([0.0, 0.0, 0.78]))
    gate = VelocityCommand([-1.0, -0.5, -1.0], [1.0, 0.5, 1.0], [4.0, 4.0, 8.0], default=(0.9, 0.4, 0.9))
    cmd = gate.target  # what the follower commanded (the policy sees it rate-limited)
    op = FollowOperator(path, gate, lambda: pose, update_dt=0.02)
    op.poll(0.0, _Machine(Mode.STAND))
    assert np.all(cmd == 0.0)
    m = _Machine(Mode.RUN)
    for k in range(120):  # polled every 10 ms, updated every 20 ms
        pose.pos_w[0] = min(0.0125 * k, 1.0)
        op.poll(k * 0.01, m)
    assert op.record.t_run_start == 0.0 and len(op.record.t) == 60
    s = op.summary()
    assert s["reached_end"] and s["progress"] == pytest.approx(1.0) and s["cross_track_m_max"] < 1e-9
    assert s["time_to_end_s"] > 0 and s["path_length_m"] == pytest.approx(1.0)
    op_none = FollowOperator(path, gate, lambda: None)
    op_none.poll(0.0, m)
    assert op_none.record.no_pose == 1 and np.all(cmd == 0.0)


def test_bad_reference_files_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_root_path(tmp_path / "nope.npz")
    np.savez(tmp_path / "x.npz", fps=np.array(50.0))
    with pytest.raises(ConfigError, match="not a reference file"):
        load_root_path(tmp_path / "x.npz")
    xy, th = arc_samples(duration=1.0)
    ref = write_reference(tmp_path / "r.npz", xy, th)
    with pytest.raises(ConfigError, match="no body 'head'"):
        load_root_path(ref, body="head")


def _gvhc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gvhc.app.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def test_follow_needs_a_velocity_policy_and_a_position(tmp_path):
    xy, th = arc_samples(duration=1.0)
    ref = write_reference(tmp_path / "r.npz", xy, th)
    p = _gvhc("run", "--follow", str(ref), "--duration", "0.1", "--schedule", "stand@0")
    assert p.returncode == 2 and "--follow steers a velocity-command policy" in p.stderr
    p = _gvhc("run", "--policy", str(POLICY), "--follow", str(ref), "--command", "vx=0.3", "--duration", "0.1")
    assert p.returncode == 2 and "--follow and --command" in p.stderr
    p = _gvhc("run", "--bridge", "dds", "--domain", "231", "--arm", "--policy", str(POLICY), "--follow", str(ref),
              "--duration", "0.1")
    assert p.returncode == 2 and "--sim-ground-truth" in p.stderr, p.stderr


# ------------------------------------------------------------------------------ in lockstep MuJoCo


def test_the_walker_follows_a_curved_path_in_lockstep(tmp_path):
    """A 3.6 m left turn (radius 2 m, 0.45 m/s, with 3 cm of gait sway) from the default start pose."""
    xy, th = arc_samples()
    ref = write_reference(tmp_path / "arc.npz", xy, th)
    summary = tmp_path / "s.json"
    p = _gvhc("run", "--policy", str(POLICY), "--follow", str(ref), "--lockstep", "--duration", "13",
              "--no-status", "--summary-json", str(summary))
    assert p.returncode == 0, p.stderr
    s = json.loads(summary.read_text())
    f = s["follow"]
    assert not s["fell"] and s["final_mode"] == "RUN"
    assert f["reached_end"] and f["progress"] == pytest.approx(1.0), f
    # measured: mean 4.4 cm, max 7 cm (the robot's own pelvis sways +-3 cm about the smoothed path)
    assert f["cross_track_m_mean"] < 0.08 and f["cross_track_m_max"] < 0.15, f
    # measured 9.1 s for the reference's 8.0 s (the walker takes a second to get going)
    assert f["time_to_end_s"] < f["reference_duration_s"] + 3.0, f
    assert "follow: path_length_m=" in p.stdout
