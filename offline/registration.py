"""Static scene registration (GVHC paper §4.3): camera poses from per-frame point maps and the video.

For frame pairs (a, a + g), g in {1, 2, 4, ..., 64}: DIS optical flow both ways, matches kept when in
bounds, static (outside the dilated robot mask, eq. 3), valid, forward-backward consistent within
tau_cyc (eq. 6) and among the nearest depth_keep of valid depths; up to max_samples correspondences give
3D pairs (X_a(p), X_b(p')) for a RANSAC-wrapped, iteratively reweighted Kabsch fit (eq. 7). Edges with
enough inliers form a pose graph, initialised breadth-first and solved as robust least squares (eq. 8,
weights sqrt(n_inliers) / median residual, T_0 = identity), then smoothed (Savitzky-Golay). Frames the
graph cannot reach are reported, never invented.

Conventions: T_t (4, 4) maps world to camera t (x_t = s_t R_t y + t_t, a similarity: s_t = 1 for the rigid
variant); the world is camera 0 (T_0 = identity), so world units are frame 0's depth units.
"""

from __future__ import annotations

import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter
from scipy.spatial.transform import Rotation

from gvhc.runtime.errors import GvhcError
from gvhc.offline.depth_warp import apply_warp, refine
from gvhc.offline.free_space import FreeSpace
from gvhc.offline.similarity import kabsch, kabsch_batch, sim_matrix, sim_parts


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
    # not in the paper (it names DIS, not a preset): flow on frames at most this wide, sampled bilinearly
    # at full resolution; the medium preset at 640x360 costs ~12 ms a direction on 2 cores (1280: ~4x)
    flow_preset: str = "medium"
    flow_width: int = 640
    workers: int = 2
    # not in the paper: correspondences only where the image has texture to track (see textured)
    min_texture: float = 1.0
    reweight_iters: int = 5
    # not in the paper: a long edge must agree with the fewest-hop chain of shorter verified edges, and
    # every edge with the solved graph, to within these (see verify_edges, solve_pose_graph)
    verify_m: float = 0.05
    verify_deg: float = 3.0
    # not in the paper: a monocular estimator's depth scale wanders from frame to frame, and a rigid fit
    # turns a 1 % scale change at 3 m into a 3 cm translation error on every edge. With scale on, edges
    # are similarities (Umeyama) and the pose graph solves a scale per frame (frame 0's is 1); off is the
    # paper's rigid Kabsch. scale_residual_m weighs a log-scale residual as a distance (a scale error
    # of e moves points at this depth by about e * scale_residual_m).
    scale: bool = True
    scale_residual_m: float = 3.0
    # not in the paper, off by default: a smooth per-frame depth bend (offline/depth_warp.py) refined with
    # the poses after the pose graph; warp_degree=3 switches it on. On the default-corruption benchmark it
    # took ATE from 1.9 to 1.2 cm, Chamfer from 2.0 to 1.3 cm and the scale error from 1.8 to 0.4 % for
    # ~4 s of registration, but the motion fitted on it was worse (joint MAE 5.2 -> 6.4 deg, foot
    # penetration 0.2 -> 0.7 cm), consistency called a false scene change (its first frames then agree
    # less with the rest) and took 16 s instead of 2 (every pixel bent)
    warp_degree: int = 0
    warp_iters: int = 40
    warp_ridge: float = 1e-3
    warp_pairs: int = 400
    savgol_window: int = 9
    savgol_order: int = 2
    # not in the paper: a frame whose grey image differs from the previous one by less than this mean
    # [grey levels] repeats it (a frame-rate conversion's judder); the smoothing runs over the distinct
    # frames and a repeat takes its original's pose (smoothing over the index bent a 24 -> 30 fps clip's
    # path by 2.4 cm ATE, measured; 0.75 cm unsmoothed)
    repeat_grey: float = 0.5
    # not in the paper, off by default: refuse an edge when more of frame a's static points, moved into frame b
    # by it (and b's into a by its inverse), lie clearly in front of the surface the other frame sees (free
    # space, 2 cm + 3 % of the depth) than max(max_violation, 4x the median edge's fraction). A flow field
    # locked onto a wrong match (aliased texture, compression blocks) gives an edge whose own inliers agree
    # with it to a centimetre while the rest of the view does not: on the small benchmark the refused edges
    # were 10-119 cm off and violated 20-62 %, right ones 0.2-3 %. Measured with 0.1, small benchmarks
    # (ATE / Chamfer [cm], off -> on): H.264 5.0 / 3.5 -> 5.5 / 1.0; depth-corrupted blocks 3.6 / 2.9 -> 2.5 /
    # 4.4, tiles 1.7 / 3.7 -> 1.6 / 3.4, stairs 2.1 / 1.8 -> 1.8 / 1.7, clutter 5.8 / 3.0 -> 6.9 / 3.5 (its F@5cm
    # 0.98 -> 0.86); exact inputs unchanged. Mixed, so not the default: removing wrong edges also removes what
    # held some frames' depth scales
    max_violation: float = 0.0
    seed: int = 0


