"""Per-frame smooth depth warps, estimated from the registration's own correspondences (not in the paper;
experimental, off by default: see RegistrationConfig.warp_degree for what it gained and where it fails).

A monocular estimator bends each frame's depth by a smooth, frame-specific factor (the benchmark's default
corruption: 2 % amplitude). A similarity per frame cannot absorb it: the bend tilts and curves the frame's
geometry, so the registered camera drifts sideways by about the bend times the distance to the scene
(4.5 % path-scale error and 3.3 cm ATE on 48 benchmark frames with the warp alone, none without it).

Model: a point X of frame t is corrected along its ray, X' = X (1 + phi(X) . c_t), with phi the monomials
of degree 1..3 in the ray's slopes (x/z, y/z) / RAY_SCALE; no constant term (the frame's scale is the
registration's). Estimation alternates with the pose graph: given the poses, each frame's c_t is a small
linear least-squares problem (the world points of its correspondences against their partners', a ridge
keeping unobserved bends at zero); given the warps, every edge's similarity is refitted on its corrected
correspondences.
"""

from __future__ import annotations

import numpy as np

RAY_SCALE = 0.5  # slopes of a ~55-65 degree field of view reach about this: the monomials stay O(1)
EXPONENTS = [(i, d - i) for d in (1, 2, 3) for i in range(d, -1, -1)]  # (power of x/z, power of y/z)


def n_terms(degree: int) -> int:
    return sum(1 for i, j in EXPONENTS if i + j <= degree)


def basis(points: np.ndarray, degree: int) -> np.ndarray:
    """(N, K) monomials of the rays of (N, 3) camera-frame points (OpenCV axes, z forward)."""
    z = np.where(np.abs(points[:, 2]) > 1e-9, points[:, 2], 1e-9)
    a, b = points[:, 0] / z / RAY_SCALE, points[:, 1] / z / RAY_SCALE
    return np.stack([a ** i * b ** j for i, j in EXPONENTS if i + j <= degree], axis=1)


def apply_warp(points: np.ndarray, coeffs: np.ndarray | None) -> np.ndarray:
    """(N, 3) camera-frame points corrected by one frame's warp coefficients (K,) (None or zeros: as is)."""
    if coeffs is None or not np.any(coeffs):
        return points
    degree = next(d for d in (1, 2, 3) if n_terms(d) == len(coeffs))
    return points * (1.0 + basis(points, degree) @ coeffs)[:, None]


def solve_frame_warp(J_blocks: list[np.ndarray], r_blocks: list[np.ndarray], ridge: float) -> np.ndarray:
    """Ridge least squares over stacked (N_i, 3, K) Jacobians and (N_i, 3) residuals: argmin |J c - r|^2."""
    J = np.concatenate(J_blocks).reshape(-1, J_blocks[0].shape[-1])
    r = np.concatenate(r_blocks).ravel()
    JtJ = J.T @ J
    lam = ridge * float(np.trace(JtJ)) / JtJ.shape[0]
    return np.linalg.solve(JtJ + lam * np.eye(JtJ.shape[0]), J.T @ r)


def estimate_warps(corr: list[tuple[int, int, np.ndarray, np.ndarray]], T_cam_world: np.ndarray,
                   coeffs: np.ndarray, ridge: float = 1e-3) -> np.ndarray:
    """One Jacobi sweep: each frame's (K,) coefficients given the poses and the other frames' current ones.

    corr: (a, b, x_a (N, 3), x_b (N, 3)) camera-frame correspondences per edge; T_cam_world (n, 4, 4)
    similarities (NaN where unregistered); coeffs (n, K) the current warps; ridge relative to the data term
    keeps what no correspondence constrains at zero. Returns the new (n, K)."""
    degree = next(d for d in (1, 2, 3) if n_terms(d) == coeffs.shape[1])
    inv = np.linalg.inv(np.where(np.isfinite(T_cam_world), T_cam_world, np.eye(4)))
    J_by: dict[int, list[np.ndarray]] = {}
    r_by: dict[int, list[np.ndarray]] = {}
    world = {}
    for k, (a, b, xa, xb) in enumerate(corr):
        for f, x in ((a, xa), (b, xb)):
            world[(k, f)] = apply_warp(x, coeffs[f]) @ inv[f, :3, :3].T + inv[f, :3, 3]
    for k, (a, b, xa, xb) in enumerate(corr):
        for f, x, other in ((a, xa, b), (b, xb, a)):
            D = x @ inv[f, :3, :3].T  # ray from the camera centre to the raw point, world frame
            phi = basis(x, degree)
            J_by.setdefault(f, []).append(D[:, :, None] * phi[:, None, :])
            # target: the partner's world point, minus this frame's world point without its own warp
            r_by.setdefault(f, []).append(world[(k, other)] - (D + inv[f, :3, 3]))
    out = coeffs.copy()
    for f in J_by:
        out[f] = solve_frame_warp(J_by[f], r_by[f], ridge)
    return out


def estimate_poses(corr: list[tuple[int, int, np.ndarray, np.ndarray]], T_cam_world: np.ndarray,
                   coeffs: np.ndarray, fixed: int = 0, scale: bool = True) -> np.ndarray:
    """One Jacobi sweep over the poses: each frame's similarity (Umeyama) taking its warp-corrected points
    onto its partners' current world points; frame ``fixed`` stays (the world is camera 0)."""
    from offline.registration import kabsch, sim_matrix

    inv = np.linalg.inv(np.where(np.isfinite(T_cam_world), T_cam_world, np.eye(4)))
    src: dict[int, list[np.ndarray]] = {}
    dst: dict[int, list[np.ndarray]] = {}
    for a, b, xa, xb in corr:
        ca, cb = apply_warp(xa, coeffs[a]), apply_warp(xb, coeffs[b])
        wa, wb = ca @ inv[a, :3, :3].T + inv[a, :3, 3], cb @ inv[b, :3, :3].T + inv[b, :3, 3]
        src.setdefault(a, []).append(ca)
        dst.setdefault(a, []).append(wb)
        src.setdefault(b, []).append(cb)
        dst.setdefault(b, []).append(wa)
    out = T_cam_world.copy()
    for f in src:
        if f == fixed or not np.isfinite(T_cam_world[f, 0, 0]):
            continue
        R, t, s = kabsch(np.concatenate(src[f]), np.concatenate(dst[f]), scale=scale)  # camera f -> world
        out[f] = np.linalg.inv(sim_matrix(np.asarray(s), R, t))
    return out
