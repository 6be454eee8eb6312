"""The reference as the training environment reads it: arrays per frame, tracked bodies picked out."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gvhc.runtime.errors import GvhcError
from gvhc.offline.reference import Reference


class MotionError(GvhcError, ValueError):
    """A reference unusable for training (too short, a body or joint it lacks)."""


@dataclass(frozen=True)
class MotionData:
    """T frames at fps. joint_pos, joint_vel (T, n) in the robot's joint order; body_* (T, B, .) for the
    tracked bodies in ``body_names`` order, world frame, quaternions wxyz; anchor: index into body_names."""

    fps: float
    joint_names: tuple[str, ...]
    body_names: tuple[str, ...]
    anchor: int
    joint_pos: np.ndarray
    joint_vel: np.ndarray
    body_pos_w: np.ndarray
    body_quat_w: np.ndarray
    body_lin_vel_w: np.ndarray
    body_ang_vel_w: np.ndarray
    sha256: str  # of the reference file

    @property
    def n_frames(self) -> int:
        return len(self.joint_pos)


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_motion(path: Path, joint_names: tuple[str, ...], bodies: tuple[str, ...], anchor: str,
                fps: float) -> MotionData:
    ref = Reference.load(Path(path))
    where = str(path)
    if abs(ref.fps - fps) > 1e-6:
        raise MotionError(f"{where}: {ref.fps} fps; training steps the policy at {fps} Hz (rebuild the reference)")
    if ref.joint_pos.shape[0] < 3:
        raise MotionError(f"{where}: {ref.joint_pos.shape[0]} frames; a reference to track needs at least 3")
    if tuple(ref.joint_names) != tuple(joint_names):
        raise MotionError(f"{where}: joint order differs from the robot config's")
    missing = [b for b in bodies if b not in ref.body_names]
    if missing:
        raise MotionError(f"{where}: no trajectory for bodies {missing}")
    if anchor not in bodies:
        raise MotionError(f"anchor body {anchor!r} is not among the tracked bodies")
    idx = [ref.body_names.index(b) for b in bodies]
    arrays = [ref.joint_pos, ref.joint_vel, ref.body_pos_w, ref.body_quat_w, ref.body_lin_vel_w, ref.body_ang_vel_w]
    if not all(np.isfinite(a).all() for a in arrays):
        raise MotionError(f"{where}: non-finite values")
    return MotionData(
        fps=ref.fps, joint_names=tuple(joint_names), body_names=tuple(bodies), anchor=bodies.index(anchor),
        joint_pos=ref.joint_pos.astype(np.float64), joint_vel=ref.joint_vel.astype(np.float64),
        body_pos_w=ref.body_pos_w[:, idx].astype(np.float64), body_quat_w=ref.body_quat_w[:, idx].astype(np.float64),
        body_lin_vel_w=ref.body_lin_vel_w[:, idx].astype(np.float64),
        body_ang_vel_w=ref.body_ang_vel_w[:, idx].astype(np.float64), sha256=file_sha256(path))