@dataclass(frozen=True, slots=True)
class Edge:
    """Measured relative pose a -> b (x_b = R x_a + t) with its support."""

    a: int
    b: int
    T_ab: np.ndarray  # (4, 4)
    inliers: int
    median_residual_m: float
    violation: float = float("nan")  # free-space violation fraction (FreeSpace.violation); NaN: not checked

    @property
    def weight(self) -> float:
        return float(np.sqrt(self.inliers) / max(self.median_residual_m, 1e-4))


@dataclass(slots=True)
class Registration:
    T_cam_world: np.ndarray  # (T, 4, 4) similarities: world (camera 0) -> camera t; NaN for unregistered frames
    edges: list[Edge]
    unregistered: list[int] = field(default_factory=list)  # frames no edge connects to frame 0
    depth_warp: np.ndarray | None = None  # (T, K) per-frame depth-bend coefficients (offline/depth_warp.py)

    def unbent(self, t: int, points_cam: np.ndarray) -> np.ndarray:
        """(N, 3) camera-t points, float64, with the frame's depth bend undone (as they are without one)."""
        X = points_cam.astype(np.float64)
        return X if self.depth_warp is None else apply_warp(X, self.depth_warp[t])

    def frame_to_world(self, t: int, points_cam: np.ndarray) -> np.ndarray:
        """Eq. 9 for one frame: (N, 3) camera-t points -> (N, 3) world (camera 0) points, float64; the
        frame's depth bend undone first."""
        C = np.linalg.inv(self.T_cam_world[t])
        return self.unbent(t, points_cam) @ C[:3, :3].T + C[:3, 3]

    def world_points(self, points_cam: np.ndarray, frames: list[int] | None = None) -> np.ndarray:
        """Eq. 9: (F, H, W, 3) camera-frame points of frames (default all) -> world frame, Y = T_t^-1 X."""
        idx = list(range(len(self.T_cam_world))) if frames is None else list(frames)
        return np.stack([self.frame_to_world(t, p.reshape(-1, 3)).reshape(p.shape) for t, p in zip(idx, points_cam)])


def save_registration(reg: Registration, path: Path) -> Path:
    np.savez(path, T_cam_world=reg.T_cam_world, unregistered=np.array(reg.unregistered, int),
             depth_warp=np.zeros((len(reg.T_cam_world), 0)) if reg.depth_warp is None else reg.depth_warp)
    return path


def load_registration(path: Path) -> Registration:
    """A registration.npz written by save_registration (edges are not kept)."""
    z = np.load(path)
    warp = z["depth_warp"] if "depth_warp" in z.files and z["depth_warp"].shape[1] > 0 else None
    return Registration(z["T_cam_world"], [], [int(i) for i in z["unregistered"]], warp)


def static_masks(robot_masks: np.ndarray, radius_px: int) -> np.ndarray:
    """Eq. 3: S_t = not dilate_r(D_t); (T, H, W) bool."""
    import cv2

    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    return np.stack([~cv2.dilate(m.astype(np.uint8), k).astype(bool) for m in robot_masks])


def _sample_triples(n: int, iters: int, rng: np.random.Generator) -> np.ndarray:
    """(iters, 3) index triples of distinct points (drawn with replacement, repeats redrawn)."""
    idx = rng.integers(0, n, (iters, 3))
    for _ in range(10):
        bad = (idx[:, 0] == idx[:, 1]) | (idx[:, 0] == idx[:, 2]) | (idx[:, 1] == idx[:, 2])
        if not bad.any():
            break
        idx[bad] = rng.integers(0, n, (int(bad.sum()), 3))
    return idx


