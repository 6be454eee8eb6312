"""Per-frame smooth depth bends, estimated with the poses from the registration's own correspondences (not
in the paper; see RegistrationConfig.warp_degree for what it gains).

A monocular estimator bends each frame's depth by a smooth, frame-specific factor (the benchmark's default
corruption: 2 % amplitude). A similarity per frame cannot absorb it: the bend tilts and curves the frame's
geometry, so every edge is off by a few cm and a degree, and the registered camera wanders by about the
bend times the distance to the scene.

Model: a point X of frame t is corrected along its ray, X' = X (1 + phi(X) . c_t), with phi the monomials
of degree 1..3 in the ray's slopes (x/z, y/z) / RAY_SCALE; no constant term (the frame's scale is the
registration's). Estimation is block-coordinate descent from the pose graph's solution, both blocks Jacobi
sweeps over all frames at once: given the poses, each frame's c_t is a small ridge least-squares problem
(a ridge keeps unobserved bends at zero); given the bends, each frame's similarity is an Umeyama fit.

Both blocks measure residuals in the observing camera's own units: a frame's corrected point against its
partner's world point mapped into that camera. Measured in world units, shrinking every frame but the fixed
frame 0 shrinks every residual, and the descent slides towards that collapse; in camera units shrinking the
world no longer lowers the residuals (frame 0 stays fixed, so it is not an exact invariance).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gvhc.offline.similarity import kabsch, sim_matrix

RAY_SCALE = 0.5  # slopes of a ~55-65 degree field of view reach about this: the monomials stay O(1)
EXPONENTS = [(i, d - i) for d in (1, 2, 3) for i in range(d, -1, -1)]  # (power of x/z, power of y/z)


def n_terms(degree: int) -> int:
    return sum(1 for i, j in EXPONENTS if i + j <= degree)


def _degree(n_coeffs: int) -> int:
    return next(d for d in (1, 2, 3) if n_terms(d) == n_coeffs)


def basis(points: np.ndarray, degree: int) -> np.ndarray:
    """(N, K) monomials of the rays of (N, 3) camera-frame points (OpenCV axes, z forward)."""
    z = np.where(np.abs(points[:, 2]) > 1e-9, points[:, 2], 1e-9)
    a, b = points[:, 0] / z / RAY_SCALE, points[:, 1] / z / RAY_SCALE
    return np.stack([a ** i * b ** j for i, j in EXPONENTS if i + j <= degree], axis=1)


def apply_warp(points: np.ndarray, coeffs: np.ndarray | None) -> np.ndarray:
    """(N, 3) camera-frame points corrected by one frame's warp coefficients (K,) (None or zeros: as is)."""
    if coeffs is None or not np.any(coeffs):
        return points
    return points * (1.0 + basis(points, _degree(len(coeffs))) @ coeffs)[:, None]


