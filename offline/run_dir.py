"""One reconstruction run directory, read back: its inputs and the registration and alignment stages.

``gvhc reconstruct`` records where its inputs are (``inputs.json``), so later stages (motion estimation,
training) take just RUN_DIR. Frames: camera t (OpenCV axes) -> Y (camera 0, registration) -> aligned
metric world (z up, eq. 13).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from gvhc.runtime.errors import GvhcError
from gvhc.offline.alignment import Alignment
from gvhc.offline.registration import Registration, load_registration


class RunDirError(GvhcError, FileNotFoundError):
    """A run directory lacks a stage's artifact."""


def _need(path: Path, hint: str) -> Path:
    if not path.is_file():
        raise RunDirError(f"{path}: missing ({hint})")
    return path


@dataclass(frozen=True)
class RunDir:
    run: Path

    @cached_property
    def inputs(self) -> Path:
        meta = _need(self.run / "inputs.json", "not a gvhc reconstruct run directory")
        return Path(json.loads(meta.read_text())["inputs"])

    @cached_property
    def geometry(self) -> np.lib.npyio.NpzFile:
        return np.load(_need(self.inputs / "geometry.npz", "the files back-end's point maps"))

    @cached_property  # cached: an NpzFile reads the whole array again on every access
    def points_cam(self) -> np.ndarray:
        """(T, H, W, 3) float32 camera-frame points, OpenCV axes."""
        return self.geometry["points"]

    @cached_property
    def valid(self) -> np.ndarray:
        """(T, H, W) bool."""
        return self.geometry["valid"]

    @cached_property
    def masks(self) -> np.ndarray:
        """(T, H, W) bool, the robot."""
        return np.load(_need(self.inputs / "masks.npz", "the files back-end's masks"))["masks"]

    @cached_property
    def K(self) -> np.ndarray:
        """(T, 3, 3) intrinsics."""
        return np.load(_need(self.inputs / "intrinsics.npz", "the camera intrinsics"))["K"]

    @cached_property
    def registration(self) -> Registration:
        """The camera poses (and per-frame depth bends) of the registration stage."""
        return load_registration(_need(self.run / "registration.npz", "run gvhc reconstruct"))

    @property
    def T_cam_Y(self) -> np.ndarray:
        """(T, 4, 4): registration frame Y (camera 0) -> camera t; NaN rows for unregistered frames."""
        return self.registration.T_cam_world

    @cached_property
    def alignment(self) -> Alignment:
        a = np.load(_need(self.run / "alignment.npz", "run gvhc reconstruct"))
        return Alignment(a["E"], a["b"], float(a["s"]), a["c"])

    @property
    def registered(self) -> np.ndarray:
        """(T,) bool: frames with a camera pose."""
        return np.isfinite(self.T_cam_Y[:, 0, 0])

    def T_world_cam(self) -> np.ndarray:
        """(T, 4, 4) camera t -> aligned world, rotation part scaled by s (a similarity); NaN if unregistered."""
        al = self.alignment
        S = np.eye(4)
        S[:3, :3] = al.s * al.E
        S[:3, 3] = al.s * al.b + al.c
        return S @ np.linalg.inv(np.where(np.isfinite(self.T_cam_Y), self.T_cam_Y, np.eye(4))) * \
            np.where(self.registered, 1.0, np.nan)[:, None, None]

    def world_points(self, frame: int) -> np.ndarray:
        """(H, W, 3) aligned-world points of one registered frame (eq. 9 then eq. 13)."""
        if not self.registered[frame]:
            raise RunDirError(f"{self.run}: frame {frame} has no camera pose (unregistered)")
        Y = self.registration.frame_to_world(frame, self.points_cam[frame].reshape(-1, 3))
        return self.alignment.apply(Y).reshape(self.points_cam.shape[1:])
