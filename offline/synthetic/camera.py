"""A hand-held exocentric camera path: a slow arc around the walking robot with smooth shake.

Poses are T_world_cam (4, 4) in the OpenCV camera convention (x right, y down, z forward); MuJoCo's
cameras look along -z with y up, i.e. R_mj = R_cv @ diag(1, -1, -1).
"""

from __future__ import annotations

import numpy as np

CV_FROM_MJ = np.diag([1.0, -1.0, -1.0])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_world_cam (4, 4), OpenCV axes, camera at eye looking at target, world z up."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def camera_path(targets_w: np.ndarray, fps: float, seed: int) -> np.ndarray:
    """(T, 4, 4) camera poses following targets_w (T, 3) (the robot's pelvis), seeded shake."""
    rng = np.random.default_rng(seed)
    T = len(targets_w)
    t = np.arange(T) / fps
    # smooth the target so the camera does not bob with every step
    k = max(1, int(fps // 2))
    pad = np.pad(targets_w, ((k, k), (0, 0)), mode="edge")
    smooth = np.stack([np.convolve(pad[:, i], np.ones(2 * k + 1) / (2 * k + 1), mode="valid") for i in range(3)], 1)
    phase0 = rng.uniform(-0.4, 0.4)
    angle = -np.pi / 2 + phase0 + 0.25 * np.sin(2 * np.pi * t / (T / fps) * 0.5)  # arc beside the path
    radius = 3.2 + 0.2 * np.sin(2 * np.pi * 0.11 * t + rng.uniform(0, 6))
    shake = np.stack([0.03 * np.sin(2 * np.pi * f * t + p) for f, p in zip((0.7, 1.3, 0.9), rng.uniform(0, 6, 3))], 1)
    out = np.empty((T, 4, 4))
    for i in range(T):
        c = smooth[i]
        eye = c + np.array([radius[i] * np.cos(angle[i]), radius[i] * np.sin(angle[i]), 0.75]) + shake[i]
        out[i] = look_at(eye, c + np.array([0.0, 0.0, -0.1]) + 0.5 * shake[i])
    return out
