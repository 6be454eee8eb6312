"""GeometryCrafter point-map back-end (its repository's ``geometrycrafter`` package, with diffusers and
MoGe-1 as its per-frame prior).

GeometryCrafter returns ``point_map`` (T,H,W,3) in the camera frame with OpenCV axes and ``valid`` (T,H,W):
x/z and y/z follow a pinhole model with one focal length for the whole video (``force_fixed_focal``), and
z is *scale-invariant* -- normalised so its mean over valid pixels is about 1, not metres. So: intrinsics
are fitted to the point map itself (least squares of u = fx x/z + cx, v = fy y/z + cy over valid pixels,
one K for the video), and the point maps are marked ``metric=False``: the alignment stage fixes the one
global scale (the G1's known size). Its pipeline hard-codes CUDA, so it needs a GPU.

Weights, all local: a folder holding ``geometrycrafter/`` (the TencentARC/GeometryCrafter checkpoint:
unet_diff/, point_map_vae/), ``svd/`` (stabilityai/stable-video-diffusion-img2vid-xt) and ``moge-vitl/model.pt``
(Ruicheng/moge-vitl); without a folder, the three are looked up in the offline hub cache.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gvhc.offline.backends.base import BackendError, BackendUnavailable, PointMaps, check_frames
from gvhc.offline.backends.hub import hub_offline, local_weights, require

GC_REPO = "TencentARC/GeometryCrafter"
SVD_REPO = "stabilityai/stable-video-diffusion-img2vid-xt"
MOGE1_REPO = "Ruicheng/moge-vitl"
_INSTALL = ("put GeometryCrafter's repository on PYTHONPATH (its `geometrycrafter` package) and pip install its "
            "requirements (diffusers, kornia) and the `moge` package")


def intrinsics_from_point_map(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """One pixel K (3,3), integer pixel centres, fitted to (T,H,W,3) camera-frame points by least squares."""
    T, H, W = valid.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    ok = valid & (points[..., 2] > 1e-9)
    if ok.sum() < 3:
        raise BackendError("geometrycrafter: too few valid points to fit the intrinsics")
    z = points[..., 2][ok]
    a, b = points[..., 0][ok] / z, points[..., 1][ok] / z
    uu, vv = np.broadcast_to(u, ok.shape)[ok], np.broadcast_to(v, ok.shape)[ok]
    fx, cx = np.linalg.lstsq(np.stack([a, np.ones_like(a)], 1), uu, rcond=None)[0]
    fy, cy = np.linalg.lstsq(np.stack([b, np.ones_like(b)], 1), vv, rcond=None)[0]
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def from_geometrycrafter_output(point_map: np.ndarray, valid: np.ndarray, z_max: float = float(np.exp(10.0)) * 0.999
                                ) -> PointMaps:
    """(T,H,W,3) point map + (T,H,W) valid -> our PointMaps (one fitted K repeated, metric=False). Depths at
    the pipeline's clamp (exp(10)) are not real geometry and are marked invalid."""
    pts = np.asarray(point_map, dtype=np.float32)
    ok = np.asarray(valid, bool) & np.isfinite(pts).all(-1) & (pts[..., 2] > 0) & (pts[..., 2] < z_max)
    K = intrinsics_from_point_map(pts, ok)
    return PointMaps(np.where(ok[..., None], pts, 0).astype(np.float32), ok, np.repeat(K[None], len(pts), 0),
                     metric=False)


class _MoGePrior:
    """The per-frame prior GeometryCrafter's pipeline calls: MoGe-1, unmasked (as its own wrapper does)."""

    def __init__(self, model):
        self.model = model

    def forward_image(self, image, **kw):
        out = self.model.infer(image, resolution_level=9, apply_mask=False, **kw)
        return out["points"].cpu(), out["mask"].cpu()


class GeometryCrafterPoints:
    name = "geometrycrafter"

    def __init__(self, weights: Path | None = None, device: str = "auto", max_res: int = 1024,
                 num_inference_steps: int = 5, window_size: int = 110, overlap: int = 25, decode_chunk_size: int = 8):
        self.weights, self.device, self.max_res = weights, device, max_res
        self.steps, self.window, self.overlap, self.chunk = num_inference_steps, window_size, overlap, decode_chunk_size

    def _paths(self) -> tuple[Path, Path, Path]:
        if self.weights is not None:
            root = Path(self.weights)
            need = (root / "geometrycrafter", root / "svd", root / "moge-vitl" / "model.pt")
            for p in need:
                if not p.exists():
                    raise BackendUnavailable(f"geometrycrafter: {p} not found; --weights geometrycrafter=DIR needs "
                                             "DIR/geometrycrafter/ (TencentARC/GeometryCrafter), DIR/svd/ "
                                             f"({SVD_REPO}) and DIR/moge-vitl/model.pt ({MOGE1_REPO})")
            return need
        opt = "--weights geometrycrafter=DIR"
        return (local_weights(None, GC_REPO, "geometrycrafter", opt), local_weights(None, SVD_REPO, "geometrycrafter", opt),
                local_weights(None, MOGE1_REPO, "geometrycrafter", opt, filename="model.pt"))

    def point_maps(self, frames_rgb: np.ndarray) -> PointMaps:
        T, H, W = check_frames(frames_rgb, "geometrycrafter")
        gc = require("geometrycrafter", "geometrycrafter", _INSTALL)
        require("diffusers", "geometrycrafter", "pip install diffusers")
        require("moge.model.v1", "geometrycrafter (its MoGe-1 prior)", _INSTALL)
        import torch

        if not torch.cuda.is_available():
            raise BackendUnavailable("geometrycrafter: its pipeline runs on CUDA only, and no GPU is usable here")
        gc_dir, svd_dir, moge_ckpt = self._paths()
        from moge.model.v1 import MoGeModel

        with hub_offline():
            kw = dict(low_cpu_mem_usage=True, torch_dtype=torch.float16, local_files_only=True)
            unet = gc.UNetSpatioTemporalConditionModelVid2vid.from_pretrained(gc_dir, subfolder="unet_diff", **kw)
            vae = gc.PMapAutoencoderKLTemporalDecoder.from_pretrained(gc_dir, subfolder="point_map_vae",
                                                                      **{**kw, "torch_dtype": torch.float32})
            pipe = gc.GeometryCrafterDiffPipeline.from_pretrained(svd_dir, unet=unet.requires_grad_(False),
                                                                  torch_dtype=torch.float16, variant="fp16",
                                                                  local_files_only=True).to("cuda")
        prior = _MoGePrior(MoGeModel.from_pretrained(str(moge_ckpt)).eval().to("cuda"))
        scale = min(1.0, self.max_res / max(H, W))
        h, w = (max(64, round(H * scale / 64) * 64), max(64, round(W * scale / 64) * 64))  # multiples of 64
        video = torch.from_numpy(frames_rgb).permute(0, 3, 1, 2).float().div(255.0).cuda()
        window = min(self.window, T)
        with torch.inference_mode():
            pm, ok = pipe(video, vae.requires_grad_(False).to("cuda"), prior, height=h, width=w,
                          num_inference_steps=self.steps, guidance_scale=1.0, window_size=window,
                          decode_chunk_size=self.chunk, overlap=0 if window == T else self.overlap,
                          force_projection=True, force_fixed_focal=True)
        return from_geometrycrafter_output(pm.float().cpu().numpy(), ok.cpu().numpy())
