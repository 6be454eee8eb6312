"""Input back-ends: the files formats, prepare_inputs, the conventions of the learned adapters, SAM 2 end to
end on a tiny randomly initialised transformers model, and the messages when a package or weights are absent."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gvhc.runtime.errors import ConfigError, GvhcError
from gvhc.offline.backends import (BackendError, BackendOptions, BackendUnavailable, PointMaps, check_point_maps,
                              make_mask_backend, make_point_backend, parse_floats, parse_weights, prepare_inputs,
                              read_frames)
from gvhc.offline.backends.files import read_masks, read_point_maps, write_masks, write_point_maps
from gvhc.offline.backends.geometrycrafter import GeometryCrafterPoints, from_geometrycrafter_output
from gvhc.offline.backends.hub import hub_offline, local_weights, require
from gvhc.offline.backends.moge import MoGe2Points, from_moge_output, normalized_to_pixel_K, pixel_to_normalized_K
from gvhc.offline.backends.sam import Sam2Masks, Sam3Masks, first_frame_prompt
from gvhc.offline.synthetic.render import backproject, intrinsics
from tests.conftest import ROOT

T, H, W = 6, 48, 64


def _scene(T=T, H=H, W=W):
    """Frames, masks and point maps of a camera looking at a slanted wall, the 'robot' a moving box."""
    K = intrinsics(W, H, 60.0)
    v, u = np.mgrid[0:H, 0:W]
    depth = 2.0 + 0.01 * u
    pts = np.repeat(backproject(depth, K)[None].astype(np.float32), T, 0)
    valid = np.ones((T, H, W), bool)
    valid[:, :2] = False
    masks = np.zeros((T, H, W), bool)
    frames = np.zeros((T, H, W, 3), np.uint8)
    frames[..., 1] = (u * 3 % 256).astype(np.uint8)
    for i in range(T):
        masks[i, 16:36, 10 + 3 * i:26 + 3 * i] = True
        frames[i][masks[i]] = (220, 40, 40)
    return frames, masks, PointMaps(pts, valid, np.repeat(K[None], T, 0))


def _write_inputs(folder, frames, masks, pm, fps=12):
    import imageio.v2 as iio

    folder.mkdir(parents=True, exist_ok=True)
    with iio.get_writer(folder / "video.mp4", fps=fps, codec="libx264", quality=10, macro_block_size=16) as w:
        for f in frames:
            w.append_data(f)
    write_masks(folder / "masks.npz", masks)
    write_point_maps(folder, pm)
    return folder / "video.mp4"


# --- files formats -------------------------------------------------------------------------------------------

def test_files_round_trip_and_checks(tmp_path):
    frames, masks, pm = _scene()
    write_masks(tmp_path / "masks.npz", masks)
    write_point_maps(tmp_path, pm)
    assert (read_masks(tmp_path / "masks.npz", (T, H, W)) == masks).all()
    back = read_point_maps(tmp_path / "geometry.npz", tmp_path / "intrinsics.npz", (T, H, W))
    assert back.points.dtype == np.float32 and back.valid.dtype == bool and back.K.shape == (T, 3, 3)
    np.testing.assert_array_equal(back.points[pm.valid], pm.points[pm.valid])
    assert (back.points[~pm.valid] == 0).all()  # invalid points are zeroed

    with pytest.raises(BackendError, match=r"masks\.npz: key 'masks' must be \(6,48,32\) bool"):
        read_masks(tmp_path / "masks.npz", (T, H, 32))
    np.savez(tmp_path / "m2.npz", mask=masks)
    with pytest.raises(BackendError, match=r"m2\.npz: no key 'masks' \(has mask"):
        read_masks(tmp_path / "m2.npz")
    np.savez(tmp_path / "m3.npz", masks=masks.astype(np.uint8))
    with pytest.raises(BackendError, match=r"m3\.npz: key 'masks' must be .* bool, got uint8"):
        read_masks(tmp_path / "m3.npz")
    with pytest.raises(BackendError, match=r"nothing\.npz: missing"):
        read_masks(tmp_path / "nothing.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(BackendError, match=r"bad\.npz: not a readable \.npz"):
        read_masks(tmp_path / "bad.npz")


@pytest.mark.parametrize("damage, match", [
    (lambda p, v, K: (p.astype(np.int32), v, K), r"geometry\.npz: key 'points' must be \(6,48,64,3\) float32, got int32"),
    (lambda p, v, K: (p, v.astype(np.uint8), K), r"geometry\.npz: key 'valid' must be \(6,48,64\) bool, got uint8"),
    (lambda p, v, K: (p, v[:, :-1], K), r"geometry\.npz: key 'valid' must be \(6,48,64\) bool"),
    (lambda p, v, K: (np.where(v[..., None], np.nan, p).astype(np.float32), v, K), r"non-finite"),
    (lambda p, v, K: (-p, v, K), r"z <= 0 \(expected OpenCV axes"),
    (lambda p, v, K: (p, v, K[:3]), r"intrinsics\.npz: key 'K' must be \(6,3,3\)"),
    (lambda p, v, K: (p, v, K * 0), r"intrinsics\.npz: key 'K' must hold finite, invertible"),
])
def test_point_map_checks_name_file_and_key(tmp_path, damage, match):
    _, _, pm = _scene()
    p, v, K = damage(pm.points, pm.valid, pm.K)
    np.savez(tmp_path / "geometry.npz", points=p, valid=v)
    np.savez(tmp_path / "intrinsics.npz", K=K)
    with pytest.raises(BackendError, match=match):
        read_point_maps(tmp_path / "geometry.npz", tmp_path / "intrinsics.npz", (T, H, W))


def test_prepare_inputs_with_files_back_ends(tmp_path):
    frames, masks, pm = _scene()
    video = _write_inputs(tmp_path / "src", frames, masks, pm)
    msgs = []
    out = prepare_inputs(video, tmp_path / "out", files_dir=tmp_path / "src", progress=msgs.append)
    for name in ("video.mp4", "masks.npz", "geometry.npz", "intrinsics.npz", "prepare.json"):
        assert (out / name).is_file(), name
    assert (out / "video.mp4").read_bytes() == video.read_bytes()  # copied, not re-encoded
    got, fps = read_frames(out / "video.mp4")
    assert got.shape == (T, H, W, 3) and fps == 12
    assert (read_masks(out / "masks.npz", (T, H, W)) == masks).all()
    meta = json.loads((out / "prepare.json").read_text())
    assert meta["masks"] == "files" and meta["points"] == "files" and meta["frames"] == T and meta["metric"]
    assert any("prepare: wrote" in m for m in msgs)


def test_prepare_inputs_names_what_does_not_fit(tmp_path):
    frames, masks, pm = _scene()
    video = _write_inputs(tmp_path / "src", frames, masks, pm)
    write_masks(tmp_path / "src" / "masks.npz", masks[:-1])
    with pytest.raises(BackendError, match=r"masks\.npz: key 'masks' must be \(6,48,64\) bool, got bool \(5, 48, 64\)"):
        prepare_inputs(video, tmp_path / "out", files_dir=tmp_path / "src", progress=lambda m: None)
    write_masks(tmp_path / "src" / "masks.npz", np.zeros_like(masks))
    with pytest.raises(BackendError, match="found the robot in no frame"):
        prepare_inputs(video, tmp_path / "out", files_dir=tmp_path / "src", progress=lambda m: None)
    with pytest.raises(GvhcError, match="no such video file"):
        prepare_inputs(tmp_path / "none.mp4", tmp_path / "out", files_dir=tmp_path / "src", progress=lambda m: None)


def test_registry_and_option_parsers(tmp_path):
    with pytest.raises(ConfigError, match="--masks 'sam9': expected one of files, sam3, sam2"):
        make_mask_backend("sam9", tmp_path)
    with pytest.raises(ConfigError, match="--points 'dust3r': expected one of files, moge2, geometrycrafter"):
        make_point_backend("dust3r", tmp_path)
    with pytest.raises(ConfigError, match="--masks files needs a folder"):
        make_mask_backend("files", None)
    assert make_mask_backend("sam3", None).name == "sam3" and make_point_backend("moge2", None).name == "moge2"
    assert parse_weights(["sam3=/w/sam3", "moge2=/w/m.pt"]) == {"sam3": Path("/w/sam3"), "moge2": Path("/w/m.pt")}
    with pytest.raises(ConfigError, match="expected NAME=PATH"):
        parse_weights(["files=/x"])
    assert parse_floats("1,2,30,40", 4, "--box") == (1.0, 2.0, 30.0, 40.0)
    with pytest.raises(ConfigError, match="--box '1,2': expected 4 comma-separated numbers"):
        parse_floats("1,2", 4, "--box")


def test_importing_the_back_ends_imports_no_torch():
    code = "import sys, offline.backends, offline.video_source; print('torch' in sys.modules, 'transformers' in sys.modules)"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert p.stdout.strip() == "False False", p.stderr


# --- conventions of the learned adapters -------------------------------------------------------------------

def test_moge_intrinsics_and_points_convert_to_ours():
    """A point map in MoGe's convention (normalised uv, pixel i's centre at (i+0.5)/W) projects, through the
    converted K, onto integer pixel centres -- ours."""
    K_px = intrinsics(W, H, 55.0)
    K_n = pixel_to_normalized_K(K_px, H, W)
    assert K_n[0, 2] == pytest.approx(0.5) and K_n[1, 2] == pytest.approx(0.5)  # MoGe's principal point
    np.testing.assert_allclose(normalized_to_pixel_K(K_n, H, W), K_px, atol=1e-12)
    v, u = np.mgrid[0:H, 0:W]
    un, vn = (u + 0.5) / W, (v + 0.5) / H
    z = 1.5 + 0.02 * v
    moge_pts = np.stack([(un - K_n[0, 2]) / K_n[0, 0] * z, (vn - K_n[1, 2]) / K_n[1, 1] * z, z], -1)
    mask = np.ones((H, W), bool)
    mask[0] = False
    moge_pts[~mask] = np.inf
    pts, valid, K = from_moge_output(moge_pts, mask, K_n)
    assert pts.dtype == np.float32 and (valid == mask).all() and (pts[~valid] == 0).all()
    proj = (K @ (pts[valid] / pts[valid][:, 2:3]).T).T
    np.testing.assert_allclose(proj[:, 0], u[valid], atol=1e-3)
    np.testing.assert_allclose(proj[:, 1], v[valid], atol=1e-3)
    np.testing.assert_allclose(pts[valid][:, 2], z[valid], rtol=1e-6)  # metres in, metres out
    check_point_maps(PointMaps(pts[None], valid[None], K[None]), (1, H, W), "moge2")


def test_geometrycrafter_points_get_a_fitted_k_and_no_metric_claim():
    """GeometryCrafter's x/z, y/z follow kornia's normalised grid (-1 at the first pixel centre, +1 at the
    last) times one focal; z is scale-invariant. The fitted K must project onto integer pixel centres."""
    v, u = np.mgrid[0:H, 0:W]
    gu, gv = -1 + 2 * u / (W - 1), -1 + 2 * v / (H - 1)
    nfx, nfy = 0.62, 0.47
    z = np.stack([0.8 + 0.01 * u + 0.05 * i for i in range(3)])  # mean depth ~1: not metres
    pm = np.stack([nfx * gu * z, nfy * gv * z, z], -1).astype(np.float32)
    valid = np.ones(z.shape, bool)
    valid[1, :, :5] = False
    pm[2, 0, 0, 2] = np.exp(10.0)  # the pipeline's depth clamp: not geometry
    out = from_geometrycrafter_output(pm, valid)
    assert out.metric is False and out.K.shape == (3, 3, 3) and not out.valid[2, 0, 0]
    assert (out.valid == (valid & (pm[..., 2] < np.exp(10) * 0.999))).all()
    K = out.K[0]
    np.testing.assert_allclose([K[0, 0], K[0, 2], K[1, 1], K[1, 2]], [(W - 1) / (2 * nfx), (W - 1) / 2,
                                                                      (H - 1) / (2 * nfy), (H - 1) / 2], rtol=1e-4)
    ok = out.valid[0]
    proj = (K @ (out.points[0][ok] / out.points[0][ok][:, 2:3]).T).T
    np.testing.assert_allclose(proj[:, 0], u[ok], atol=2e-3)


def test_sam2_first_frame_prompt():
    assert first_frame_prompt(None, None, 480, 640).point_xy == (319.5, 239.5)  # the frame's centre pixel
    assert first_frame_prompt((10, 20, 300, 400), None, 480, 640).box_xyxy == (10, 20, 300, 400)
    with pytest.raises(BackendError, match="0 <= x0 < x1 <= 640"):
        first_frame_prompt((300, 20, 10, 400), None, 480, 640)
    with pytest.raises(BackendError, match="outside the 640x480"):
        first_frame_prompt(None, (700, 10), 480, 640)
    with pytest.raises(BackendError, match="not both"):
        first_frame_prompt((1, 1, 5, 5), (2, 2), 480, 640)


# --- absence and offline ----------------------------------------------------------------------------------

def test_absent_packages_and_weights_say_what_to_install(tmp_path, monkeypatch):
    frames, _, _ = _scene()
    with pytest.raises(BackendUnavailable, match=r"demo needs the Python package 'gvhc_no_such_pkg'.*install: pip x"):
        require("gvhc_no_such_pkg.sub", "demo", "pip x")
    with pytest.raises(BackendUnavailable, match=r"moge2 needs the Python package 'moge'.*MoGe's official repository"):
        MoGe2Points().point_maps(frames)
    with pytest.raises(BackendUnavailable, match=r"geometrycrafter needs the Python package 'geometrycrafter'"):
        GeometryCrafterPoints().point_maps(frames)
    with pytest.raises(BackendUnavailable) as e:  # torchvision is not installed here (no CPU wheel on PyPI)
        Sam3Masks(weights=tmp_path / "none").masks(frames, "humanoid robot")
    assert "sam3" in str(e.value) and ("torchvision" in str(e.value) or "not found" in str(e.value))
    with pytest.raises(BackendUnavailable, match=r"sam2: weights .*none not found; pass --weights sam2=DIR \(a local "
                                                 r"copy of the facebook/sam2.1-hiera-large checkpoint"):
        Sam2Masks(weights=tmp_path / "none").masks(frames, "")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BackendUnavailable, match=r"sam2: .*empty is not a transformers Sam2Video checkpoint"):
        Sam2Masks(weights=tmp_path / "empty").masks(frames, "")
    import huggingface_hub.constants as c

    monkeypatch.setattr(c, "HF_HUB_CACHE", str(tmp_path / "cache"))  # an empty hub cache: nothing to find
    with pytest.raises(BackendUnavailable, match=r"sam3: no local weights; pass --weights sam3=DIR"):
        local_weights(None, "facebook/sam3", "sam3", "--weights sam3=DIR")


def test_hub_offline_is_on_inside_and_restored_after(monkeypatch):
    import huggingface_hub.constants as c

    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    before = c.HF_HUB_OFFLINE
    with hub_offline():
        assert c.is_offline_mode() and os.environ["HF_HUB_OFFLINE"] == "1"
    assert c.HF_HUB_OFFLINE == before and "HF_HUB_OFFLINE" not in os.environ


# --- SAM 2 end to end on a tiny random model ---------------------------------------------------------------

S = 128  # the tiny model's square input


def _tiny_sam2(folder):
    """A randomly initialised Sam2VideoModel small enough for CI, saved as a local checkpoint folder."""
    import torch
    from transformers import Sam2VideoConfig, Sam2VideoModel
    from transformers.models.sam2.configuration_sam2 import Sam2HieraDetConfig, Sam2VisionConfig

    hiera = Sam2HieraDetConfig(hidden_size=16, num_attention_heads=1, image_size=[S, S], blocks_per_stage=[1, 1, 2, 1],
                               embed_dim_per_stage=[16, 32, 64, 128], num_attention_heads_per_stage=[1, 1, 1, 1],
                               window_size_per_stage=[4, 4, 4, 4], global_attention_blocks=[3],
                               window_positional_embedding_background_size=[2, 2])
    vision = Sam2VisionConfig(backbone_config=hiera, backbone_channel_list=[128, 64, 32, 16], fpn_hidden_size=128,
                              backbone_feature_sizes=[[S // 4, S // 4], [S // 8, S // 8], [S // 16, S // 16]])
    # hidden 128 over the 64-channel memory (the library splits object pointers by that ratio)
    cfg = Sam2VideoConfig(vision_config=vision, image_size=S, num_maskmem=3,
                          prompt_encoder_config=dict(hidden_size=128, image_size=S, patch_size=16),
                          mask_decoder_config=dict(hidden_size=128, mlp_dim=64, num_attention_heads=2,
                                                   iou_head_hidden_dim=32),
                          memory_attention_hidden_size=128, memory_attention_num_layers=1,
                          memory_attention_feed_forward_hidden_size=64, memory_attention_rope_feat_sizes=[S // 16, S // 16],
                          memory_encoder_hidden_size=128, memory_encoder_output_channels=64,
                          mask_downsampler_embed_dim=128, memory_fuser_embed_dim=128, memory_fuser_intermediate_dim=64)
    torch.manual_seed(0)
    Sam2VideoModel(cfg).save_pretrained(folder)
    (folder / "video_preprocessor_config.json").write_text(json.dumps(
        {"size": {"height": S, "width": S}, "image_mean": [0.485, 0.456, 0.406], "image_std": [0.229, 0.224, 0.225]}))
    return folder


@pytest.fixture(scope="module")
def tiny_sam2(tmp_path_factory):
    return _tiny_sam2(tmp_path_factory.mktemp("sam2tiny"))


@pytest.fixture
def no_network(monkeypatch):
    """Any connection to a non-loopback address fails the test: nothing may reach a hub."""
    real = socket.socket.connect
    tried = []

    def guarded(self, addr):
        host = addr[0] if isinstance(addr, tuple) else str(addr)
        if not (host.startswith("127.") or host in ("::1", "localhost")) and self.family != socket.AF_UNIX:
            tried.append(addr)
            raise OSError(f"test: network access to {addr} refused")
        return real(self, addr)

    monkeypatch.setattr(socket.socket, "connect", guarded)
    yield tried
    assert not tried, f"tried to reach {tried}"


def test_sam2_tiny_model_end_to_end(tiny_sam2, no_network):
    frames, _, _ = _scene()
    box = Sam2Masks(weights=tiny_sam2, box_xyxy=(10, 16, 26, 36), device="cpu").masks(frames, "humanoid robot")
    assert box.shape == (T, H, W) and box.dtype == bool
    centre = Sam2Masks(weights=tiny_sam2, device="cpu").masks(frames, "")  # no prompt given: the frame centre
    assert centre.shape == (T, H, W) and centre.any()
    assert (box[0] != centre[0]).any()  # the first-frame prompt reaches the model


def test_prepare_inputs_with_sam2(tiny_sam2, tmp_path, no_network):
    frames, masks, pm = _scene()
    video = _write_inputs(tmp_path / "src", frames, masks, pm)
    opts = BackendOptions(weights={"sam2": tiny_sam2}, box_xyxy=(10, 16, 26, 36), device="cpu")
    out = prepare_inputs(video, tmp_path / "out", masks="sam2", points="files", files_dir=tmp_path / "src",
                         progress=lambda m: None, options=opts)
    got = read_masks(out / "masks.npz", (T, H, W))
    assert got.any()
    meta = json.loads((out / "prepare.json").read_text())
    assert meta["masks"] == "sam2" and meta["options"]["weights"]["sam2"] == str(tiny_sam2)


def test_hub_offline_first_import_inside_is_not_left_offline():
    code = ("import os; os.environ.pop('HF_HUB_OFFLINE', None); os.environ.pop('TRANSFORMERS_OFFLINE', None)\n"
            "from gvhc.offline.backends.hub import hub_offline\n"
            "with hub_offline():\n    import huggingface_hub.constants as c; inside = c.is_offline_mode()\n"
            "print(inside, c.is_offline_mode())")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert p.stdout.split() == ["True", "False"], p.stderr
