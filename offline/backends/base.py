"""The two back-end interfaces of the pipeline's input stage, their record and their checks.

A mask back-end turns the video's frames into the robot's masks; a point-map back-end turns them into
per-frame point maps with intrinsics. Conventions every back-end returns, whatever its model uses:
  frames_rgb  (T,H,W,3) uint8, RGB
  masks       (T,H,W) bool, True on the robot
  points      (T,H,W,3) float32, metres, camera frame with OpenCV axes (x right, y down, z forward);
              0 where not valid
  valid       (T,H,W) bool
  K           (T,3,3) float64 pixel intrinsics; integer pixel coordinates are pixel centres (as in
              offline/synthetic/render.py)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from gvhc.runtime.errors import GvhcError


class BackendError(GvhcError, ValueError):
    """A back-end's input or output is malformed: names the file or back-end, the key and what was expected."""


class BackendUnavailable(GvhcError, RuntimeError):
    """A learned back-end's package or weights are not installed: says which and how to install them."""


@dataclass(frozen=True, slots=True)
class PointMaps:
    points: np.ndarray  # (T,H,W,3) float32, metres, camera frame, OpenCV axes
    valid: np.ndarray   # (T,H,W) bool
    K: np.ndarray       # (T,3,3) float64, pixel centres at integer coordinates
    metric: bool = True  # False: one global scale is unknown (the alignment stage fixes it)


@runtime_checkable
class MaskBackend(Protocol):
    name: str

    def masks(self, frames_rgb: np.ndarray, prompt: str) -> np.ndarray:
        """(T,H,W,3) uint8 RGB frames and a text prompt -> (T,H,W) bool masks of the prompted object."""
        ...


@runtime_checkable
class PointMapBackend(Protocol):
    name: str

    def point_maps(self, frames_rgb: np.ndarray) -> PointMaps:
        """(T,H,W,3) uint8 RGB frames -> point maps, validity and intrinsics per frame."""
        ...


def check_frames(frames_rgb: np.ndarray, where: str) -> tuple[int, int, int]:
    """(T, H, W) of a (T,H,W,3) uint8 frame stack, or a BackendError naming where it came from."""
    a = frames_rgb
    if not isinstance(a, np.ndarray) or a.ndim != 4 or a.shape[-1] != 3 or a.dtype != np.uint8 or a.shape[0] < 1:
        got = f"{a.dtype} {a.shape}" if isinstance(a, np.ndarray) else type(a).__name__
        raise BackendError(f"{where}: frames must be (T,H,W,3) uint8 RGB with T >= 1, got {got}")
    return a.shape[0], a.shape[1], a.shape[2]


def check_array(a: object, where: str, key: str, shape: tuple[int, ...], kinds: str, dtype_name: str) -> np.ndarray:
    """a as an ndarray of exactly `shape` (-1 matches any size) whose dtype kind is in `kinds`."""
    if not isinstance(a, np.ndarray):
        raise BackendError(f"{where}: key {key!r} must be an array, got {type(a).__name__}")
    ok = a.ndim == len(shape) and all(s == -1 or s == n for s, n in zip(shape, a.shape))
    if not ok or a.dtype.kind not in kinds:
        want = "(" + ",".join("*" if s == -1 else str(s) for s in shape) + ")"
        raise BackendError(f"{where}: key {key!r} must be {want} {dtype_name}, got {a.dtype} {a.shape}")
    return a


def check_masks(masks: np.ndarray, thw: tuple[int, int, int], where: str, key: str = "masks") -> np.ndarray:
    m = check_array(masks, where, key, thw, "b", "bool")
    return m.astype(bool, copy=False)


def check_point_maps(pm: PointMaps, thw: tuple[int, int, int], where: str, where_K: str | None = None) -> PointMaps:
    """The same point maps with dtypes made exact and invalid points zeroed; a BackendError for a wrong
    shape, a non-finite valid point, a valid point behind the camera or a singular K."""
    where_K = where_K or where
    T, H, W = thw
    pts = check_array(pm.points, where, "points", (T, H, W, 3), "f", "float32")  # float16/64 are converted
    valid = check_array(pm.valid, where, "valid", (T, H, W), "b", "bool")
    K = check_array(pm.K, where_K, "K", (T, 3, 3), "fiu", "float")
    good = valid & np.isfinite(pts).all(-1)
    if (good != valid).any():
        raise BackendError(f"{where}: key 'points' has {int((good != valid).sum())} non-finite values where "
                           "'valid' is True")
    if (pts[..., 2][valid] <= 0).any():
        raise BackendError(f"{where}: key 'points' has valid points with z <= 0 (expected OpenCV axes, z forward)")
    if not np.isfinite(K).all() or (np.abs(np.linalg.det(K.astype(np.float64))) < 1e-12).any():
        raise BackendError(f"{where_K}: key 'K' must hold finite, invertible 3x3 intrinsics per frame")
    return PointMaps(np.where(valid[..., None], pts, 0).astype(np.float32), valid.astype(bool),
                     K.astype(np.float64), pm.metric)
