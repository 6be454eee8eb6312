"""Fit the G1 to one frame's robot points: robust, box-constrained Gauss-Newton on point-to-surface residuals.

Unknowns: the Pinocchio tangent step (root twist in the root frame, 29 joint steps) and, optionally, a
depth scale sigma about the camera centre (a monocular depth map's scale drifts per frame; the robot's
known size fixes it): an observed point p is taken at c + sigma (p - c).

Residuals (each term a mean over its points, so its weight is independent of the image size):
  data -> model  point-to-plane distance of each observed point to its nearest *visible* model sample
  model -> data  each visible model sample to its nearest observed point (keeps limbs from drifting
                 off the data where the points of the other direction are sparse)
  prior          the tangent difference to a predicted pose (the temporal prior) and sigma to its prior
  anchor         joints the data barely constrains held to an anchor pose (by default the prediction,
                 see EstimateConfig.anchor), as strongly as the data is weak on them
Robust: Cauchy weights (iteratively reweighted), correspondences beyond a gate dropped. Hard bounds:
joint limits (and sigma's range) by an active-set solve of the box-constrained Gauss-Newton step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from gvhc.offline.pose.model import PoseModel
from gvhc.offline.pose.visibility import Camera, visible


@dataclass(frozen=True)
class FitConfig:
    voxel_m: float = 0.015  # observed points are thinned to one per voxel
    iters: int = 6  # Gauss-Newton iterations of a tracked frame
    robust_m: float = 0.02  # Cauchy scale [m]
    gate_m: float = 0.15  # correspondences further than this are dropped [m]
    w_model_to_data: float = 0.2
    model_to_data_gate_m: float = 0.08  # short: a limb hidden by the body must not be pulled onto it
    w_root_pos: float = 2e-4  # temporal prior weights, per m^2 / rad^2 of tangent deviation
    w_root_rot: float = 2e-4
    w_joint: float = 2e-4
    w_anchor: float = 1e-3  # pull of the joints towards the anchor pose, scaled down where the
    # data sees the joint well: one the data barely sees (a wrist's roll, the far arm) would otherwise
    # random-walk from frame to frame under the noise
    anchor_h_ref: float = 1e-4  # data curvature [m^2/rad^2, per-point mean] at which the anchor is halved
    fit_scale: bool = False  # solve the per-frame depth scale sigma
    w_scale: float = 1e-2  # prior of sigma
    scale_range: tuple[float, float] = (0.8, 1.25)
    damping: float = 1e-3  # Levenberg-Marquardt, relative to the diagonal
    max_step: float = 0.3  # [rad] / [m] per iteration and tangent entry
    inlier_m: float = 0.025  # for the confidence figures
    coverage_m: float = 0.03
    min_link_samples: int = 8  # links with fewer visible samples are "not seen"


@dataclass(frozen=True)
class FrameFit:
    """Result of :func:`fit_frame`.

    q: (nq,) Pinocchio configuration; sigma: depth scale; cost: robust mean cost [m^2];
    inlier_frac: observed points within ``inlier_m`` of the visible surface; coverage: visible model samples
    with an observed point within ``coverage_m``; link_coverage: (n_links,) the same per link, NaN where the
    link shows fewer than ``min_link_samples``; n_points: observed points used; iters: iterations run.
    """

    q: np.ndarray
    sigma: float
    cost: float
    inlier_frac: float
    coverage: float
    link_coverage: np.ndarray
    n_points: int
    iters: int


def thin(points_w: np.ndarray, voxel_m: float) -> np.ndarray:
    """(k, 3) one point (the first) per voxel of points_w (N, 3)."""
    if len(points_w) == 0:
        return points_w
    key = np.floor(points_w / voxel_m).astype(np.int64)
    if np.abs(key).max() < 1 << 20:  # one int64 per voxel: a 1-D unique is ~6x faster than unique rows
        key = ((key[:, 0] + (1 << 20)) << 42) | ((key[:, 1] + (1 << 20)) << 21) | (key[:, 2] + (1 << 20))
        _, first = np.unique(key, return_index=True)
    else:
        _, first = np.unique(key, axis=0, return_index=True)
    return points_w[np.sort(first)]


def _cauchy(d: np.ndarray, scale: float) -> np.ndarray:
    return 1.0 / (1.0 + (d / scale) ** 2)


def solve_box(H: np.ndarray, g: np.ndarray, idx: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """argmin 1/2 x'Hx + g'x subject to lo <= x[idx] <= hi (H positive definite, lo <= 0 <= hi).

    Primal active set from x = 0: step towards the minimiser over the free variables, stop at the first
    bound met and fix it there; at a stationary point release the fixed variable whose multiplier has the
    wrong sign. Exact for a convex QP; each iteration is one small solve (36 unknowns for the G1).
    """
    n = len(g)
    lo_full = np.full(n, -np.inf)
    hi_full = np.full(n, np.inf)
    lo_full[idx], hi_full[idx] = np.minimum(lo, 0.0), np.maximum(hi, 0.0)
    x = np.zeros(n)
    fixed = np.zeros(n, dtype=bool)
    for _ in range(4 * n + 10):
        f = ~fixed
        target = x.copy()
        target[f] = np.linalg.solve(H[np.ix_(f, f)], -(g[f] + H[np.ix_(f, fixed)] @ x[fixed]))
        p = target - x
        if np.abs(p).max() < 1e-14:
            grad = H @ x + g
            at_lo = fixed & (x <= lo_full)
            lam = np.where(at_lo, grad, -grad)
            lam[~fixed] = np.inf
            i = int(np.argmin(lam))
            if lam[i] >= -1e-12:
                return x
            fixed[i] = False
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(p > 0, (hi_full - x) / p, np.where(p < 0, (lo_full - x) / p, np.inf))
        room[fixed] = np.inf
        j = int(np.argmin(room))
        alpha = min(1.0, float(room[j]))
        x += alpha * p
        if alpha < 1.0:
            x[j] = hi_full[j] if p[j] > 0 else lo_full[j]
            fixed[j] = True
    return np.clip(x, lo_full, hi_full)


class FrameFitter:
    """Fits one frame at a time; holds the model and the configuration."""

    def __init__(self, model: PoseModel, cfg: FitConfig = FitConfig()) -> None:
        self.m = model
        self.cfg = cfg
        nv = model.nv
        self.nx = nv + 1  # tangent + sigma
        k = model.q_joint >= 0
        self._box_v = model.v_joint[k]
        self._box_q = model.q_joint[k]
        self._lo, self._hi = model.lower[k], model.upper[k]
        self._prior_diag = np.concatenate([
            np.full(3, cfg.w_root_pos), np.full(3, cfg.w_root_rot), np.full(nv - 6, cfg.w_joint)])

    def fit(self, points_w: np.ndarray, cam: Camera, q0: np.ndarray, q_prior: np.ndarray | None = None,
            sigma0: float = 1.0, sigma_prior: float = 1.0, iters: int | None = None,
            robust_m: float | None = None, prior_scale: float = 1.0, q_anchor: np.ndarray | None = None
            ) -> FrameFit:
        """Fit from q0 to the observed points_w (N, 3) [m, aligned world] seen by cam.

        q_prior: the temporal prior's pose (default q0); prior_scale multiplies its weights.
        q_anchor: the pose the joints are weakly pulled to (``w_anchor``); None: no anchor.
        """
        cfg, m = self.cfg, self.m
        iters = cfg.iters if iters is None else iters
        rho = cfg.robust_m if robust_m is None else robust_m
        q_prior = q0 if q_prior is None else q_prior
        c = cam.centre_w
        dp = points_w - c  # rays to the observed points (scaled by sigma)
        q, sigma = q0.copy(), float(sigma0)
        W = self._prior_diag * prior_scale
        nv = m.nv
        joint = m.surface.joint
        it = 0
        tree_x, tree_sigma = None, np.nan
        for it in range(1, iters + 1):
            R, t = m.placements(q, jacobians=True)
            s, n = m.surface_world(R, t)
            vis = np.flatnonzero(visible(s, n, cam))
            if len(vis) < 10 or len(dp) < 10:
                break
            sv, nvis, jv = s[vis], n[vis], joint[vis]
            x = c + sigma * dp
            # data -> model, point to plane
            dA, iA = cKDTree(sv).query(x, distance_upper_bound=cfg.gate_m)
            okA = np.isfinite(dA)
            iA, xa, dpa = iA[okA], x[okA], dp[okA]
            na, sa = nvis[iA], sv[iA]
            rA = np.einsum("ij,ij->i", na, xa - sa)
            wA = _cauchy(dA[okA], rho) / max(len(dp), 1)
            JA = np.empty((len(iA), self.nx))
            JA[:, :nv] = -m.point_jacobian_rows(sa, jv[iA], na)
            JA[:, nv] = np.einsum("ij,ij->i", na, dpa)
            if cfg.w_model_to_data <= 0.0:
                J, r, w = JA, rA, wA
            else:
                if tree_x is None or tree_sigma != sigma:  # the observed points move only with sigma
                    tree_x, tree_sigma = cKDTree(x), sigma
                J, r, w = self._model_to_data(tree_x, x, dp, sv, jv, rho, JA, rA, wA)
            Jw = J * w[:, None]
            H = Jw.T @ J
            g = Jw.T @ r
            # temporal prior on the tangent deviation from q_prior (linearised at q)
            e = m.difference(q, q_prior)
            H[np.arange(nv), np.arange(nv)] += W
            g[:nv] -= W * e
            if q_anchor is not None and cfg.w_anchor > 0:
                # only as strong as the data is weak on each joint (its curvature h): h_ref / (h_ref + h)
                h = np.diag(H)[6:nv] - W[6:]
                wa = cfg.w_anchor * cfg.anchor_h_ref / (cfg.anchor_h_ref + np.maximum(h, 0.0))
                ea = m.difference(q, q_anchor)[6:]
                H[np.arange(6, nv), np.arange(6, nv)] += wa
                g[6:nv] -= wa * ea
            if cfg.fit_scale:
                H[nv, nv] += cfg.w_scale
                g[nv] += cfg.w_scale * (sigma - sigma_prior)
            else:
                H[nv, :] = 0.0
                H[:, nv] = 0.0
                H[nv, nv] = 1.0
                g[nv] = 0.0
            H[np.diag_indices(self.nx)] += cfg.damping * np.diag(H) + 1e-12
            qj = q[self._box_q]
            lo = np.concatenate([np.maximum(self._lo - qj, -cfg.max_step), [cfg.scale_range[0] - sigma]])
            hi = np.concatenate([np.minimum(self._hi - qj, cfg.max_step), [cfg.scale_range[1] - sigma]])
            dx = solve_box(H, g, np.concatenate([self._box_v, [nv]]), lo, hi)
            dv = np.clip(dx[:nv], -cfg.max_step, cfg.max_step)
            q = m.clamp(m.integrate(q, dv))
            sigma += float(dx[nv])
            if np.abs(dv).max() < 1e-5:
                break
        return self.evaluate(points_w, cam, q, sigma, it, rho, tree_x if tree_sigma == sigma else None)

    def _model_to_data(self, tree_x, x, dp, sv, jv, rho, JA, rA, wA):
        """The model -> data rows (point to point, 3 per visible sample) stacked under the data -> model rows."""
        cfg, m, nv = self.cfg, self.m, self.m.nv
        dB, iB = tree_x.query(sv, distance_upper_bound=cfg.model_to_data_gate_m)
        okB = np.isfinite(dB)
        iB = iB[okB]
        rB = (sv[okB] - x[iB]).ravel()
        wB = np.repeat(_cauchy(dB[okB], rho) * cfg.w_model_to_data / len(sv), 3)
        JB = np.empty((okB.sum(), 3, self.nx))
        JB[:, :, :nv] = m.point_jacobian_rows(sv[okB], jv[okB])
        JB[:, :, nv] = -dp[iB]
        return (np.concatenate([JA, JB.reshape(-1, self.nx)]), np.concatenate([rA, rB]),
                np.concatenate([wA, wB]))

    def evaluate(self, points_w: np.ndarray, cam: Camera, q: np.ndarray, sigma: float, iters: int = 0,
                 robust_m: float | None = None, tree_x: cKDTree | None = None) -> FrameFit:
        """The confidence figures of pose q against the observed points."""
        cfg, m = self.cfg, self.m
        rho = cfg.robust_m if robust_m is None else robust_m
        n_links = len(m.surface.link_names)
        R, t = m.placements(q)
        s, n = m.surface_world(R, t)
        vis = np.flatnonzero(visible(s, n, cam))
        if len(vis) < 10 or len(points_w) < 10:
            return FrameFit(q, sigma, np.inf, 0.0, 0.0, np.full(n_links, np.nan), len(points_w), iters)
        x = cam.centre_w + sigma * (points_w - cam.centre_w)
        dA, _ = cKDTree(s[vis]).query(x)
        dB, _ = (tree_x if tree_x is not None else cKDTree(x)).query(s[vis])
        cost = float(np.mean(rho ** 2 * np.log1p((np.minimum(dA, cfg.gate_m) / rho) ** 2)))
        covered = dB < cfg.coverage_m
        link = m.surface.link[vis]
        cnt = np.bincount(link, minlength=n_links)
        hit = np.bincount(link, weights=covered, minlength=n_links)
        with np.errstate(invalid="ignore", divide="ignore"):
            link_cov = np.where(cnt >= cfg.min_link_samples, hit / cnt, np.nan)
        return FrameFit(q, sigma, cost, float(np.mean(dA < cfg.inlier_m)), float(covered.mean()), link_cov,
                        len(points_w), iters)
