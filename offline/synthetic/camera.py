"""Hand-held exocentric camera paths: a slow arc beside the walking robot (``orbit``), or an operator walking
behind it and panning (``follow``); both with smooth shake.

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


def _smoothed(x: np.ndarray, fps: float) -> np.ndarray:
    """(T, D) -> a moving average over half a second (the camera does not bob with every step)."""
    k = max(1, int(fps // 2))
    pad = np.pad(x, ((k, k), (0, 0)), mode="edge")
    return np.stack([np.convolve(pad[:, i], np.ones(2 * k + 1) / (2 * k + 1), mode="valid")
                     for i in range(x.shape[1])], 1)


def camera_path(targets_w: np.ndarray, fps: float, seed: int) -> np.ndarray:
    """(T, 4, 4) camera poses arcing beside targets_w (T, 3) (the robot's pelvis), seeded shake."""
    rng = np.random.default_rng(seed)
    T = len(targets_w)
    t = np.arange(T) / fps
    smooth = _smoothed(targets_w, fps)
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


def follow_path(targets_w: np.ndarray, yaw_w: np.ndarray, fps: float, seed: int) -> np.ndarray:
    """(T, 4, 4) poses of an operator walking behind and to the right of the robot (pelvis targets_w (T, 3),
    heading yaw_w (T,) [rad]), at eye height, with a walker's bob and sway, panning across the scene and back."""
    rng = np.random.default_rng(seed)
    T = len(targets_w)
    t = np.arange(T) / fps
    smooth = _smoothed(targets_w, fps)
    yaw = _smoothed(np.unwrap(yaw_w)[:, None], fps)[:, 0]
    ahead = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(T)], 1)
    left = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros(T)], 1)
    step_hz = rng.uniform(1.6, 2.0)  # the operator's cadence
    bob = 0.025 * np.sin(2 * np.pi * step_hz * t)[:, None] * np.array([0.0, 0.0, 1.0])
    sway = 0.02 * np.sin(np.pi * step_hz * t + rng.uniform(0, 6))[:, None] * left
    shake = np.stack([0.02 * np.sin(2 * np.pi * f * t + p) for f, p in zip((0.7, 1.3, 0.9), rng.uniform(0, 6, 3))], 1)
    pan = 0.9 * np.sin(2 * np.pi * t / max(t[-1], 1e-9) + rng.uniform(-0.3, 0.3))[:, None] * left  # one sweep
    out = np.empty((T, 4, 4))
    for i in range(T):
        eye = smooth[i] - 2.3 * ahead[i] - 1.9 * left[i] + np.array([0.0, 0.0, 0.75]) + bob[i] + sway[i] + shake[i]
        out[i] = look_at(eye, smooth[i] + 0.6 * ahead[i] + pan[i] + np.array([0.0, 0.0, -0.15]))
    return out
