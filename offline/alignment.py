"""Gravity alignment and metric scale (GVHC paper §4.4), by keypoints or automatically.

Both return an ``Alignment``: Z = s (E Y + b) + c (eq. 13), mapping registered world points Y (camera 0's
frame) into a gravity-aligned metric frame, z up.

* keypoints (the paper): p1, p2 on the floor, p3 above their midpoint, and the known distance d from the
  midpoint to p3 (eq. 10-12);
* automatic (the paper's future work): the floor is the dominant plane among static points around the
  robot's feet (RANSAC), its normal is up (pointing towards the robot), and the scale is the G1's known
  standing height over the height of the top of its head above that plane in the first frame (a sphere
  fitted to the head's points: the highest visible point lies below the top, and a percentile of noisy
  depth lies above or below it by the noise).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gvhc.runtime.errors import GvhcError

# Floor-to-head-top height of a G1 standing in its default pose (top of the MJCF head sphere), [m];
# tests/test_alignment.py checks it against the compiled model
G1_STANDING_HEIGHT_M = 1.32


class AlignmentError(GvhcError, ValueError):
    """Alignment inputs are degenerate (collinear keypoints, no floor plane, no robot points)."""


@dataclass(frozen=True, slots=True)
class Alignment:
    E: np.ndarray  # (3, 3) rotation, rows x^, y^, z^ in Y coordinates
    b: np.ndarray  # (3,)
    s: float
    c: np.ndarray  # (3,) offset in the aligned frame

    def apply(self, Y: np.ndarray) -> np.ndarray:
        """(..., 3) registered points -> (..., 3) aligned metric points (eq. 13)."""
        return self.s * (Y @ self.E.T + self.b) + self.c

    @property
    def up_in_Y(self) -> np.ndarray:
        """The aligned frame's z axis expressed in Y coordinates (unit)."""
        return self.E[2]


def keypoint_alignment(p1: np.ndarray, p2: np.ndarray, p3: np.ndarray, d: float,
                       c: np.ndarray | None = None) -> Alignment:
    """Eq. 10-13 from three lifted keypoints (3,) and the known distance d [m] from their midpoint to p3."""
    o = 0.5 * (p1 + p2)
    up = p3 - o
    norm = np.linalg.norm(up)
    if norm < 1e-9 or d <= 0:
        raise AlignmentError(f"keypoints: p3 must differ from the midpoint of p1, p2 and d > 0 (got d={d})")
    z = up / norm
    y = (p1 - o) - ((p1 - o) @ z) * z
    if np.linalg.norm(y) < 1e-9:
        raise AlignmentError("keypoints: p1 - o is parallel to the up direction; pick p1, p2 across the floor")
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    E = np.stack([x, y, z])
    return Alignment(E, -E @ o, float(d / norm), np.zeros(3) if c is None else np.asarray(c, float))


def fit_plane_ransac(points: np.ndarray, thresh: float, iters: int = 300, seed: int = 0
                     ) -> tuple[np.ndarray, float, np.ndarray]:
    """(normal (3,), offset, inlier mask): n . x + offset = 0 for the plane most points lie on."""
    if len(points) < 3:
        raise AlignmentError("floor plane: fewer than 3 points")
    rng = np.random.default_rng(seed)
    best = None
    for _ in range(iters):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-12:
            continue
        n /= np.linalg.norm(n)
        inl = np.abs((points - a) @ n) < thresh
        if best is None or inl.sum() > best[2].sum():
            best = (n, -n @ a, inl)
    if best is None:
        raise AlignmentError("floor plane: the candidate points are collinear")
    P = points[best[2]]  # least-squares refit on the inliers
    centroid = P.mean(axis=0)
    n = np.linalg.svd(P - centroid, full_matrices=False)[2][-1]
    return n, float(-n @ centroid), best[2]


def head_top(robot_Y: np.ndarray, up: np.ndarray, offset: float, band_frac: float = 0.05) -> float:
    """Height above the plane up . x + offset = 0 of the top of the robot's head, from its points (M, 3).

    A sphere (free centre and radius: linear least squares) through the points within band_frac of the
    robot's height below its 99.5th-percentile top, its highest point taken; the percentile itself where
    the fit is degenerate (too few points, a radius far from the band's size)."""
    h = robot_Y @ up + offset
    top = float(np.percentile(h, 99.5))
    band = band_frac * (top - float(np.percentile(h, 0.5)))
    cap = robot_Y[h > top - band]
    if len(cap) < 30 or band <= 0:
        return top
    A = np.c_[2.0 * cap, np.ones(len(cap))]
    x, *_ = np.linalg.lstsq(A, np.einsum("ij,ij->i", cap, cap), rcond=None)
    r2 = x[3] + x[:3] @ x[:3]
    if not r2 > 0 or not 0.3 * band < np.sqrt(r2) < 3.0 * band:
        return top
    return float(x[:3] @ up + offset + np.sqrt(r2))


def automatic_alignment(static_Y: np.ndarray, robot_Y0: np.ndarray, *, radius: float = 1.0,
                        robot_height_m: float = G1_STANDING_HEIGHT_M, thresh_frac: float = 0.01) -> Alignment:
    """static_Y: (N, 3) registered static points; robot_Y0: (M, 3) the robot's points in frame 0 (standing).

    The floor: RANSAC plane among static points within ``radius`` (in units of the robot's own extent) of
    the robot; up: its normal, oriented towards the robot; scale: robot_height_m / the robot's extent
    above the floor. The aligned origin is the robot's foot point on the floor.
    """
    if len(robot_Y0) < 10:
        raise AlignmentError("automatic alignment: fewer than 10 robot points in the first frame")
    centre = np.median(robot_Y0, axis=0)
    extent = float(np.linalg.norm(np.percentile(robot_Y0, 98, axis=0) - np.percentile(robot_Y0, 2, axis=0)))
    near = static_Y[np.linalg.norm(static_Y - centre, axis=1) < radius * 2.0 * extent]
    n, off, _ = fit_plane_ransac(near, thresh_frac * extent * 2.0)
    if (centre @ n + off) < 0:
        n, off = -n, -off
    top = head_top(robot_Y0, n, off)
    if top <= 0:
        raise AlignmentError("automatic alignment: the robot is not above the floor plane found")
    s = robot_height_m / top
    foot = centre - (centre @ n + off) * n
    # horizontal axes: any basis orthogonal to up, with x along camera 0's viewing direction on the floor
    view = np.array([0.0, 0.0, 1.0]) - n[2] * n
    if np.linalg.norm(view) < 1e-6:
        view = np.array([1.0, 0.0, 0.0]) - n[0] * n
    x = view / np.linalg.norm(view)
    y = np.cross(n, x)
    E = np.stack([x, y, n])
    return Alignment(E, -E @ foot, float(s), np.zeros(3))
