"""Image-level corruption: what a generated video does to the frames the optical flow reads.

The depth and mask models (``corrupt.py``) imitate the estimators; these imitate the video itself:
  * ``exposure``: per-frame brightness as a slow random walk plus frame-to-frame flicker, and white balance
    (per-channel gains) flickering with it;
  * ``noise``: sensor noise, a read-noise floor plus shot noise growing with brightness;
  * ``blur``: motion blur, a line kernel of random direction per frame;
  * ``shimmer``: a smooth sub-pixel displacement of the whole image, new every frame (texture that swims);
  * ``h264``: the result encoded at a low bit rate (blocking, smeared texture);
  * a frame-rate change (``write_frame_rate_changed``): the clip resampled to another rate by repeating or
    dropping frames, every per-frame file with it (the copy is its own ground truth).
Each of the first five is off at 0 and is measurable alone (``image_kinds``) or with the others. The geometry, masks, cameras
and intrinsics stay as they are: the ground truth still describes the scene the frames show. Seeded.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from gvhc.offline.synthetic.corrupt import copy_benchmark
from gvhc.runtime.errors import ConfigError


@dataclass(frozen=True, slots=True)
class ImageCorruption:
    exposure_drift: float = 0.15  # std of the log-brightness random walk over the clip
    exposure_flicker: float = 0.04  # std of the frame-to-frame log-brightness jitter
    white_balance_flicker: float = 0.03  # std of the per-channel log-gain jitter
    noise_std: float = 3.0  # read noise [8-bit levels]
    shot_noise: float = 0.6  # shot-noise std at full brightness [8-bit levels per sqrt(level)]
    blur_px: float = 4.0  # motion-blur length [px at 1280 wide; scaled to the frame width]
    shimmer_px: float = 0.6  # amplitude of the per-frame smooth displacement [px at 1280 wide]
    h264_kbps: float = 1500.0  # bit rate of the re-encoded video at 1280x720 (scaled by pixel count); 0: default quality
    seed: int = 0


IMAGE_DEFAULT = ImageCorruption()
IMAGE_NONE = ImageCorruption(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
# the kinds, each with the fields it owns: one kind alone is IMAGE_NONE with those fields at their defaults
IMAGE_KINDS: dict[str, tuple[str, ...]] = {
    "exposure": ("exposure_drift", "exposure_flicker", "white_balance_flicker"),
    "noise": ("noise_std", "shot_noise"),
    "blur": ("blur_px",),
    "shimmer": ("shimmer_px",),
    "h264": ("h264_kbps",),
}


def image_kinds(kinds: tuple[str, ...], seed: int = 0) -> ImageCorruption:
    """The default corruption of the named kinds only (``("images",)``: all of them)."""
    if kinds == ("images",):
        return replace(IMAGE_DEFAULT, seed=seed)
    unknown = [k for k in kinds if k not in IMAGE_KINDS]
    if unknown:
        raise ConfigError(f"image corruption {', '.join(unknown)}: expected any of {', '.join(IMAGE_KINDS)} "
                          f"(or images: all of them)")
    on = {f for k in kinds for f in IMAGE_KINDS[k]}
    return replace(IMAGE_NONE, seed=seed, **{f.name: getattr(IMAGE_DEFAULT, f.name) for f in fields(ImageCorruption)
                                             if f.name in on})


def _line_kernel(length: float, angle: float) -> np.ndarray:
    """A normalised motion-blur kernel: a line of ``length`` px at ``angle`` [rad], anti-aliased."""
    import cv2

    size = int(np.ceil(length)) | 1
    k = np.zeros((size * 4, size * 4), np.float32)  # drawn 4x larger, then shrunk: sub-pixel lengths
    c = size * 2 - 0.5
    d = np.array([np.cos(angle), np.sin(angle)]) * length * 2
    p0, p1 = (c - d[0], c - d[1]), (c + d[0], c + d[1])
    cv2.line(k, (int(round(p0[0] * 16)), int(round(p0[1] * 16))), (int(round(p1[0] * 16)), int(round(p1[1] * 16))),
             1.0, thickness=4, lineType=cv2.LINE_AA, shift=4)
    k = cv2.resize(k, (size, size), interpolation=cv2.INTER_AREA)
    return k / max(float(k.sum()), 1e-9)


def _shimmer_maps(v: np.ndarray, u: np.ndarray, amp_px: float, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps for a smooth random displacement of amplitude amp_px (a few waves across the frame);
    v, u: (H, W) float32 pixel grids."""
    h, w = u.shape
    dx = np.zeros((h, w), np.float32)
    dy = np.zeros((h, w), np.float32)
    for _ in range(3):
        fu, fv = rng.uniform(0.5, 3.0, 2) * 2 * np.pi
        ph = rng.uniform(0, 2 * np.pi, 2)
        dx += np.sin(fu * u / w + fv * v / h + ph[0]).astype(np.float32)
        dy += np.cos(fv * u / w - fu * v / h + ph[1]).astype(np.float32)
    return u + dx * (amp_px / 3), v + dy * (amp_px / 3)


