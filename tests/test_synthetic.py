"""The synthetic benchmark renders a walking G1 with ground truth that agrees with itself."""

from __future__ import annotations

import subprocess
import sys

import json

import numpy as np
from scipy.spatial.transform import Rotation

from tests.conftest import ROOT


def _distance_to_scene(points_w: np.ndarray, props: list[dict]) -> np.ndarray:
    """Distance [m] of (N, 3) world points to the floor plane and the box props, computed independently."""
    best = np.abs(points_w[:, 2])
    for p in props:
        R = Rotation.from_euler("ZY", [p["yaw"], p["pitch"]]).as_matrix()  # yaw, then pitch about the new y
        local = (points_w - np.array(p["center"])) @ R
        q = np.abs(local) - np.array(p["half"])
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        inside = np.minimum(q.max(axis=1), 0.0)
        best = np.minimum(best, np.abs(outside + inside))
    return best


def test_synth_writes_consistent_ground_truth(tmp_path):
    out = tmp_path / "bench"
    proc = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "synth", "--scene", "steps", "--out", str(out),
                           "--frames", "8", "--width", "160", "--height", "90", "--seed", "3"],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    T, H, W = 8, 90, 160  # 90 rows: no multiple of 8 or 16, which a video encoder's blocks would pad
    K = np.load(out / "intrinsics.npz")["K"]
    cams = np.load(out / "cameras.npz")["T_world_cam"]
    geo = np.load(out / "geometry.npz")
    masks = np.load(out / "masks.npz")["masks"]
    robot = np.load(out / "robot.npz")
    assert K.shape == (T, 3, 3) and cams.shape == (T, 4, 4)
    assert geo["points"].shape == (T, H, W, 3) and geo["points"].dtype == np.float32
    assert geo["valid"].shape == masks.shape == (T, H, W)
    assert robot["qpos"].shape == (T, 36) and list(robot["joint_names"])[3] == "left_knee_joint"
    assert (out / "video.mp4").stat().st_size > 1000
    import imageio.v2 as iio

    with iio.get_reader(out / "video.mp4") as video:
        frames = [f for f in video]
    assert len(frames) == T and all(f.shape[:2] == (H, W) for f in frames)  # what reconstruct will compare
    # rotations are orthonormal, the camera looks at the robot, and the robot is seen in every frame
    for Tc in cams:
        np.testing.assert_allclose(Tc[:3, :3] @ Tc[:3, :3].T, np.eye(3), atol=1e-9)
    assert masks.reshape(T, -1).any(axis=1).all()
    props = json.loads((out / "synth.json").read_text())["props"]
    assert (out / "scene.ply").stat().st_size > 500
    for i in range(T):
        pts = geo["points"][i].reshape(-1, 3).astype(np.float64)
        keep = geo["valid"][i].ravel() & ~masks[i].ravel()
        world = pts[keep] @ cams[i][:3, :3].T + cams[i][:3, 3]
        # every background point lies on the static scene surface (floor or a prop), to render precision
        dist = _distance_to_scene(world, props)
        assert np.percentile(dist, 95) < 0.01, np.percentile(dist, [50, 95, 99])
        # robot points lie around the G1's pelvis, which is the simulated root position
        rob = pts[geo["valid"][i].ravel() & masks[i].ravel()] @ cams[i][:3, :3].T + cams[i][:3, 3]
        assert np.linalg.norm(np.median(rob, axis=0)[:2] - robot["qpos"][i, :2]) < 0.3
    # the camera moves (hand-held), the robot walks forward
    assert np.linalg.norm(cams[-1][:3, 3] - cams[0][:3, 3]) > 0.01
    assert robot["qpos"][-1, 0] > robot["qpos"][0, 0]
