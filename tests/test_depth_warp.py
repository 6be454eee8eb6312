"""Per-frame depth bends (offline/depth_warp.py): the maths on a scene with known cameras."""

from __future__ import annotations

import numpy as np

from gvhc.offline.depth_warp import BendProblem, apply_warp, basis, n_terms, refine
from gvhc.offline.similarity import kabsch, sim_matrix, sim_parts


def _scene(n_cams: int = 5, n_pts: int = 600, seed: int = 0):
    """World points on a floor and two box faces, cameras 3-4 m away looking at them; T (n, 4, 4) world->camera."""
    rng = np.random.default_rng(seed)
    floor = np.c_[rng.uniform(-1.5, 1.5, (n_pts, 2)), np.zeros(n_pts)]
    wall = np.c_[rng.uniform(-1, 1, n_pts // 2), np.full(n_pts // 2, 0.8), rng.uniform(0, 0.6, n_pts // 2)]
    Y = np.concatenate([floor, wall])
    T = []
    for k in range(n_cams):
        ang = -0.4 + 0.8 * k / (n_cams - 1)
        C = np.array([3.5 * np.sin(ang), -3.5 * np.cos(ang), 1.5])
        z = -C / np.linalg.norm(C)  # looks at the origin
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        R_wc = np.stack([x, np.cross(z, x), z], axis=1)  # camera axes (OpenCV: x right, y down, z forward)
        T.append(np.linalg.inv(sim_matrix(np.asarray(1.0), R_wc, C)))
    return Y, np.stack(T)


def test_zero_coefficients_leave_points_alone_and_the_basis_has_no_constant():
    X = np.array([[0.1, -0.2, 3.0], [0.0, 0.0, 2.0]])
    assert apply_warp(X, np.zeros(n_terms(3))) is X and apply_warp(X, None) is X
    assert basis(X, 3).shape == (2, 9) and np.allclose(basis(X[1:], 3), 0.0)  # the optical axis is unbent


def test_a_bent_frame_is_straightened():
    Y, T = _scene()
    n = len(T)
    X = [Y @ T[k, :3, :3].T + T[k, :3, 3] for k in range(n)]
    c_true = np.zeros((n, n_terms(3)))
    c_true[2, [0, 1, 3]] = [0.02, -0.015, 0.01]
    # frame 2's estimator bent its depth: X_obs (1 + phi c) = X, to first order X_obs = X (1 - phi c)
    X_obs = [x.copy() for x in X]
    X_obs[2] = X[2] / (1.0 + basis(X[2], 3) @ c_true[2])[:, None]
    corr = [(a, b, X_obs[a], X_obs[b]) for a in range(n) for b in range(a + 1, n)]
    coeffs = np.zeros_like(c_true)
    Tk = BendProblem.build(corr, 3).poses(T, coeffs)  # the poses a similarity per frame gives: frame 2 pulled off

    def err(Tk, coeffs) -> float:
        inv = np.linalg.inv(Tk[2])
        return float(np.abs(apply_warp(X_obs[2], coeffs[2]) @ inv[:3, :3].T + inv[:3, 3] - Y).max())

    before = err(Tk, coeffs)
    Tk, coeffs = refine(corr, Tk, 3, iters=40, ridge=1e-6)
    assert err(Tk, coeffs) < 0.25 * before and err(Tk, coeffs) < 0.01, (before, err(Tk, coeffs))
    np.testing.assert_allclose(coeffs[2, [0, 1, 3]], c_true[2, [0, 1, 3]], atol=0.003)
    assert np.abs(Tk[0] - T[0]).max() == 0.0  # the world stays camera 0


def test_the_pose_sweep_is_umeyama_per_frame_in_camera_units():
    Y, T = _scene(n_cams=4)
    rng = np.random.default_rng(3)
    X = [Y @ T[k, :3, :3].T + T[k, :3, 3] + rng.normal(0, 0.01, Y.shape) for k in range(len(T))]
    corr = [(a, b, X[a], X[b]) for a in range(len(T)) for b in range(a + 1, len(T))]
    prob = BendProblem.build(corr, 3)
    coeffs = np.zeros((len(T), n_terms(3)))
    Tk = prob.poses(T, coeffs)
    inv = np.linalg.inv(T)
    for f in range(1, len(T)):  # frame f against its partners' world points, each partner through its own pose
        src = np.concatenate([X[o] @ inv[o, :3, :3].T + inv[o, :3, 3] for o in range(len(T)) if o != f])
        R, t, sc = kabsch(src, np.concatenate([X[f]] * (len(T) - 1)), scale=True)
        np.testing.assert_allclose(Tk[f], sim_matrix(np.asarray(sc), R, t), atol=1e-9)


def test_bending_every_frame_does_not_shrink_the_world():
    """Residuals in world units reward shrinking every frame but frame 0; in camera units nothing does."""
    Y, T = _scene(n_cams=6)
    rng = np.random.default_rng(4)
    c_true = rng.normal(0, 0.01, (len(T), n_terms(3)))
    X = [(Y @ T[k, :3, :3].T + T[k, :3, 3]) for k in range(len(T))]
    X = [x / (1.0 + basis(x, 3) @ c)[:, None] for x, c in zip(X, c_true)]
    corr = [(a, b, X[a], X[b]) for a in range(len(T)) for b in range(a + 1, len(T))]
    Tk, _ = refine(corr, T, 3, iters=200, ridge=1e-4)
    C_true, C = sim_parts(np.linalg.inv(T))[2], sim_parts(np.linalg.inv(Tk))[2]
    path = np.linalg.norm(C - C[0], axis=1)[1:] / np.linalg.norm(C_true - C_true[0], axis=1)[1:]
    assert np.all(np.abs(path - 1.0) < 0.02), path
