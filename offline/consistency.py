"""Does the scene stay put? Free-space violations between registered frames (a failure mode of §6).

A static point seen in frame t, moved into frame s's camera, must not lie clearly in front of the surface
s sees along that ray: s would be seeing through it. Occlusion only puts points behind, so a static
scene gives (almost) no violations, whatever the views; a prop that moved, appeared or vanished gives
them between frames on either side of the change. The change is where splitting the video into before
and after best separates violating pairs from consistent ones; it is only called when each side agrees
with itself, since point maps whose depth drifts violate everywhere (reported as the median level).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from gvhc.offline.free_space import nearest_depth, violation_fraction

if TYPE_CHECKING:
    from gvhc.offline.registration import Registration


@dataclass(frozen=True, slots=True)
class ConsistencyConfig:
    stride: int = 2  # frames compared: every stride-th registered frame
    samples: int = 4000  # static points per frame
    tol_m: float = 0.05  # a point must be this much (plus rel_tol of the depth) in front to count
    rel_tol: float = 0.03
    change_min: float = 0.02  # violation fraction across a change, above the within-segment fraction
    change_ratio: float = 2.0  # ... and at least this many times it (inconsistent depth raises both)
    within_max: float = 0.01  # ... while each side agrees with itself: drifting depth is not a change
    min_segment: int = 3  # compared frames on each side of a change; a lone bad frame is an outlier
    # the views do not hold together when the median pair violates more than this: the registration is wrong
    # (or the depth is), whatever it reports. Every benchmark run measured 0-0.033 (exact, depth-, image-
    # corrupted, five scenes); the collapsed registration of issue 22 (ATE 56 cm) 0.31
    broken_level: float = 0.1
    seed: int = 0


@dataclass(slots=True)
class Consistency:
    frames: list[int]  # the frames compared
    violation: np.ndarray  # (F, F): fraction of frame i's tested points in front of frame j's surface
    changes: list[int] = field(default_factory=list)  # first frame after each detected change
    outliers: list[int] = field(default_factory=list)  # frames at odds with the others (e.g. a missed mask)

    @property
    def level(self) -> float:
        """The median pair's violation (either way round, the larger), 0 with fewer than two frames."""
        if len(self.frames) < 2:
            return 0.0
        return float(np.nanmedian(np.fmax(self.violation, self.violation.T)))

    def frame_confidence(self) -> dict[int, float]:
        """Per compared frame, 1 - its median violation against the others: how far the rest of the video
        vouches for its pose (1: fully; NaN: no other frame's view overlaps it)."""
        sym = np.fmax(self.violation, self.violation.T)
        with np.errstate(all="ignore"):
            med = [np.nanmedian(row) if np.isfinite(row).any() else np.nan for row in sym]
        return {f: float(1.0 - m) for f, m in zip(self.frames, med)}

    def segments(self, n: int) -> list[tuple[int, int]]:
        """Inclusive [first, last] frame ranges the changes split 0..n-1 into."""
        edges = [0, *self.changes, n]
        return [(a, b - 1) for a, b in zip(edges[:-1], edges[1:])]


def check_consistency(points: np.ndarray, static: np.ndarray, reg: "Registration", K: np.ndarray,
                      cfg: ConsistencyConfig = ConsistencyConfig()) -> Consistency:
    """points (T, H, W, 3) camera frames; static (T, H, W) bool (static and valid); reg the registration
    (T_cam_world NaN for unregistered frames; its depth bends undone); K (T, 3, 3)."""
    T_cam_Y = reg.T_cam_world
    rng = np.random.default_rng(cfg.seed)
    registered = np.flatnonzero(np.isfinite(T_cam_Y[:, 0, 0]))
    frames = [int(t) for t in registered[:: max(1, cfg.stride)]]
    Y = {}
    for t in frames:
        v, u = np.nonzero(static[t])
        if len(u) > cfg.samples:
            pick = rng.choice(len(u), cfg.samples, replace=False)
            v, u = v[pick], u[pick]
        Y[t] = reg.frame_to_world(t, points[t][v, u])
    near = {s: nearest_depth(_depth(reg, points[s], s), static[s]) for s in frames}
    F = len(frames)
    V = np.full((F, F), np.nan)
    for i, t in enumerate(frames):
        for j, s in enumerate(frames):
            if i != j:
                V[i, j] = violation_fraction(Y[t], T_cam_Y[s], K[s], near[s], static[s], cfg.tol_m, cfg.rel_tol)
    return Consistency(frames, V, _changes(frames, V, cfg), _outliers(frames, V, cfg))


def _depth(reg: "Registration", points_s: np.ndarray, s: int) -> np.ndarray:
    """(H, W) depth of frame s in its registered units: its depth bend undone where there is one."""
    if reg.depth_warp is None:  # as is: no float64 copy of every pixel
        return points_s[..., 2]
    return reg.unbent(s, points_s.reshape(-1, 3))[:, 2].reshape(points_s.shape[:2])


def _outliers(frames: list[int], V: np.ndarray, cfg: ConsistencyConfig) -> list[int]:
    """Frames whose points violate the others' (or theirs them) far more than is typical."""
    per = np.nanmean(np.fmax(V, V.T), axis=1)
    if not np.isfinite(per).any():
        return []
    typical = float(np.nanmedian(per))
    return [f for f, p in zip(frames, per) if np.isfinite(p) and p > cfg.change_ratio * typical + cfg.change_min]


def _changes(frames: list[int], V: np.ndarray, cfg: ConsistencyConfig) -> list[int]:
    """Split points, found one at a time: the split whose across-pairs violate most above the within-pairs."""
    sym = np.fmax(V, V.T)

    def best_split(lo: int, hi: int) -> tuple[float, int]:  # frames[lo:hi]
        best = (0.0, -1)
        for k in range(lo + cfg.min_segment, hi - cfg.min_segment + 1):
            across = sym[lo:k, k:hi]
            within = np.concatenate([sym[lo:k, lo:k][~np.eye(k - lo, dtype=bool)],
                                     sym[k:hi, k:hi][~np.eye(hi - k, dtype=bool)]])
            if np.isnan(across).all():
                continue
            base = float(np.nanmean(within)) if np.isfinite(within).any() else 0.0
            gap = float(np.nanmean(across) - base)
            if gap > best[0] and base <= cfg.within_max and np.nanmean(across) > cfg.change_ratio * base:
                best = (gap, k)
        return best

    out, todo = [], [(0, len(frames))]
    while todo:
        lo, hi = todo.pop()
        if hi - lo < 2 * cfg.min_segment:
            continue
        gap, k = best_split(lo, hi)
        if k > 0 and gap > cfg.change_min:
            out.append(frames[k])
            todo += [(lo, k), (k, hi)]
    return sorted(out)
