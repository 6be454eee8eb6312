"""`prepare_inputs`: a video and two back-ends -> a folder in the ``files`` formats that
`gvhc reconstruct --inputs` reads (video.mp4, masks.npz, geometry.npz, intrinsics.npz, prepare.json)."""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np

from gvhc.runtime.errors import GvhcError
from gvhc.offline.backends.base import BackendError, check_masks, check_point_maps
from gvhc.offline.backends.files import write_masks, write_point_maps
from gvhc.offline.backends.registry import BackendOptions, make_mask_backend, make_point_backend


class VideoReadError(GvhcError, ValueError):
    """A video file is missing or cannot be decoded."""


def read_frames(video: Path) -> tuple[np.ndarray, float]:
    """(T,H,W,3) uint8 RGB frames of a video file and its frame rate (24 when the file does not say)."""
    import imageio.v2 as iio

    if not Path(video).is_file():
        raise VideoReadError(f"{video}: no such video file")
    try:
        reader = iio.get_reader(video)
        fps = float(reader.get_meta_data().get("fps") or 24.0)
        frames = np.stack([f[..., :3] for f in reader])  # list(reader) would ask its len(): inf
        reader.close()
    except (OSError, ValueError, RuntimeError) as e:
        raise VideoReadError(f"{video}: cannot decode video ({e})") from None
    if frames.dtype != np.uint8:
        raise VideoReadError(f"{video}: expected 8-bit RGB frames, got {frames.dtype}")
    return frames, fps


def _write_video(src: Path, dst: Path, frames: np.ndarray, fps: float) -> None:
    if src.resolve() == dst.resolve():
        return
    if src.suffix.lower() == ".mp4":
        shutil.copyfile(src, dst)  # the same bytes: no second lossy encode
        return
    import imageio.v2 as iio

    with iio.get_writer(dst, fps=fps, codec="libx264", quality=8, macro_block_size=1) as w:
        for f in frames:
            w.append_data(f)


def prepare_inputs(video: Path, out: Path, masks: str = "files", points: str = "files", files_dir: Path | None = None,
                   prompt: str = "humanoid robot", progress: Callable[[str], None] = print,
                   options: BackendOptions = BackendOptions()) -> Path:
    """Run the chosen back-ends on the video's frames and write the files formats into `out`."""
    mask_be = make_mask_backend(masks, files_dir, options)  # bad names and options fail before decoding
    point_be = make_point_backend(points, files_dir, options)
    frames, fps = read_frames(video)
    T, H, W = frames.shape[:3]
    progress(f"prepare: {video}: {T} frames, {W}x{H}, {fps:g} fps")
    out.mkdir(parents=True, exist_ok=True)
    _write_video(Path(video), out / "video.mp4", frames, fps)

    progress(f"prepare: masks ({mask_be.name}, prompt {prompt!r})")
    m = check_masks(mask_be.masks(frames, prompt), (T, H, W), f"{mask_be.name} masks")
    if not m.any():
        raise BackendError(f"{mask_be.name} masks: the prompt {prompt!r} found the robot in no frame")
    write_masks(out / "masks.npz", m)

    progress(f"prepare: point maps ({point_be.name})")
    pm = check_point_maps(point_be.point_maps(frames), (T, H, W), f"{point_be.name} point maps")
    write_point_maps(out, pm)

    opts = asdict(options)
    opts["weights"] = {k: str(v) for k, v in options.weights.items()}
    meta = {"video": str(Path(video).resolve()), "frames": T, "width": W, "height": H, "fps": fps,
            "masks": masks, "points": points, "prompt": prompt, "metric": pm.metric,
            "files_dir": str(files_dir) if files_dir else None, "options": opts,
            "mask_frames_empty": [int(i) for i in np.flatnonzero(~m.any(axis=(1, 2)))]}
    (out / "prepare.json").write_text(json.dumps(meta, indent=2) + "\n")
    progress(f"prepare: wrote {out} (robot found in {T - len(meta['mask_frames_empty'])}/{T} frames)")
    return out
