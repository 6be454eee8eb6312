"""Static scene registration (GVHC paper §4.3): camera poses from per-frame point maps and the video.

For frame pairs (a, a + g), g in {1, 2, 4, ..., 64}: DIS optical flow both ways, matches kept when in
bounds, static (outside the dilated robot mask, eq. 3), valid, forward-backward consistent within
tau_cyc (eq. 6) and among the nearest depth_keep of valid depths; up to max_samples correspondences give
3D pairs (X_a(p), X_b(p')) for a RANSAC-wrapped, iteratively reweighted Kabsch fit (eq. 7). Edges with
enough inliers form a pose graph, initialised breadth-first and solved as robust least squares (eq. 8,
weights sqrt(n_inliers) / median residual, T_0 = identity), then smoothed (Savitzky-Golay). Frames the
graph cannot reach are reported, never invented.

Conventions: T_t (4, 4) maps world to camera t (x_t = R_t y + t_t); the world is camera 0 (T_0 = identity).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter
from scipy.spatial.transform import Rotation

from gvhc_runtime.errors import GvhcError


class RegistrationError(GvhcError, RuntimeError):
    """The frames could not be registered (e.g. no edge survived)."""


@dataclass(frozen=True, slots=True)
class RegistrationConfig:
    """The paper's values as defaults."""

    gaps: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64)
    dilation_px: int = 5
    cycle_px: float = 0.5
    depth_keep: float = 0.5
    max_samples: int = 3000
    ransac_iters: int = 300
    inlier_m: float = 0.02
    min_inliers: int = 50
    reweight_iters: int = 5
    savgol_window: int = 9
    savgol_order: int = 2
    seed: int = 0


@dataclass(frozen=True, slots=True)
class Edge:
    """Measured relative pose a -> b (x_b = R x_a + t) with its support."""

    a: int
    b: int
    T_ab: np.ndarray  # (4, 4)
    inliers: int
    median_residual_m: float

    @property
    def weight(self) -> float:
        return float(np.sqrt(self.inliers) / max(self.median_residual_m, 1e-4))


@dataclass(slots=True)
class Registration:
    T_cam_world: np.ndarray  # (T, 4, 4): world (camera 0) -> camera t; NaN for unregistered frames
    edges: list[Edge]
    unregistered: list[int] = field(default_factory=list)  # frames no edge connects to frame 0

    def world_points(self, points_cam: np.ndarray, frames: list[int] | None = None) -> np.ndarray:
        """Eq. 9: (F, H, W, 3) camera-frame points of frames (default all) -> world frame, Y = R^T (X - t)."""
        T = self.T_cam_world if frames is None else self.T_cam_world[frames]
        R = T[:, :3, :3]
        t = T[:, :3, 3]
        return np.einsum("tji,thwj->thwi", R, points_cam - t[:, None, None, :])


def static_masks(robot_masks: np.ndarray, radius_px: int) -> np.ndarray:
    """Eq. 3: S_t = not dilate_r(D_t); (T, H, W) bool."""
    import cv2

    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    return np.stack([~cv2.dilate(m.astype(np.uint8), k).astype(bool) for m in robot_masks])


def kabsch(x: np.ndarray, y: np.ndarray, w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising sum w_i |R x_i + t - y_i|^2; x, y (N, 3)."""
    w = np.ones(len(x)) if w is None else w
    ws = w / w.sum()
    cx, cy = ws @ x, ws @ y
    H = (x - cx).T @ ((y - cy) * ws[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cy - R @ cx


def ransac_kabsch(x: np.ndarray, y: np.ndarray, cfg: RegistrationConfig, rng: np.random.Generator
                  ) -> tuple[np.ndarray, int, float] | None:
    """Eq. 7 with RANSAC (3-point samples) then iterative reweighting; (T_ab, n_inliers, median residual)."""
    n = len(x)
    if n < max(cfg.min_inliers, 3):
        return None
    best = None
    for _ in range(cfg.ransac_iters):
        idx = rng.choice(n, 3, replace=False)
        R, t = kabsch(x[idx], y[idx])
        inl = np.linalg.norm(x @ R.T + t - y, axis=1) < cfg.inlier_m
        if best is None or inl.sum() > best.sum():
            best = inl
    if best is None or best.sum() < cfg.min_inliers:
        return None
    R, t = kabsch(x[best], y[best])
    for _ in range(cfg.reweight_iters):  # Cauchy-style weights on the inliers
        r = np.linalg.norm(x[best] @ R.T + t - y[best], axis=1)
        R, t = kabsch(x[best], y[best], 1.0 / (1.0 + (r / (0.5 * cfg.inlier_m)) ** 2))
    r = np.linalg.norm(x @ R.T + t - y, axis=1)
    inl = r < cfg.inlier_m
    if inl.sum() < cfg.min_inliers:
        return None
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T, int(inl.sum()), float(np.median(r[inl]))


def correspondences(gray_a, gray_b, pts_a, pts_b, ok_a, ok_b, cfg: RegistrationConfig, rng, dis
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) point pairs from DIS flow with the cycle check (eq. 5-6) and the nearest-depth filter."""
    h, w = gray_a.shape
    f_ab = dis.calc(gray_a, gray_b, None)
    f_ba = dis.calc(gray_b, gray_a, None)
    v, u = np.nonzero(ok_a)
    if len(u) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    z = pts_a[v, u, 2]
    keep = z <= np.quantile(z, cfg.depth_keep)  # nearer scene points: better depth, larger parallax
    u, v = u[keep], v[keep]
    pu = u + f_ab[v, u, 0]
    pv = v + f_ab[v, u, 1]
    ub, vb = np.rint(pu).astype(int), np.rint(pv).astype(int)
    inb = (ub >= 0) & (ub < w) & (vb >= 0) & (vb < h)
    u, v, pu, pv, ub, vb = u[inb], v[inb], pu[inb], pv[inb], ub[inb], vb[inb]
    back_u = pu + f_ba[vb, ub, 0]
    back_v = pv + f_ba[vb, ub, 1]
    good = (np.hypot(back_u - u, back_v - v) < cfg.cycle_px) & ok_b[vb, ub]
    u, v, ub, vb = u[good], v[good], ub[good], vb[good]
    if len(u) > cfg.max_samples:
        pick = rng.choice(len(u), cfg.max_samples, replace=False)
        u, v, ub, vb = u[pick], v[pick], ub[pick], vb[pick]
    return pts_a[v, u].astype(np.float64), pts_b[vb, ub].astype(np.float64)


def _se3(T: np.ndarray) -> np.ndarray:
    return np.concatenate([Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]])


