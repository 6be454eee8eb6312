"""Free space: a static point seen in one frame and moved into another frame's camera must not lie clearly in
front of the surface that frame sees along its ray (it would be seeing through it). Occlusion only puts points
behind, so a right relative pose of a static scene gives (almost) no violations, whatever the views.

Used by the consistency stage (does the scene stay put between frames?) and, opt-in, by the registration
(is an edge's relative pose right?).
"""

from __future__ import annotations

import numpy as np


def violation_fraction(Y: np.ndarray, T_cam_Y_s: np.ndarray, K_s: np.ndarray, z_s: np.ndarray, ok_s: np.ndarray,
                       tol_m: float, rel_tol: float) -> float:
    """Fraction of points Y (N, 3) that, moved by T_cam_Y_s into frame s's camera, land on a static, valid
    pixel (ok_s (H, W)) and lie in front of its depth z_s (H, W) by more than tol_m + rel_tol x depth; NaN
    when fewer than 50 land."""
    X = Y @ T_cam_Y_s[:3, :3].T + T_cam_Y_s[:3, 3]
    X = X[X[:, 2] > 1e-3]
    uv = X @ K_s.T
    u = np.rint(uv[:, 0] / uv[:, 2]).astype(int)
    v = np.rint(uv[:, 1] / uv[:, 2]).astype(int)
    H, W = z_s.shape
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    u, v, z = u[inside], v[inside], X[inside, 2]
    hit = ok_s[v, u]
    if hit.sum() < 50:
        return float("nan")
    surf = z_s[v[hit], u[hit]]  # z_s: the nearest depth around each pixel, so edges do not count
    return float((z[hit] < surf - (tol_m + rel_tol * surf)).mean())


def nearest_depth(z: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(H, W) float32: the nearest depth of ok pixels over each 5x5 neighbourhood (inf where none): a point
    rounded onto the background next to an edge is not in front of anything."""
    import cv2

    return cv2.erode(np.where(ok, z, np.inf).astype(np.float32), np.ones((5, 5), np.uint8))


def intrinsics_from_points(points: np.ndarray, valid: np.ndarray, n: int = 4000, seed: int = 0) -> np.ndarray | None:
    """(3, 3) pinhole K that the point map (H, W, 3) was back-projected with (u = fx x / z + cx, and v alike),
    by least squares over up to n valid pixels; None when too few are valid or the fit is degenerate."""
    v, u = np.nonzero(valid & (points[..., 2] > 1e-6))
    if len(u) < 20:
        return None
    if len(u) > n:
        pick = np.random.default_rng(seed).choice(len(u), n, replace=False)
        v, u = v[pick], u[pick]
    X = points[v, u].astype(np.float64)
    K = np.eye(3)
    for row, pix, coord in ((0, u, X[:, 0]), (1, v, X[:, 1])):
        A = np.c_[coord / X[:, 2], np.ones(len(pix))]
        (f, c), *_ = np.linalg.lstsq(A, pix.astype(np.float64), rcond=None)
        if not f > 0:
            return None
        K[row, row], K[row, 2] = f, c
    return K


class FreeSpace:
    """Per frame what a free-space check of an edge needs: the static valid pixels, their nearest depth over a
    5x5 neighbourhood (a point rounded onto the background beside an edge is in front of nothing) and K."""

    tol_m, rel_tol = 0.02, 0.03  # "clearly in front": by more than 2 cm + 3 % of the depth

    def __init__(self, points: np.ndarray, surface: np.ndarray, samples: int = 2000) -> None:
        self.points, self.surface, self.samples = points, surface, samples
        self.near = [nearest_depth(points[t][..., 2], surface[t]) for t in range(len(points))]
        self.K = [intrinsics_from_points(points[t], surface[t]) for t in range(len(points))]

    def _from(self, a: int, b: int, T_ab: np.ndarray, rng: np.random.Generator) -> float:
        if self.K[b] is None:
            return float("nan")
        v, u = np.nonzero(self.surface[a])
        if len(u) > self.samples:
            pick = rng.choice(len(u), self.samples, replace=False)
            v, u = v[pick], u[pick]
        return violation_fraction(self.points[a][v, u].astype(np.float64), T_ab, self.K[b], self.near[b],
                                  self.surface[b], self.tol_m, self.rel_tol)

    def violation(self, a: int, b: int, T_ab: np.ndarray, rng: np.random.Generator) -> float:
        """The larger of the two directions' free-space violation fractions (NaN where neither can tell:
        the edge then stands)."""
        both = [self._from(a, b, T_ab, rng), self._from(b, a, np.linalg.inv(T_ab), rng)]
        both = [x for x in both if np.isfinite(x)]
        return max(both) if both else float("nan")