def _inlier_counts(Rs: np.ndarray, ts: np.ndarray, x: np.ndarray, y: np.ndarray, thresh: float) -> np.ndarray:
    """(K,) number of pairs with |A_k x + t_k - y| < thresh for each hypothesis; one GEMM per chunk
    (x (n, 3) against the stacked (3K, 3) rotations) instead of a batched einsum, ~10x faster."""
    out = np.empty(len(Rs), dtype=np.int64)
    for k in range(0, len(Rs), 100):  # chunks bound the (n, 3 * chunk) residual array
        R, t = Rs[k:k + 100], ts[k:k + 100]
        r = (x @ R.reshape(-1, 3).T).reshape(len(x), len(R), 3) + t[None] - y[:, None]
        out[k:k + 100] = (np.einsum("nki,nki->kn", r, r) < thresh ** 2).sum(axis=1)
    return out


def ransac_kabsch(x: np.ndarray, y: np.ndarray, cfg: RegistrationConfig, rng: np.random.Generator
                  ) -> tuple[np.ndarray, int, float] | None:
    """Eq. 7 with RANSAC (3-point samples, all hypotheses scored at once) then iterative reweighting;
    (T_ab (4, 4), a similarity when cfg.scale, n_inliers, median residual, inlier mask (N,))."""
    n = len(x)
    if n < max(cfg.min_inliers, 3):
        return None
    idx = _sample_triples(n, cfg.ransac_iters, rng)
    As, ts = kabsch_batch(x[idx], y[idx], cfg.scale)
    if cfg.scale:  # 3-point similarities of near-collinear samples have wild scales: not hypotheses
        sc = np.cbrt(np.linalg.det(As))
        sane = (sc > 0.7) & (sc < 1.4)
        As, ts = As[sane], ts[sane]
        if len(As) == 0:
            return None
    # preemptive scoring: every hypothesis on a subset, the best few on all pairs
    sub = rng.integers(0, n, min(n, 500))
    top = np.argsort(-_inlier_counts(As, ts, x[sub], y[sub], cfg.inlier_m))[:10]
    k = int(top[np.argmax(_inlier_counts(As[top], ts[top], x, y, cfg.inlier_m))])
    best = np.linalg.norm(x @ As[k].T + ts[k] - y, axis=1) < cfg.inlier_m
    if best.sum() < cfg.min_inliers:
        return None
    R, t, sc = kabsch(x[best], y[best], scale=cfg.scale)
    for _ in range(cfg.reweight_iters):  # Cauchy-style weights on the inliers
        r = np.linalg.norm(sc * x[best] @ R.T + t - y[best], axis=1)
        R, t, sc = kabsch(x[best], y[best], 1.0 / (1.0 + (r / (0.5 * cfg.inlier_m)) ** 2), scale=cfg.scale)
    r = np.linalg.norm(sc * x @ R.T + t - y, axis=1)
    inl = r < cfg.inlier_m
    if inl.sum() < cfg.min_inliers:
        return None
    return sim_matrix(np.asarray(sc), R, t), int(inl.sum()), float(np.median(r[inl])), inl


def textured(gray: np.ndarray, min_gradient: float, window_px: int = 9) -> np.ndarray:
    """(H, W) bool: pixels whose neighbourhood has a mean intensity gradient of at least min_gradient
    [grey levels / pixel]. Flow in flat regions is an interpolation, not a measurement: a blank frame
    flows to zero both ways and would pass the cycle check with every pixel matched to itself."""
    import cv2

    g = gray.astype(np.float32)
    mag = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)) / 8.0
    return cv2.blur(mag, (window_px, window_px)) >= min_gradient


def flow_size(shape: tuple[int, int], width: int) -> tuple[int, int]:
    """(w, h) the flow is computed at: at most ``width`` pixels wide, the frame's aspect kept."""
    h, w = shape
    return (w, h) if w <= width else (width, int(round(h * width / w)))