def _mat(x: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
    T[:3, 3] = x[3:]
    return T


def solve_pose_graph(n: int, edges: list[Edge]) -> tuple[np.ndarray, list[int]]:
    """Eq. 8: BFS initialisation from frame 0, robust least squares over the other frames' poses."""
    adj: dict[int, list[tuple[int, np.ndarray]]] = {i: [] for i in range(n)}
    for e in edges:
        adj[e.a].append((e.b, e.T_ab))
        adj[e.b].append((e.a, np.linalg.inv(e.T_ab)))
    T0 = np.full((n, 4, 4), np.nan)
    T0[0] = np.eye(4)
    seen, q = {0}, deque([0])
    while q:
        a = q.popleft()
        for b, T_ab in adj[a]:
            if b not in seen:
                T0[b] = T_ab @ T0[a]
                seen.add(b)
                q.append(b)
    frames = sorted(seen - {0})
    if not frames:
        return T0, [i for i in range(1, n)]
    col = {f: i for i, f in enumerate(frames)}
    used = [e for e in edges if e.a in seen and e.b in seen]
    inv_meas = [np.linalg.inv(e.T_ab) for e in used]
    sw = np.sqrt([e.weight for e in used])
    sw = sw / sw.mean()

    def pose(x, f):
        return np.eye(4) if f == 0 else _mat(x[6 * col[f] : 6 * col[f] + 6])

    def residuals(x):
        out = np.empty((len(used), 6))
        for k, e in enumerate(used):
            E = pose(x, e.b) @ np.linalg.inv(pose(x, e.a)) @ inv_meas[k]
            out[k] = sw[k] * _se3(E)
        return out.ravel()

    x0 = np.concatenate([_se3(T0[f]) for f in frames])
    sol = least_squares(residuals, x0, loss="soft_l1", f_scale=0.05, max_nfev=50)
    T = T0.copy()
    for f in frames:
        T[f] = pose(sol.x, f)
    return T, [i for i in range(1, n) if i not in seen]


def smooth_poses(T: np.ndarray, cfg: RegistrationConfig) -> np.ndarray:
    """Savitzky-Golay over camera positions and rotation vectors (registered frames, in order)."""
    ok = np.isfinite(T[:, 0, 0])
    idx = np.flatnonzero(ok)
    win = min(cfg.savgol_window, len(idx) - (1 - len(idx) % 2))
    if win <= cfg.savgol_order:
        return T
    cams = np.linalg.inv(T[idx])  # camera poses in the world
    rv = np.unwrap(Rotation.from_matrix(cams[:, :3, :3]).as_rotvec(), axis=0)
    pos = savgol_filter(cams[:, :3, 3], win, cfg.savgol_order, axis=0)
    rv = savgol_filter(rv, win, cfg.savgol_order, axis=0)
    out = T.copy()
    for k, i in enumerate(idx):
        C = np.eye(4)
        C[:3, :3] = Rotation.from_rotvec(rv[k]).as_matrix()
        C[:3, 3] = pos[k]
        out[i] = np.linalg.inv(C)
    if ok[0]:  # re-anchor: the world stays camera 0 (T_t <- T_t T_0^-1)
        out[idx] = out[idx] @ np.linalg.inv(out[0])
    return out


def register(frames_rgb: np.ndarray, points: np.ndarray, valid: np.ndarray, robot_masks: np.ndarray,
             cfg: RegistrationConfig = RegistrationConfig()) -> Registration:
    """frames_rgb (T, H, W, 3) uint8; points (T, H, W, 3) camera frame [m]; valid, robot_masks (T, H, W)."""
    import cv2

    n = len(frames_rgb)
    if not (points.shape[:3] == valid.shape == robot_masks.shape == frames_rgb.shape[:3]):
        raise RegistrationError(f"shapes disagree: frames {frames_rgb.shape}, points {points.shape}, "
                                f"valid {valid.shape}, masks {robot_masks.shape}")
    rng = np.random.default_rng(cfg.seed)
    gray = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames_rgb]
    ok = static_masks(robot_masks, cfg.dilation_px) & valid & np.isfinite(points).all(axis=-1)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    edges: list[Edge] = []
    for g in cfg.gaps:
        for a in range(0, n - g):
            b = a + g
            x, y = correspondences(gray[a], gray[b], points[a], points[b], ok[a], ok[b], cfg, rng, dis)
            fit = ransac_kabsch(x, y, cfg, rng)
            if fit is not None:
                edges.append(Edge(a, b, fit[0], fit[1], fit[2]))
    if not edges:
        raise RegistrationError("no frame pair has enough static correspondences to register")
    T, missing = solve_pose_graph(n, edges)
    return Registration(smooth_poses(T, cfg), edges, missing)
