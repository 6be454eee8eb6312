"""The consistency stage says when the registered views do not hold together, and how far each frame is vouched for."""

from __future__ import annotations

import numpy as np

from gvhc.offline.consistency import ConsistencyConfig, check_consistency
from gvhc.offline.registration import Registration, static_masks


def _inputs(bench):
    g = np.load(bench / "geometry.npz")
    masks = np.load(bench / "masks.npz")["masks"]
    cams = np.load(bench / "cameras.npz")["T_world_cam"]
    T_cam_world = np.linalg.inv(cams) @ cams[0]  # the registration's world is camera 0 (exact depth: metric)
    return g["points"], static_masks(masks, 5) & g["valid"], np.load(bench / "intrinsics.npz")["K"], T_cam_world


def test_true_poses_hold_together_and_scrambled_ones_do_not(small_bench):
    points, static, K, T = _inputs(small_bench)
    good = check_consistency(points, static, Registration(T, []), K)
    assert good.level < 0.01 and good.outliers == [] and good.changes == []
    assert min(good.frame_confidence().values()) > 0.97
    rng = np.random.default_rng(0)
    bad_T = T.copy()
    for t in range(1, len(T)):  # every pose but frame 0's 30 cm off in a random direction
        d = rng.normal(size=3)
        bad_T[t, :3, 3] += 0.3 * d / np.linalg.norm(d)
    bad = check_consistency(points, static, Registration(bad_T, []), K)
    assert bad.level > ConsistencyConfig().broken_level, bad.level
    assert np.median(list(bad.frame_confidence().values())) < 0.9
