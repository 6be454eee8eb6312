"""The corruption models change what they say they change, and nothing else."""

from __future__ import annotations

import numpy as np

from gvhc.offline.synthetic.corrupt import NONE, Corruption, corrupt_depth, corrupt_masks


def _scene(T=6, H=40, W=60):
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    z = np.where(u < W // 2, 2.0, 4.0)  # two planes: a depth edge down the middle
    K = np.array([[50.0, 0, W / 2], [0, 50.0, H / 2], [0, 0, 1]])
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)
    return np.repeat(pts[None], T, 0).astype(np.float32), np.ones((T, H, W), bool)


def test_no_corruption_is_the_identity():
    pts, ok = _scene()
    out, ok2 = corrupt_depth(pts, ok, NONE, np.random.default_rng(0))
    np.testing.assert_allclose(out, pts, atol=1e-6)
    assert ok2.all()


def test_depth_drift_noise_and_edges():
    pts, ok = _scene()
    out, ok2 = corrupt_depth(pts, ok, Corruption(scale_drift=0.05, warp=0.0, noise_per_m=0.0, seed=1),
                             np.random.default_rng(1))
    # rays are kept: every point moves along its own viewing ray
    cross = np.cross(out.reshape(-1, 3), pts.reshape(-1, 3))
    assert np.abs(cross).max() < 1e-4
    ratio = (out[..., 2] / pts[..., 2]).reshape(len(pts), -1)
    assert np.ptp(ratio.mean(axis=1)) > 1e-3  # the scale wanders from frame to frame
    assert not ok2[:, :, 29:31].any() and ok2[:, :, :25].all()  # the depth edge is invalid, the rest not


def test_masks_miss_limbs_and_frames():
    masks = np.zeros((40, 30, 20), bool)
    masks[:, 5:25, 6:14] = True
    out = corrupt_masks(masks, Corruption(limb_miss_frames=0.3, mask_miss_frames=0.1), np.random.default_rng(2))
    assert not (out & ~masks).any()  # only ever removes
    empty = ~out.reshape(40, -1).any(axis=1)
    partial = (out.reshape(40, -1).sum(1) < masks.reshape(40, -1).sum(1)) & ~empty
    assert empty.any() and partial.any()