@dataclass(frozen=True, slots=True)
class BendProblem:
    """Every edge's correspondences as observations sorted by frame: observation i is x[i] seen by camera
    frame[i] and matched to observation partner[i] of the other camera. The bend's normal matrices depend
    on the raw points only, so they are formed once."""

    x: np.ndarray  # (N, 3) camera-frame points
    phi: np.ndarray  # (N, K) their ray monomials
    frame: np.ndarray  # (N,) int, non-decreasing
    partner: np.ndarray  # (N,) int
    frames: np.ndarray  # (F,) the frames observed
    starts: np.ndarray  # (F,) first observation of each
    JtJ: np.ndarray  # (F, K, K) sum of |x|^2 phi phi^T per frame

    @staticmethod
    def build(corr: list[tuple[int, int, np.ndarray, np.ndarray]], degree: int) -> BendProblem:
        """corr: (a, b, x_a (N, 3), x_b (N, 3)) camera-frame correspondences per edge."""
        xs, fs, offs = [], [], []
        n = 0
        for a, b, xa, xb in corr:
            xs += [xa, xb]
            fs += [np.full(len(xa), a), np.full(len(xb), b)]
            offs.append(n)
            n += len(xa) + len(xb)
        x = np.concatenate(xs).astype(np.float64)
        frame = np.concatenate(fs)
        partner = np.empty(n, dtype=np.int64)
        for (_, _, xa, _), o in zip(corr, offs):
            k = np.arange(len(xa))
            partner[o + k] = o + len(xa) + k
            partner[o + len(xa) + k] = o + k
        order = np.argsort(frame, kind="stable")
        rank = np.empty(n, dtype=np.int64)
        rank[order] = np.arange(n)
        x, frame, partner = x[order], frame[order], rank[partner[order]]
        frames, starts = np.unique(frame, return_index=True)
        phi = basis(x, degree)
        w = np.einsum("ni,ni->n", x, x)
        ends = np.r_[starts[1:], n]
        JtJ = np.stack([phi[s:e].T @ (phi[s:e] * w[s:e, None]) for s, e in zip(starts, ends)])
        return BendProblem(x, phi, frame, partner, frames, starts, JtJ)

    def _segments(self):
        """(frame, slice of its observations) for every observed frame."""
        ends = np.r_[self.starts[1:], len(self.x)]
        return [(int(f), slice(int(a), int(b))) for f, a, b in zip(self.frames, self.starts, ends)]

    def corrected(self, coeffs: np.ndarray) -> np.ndarray:
        """(N, 3) observations with their frame's bend undone."""
        X = self.x.copy()
        for f, sl in self._segments():
            X[sl] *= (1.0 + self.phi[sl] @ coeffs[f])[:, None]
        return X

    def world(self, T_cam_world: np.ndarray, X: np.ndarray) -> np.ndarray:
        """(N, 3) corrected observations X in the world (one small GEMM per frame: the observations are
        sorted by frame)."""
        inv = np.linalg.inv(T_cam_world)
        Y = np.empty_like(X)
        for f, sl in self._segments():
            Y[sl] = X[sl] @ inv[f, :3, :3].T + inv[f, :3, 3]
        return Y

    def bends(self, T_cam_world: np.ndarray, coeffs: np.ndarray, ridge: float) -> np.ndarray:
        """One Jacobi sweep over the bends: (n, K) coefficients minimising, per frame, |x (1 + phi c) - p|^2
        with p the partner (bend as given) through the world into this camera; ridge relative to the data
        term."""
        y = self.world(T_cam_world, self.corrected(coeffs))[self.partner]
        K = self.JtJ.shape[-1]
        g = np.empty((len(self.frames), K))
        for k, (f, sl) in enumerate(self._segments()):
            x = self.x[sl]
            r = y[sl] @ T_cam_world[f, :3, :3].T + T_cam_world[f, :3, 3] - x
            g[k] = np.einsum("ni,ni->n", x, r) @ self.phi[sl]
        lam = ridge * np.einsum("fkk->f", self.JtJ) / K
        out = coeffs.copy()
        out[self.frames] = np.linalg.solve(self.JtJ + lam[:, None, None] * np.eye(K), g[..., None])[..., 0]
        return out

    def poses(self, T_cam_world: np.ndarray, coeffs: np.ndarray, fixed: int = 0, scale: bool = True) -> np.ndarray:
        """One Jacobi sweep over the poses: per frame, the world-to-camera similarity (Umeyama) taking the
        partners' world points onto the frame's corrected points; frame ``fixed`` stays."""

        dst = self.corrected(coeffs)
        src = self.world(T_cam_world, dst)[self.partner]
        out = T_cam_world.copy()
        for f, sl in self._segments():
            if f != fixed:
                R, t, sc = kabsch(src[sl], dst[sl], scale=scale)
                out[f] = sim_matrix(np.asarray(sc), R, t)
        return out


def refine(corr: list[tuple[int, int, np.ndarray, np.ndarray]], T_cam_world: np.ndarray, degree: int,
           iters: int, ridge: float, scale: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Bends and poses from the pose graph's similarities T_cam_world (n, 4, 4) (NaN: unregistered, and
    then in no edge of corr): (T (n, 4, 4), coefficients (n, K)); frame 0 stays the world."""
    prob = BendProblem.build(corr, degree)
    coeffs = np.zeros((len(T_cam_world), n_terms(degree)))
    known = np.isfinite(T_cam_world[:, 0, 0])
    T = np.where(known[:, None, None], T_cam_world, np.eye(4))  # unregistered frames have no observations
    for _ in range(iters):
        coeffs = prob.bends(T, coeffs, ridge)
        T = prob.poses(T, coeffs, scale=scale)
    return np.where(known[:, None, None], T, np.nan), coeffs
