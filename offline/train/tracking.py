"""Tracking rewards, terminations and privileged observations: pure numpy over (N, ...) batches.

Conventions: quaternions wxyz; positions and velocities in the world frame unless the name says ``_b``
(the robot's anchor frame). The reference is first carried onto the robot the BeyondMimic way: its anchor
moved to the robot's anchor (xy, and yaw about z), so body errors measure posture, not drift.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gvhc.runtime.spatial import (projected_gravity, quat_angle, quat_mul, quat_to_matrix, quat_yaw, rotate,
                                  yaw_rotate)
from gvhc.offline.train.config import RewardConfig, TerminationConfig


@dataclass(frozen=True)
class Frame:
    """One instant of N robots or N reference frames: tracked bodies (N, B, .), world frame."""

    body_pos: np.ndarray
    body_quat: np.ndarray
    body_lin_vel: np.ndarray
    body_ang_vel: np.ndarray


def reference_on_robot(ref: Frame, robot: Frame, anchor: int) -> tuple[np.ndarray, np.ndarray]:
    """(body_pos (N, B, 3), body_quat (N, B, 4)): the reference posture carried to where the robot's anchor
    stands (xy position and heading; height stays the reference's)."""
    dyaw = quat_yaw(robot.body_quat[:, anchor]) - quat_yaw(ref.body_quat[:, anchor])
    a_ref = ref.body_pos[:, anchor : anchor + 1]
    origin = a_ref.copy()
    origin[..., :2] = robot.body_pos[:, anchor : anchor + 1, :2]
    dq = yaw_rotate(np.broadcast_to(np.array([1.0, 0.0, 0.0, 0.0]), dyaw.shape + (4,)), dyaw)[:, None, :]
    pos = origin + rotate(np.broadcast_to(dq, ref.body_pos.shape[:2] + (4,)), ref.body_pos - a_ref)
    return pos, quat_mul(np.broadcast_to(dq, ref.body_quat.shape), ref.body_quat)


def rewards(ref: Frame, robot: Frame, anchor: int, action: np.ndarray, last_action: np.ndarray,
            q: np.ndarray, q_soft_lo: np.ndarray, q_soft_hi: np.ndarray, cfg: RewardConfig) -> dict[str, np.ndarray]:
    """Each term (N,), weighted; per second of motion (the env multiplies their sum by the policy dt)."""
    pos_rel, quat_rel = reference_on_robot(ref, robot, anchor)
    e_apos = np.sum((ref.body_pos[:, anchor] - robot.body_pos[:, anchor]) ** 2, axis=-1)
    e_aori = quat_angle(ref.body_quat[:, anchor], robot.body_quat[:, anchor]) ** 2
    e_pos = np.mean(np.sum((pos_rel - robot.body_pos) ** 2, axis=-1), axis=-1)
    e_ori = np.mean(quat_angle(quat_rel, robot.body_quat) ** 2, axis=-1)
    e_lv = np.mean(np.sum((ref.body_lin_vel - robot.body_lin_vel) ** 2, axis=-1), axis=-1)
    e_av = np.mean(np.sum((ref.body_ang_vel - robot.body_ang_vel) ** 2, axis=-1), axis=-1)
    c = cfg
    out_of_limits = np.sum(np.clip(q_soft_lo - q, 0.0, None) + np.clip(q - q_soft_hi, 0.0, None), axis=-1)
    return {
        "anchor_pos": c.anchor_pos_weight * np.exp(-e_apos / c.anchor_pos_sigma**2),
        "anchor_ori": c.anchor_ori_weight * np.exp(-e_aori / c.anchor_ori_sigma**2),
        "body_pos": c.body_pos_weight * np.exp(-e_pos / c.body_pos_sigma**2),
        "body_ori": c.body_ori_weight * np.exp(-e_ori / c.body_ori_sigma**2),
        "body_lin_vel": c.body_lin_vel_weight * np.exp(-e_lv / c.body_lin_vel_sigma**2),
        "body_ang_vel": c.body_ang_vel_weight * np.exp(-e_av / c.body_ang_vel_sigma**2),
        "action_rate": c.action_rate_weight * np.sum((action - last_action) ** 2, axis=-1),
        "joint_limit": c.joint_limit_weight * out_of_limits,
    }


def terminated(ref: Frame, robot: Frame, anchor: int, end_effectors: np.ndarray,
               cfg: TerminationConfig) -> np.ndarray:
    """(N,) bool: the robot has left the reference for good (fallen or far off)."""
    pos_rel, _ = reference_on_robot(ref, robot, anchor)
    dz = np.abs(ref.body_pos[:, anchor, 2] - robot.body_pos[:, anchor, 2]) > cfg.anchor_z_m
    g_ref = projected_gravity(ref.body_quat[:, anchor])[:, 2]
    g_rob = projected_gravity(robot.body_quat[:, anchor])[:, 2]
    tilt = np.abs(g_ref - g_rob) > cfg.anchor_gravity_z
    ee = np.any(np.abs(pos_rel[:, end_effectors, 2] - robot.body_pos[:, end_effectors, 2]) > cfg.end_effector_z_m,
                axis=-1)
    return dz | tilt | ee


def privileged(ref: Frame, robot: Frame, anchor: int, base_lin_vel_b: np.ndarray) -> np.ndarray:
    """(N, 3 + 3 + 9 B) the critic sees besides the actor's observation: the reference anchor's position
    in the robot anchor frame, the base's linear velocity, every tracked body's position and orientation
    (two matrix columns) in the robot anchor frame."""
    qa = robot.body_quat[:, anchor]
    Rt = np.swapaxes(quat_to_matrix(qa), -1, -2)  # world -> anchor
    pa = robot.body_pos[:, anchor]
    ref_anchor_b = np.einsum("nij,nj->ni", Rt, ref.body_pos[:, anchor] - pa)
    body_b = np.einsum("nij,nbj->nbi", Rt, robot.body_pos - pa[:, None])
    ori_b = (Rt[:, None] @ quat_to_matrix(robot.body_quat))[..., :2]
    n = len(qa)
    return np.concatenate([ref_anchor_b, base_lin_vel_b, body_b.reshape(n, -1), ori_b.reshape(n, -1)], axis=-1)
