"""Support polygon geometry for the "CoM ground projection inside the support polygon while standing" check.

Pure numpy, no robot model. Points are in the world frame [m], z up, the ground at ``ground_z``; polygons are
(m, 2) arrays of x, y vertices in counter-clockwise order, not closed (the last vertex is not repeated).
Feed them from :meth:`safety.pin_model.PinModel.foot_points` and :meth:`~safety.pin_model.PinModel.com`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


def _cross2(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """z of (a - o) x (b - o): > 0 when o -> a -> b turns left (counter-clockwise)."""
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def support_polygon(points_xy: np.ndarray) -> np.ndarray:
    """Convex hull (m, 2) of (k, 2) points, counter-clockwise, collinear points dropped.

    Degenerate input gives a degenerate polygon: one distinct point -> (1, 2), all points on a line -> its two
    extreme points (2, 2). Raises ValueError on an empty or non-finite input.
    """
    pts = np.asarray(points_xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise ValueError(f"points_xy: expected a non-empty (k, 2) array, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("points_xy: non-finite coordinates")
    pts = np.unique(pts, axis=0)  # sorted by x, then y: what the monotone chain needs
    if len(pts) < 3:
        return pts.copy()
    # Andrew's monotone chain: lower hull left to right, upper hull right to left.
    lower: list[np.ndarray] = []
    for p in pts:
        while len(lower) >= 2 and _cross2(lower[-2], lower[-1], p) <= 0.0:
            lower.pop()
        lower.append(p)
    upper: list[np.ndarray] = []
    for p in pts[::-1]:
        while len(upper) >= 2 and _cross2(upper[-2], upper[-1], p) <= 0.0:
            upper.pop()
        upper.append(p)
    hull = np.array(lower[:-1] + upper[:-1])
    return hull


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from point p (2,) to each segment a[i] -> b[i] ((s, 2) arrays)."""
    ab = b - a
    ap = p - a
    len2 = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", ap, ab) / np.where(len2 > 0, len2, 1.0), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return np.linalg.norm(p - closest, axis=1)


def point_in_polygon_margin(p_xy: np.ndarray, poly: np.ndarray) -> float:
    """Signed distance [m] from p_xy (2,) to the boundary of the convex CCW polygon ``poly`` (m, 2).

    Positive inside (distance to the nearest edge), negative outside (minus the distance to the polygon),
    0 on the boundary. A degenerate polygon (a point or a segment) has no inside: the result is minus the
    distance to it.
    """
    p = np.asarray(p_xy, dtype=np.float64).reshape(2)
    v = np.asarray(poly, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2 or len(v) == 0:
        raise ValueError(f"poly: expected a non-empty (m, 2) array, got shape {v.shape}")
    if len(v) == 1:
        return -float(np.linalg.norm(p - v[0]))
    if len(v) == 2:
        return -float(_segment_distance(p, v[:1], v[1:])[0])
    a = v
    b = np.roll(v, -1, axis=0)
    e = b - a
    elen = np.linalg.norm(e, axis=1)
    # Left of each CCW edge = inside; signed distance to the edge's line.
    side = (e[:, 0] * (p[1] - a[:, 1]) - e[:, 1] * (p[0] - a[:, 0])) / np.where(elen > 0, elen, 1.0)
    if (side >= 0.0).all():
        return float(side.min())
    return -float(_segment_distance(p, a, b).min())


def feet_in_contact(
    foot_points_w: Mapping[str, np.ndarray], height_tol: float = 0.02, ground_z: float = 0.0
) -> dict[str, bool]:
    """Per foot: True when its lowest point (z of the (k, 3) world points) is within height_tol [m] of the ground.

    Pass the capsule bottoms (``PinModel.foot_points(q, bottom=True)``, the default) so the radius is counted.
    """
    return {foot: bool(np.asarray(pts)[:, 2].min() - ground_z <= height_tol) for foot, pts in foot_points_w.items()}


def support_margin(
    com_w: np.ndarray,
    foot_points_w: Mapping[str, np.ndarray],
    height_tol: float = 0.02,
    ground_z: float = 0.0,
) -> float:
    """Signed distance [m] of the CoM's ground projection to the support polygon of the feet in contact.

    com_w: (3,) world CoM; foot_points_w: per foot (k, 3) world points (see :func:`feet_in_contact`).
    Positive inside. ``-inf`` when no foot is in contact (there is no support polygon: the caller decides
    whether that is a fault, e.g. only while standing).
    """
    contact = feet_in_contact(foot_points_w, height_tol, ground_z)
    pts = [np.asarray(foot_points_w[f])[:, :2] for f, c in contact.items() if c]
    if not pts:
        return -np.inf
    poly = support_polygon(np.concatenate(pts))
    return point_in_polygon_margin(np.asarray(com_w)[:2], poly)