def _sample_flow(f: np.ndarray, u: np.ndarray, v: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
    """Full-resolution flow (du, dv) at full-resolution pixels (u, v), bilinear in the flow-size field f
    (k = flow width / frame width); only the sampled points are interpolated, not the whole field."""
    import cv2

    n = len(u)
    if n == 0:
        return np.zeros(0, np.float32), np.zeros(0, np.float32)
    rows = -(-n // 1024)  # remap's maps are images: at most 32767 wide, so (rows, 1024), padded
    x = np.zeros(rows * 1024, np.float32)
    y = np.zeros(rows * 1024, np.float32)
    x[:n] = (u + 0.5) * k - 0.5
    y[:n] = (v + 0.5) * k - 0.5
    d = cv2.remap(f, x.reshape(rows, 1024), y.reshape(rows, 1024), cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_REPLICATE).reshape(-1, 2)[:n] / k
    return d[:, 0], d[:, 1]


def candidates(pts: np.ndarray, ok: np.ndarray, depth_keep: float) -> tuple[np.ndarray, np.ndarray]:
    """(v, u) int arrays of a frame's pixels that may be matched: usable (ok (H, W)) and among the nearest
    depth_keep of them (nearer scene points: better depth, larger parallax). Once per frame, not per pair."""
    v, u = np.nonzero(ok)
    if len(u) == 0:
        return v.astype(np.int32), u.astype(np.int32)
    z = pts[v, u, 2]
    keep = z <= np.quantile(z, depth_keep)
    return v[keep].astype(np.int32), u[keep].astype(np.int32)


def correspondences(small_a, small_b, pts_a, pts_b, cand_a: tuple[np.ndarray, np.ndarray], ok_b,
                    cfg: RegistrationConfig, rng, dis) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) point pairs from DIS flow with the cycle check (eq. 5-6), from frame a's candidates.

    The cycle check runs on a random subset of the candidates 8x max_samples (on all of them when fewer
    than max_samples of the subset pass): the same distribution as checking every pixel and then sampling, at a
    fraction of the cost."""
    h, w = ok_b.shape
    k = small_a.shape[1] / w
    f_ab = dis.calc(small_a, small_b, None)  # flow-size fields, in flow-size pixels
    f_ba = dis.calc(small_b, small_a, None)

    def checked(v: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        du, dv = _sample_flow(f_ab, u, v, k)
        pu, pv = u + du, v + dv
        ub, vb = np.rint(pu).astype(np.int32), np.rint(pv).astype(np.int32)
        inb = (ub >= 0) & (ub < w) & (vb >= 0) & (vb < h)
        u, v, pu, pv, ub, vb = u[inb], v[inb], pu[inb], pv[inb], ub[inb], vb[inb]
        bu, bv = _sample_flow(f_ba, pu, pv, k)
        good = (np.hypot(pu + bu - u, pv + bv - v) < cfg.cycle_px) & ok_b[vb, ub]
        return pts_a[v[good], u[good]].astype(np.float64), pts_b[vb[good], ub[good]].astype(np.float64)

    n = len(cand_a[0])
    x = y = np.zeros((0, 3))
    if n > 8 * cfg.max_samples:
        # duplicates among 8 x max_samples draws from ~10^5 candidates are rare and harmless
        sub = rng.integers(0, n, 8 * cfg.max_samples)
        x, y = checked(cand_a[0][sub], cand_a[1][sub])
    if len(x) < cfg.max_samples:
        x, y = checked(*cand_a)
    if len(x) > cfg.max_samples:
        pick = rng.choice(len(x), cfg.max_samples, replace=False)
        x, y = x[pick], y[pick]
    return x, y


def _relative_error(T: np.ndarray) -> tuple[float, float]:
    """(translation [m], rotation [deg]) of a near-identity (4, 4) similarity."""
    cos = np.clip((np.trace(sim_parts(T)[1]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(T[:3, 3])), float(np.degrees(np.arccos(cos)))


class _Verified:
    """Verified edges walkable both ways: adj[f] = [(g, T_fg)], T_fg maps frame f's points to frame g's."""

    def __init__(self) -> None:
        self.adj: dict[int, list[tuple[int, np.ndarray]]] = {}

    def add(self, e: Edge) -> None:
        self.adj.setdefault(e.a, []).append((e.b, e.T_ab))
        self.adj.setdefault(e.b, []).append((e.a, np.linalg.inv(e.T_ab)))

    def chain(self, a: int, b: int) -> tuple[np.ndarray, int] | None:
        """(composition a -> b, hops) along the fewest verified edges, either way, through frames within
        one gap of [a, b]; None if there is none."""
        lo, hi = a - (b - a), b + (b - a)
        reach = {a: np.eye(4)}
        front, hops = [a], 0
        while front and b not in reach:
            hops += 1
            nxt = []
            for f in front:
                for g, T_fg in self.adj.get(f, []):
                    if lo <= g <= hi and g not in reach:
                        reach[g] = T_fg @ reach[f]
                        nxt.append(g)
            front = nxt
        return (reach[b], hops) if b in reach else None


def verify_edges(edges: list[Edge], tol_m: float, tol_deg: float) -> list[Edge]:
    """Drop long edges that contradict the shorter ones: each edge (a, b), shortest gaps first, against the
    composition of already-verified edges along the fewest hops from a to b (walked either way).

    A wide-gap flow field can lock onto a consistent but wrong match (forward and backward flow agree, so
    the cycle check passes; a planar floor then fits any in-plane shift) and yield a confident edge off by
    tens of cm to a metre. Such edges agree with each other, so they must be judged by the short edges, not
    by a vote. The chain is not only the two half-gap edges: with powers-of-two gaps that triangle is the
    only one, and one failed half edge would leave a wrong long edge unchecked. It may step backwards, so a
    frame whose gap-1 edge failed still has its gap-2 edge checked through its incoming edges (else that
    edge, unchecked, would vouch for every longer edge out of the frame). The tolerances are 4x the typical
    discrepancy, so point maps whose depth bends (every edge a little off) lose only the outliers, and grow
    as sqrt(hops / 2), as drift does along a chain, from the two hops most checks take. Edges with no
    chain are kept: they may be the only bridge.
    """
    def discrepancy(e: Edge, verified: _Verified) -> tuple[float, float, int] | None:
        c = verified.chain(e.a, e.b)
        if c is None:
            return None
        dm, ddeg = _relative_error(np.linalg.inv(c[0]) @ e.T_ab)
        return dm, ddeg, c[1]

    ordered = sorted(edges, key=lambda e: (e.b - e.a, e.a))
    every = _Verified()
    typical = []
    for e in ordered:  # the typical discrepancy, against chains of all shorter edges
        if (d := discrepancy(e, every)) is not None:
            typical.append(d)
        every.add(e)
    if typical:
        tol_m = max(tol_m, 4.0 * float(np.median([t for t, _, _ in typical])))
        tol_deg = max(tol_deg, 4.0 * float(np.median([r for _, r, _ in typical])))
    kept: list[Edge] = []
    verified = _Verified()
    for e in ordered:
        d = discrepancy(e, verified)
        if d is not None:
            grow = np.sqrt(max(d[2], 2) / 2.0)
            if not (d[0] < tol_m * grow and d[1] < tol_deg * grow):
                continue
        kept.append(e)
        verified.add(e)
    return kept


def refuse_violating(edges: list[Edge], floor: float) -> list[Edge]:
    """The edges whose free-space violation (``Edge.violation``) is at most max(floor, 4x the median edge's);
    all of them when floor is 0 or no edge was checked."""
    v = np.array([e.violation for e in edges])
    if floor <= 0 or not np.isfinite(v).any():
        return edges
    limit = max(floor, 4.0 * float(np.nanmedian(v)))
    return [e for e in edges if not e.violation > limit]


def _bfs(n: int, edges: list[Edge]) -> np.ndarray:
    """(n, 4, 4) initial poses by breadth-first composition from frame 0; NaN where unreachable."""
    adj: dict[int, list[tuple[int, np.ndarray]]] = {i: [] for i in range(n)}
    for e in sorted(edges, key=lambda e: e.b - e.a):  # a frame's shortest edges first
        adj[e.a].append((e.b, e.T_ab))
        adj[e.b].append((e.a, np.linalg.inv(e.T_ab)))
    T0 = np.full((n, 4, 4), np.nan)
    T0[0] = np.eye(4)
    q = deque([0])
    while q:
        a = q.popleft()
        for b, T_ab in adj[a]:
            if np.isnan(T0[b, 0, 0]):
                T0[b] = T_ab @ T0[a]
                q.append(b)
    return T0


def _log_so3(R: np.ndarray) -> np.ndarray:
    """(E, 3, 3) rotations -> (E, 3) rotation vectors; the closed form, several times cheaper than scipy's
    (the pose graph calls it thousands of times). Accurate away from pi: residual rotations are small."""
    cos = np.clip((np.einsum("eii->e", R) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    w = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    sin = np.sin(theta)
    k = np.where(sin > 1e-8, theta / np.where(sin > 1e-8, sin, 1.0), 1.0)
    return w * k[:, None]


def _edge_residuals(s: np.ndarray, R: np.ndarray, t: np.ndarray, ia: np.ndarray, ib: np.ndarray,
                    M_inv: tuple[np.ndarray, np.ndarray, np.ndarray], scale_m: float) -> np.ndarray:
    """(E, 7) [rotvec, translation, scale_m * log scale] of T_b T_a^-1 M^-1 for every edge, batched.
    Poses as parts: s (n,), R (n, 3, 3), t (n, 3); M_inv = (sigma (E,), Q (E, 3, 3), q (E, 3)) the
    inverted measurements. With T_a^-1 = [R_a^T / s_a, -R_a^T t_a / s_a]:
    E = [(s_b / s_a) sigma R_b R_a^T Q,  (s_b / s_a) R_b R_a^T (q - t_a) + t_b]."""
    sig, Q, q = M_inv
    k = s[ib] / s[ia]
    R_ba = np.einsum("eij,ekj->eik", R[ib], R[ia])
    R_e = R_ba @ Q
    t_e = k[:, None] * np.einsum("eij,ej->ei", R_ba, q - t[ia]) + t[ib]
    return np.concatenate([_log_so3(R_e), t_e, scale_m * np.log(k * sig)[:, None]], axis=1)


def _to_params(T: np.ndarray) -> np.ndarray:
    """(n, 4, 4) similarities -> (n, 7) [rotvec, t, log s]."""
    s, R, t = sim_parts(T)
    return np.concatenate([Rotation.from_matrix(R).as_rotvec(), t, np.log(s)[:, None]], axis=1)


def solve_pose_graph(n: int, edges: list[Edge], gate_m: float = 0.05, gate_deg: float = 3.0, scale: bool = False,
                     scale_m: float = 3.0) -> tuple[np.ndarray, list[int], list[Edge]]:
    """Eq. 8: BFS initialisation from frame 0, robust least squares over the other frames' poses (and, with
    scale, their log scales; frame 0 keeps scale 1).

    Returns (T (n,4,4), unreached frames, the edges used). After a first solve, edges whose residual
    exceeds the gate are dropped and the graph solved again, so a wrong edge cannot bend the path.
    """
    from scipy.sparse import coo_matrix

    dof = 7 if scale else 6
    used = list(edges)
    for _ in range(2):
        T0 = _bfs(n, used)
        seen = np.isfinite(T0[:, 0, 0])
        frames = np.flatnonzero(seen)[1:]
        used = [e for e in used if seen[e.a] and seen[e.b]]
        if len(frames) == 0:
            return T0, [i for i in range(1, n)], used
        col = np.full(n, -1)
        col[frames] = np.arange(len(frames))
        ia = np.array([e.a for e in used])
        ib = np.array([e.b for e in used])
        M_inv = sim_parts(np.linalg.inv(np.stack([e.T_ab for e in used])))
        sw = np.sqrt([e.weight for e in used])
        sw = sw / sw.mean()
        s_all, R_all, t_all = np.ones(n), np.repeat(np.eye(3)[None], n, axis=0), np.zeros((n, 3))

        def poses(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            xr = x.reshape(-1, dof)
            R_all[frames] = Rotation.from_rotvec(xr[:, :3]).as_matrix()
            t_all[frames] = xr[:, 3:6]
            if scale:
                s_all[frames] = np.exp(xr[:, 6])
            return s_all, R_all, t_all

        def residuals(x: np.ndarray) -> np.ndarray:
            r = _edge_residuals(*poses(x), ia, ib, M_inv, scale_m)[:, :dof]
            return (sw[:, None] * r).ravel()

        # each edge's residual block depends on its two frames' parameter blocks (frame 0's are fixed)
        blk = np.arange(dof)
        rows, cols = [], []
        for end in (ia, ib):
            k = np.flatnonzero(col[end] >= 0)
            rows.append((dof * k[:, None, None] + blk[None, :, None] + 0 * blk[None, None, :]).ravel())
            cols.append((dof * col[end][k][:, None, None] + 0 * blk[None, :, None] + blk[None, None, :]).ravel())
        sparsity = coo_matrix((np.ones(sum(map(len, rows)), int), (np.concatenate(rows), np.concatenate(cols))),
                              shape=(dof * len(used), dof * len(frames))).tocsr()
        sparsity.data[:] = 1
        x0 = _to_params(T0[frames])[:, :dof].ravel()
        sol = least_squares(residuals, x0, loss="soft_l1", f_scale=0.05, max_nfev=100, jac_sparsity=sparsity,
                            x_scale="jac")
        parts = poses(sol.x)
        T = np.full((n, 4, 4), np.nan)
        T[seen] = sim_matrix(*(p[seen] for p in parts))
        r = _edge_residuals(*parts, ia, ib, M_inv, scale_m)
        r_t, r_r = np.linalg.norm(r[:, 3:6], axis=1), np.degrees(np.linalg.norm(r[:, :3], axis=1))
        bad = (r_t > max(gate_m, 4.0 * float(np.median(r_t)))) | (r_r > max(gate_deg, 4.0 * float(np.median(r_r))))
        if not bad.any():
            break
        keep = [e for e, b in zip(used, bad) if not b]
        reach = np.isfinite(_bfs(n, keep)[:, 0, 0])
        # an edge that alone connects frames stays: a poor pose beats no pose only where it is the sole link
        for e, b in zip(used, bad):
            if b and (reach[e.a] != reach[e.b]):
                keep.append(e)
                reach = np.isfinite(_bfs(n, keep)[:, 0, 0])
        if len(keep) == len(used):
            break
        used = keep
    return T, [i for i in range(1, n) if not seen[i]], used


def repeated_frames(gray: list[np.ndarray], max_grey: float) -> np.ndarray:
    """(T,) bool: frame t shows what frame t - 1 showed (mean absolute grey difference below max_grey)."""
    import cv2

    rep = np.zeros(len(gray), bool)
    for t in range(1, len(gray)):
        rep[t] = float(cv2.absdiff(gray[t], gray[t - 1]).mean()) < max_grey
    return rep


def smooth_poses(T: np.ndarray, cfg: RegistrationConfig, repeated: np.ndarray | None = None) -> np.ndarray:
    """Savitzky-Golay over camera positions, rotation vectors and log scales (registered frames, in order,
    repeated frames left out: each then takes the smoothed pose of the frame it repeats)."""
    ok = np.isfinite(T[:, 0, 0])
    rep = np.zeros(len(T), bool) if repeated is None else repeated
    idx = np.flatnonzero(ok & ~rep)
    win = min(cfg.savgol_window, len(idx) - (1 - len(idx) % 2))
    if win <= cfg.savgol_order:
        return T
    s, R, pos = sim_parts(np.linalg.inv(T[idx]))  # camera poses in the world
    rv = np.unwrap(Rotation.from_matrix(R).as_rotvec(), axis=0)
    pos = savgol_filter(pos, win, cfg.savgol_order, axis=0)
    rv = savgol_filter(rv, win, cfg.savgol_order, axis=0)
    log_s = savgol_filter(np.log(s), win, cfg.savgol_order)
    out = T.copy()
    out[idx] = np.linalg.inv(sim_matrix(np.exp(log_s), Rotation.from_rotvec(rv).as_matrix(), pos))
    for t in np.flatnonzero(rep & ok):
        if ok[t - 1]:
            out[t] = out[t - 1]  # in order: a run of repeats takes its original's pose
    if ok[0]:  # re-anchor: the world stays camera 0 (T_t <- T_t T_0^-1)
        keep = np.flatnonzero(ok)
        out[keep] = out[keep] @ np.linalg.inv(out[0])
    return out


@dataclass(frozen=True)
class _PairJob:
    """Everything an edge needs: flow-size grey frames, point maps, candidates and usable masks per frame."""

    small: list[np.ndarray]
    points: np.ndarray
    cand: list[tuple[np.ndarray, np.ndarray]]
    ok: np.ndarray
    cfg: RegistrationConfig
    preset: int
    free: "FreeSpace | None" = None

    def edge(self, pair: tuple[int, int], dis) -> tuple[Edge, np.ndarray, np.ndarray] | None:
        """The edge and, for the depth bend, up to cfg.warp_pairs of its inlier correspondences (x_a, x_b)
        (none when the bend is off), or None."""
        a, b = pair
        rng = np.random.default_rng([self.cfg.seed, a, b])  # per pair: the result does not depend on scheduling
        x, y = correspondences(self.small[a], self.small[b], self.points[a], self.points[b], self.cand[a],
                               self.ok[b], self.cfg, rng, dis)
        fit = ransac_kabsch(x, y, self.cfg, rng)
        if fit is None:
            return None
        e = Edge(a, b, fit[0], fit[1], fit[2],
                 self.free.violation(a, b, fit[0], rng) if self.free is not None else float("nan"))
        if self.cfg.warp_degree <= 0:
            return e, x[:0], y[:0]
        inl = np.flatnonzero(fit[3])
        keep = inl if len(inl) <= self.cfg.warp_pairs else rng.choice(inl, self.cfg.warp_pairs, replace=False)
        return e, x[keep], y[keep]


def _run_pairs(job: _PairJob, pairs: list[tuple[int, int]], workers: int):
    """Edges (or None) for the pairs, in order, from worker threads (DIS and most of numpy release the
    GIL). Not processes: forked after OpenCV has started its thread pool, workers deadlock in DIS."""
    import cv2

    local = threading.local()

    def edge(pair: tuple[int, int]):
        if not hasattr(local, "dis"):  # a DIS instance is not thread-safe: one per worker
            local.dis = cv2.DISOpticalFlow_create(job.preset)
        return job.edge(pair, local.dis)

    with ThreadPoolExecutor(max(1, workers)) as pool:
        yield from pool.map(edge, pairs)


def register(frames_rgb: np.ndarray, points: np.ndarray, valid: np.ndarray, robot_masks: np.ndarray,
             cfg: RegistrationConfig = RegistrationConfig(),
             on_pair: Callable[[int, int], None] | None = None) -> Registration:
    """frames_rgb (T, H, W, 3) uint8; points (T, H, W, 3) camera frame [m]; valid, robot_masks (T, H, W)."""
    import cv2

    n = len(frames_rgb)
    if not (points.shape[:3] == valid.shape == robot_masks.shape == frames_rgb.shape[:3]):
        raise RegistrationError(f"shapes disagree: frames {frames_rgb.shape}, points {points.shape}, "
                                f"valid {valid.shape}, masks {robot_masks.shape}")
    gray = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames_rgb]
    surface = static_masks(robot_masks, cfg.dilation_px) & valid & np.isfinite(points).all(axis=-1)
    ok = surface.copy()
    if cfg.min_texture > 0:
        ok &= np.stack([textured(g, cfg.min_texture) for g in gray])
    preset = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
              "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}.get(cfg.flow_preset)
    if preset is None:
        raise RegistrationError(f"flow_preset {cfg.flow_preset!r}: expected ultrafast, fast or medium")
    size = flow_size(gray[0].shape, cfg.flow_width)
    small = [g if size == g.shape[::-1] else cv2.resize(g, size, interpolation=cv2.INTER_AREA) for g in gray]
    cand = [candidates(points[t], ok[t], cfg.depth_keep) for t in range(n)]
    free = FreeSpace(points, surface) if cfg.max_violation > 0 else None
    job = _PairJob(small, points, cand, ok, cfg, preset, free)
    pairs = [(a, a + g) for g in cfg.gaps for a in range(0, n - g)]
    edges: list[Edge] = []
    corr: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    for k, res in enumerate(_run_pairs(job, pairs, cfg.workers)):
        if res is not None:
            edges.append(res[0])
            corr[(res[0].a, res[0].b)] = res[1], res[2]
        if on_pair is not None:
            on_pair(k + 1, len(pairs))
    if not edges:
        raise RegistrationError("no frame pair has enough static correspondences to register")
    edges = refuse_violating(edges, cfg.max_violation)
    edges = verify_edges(edges, cfg.verify_m, cfg.verify_deg)
    T, missing, used = solve_pose_graph(n, edges, cfg.verify_m, cfg.verify_deg, cfg.scale, cfg.scale_residual_m)
    warp = None
    if cfg.warp_degree > 0 and cfg.warp_iters > 0:
        T, warp = _refine_warps(corr, T, used, cfg)
    repeated = repeated_frames(gray, cfg.repeat_grey) if cfg.repeat_grey > 0 else None
    return Registration(smooth_poses(T, cfg, repeated), used, missing, warp)


def _refine_warps(corr: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]], T: np.ndarray,
                  used: list[Edge], cfg: RegistrationConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame depth bends (offline/depth_warp.py) and poses refined together on the pose graph's edges'
    correspondences, starting from its solution: (T (n, 4, 4), coefficients (n, K))."""
    keys = [(e.a, e.b) for e in used if np.isfinite(T[e.a, 0, 0]) and np.isfinite(T[e.b, 0, 0])]
    return refine([(a, b, *corr[(a, b)]) for a, b in keys], T, cfg.warp_degree, cfg.warp_iters, cfg.warp_ridge,
                  cfg.scale)
