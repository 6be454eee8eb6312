"""MoGe-2 point-map back-end (package ``moge``, model ``moge.model.v2.MoGeModel``), one frame at a time.

MoGe-2's ``infer`` returns, per image: ``points`` (H,W,3) metric, camera frame with OpenCV axes (x right,
y down, z forward), +inf where its mask is off; ``mask`` (H,W) bool; ``intrinsics`` (3,3) *normalised*:
fx, fy in units of the image width and height, cx = cy = 0.5, in uv coordinates where the image spans
[0, 1] and pixel i's centre sits at (i + 0.5) / W (utils3d's uv convention). Ours are pixel intrinsics with
pixel centres at integers, so  fx_px = fx * W,  cx_px = cx * W - 0.5  (and likewise for y with H).
Its points are already in our frame and unit; only invalid pixels are zeroed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gvhc.offline.backends.base import BackendUnavailable, PointMaps, check_frames
from gvhc.offline.backends.hub import local_weights, require, torch_device

MOGE2_REPO = "Ruicheng/moge-2-vitl-normal"
_INSTALL = "pip install the `moge` package from MoGe's official repository (with its utils3d dependency)"


def normalized_to_pixel_K(K_norm: np.ndarray, height: int, width: int) -> np.ndarray:
    """MoGe/utils3d normalised intrinsics (..., 3, 3) -> pixel intrinsics, integer pixel centres."""
    K = np.array(K_norm, dtype=np.float64, copy=True)
    K[..., 0, :] *= width
    K[..., 1, :] *= height
    K[..., 0, 2] -= 0.5
    K[..., 1, 2] -= 0.5
    return K


def pixel_to_normalized_K(K_px: np.ndarray, height: int, width: int) -> np.ndarray:
    """The inverse of normalized_to_pixel_K."""
    K = np.array(K_px, dtype=np.float64, copy=True)
    K[..., 0, 2] += 0.5
    K[..., 1, 2] += 0.5
    K[..., 0, :] /= width
    K[..., 1, :] /= height
    return K


def from_moge_output(points: np.ndarray, mask: np.ndarray, intrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                                               np.ndarray]:
    """One frame of MoGe-2 output -> (points (H,W,3) float32 with 0 where invalid, valid (H,W), K (3,3) px)."""
    H, W = mask.shape
    valid = mask.astype(bool) & np.isfinite(points).all(-1) & (points[..., 2] > 0)
    pts = np.where(valid[..., None], points, 0).astype(np.float32)
    return pts, valid, normalized_to_pixel_K(intrinsics, H, W)


class MoGe2Points:
    """MoGe-2 per frame. fov_x_deg, when given, fixes the horizontal field of view for every frame (MoGe
    then recovers only the shift), which keeps the intrinsics of a video from jittering."""

    name = "moge2"

    def __init__(self, weights: Path | None = None, device: str = "auto", fov_x_deg: float | None = None,
                 resolution_level: int = 9):
        self.weights, self.device, self.fov_x_deg, self.resolution_level = weights, device, fov_x_deg, resolution_level

    def point_maps(self, frames_rgb: np.ndarray) -> PointMaps:
        T, H, W = check_frames(frames_rgb, "moge2")
        require("moge.model.v2", "moge2", _INSTALL)
        ckpt = local_weights(self.weights, MOGE2_REPO, "moge2", "--weights moge2=FILE", filename="model.pt")
        import torch
        from moge.model.v2 import MoGeModel

        dev = torch_device(self.device)
        try:
            model = MoGeModel.from_pretrained(str(ckpt)).to(dev).eval()
        except (OSError, KeyError, RuntimeError) as e:
            raise BackendUnavailable(f"moge2: {ckpt} is not a MoGe-2 checkpoint ({e})") from None
        points = np.zeros((T, H, W, 3), np.float32)
        valid = np.zeros((T, H, W), bool)
        K = np.zeros((T, 3, 3))
        with torch.inference_mode():
            for i, f in enumerate(frames_rgb):
                img = torch.from_numpy(f).to(dev).permute(2, 0, 1).float() / 255.0
                o = model.infer(img, fov_x=self.fov_x_deg, resolution_level=self.resolution_level,
                                use_fp16=dev.startswith("cuda"))
                points[i], valid[i], K[i] = from_moge_output(o["points"].float().cpu().numpy(),
                                                             o["mask"].cpu().numpy(),
                                                             o["intrinsics"].float().cpu().numpy())
        return PointMaps(points, valid, K, metric=True)
