"""The reference as the training environment reads it: checked for training, tracked bodies picked out (a
``Reference``, the one type of a reference motion)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from gvhc.runtime.errors import GvhcError
from gvhc.offline.reference import Reference


class MotionError(GvhcError, ValueError):
    """A reference unusable for training (too short, a body or joint it lacks)."""


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_motion(path: Path, joint_names: tuple[str, ...], bodies: tuple[str, ...], anchor: str,
                fps: float) -> Reference:
    """The reference at ``path`` with only ``bodies``' trajectories (float64), checked for training: its
    rate, length, joint order, bodies, the anchor among them, finite values."""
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
    motion = ref.select_bodies(tuple(bodies))
    arrays = [motion.joint_pos, motion.joint_vel, motion.body_pos_w, motion.body_quat_w, motion.body_lin_vel_w,
              motion.body_ang_vel_w]
    if not all(np.isfinite(a).all() for a in arrays):
        raise MotionError(f"{where}: non-finite values")
    return motion
