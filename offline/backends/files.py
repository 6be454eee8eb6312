"""The ``files`` back-ends: read the benchmark's formats from a folder (and write them).

  masks.npz       masks  (T,H,W) bool
  geometry.npz    points (T,H,W,3) float32, metres, camera frame, OpenCV axes; valid (T,H,W) bool
  intrinsics.npz  K      (T,3,3), pixel centres at integer coordinates
Any outside estimator plugs in by writing these. Every error names the file and the key.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from gvhc.offline.backends.base import BackendError, PointMaps, check_frames, check_masks, check_point_maps


def load_npz(path: Path, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The arrays ``keys`` of an .npz file; missing, truncated, garbage or incomplete: one line naming it."""
    if not path.is_file():
        raise BackendError(f"{path}: missing (the files back-end reads {', '.join(keys)} from it)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in keys if k not in z.files]
            if missing:
                raise BackendError(f"{path}: no key {missing[0]!r} (has {', '.join(z.files) or 'nothing'}; "
                                   f"expected {', '.join(keys)})")
            return {k: z[k] for k in keys}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        if isinstance(e, BackendError):
            raise
        raise BackendError(f"{path}: not a readable .npz file ({e})") from None


def read_masks(path: Path, thw: tuple[int, int, int] | None = None) -> np.ndarray:
    """masks (T,H,W) bool from masks.npz; thw, when given, is the shape the video requires."""
    m = load_npz(path, ("masks",))["masks"]
    return check_masks(m, thw or (-1, -1, -1), str(path))


def read_point_maps(geometry: Path, intrinsics: Path, thw: tuple[int, int, int] | None = None) -> PointMaps:
    g = load_npz(geometry, ("points", "valid"))
    K = load_npz(intrinsics, ("K",))["K"]
    if thw is None:
        if g["points"].ndim != 4:
            raise BackendError(f"{geometry}: key 'points' must be (T,H,W,3) float32, got {g['points'].dtype} "
                               f"{g['points'].shape}")
        thw = g["points"].shape[:3]
    return check_point_maps(PointMaps(g["points"], g["valid"], K), thw, str(geometry), str(intrinsics))


def write_masks(path: Path, masks: np.ndarray) -> Path:
    np.savez_compressed(path, masks=masks.astype(bool))
    return path


def write_point_maps(folder: Path, pm: PointMaps) -> tuple[Path, Path]:
    geo, intr = folder / "geometry.npz", folder / "intrinsics.npz"
    np.savez(geo, points=pm.points.astype(np.float32), valid=pm.valid.astype(bool))  # uncompressed: loads fast
    np.savez_compressed(intr, K=pm.K.astype(np.float64))
    return geo, intr


class FilesMasks:
    """masks.npz from a folder, checked against the video's frame count and size."""

    name = "files"

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def masks(self, frames_rgb: np.ndarray, prompt: str) -> np.ndarray:
        return read_masks(self.folder / "masks.npz", check_frames(frames_rgb, "files masks"))


class FilesPoints:
    """geometry.npz and intrinsics.npz from a folder, checked against the video's frame count and size."""

    name = "files"

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def point_maps(self, frames_rgb: np.ndarray) -> PointMaps:
        thw = check_frames(frames_rgb, "files point maps")
        return read_point_maps(self.folder / "geometry.npz", self.folder / "intrinsics.npz", thw)
