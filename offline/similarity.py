"""Similarity transforms (scale, rotation, translation) and their closed-form fits from point pairs: the maths
registration (§4.3) and the depth-bend refinement share. Pure functions over numpy arrays.

Convention: a similarity maps x to s R x + t; as a (4, 4) matrix it holds s R in the rotation block.
"""

from __future__ import annotations

import numpy as np


def sim_parts(T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(..., 4, 4) similarities -> scale (...), rotation (..., 3, 3), translation (..., 3)."""
    A = T[..., :3, :3]
    s = np.cbrt(np.linalg.det(A))
    return s, A / s[..., None, None], T[..., :3, 3]


def sim_matrix(s: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Inverse of sim_parts: (..., 4, 4) with s R in the rotation block."""
    T = np.zeros(np.shape(t)[:-1] + (4, 4))
    T[..., :3, :3] = np.asarray(s)[..., None, None] * R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def kabsch(x: np.ndarray, y: np.ndarray, w: np.ndarray | None = None, scale: bool = False
           ) -> tuple[np.ndarray, np.ndarray, float]:
    """R, t, s minimising sum w_i |s R x_i + t - y_i|^2; x, y (N, 3). scale=False: s = 1 (Kabsch), else
    Umeyama's closed form."""
    w = np.ones(len(x)) if w is None else w
    ws = w / w.sum()
    cx, cy = ws @ x, ws @ y
    H = (x - cx).T @ ((y - cy) * ws[:, None])
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    s = 1.0
    if scale:
        var = float(ws @ np.einsum("ij,ij->i", x - cx, x - cx))
        s = float((S[0] + S[1] + d * S[2]) / max(var, 1e-12))
    return R, cy - s * R @ cx, s


def kabsch_batch(x: np.ndarray, y: np.ndarray, scale: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Unweighted Kabsch (Umeyama with scale) for a batch of small sets: x, y (K, m, 3) -> A (K, 3, 3) = s R,
    t (K, 3)."""
    cx, cy = x.mean(axis=1), y.mean(axis=1)
    H = np.einsum("kmi,kmj->kij", x - cx[:, None], y - cy[:, None])
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("kji,klj->kil", Vt, U)))  # det(V U^T)
    D = np.zeros((len(x), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.einsum("kji,kjl,kml->kim", Vt, D, U)  # V D U^T
    if scale:
        var = np.einsum("kmi,kmi->k", x - cx[:, None], x - cx[:, None])
        R = R * ((S[:, 0] + S[:, 1] + d * S[:, 2]) / np.maximum(var, 1e-12))[:, None, None]
    return R, cy - np.einsum("kij,kj->ki", R, cx)
