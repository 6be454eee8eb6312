"""A standing lead-in for a reference that starts mid-stride.

A tracking policy's STAND goes to the reference's first frame (training starts every episode on a
reference frame). A recovered reference often starts mid-stride, on one foot: a pose the G1 cannot hold,
so STAND tips it over before the policy runs (the demo's: right knee 0.77 rad, right hip pitch -0.44; it
fell 1.9 s into STAND). The lead-in prepends ``seconds`` of frames that go, by a minimum-jerk blend, from
the robot's default stance (both feet down, statically stable) to the first frame: the root from the
stance's height above the terrain under the first frame's pelvis and the first frame's heading only, the
joints from the default pose. The repair that follows keeps the feet on the terrain.
"""

from __future__ import annotations

import numpy as np

from gvhc.offline.pose.interp import slerp
from gvhc.offline.terrain import HeightMap
from gvhc.robot.pin_model import PinModel


def min_jerk(s: np.ndarray) -> np.ndarray:
    """(...,) the minimum-jerk blend 0 -> 1 of s in [0, 1] (zero velocity and acceleration at both ends)."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def heading_only(quat_wxyz: np.ndarray) -> np.ndarray:
    """(4,) the rotation about world z of an orientation (4,) wxyz: its heading, upright."""
    w, x, y, z = quat_wxyz
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])


def stance_root_z(pm: PinModel, q_stand: np.ndarray, xy: np.ndarray, quat_wxyz: np.ndarray,
                  terrain: HeightMap) -> float:
    """Pelvis height [m] at which the stance q_stand (n,) at xy (2,) and orientation (4,) puts its lowest sole
    point on the highest terrain under the soles."""
    feet = pm.foot_points(pm.q_pin(q_stand, np.array([xy[0], xy[1], 0.0]), quat_wxyz))
    soles = np.concatenate(list(feet.values()))  # (k, 3) at pelvis height 0
    return float(np.max(terrain.height(soles[:, :2])) - soles[:, 2].min())


def add_lead_in(root_pos: np.ndarray, root_quat_wxyz: np.ndarray, joints: np.ndarray, q_stand: np.ndarray,
                root_z_stand: float, seconds: float, fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(root_pos (L+N, 3), root_quat_wxyz (L+N, 4), joints (L+N, n)): the frames (N, ...) after L =
    round(seconds fps) lead-in frames from the stance (q_stand (n,) at root_z_stand, the first frame's xy and
    heading) towards the first frame, which follows unchanged."""
    n_lead = int(round(seconds * fps))
    if n_lead <= 0:
        return root_pos, root_quat_wxyz, joints
    b = min_jerk(np.arange(n_lead) / n_lead)  # 0 at the stance, short of 1: the first frame comes next
    p0 = np.array([root_pos[0, 0], root_pos[0, 1], root_z_stand])
    pos = p0 + b[:, None] * (root_pos[0] - p0)
    q_from = heading_only(root_quat_wxyz[0])
    quat = slerp(np.array([0.0, 1.0]), np.stack([q_from, root_quat_wxyz[0]]), b)
    j = q_stand + b[:, None] * (joints[0] - q_stand)
    return (np.concatenate([pos, root_pos]), np.concatenate([quat, root_quat_wxyz]),
            np.concatenate([j, joints]))
