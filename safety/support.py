"""Support polygon geometry for the "CoM ground projection inside the support polygon while standing" check.

Pure numpy, no robot model. Points are in the world frame [m], z up, the ground at ``ground_z``; polygons are
(m, 2) arrays of x, y vertices in counter-clockwise order, not closed (the last vertex is not repeated).
Feed them from :meth:`safety.pin_model.PinModel.foot_points` and :meth:`~safety.pin_model.PinModel.com`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np


def _turn(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    """z of (a - o) x (b - o): > 0 when o -> a -> b turns left (counter-clockwise)."""
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def support_polygon(points_xy: np.ndarray) -> np.ndarray:
    """Convex hull (m, 2) of (k, 2) points, counter-clockwise, collinear points dropped.

    Degenerate input gives a degenerate polygon: one distinct point -> (1, 2), all points on a line -> its two
    extreme points (2, 2). Raises ValueError on an empty or non-finite input. Andrew's monotone chain on
    plain floats (a foot's few dozen points: ~25 us; numpy per-point indexing would cost ~10x more). A sliver
    whose area is rounding noise next to its extent (1e-12 of it squared) counts as its segment.
    """
    pts = np.asarray(points_xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise ValueError(f"points_xy: expected a non-empty (k, 2) array, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("points_xy: non-finite coordinates")
    p = sorted(set(map(tuple, pts.tolist())))  # by x, then y: what the monotone chain needs
    if len(p) < 3:
        return np.array(p, dtype=np.float64)
    lower: list[tuple[float, float]] = []  # left to right
    for q in p:
        while len(lower) >= 2 and _turn(lower[-2], lower[-1], q) <= 0.0:
            lower.pop()
        lower.append(q)
    upper: list[tuple[float, float]] = []  # right to left
    for q in reversed(p):
        while len(upper) >= 2 and _turn(upper[-2], upper[-1], q) <= 0.0:
            upper.pop()
        upper.append(q)
    hull = lower[:-1] + upper[:-1]  # collinear input: its two ends
    if len(hull) >= 3:
        # a sliver (three points off a line by 1e-90, say) is a segment, not a support polygon: its signed
        # area is rounding noise. Its ends are its two farthest vertices (the x order is not along the line).
        o = hull[0]
        area2 = sum(_turn(o, a, b) for a, b in zip(hull[1:-1], hull[2:]))
        ys = [q[1] for q in hull]  # the hull spans the points
        extent = max(p[-1][0] - p[0][0], max(ys) - min(ys))
        if area2 <= 1e-12 * extent * extent:
            far = max(((a, b) for i, a in enumerate(hull) for b in hull[i + 1:]),
                      key=lambda ab: math.hypot(ab[1][0] - ab[0][0], ab[1][1] - ab[0][1]))
            hull = sorted(far)
    return np.array(hull, dtype=np.float64)


def _segment_distance(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Distance from (px, py) to the segment (ax, ay) -> (bx, by)."""
    ex, ey = bx - ax, by - ay
    len2 = ex * ex + ey * ey
    t = 0.0 if len2 <= 0.0 else min(1.0, max(0.0, ((px - ax) * ex + (py - ay) * ey) / len2))
    dx, dy = px - (ax + t * ex), py - (ay + t * ey)
    return math.sqrt(dx * dx + dy * dy)


def point_in_polygon_margin(p_xy: np.ndarray, poly: np.ndarray) -> float:
    """Signed distance [m] from p_xy (2,) to the boundary of the convex CCW polygon ``poly`` (m, 2).

    Positive inside (distance to the nearest edge), negative outside (minus the distance to the polygon),
    0 on the boundary. A degenerate polygon (a point or a segment) has no inside: the result is minus the
    distance to it. Plain-float loop: a support polygon has a few dozen vertices at most.
    """
    px, py = np.asarray(p_xy, dtype=np.float64).reshape(2).tolist()
    v = np.asarray(poly, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2 or len(v) == 0:
        raise ValueError(f"poly: expected a non-empty (m, 2) array, got shape {v.shape}")
    verts = v.tolist()
    if len(verts) == 1:
        return -math.hypot(px - verts[0][0], py - verts[0][1])
    if len(verts) == 2:
        return -_segment_distance(px, py, *verts[0], *verts[1])
    inside = math.inf  # min over edges of the signed distance to the edge's line, left (inside) positive
    for (ax, ay), (bx, by) in zip(verts, verts[1:] + verts[:1]):
        ex, ey = bx - ax, by - ay
        elen = math.sqrt(ex * ex + ey * ey)
        if elen > 0.0:
            inside = min(inside, (ex * (py - ay) - ey * (px - ax)) / elen)
    if inside >= 0.0:
        return inside
    return -min(_segment_distance(px, py, ax, ay, bx, by)
                for (ax, ay), (bx, by) in zip(verts, verts[1:] + verts[:1]))  # fmt: skip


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
