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


def _frames(T=6, H=48, W=64):
    """A textured, moving test clip: a checker of 8 px squares that slides 1 px per frame."""
    v, u = np.mgrid[0:H, 0:W]
    out = np.zeros((T, H, W, 3), np.uint8)
    for t in range(T):
        out[t] = (((u + t) // 8 + v // 8) % 2 * 150 + 50)[..., None]
    return out


def test_no_image_corruption_is_the_identity_and_each_kind_changes_only_its_own():
    from dataclasses import replace

    from gvhc.offline.synthetic.image_corrupt import IMAGE_NONE, corrupt_frames, image_kinds

    f = _frames()
    np.testing.assert_array_equal(corrupt_frames(f, IMAGE_NONE, np.random.default_rng(0)), f)
    rng = np.random.default_rng
    # exposure: each frame scaled by one gain per channel (ratios constant over the frame), and it flickers
    ex = corrupt_frames(f, image_kinds(("exposure",)), rng(1)).astype(float)
    gains = (ex / f)[..., :].reshape(len(f), -1, 3)
    assert np.ptp(gains, axis=1).max() < 0.02 and np.ptp(gains.mean(axis=1)[:, 0]) > 0.01
    # noise: zero-mean, with a spread that grows with brightness (shot noise)
    no = corrupt_frames(f, image_kinds(("noise",)), rng(2)).astype(float) - f
    dark, bright = no[f == 50], no[f == 200]
    assert abs(no.mean()) < 0.5 and bright.std() > dark.std() > 1.0
    # blur: the checker's edges soften (fewer pure black/white pixels), its mean stays
    wide = 1280 / f.shape[2]  # the pixel figures are for 1280-wide frames: these are 4 px here
    bl = corrupt_frames(f, replace(IMAGE_NONE, blur_px=4 * wide), rng(3))
    assert np.isin(bl, (50, 200)).mean() < np.isin(f, (50, 200)).mean() and abs(bl.mean() - f.mean()) < 1.0
    # shimmer: the pattern moves by a fraction of a pixel, differently in each frame
    sh = corrupt_frames(f, replace(IMAGE_NONE, shimmer_px=0.6 * wide), rng(4)).astype(float)
    d = np.abs(sh - f).reshape(len(f), -1).mean(axis=1)
    assert (d > 0.1).all() and (d < 40).all()
    assert image_kinds(("images",)) == image_kinds(("exposure", "noise", "blur", "shimmer", "h264"))


def test_an_unknown_image_kind_is_named():
    import pytest

    from gvhc.offline.synthetic.image_corrupt import image_kinds
    from gvhc.runtime.errors import ConfigError

    with pytest.raises(ConfigError, match="flicker: expected any of exposure, noise, blur, shimmer, h264"):
        image_kinds(("flicker",))


def test_the_corrupted_copy_keeps_the_ground_truth_and_lowers_the_bit_rate(tmp_path):
    import imageio.v2 as iio

    from gvhc.offline.synthetic.image_corrupt import image_kinds, write_image_corrupted, write_video

    src = tmp_path / "gt"
    src.mkdir()
    f = np.repeat(_frames(T=24, H=96, W=128), 1, axis=0)
    write_video(src / "video.mp4", f, 24.0, 0.0)
    (src / "synth.json").write_text('{"fps": 24.0, "frames": 24}')
    np.savez(src / "geometry.npz", points=np.zeros((24, 96, 128, 3), np.float32))
    out = write_image_corrupted(src, tmp_path / "gt-h264", image_kinds(("h264",)))
    assert (out / "geometry.npz").read_bytes() == (src / "geometry.npz").read_bytes()
    assert (out / "image_corruption.json").is_file()
    with iio.get_reader(out / "video.mp4") as r:
        got = np.stack([x for x in r])
    assert got.shape == f.shape  # the same frames, the same size: the point maps still match them
    assert (out / "video.mp4").stat().st_size < (src / "video.mp4").stat().st_size