def corrupt_frames(frames: np.ndarray, c: ImageCorruption, rng: np.random.Generator) -> np.ndarray:
    """(T, H, W, 3) uint8 RGB -> the corrupted frames (every kind but the encoding), same shape and type."""
    import cv2

    T, H, W, _ = frames.shape
    px = W / 1280.0  # the pixel figures are for 1280-wide frames
    log_gain = np.cumsum(rng.normal(0.0, c.exposure_drift / np.sqrt(max(T, 1)), T)) + \
        rng.normal(0.0, c.exposure_flicker, T)
    wb = rng.normal(0.0, c.white_balance_flicker, (T, 3))
    out = np.empty_like(frames)
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    for t in range(T):
        img = frames[t].astype(np.float32)
        if c.shimmer_px > 0:
            mx, my = _shimmer_maps(v, u, c.shimmer_px * px, rng)
            img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        if c.blur_px * px > 0.5:
            img = cv2.filter2D(img, -1, _line_kernel(c.blur_px * px, rng.uniform(0, np.pi)),
                               borderType=cv2.BORDER_REFLECT)
        img *= np.exp(log_gain[t] + wb[t])[None, None, :].astype(np.float32)
        if c.noise_std > 0 or c.shot_noise > 0:
            sigma = np.sqrt(c.noise_std ** 2 + c.shot_noise ** 2 * np.clip(img, 0, 255))
            img += rng.standard_normal(img.shape).astype(np.float32) * sigma
        out[t] = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    return out


def write_video(path: Path, frames: np.ndarray, fps: float, kbps: float) -> None:
    """H.264 at ``kbps`` (scaled from 1280x720 by pixel count), or at the benchmark's own quality when 0."""
    import imageio.v2 as iio

    T, H, W, _ = frames.shape
    kw = {"bitrate": f"{max(1, int(kbps * H * W / (1280 * 720)))}k"} if kbps > 0 else {"quality": 8}
    with iio.get_writer(path, fps=fps, codec="libx264", macro_block_size=2, **kw) as w:
        for f in frames:
            w.append_data(f)


def _benchmark(src: Path) -> tuple[dict, np.ndarray]:
    """(synth.json, (T, H, W, 3) frames) of a gvhc synth folder, or an error naming what is missing."""
    from gvhc.offline.reconstruct import frames_rgb

    for name in ("synth.json", "video.mp4"):
        if not (src / name).is_file():
            raise ConfigError(f"{src / name}: missing (a gvhc synth folder has one)")
    return json.loads((src / "synth.json").read_text()), frames_rgb(src / "video.mp4")


def write_image_corrupted(src: Path, out: Path, c: ImageCorruption = IMAGE_DEFAULT) -> Path:
    """A copy of the benchmark folder ``src`` (a gvhc synth output, or its depth-corrupted copy; ``out`` may be
    ``src`` itself) whose video is corrupted by ``c``; every other file as it is, plus ``image_corruption.json``."""
    meta, frames = _benchmark(src)
    copy_benchmark(src, out, ("video.mp4",))
    write_video(out / "video.mp4", corrupt_frames(frames, c, np.random.default_rng(c.seed)), float(meta["fps"]),
                c.h264_kbps)
    (out / "image_corruption.json").write_text(json.dumps(asdict(c), indent=2) + "\n")
    return out


def frame_map(n_src: int, src_fps: float, dst_fps: float) -> np.ndarray:
    """(n_dst,) source frame shown at each frame of the clip resampled from src_fps to dst_fps by the
    nearest frame (what a frame-rate conversion without interpolation does: repeats or drops)."""
    if not (src_fps > 0 and dst_fps > 0):
        raise ConfigError(f"frame rates {src_fps:g} -> {dst_fps:g}: expected both > 0")
    n_dst = int(np.floor((n_src - 1) * dst_fps / src_fps + 1e-9)) + 1
    return np.minimum(np.rint(np.arange(n_dst) * src_fps / dst_fps).astype(int), n_src - 1)


def write_frame_rate_changed(src: Path, out: Path, dst_fps: float) -> Path:
    """A benchmark folder whose clip plays at dst_fps, each frame the nearest of ``src`` (repeated or dropped:
    judder). Every per-frame file (video, point maps, masks, intrinsics, cameras, robot) is resampled alike,
    so the copy is its own ground truth (evaluate it with ``--gt`` the copy); synth.json says the new rate."""
    meta, frames = _benchmark(src)
    m = frame_map(len(frames), float(meta["fps"]), dst_fps)
    out.mkdir(parents=True, exist_ok=True)
    write_video(out / "video.mp4", frames[m], dst_fps, 0.0)
    g = np.load(src / "geometry.npz")
    np.savez(out / "geometry.npz", points=g["points"][m], valid=g["valid"][m])
    np.savez_compressed(out / "masks.npz", masks=np.load(src / "masks.npz")["masks"][m])
    np.savez_compressed(out / "intrinsics.npz", K=np.load(src / "intrinsics.npz")["K"][m])
    np.savez_compressed(out / "cameras.npz", T_world_cam=np.load(src / "cameras.npz")["T_world_cam"][m])
    robot = np.load(src / "robot.npz")
    np.savez_compressed(out / "robot.npz", qpos=robot["qpos"][m], joint_names=robot["joint_names"])
    shutil.copy2(src / "scene.ply", out / "scene.ply")
    (out / "synth.json").write_text(json.dumps({**meta, "frames": len(m), "fps": dst_fps,
                                                "resampled_from_fps": meta["fps"], "frame_map": m.tolist()},
                                               indent=2))
    return out
