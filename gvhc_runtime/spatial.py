"""The one home of the project's rotation maths, quaternions wxyz (MuJoCo's and the Unitree IMU's order).

Batched functions take (..., 4) and return (..., k). The ones on the tick and in the training environment
are written out rather than delegated to scipy's Rotation: they are the expressions every earlier copy
used, so gathering them here changed no simulated run in its last bit (a different operation order would,
and a walking run's trajectory is chaotic in those bits), and for one quaternion scipy is no faster (~30 us
either way measured beside the test suite). Where scipy has the operation and no run depends on its bits,
it is used (``quat_from_rotvec``: the same values to the last bit on the check's axes). Scalar functions
(``tilt_angle``, ``quat_to_rpy``, ``quat_mul`` of two (4,)) use plain floats: numpy scalar arithmetic costs
~10x more.
"""

from __future__ import annotations

import math

import numpy as np


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of wxyz quaternions, (..., 4) each. One quaternion each (4,): plain-float
    arithmetic (the same operations, so the same bits, ~10x faster than the batched form)."""
    if a.ndim == 1 and b.ndim == 1:
        aw, ax, ay, az = a.tolist()
        bw, bx, by, bz = b.tolist()
        return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                         aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """(..., 4) conjugates: the inverse rotations of unit quaternions."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(...,) rotation angle [rad] between unit orientations a and b (..., 4)."""
    d = np.abs(np.sum(a * b, axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def quat_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) unit wxyz -> (..., 3, 3) rotation matrices (body -> world)."""
    w, x, y, z = (quat_wxyz[..., i] for i in range(4))
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1).reshape(*quat_wxyz.shape[:-1], 3, 3)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors v (..., 3) rotated by q (..., 4)."""
    return np.einsum("...ij,...j->...i", quat_to_matrix(q), v)


def projected_gravity(quat_wxyz: np.ndarray) -> np.ndarray:
    """Unit gravity direction (world -z) in the body frame: (..., 4) wxyz body orientation -> (..., 3)."""
    w, x, y, z = (quat_wxyz[..., i] for i in range(4))
    return np.stack([2.0 * (w * y - x * z), -2.0 * (w * x + y * z), -(w * w - x * x - y * y + z * z)], axis=-1)


def quat_yaw(quat_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) wxyz -> (...,) heading [rad]: the angle of the body x axis projected on the world xy plane."""
    q = np.asarray(quat_wxyz)  # its dtype kept: a float32 log replays in float32, as before
    w, x, y, z = (q[..., i] for i in range(4))
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_rotate(quat_wxyz: np.ndarray, yaw: np.ndarray | float) -> np.ndarray:
    """Rz(yaw) * q: orientations (..., 4) wxyz turned about world z by yaw [rad]."""
    h = 0.5 * np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(h), np.sin(h)
    w, x, y, z = (quat_wxyz[..., i] for i in range(4))
    return np.stack([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w], axis=-1)


def tilt_angle(quat_wxyz: np.ndarray) -> float:
    """Angle [rad] between the body z axis and the world vertical of one orientation (4,) (need not be unit)."""
    w, x, y, z = quat_wxyz.tolist()
    n2 = max(w * w + x * x + y * y + z * z, 1e-12)
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y) / n2)))


def tilt_angles(quat_wxyz: np.ndarray) -> np.ndarray:
    """(...,) ``tilt_angle`` of each orientation (..., 4), which need not be unit; NaN stays NaN."""
    q2 = quat_wxyz * quat_wxyz
    n2 = np.maximum(q2.sum(axis=-1), 1e-12)
    return np.arccos(np.clip(1.0 - 2.0 * (q2[..., 1] + q2[..., 2]) / n2, -1.0, 1.0))


def tilt(quat_wxyz: np.ndarray) -> np.ndarray:
    """(...,) the same angle [rad] for unit orientations (..., 4)."""
    x, y = quat_wxyz[..., 1], quat_wxyz[..., 2]
    return np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))


def quat_from_rotvec(r: np.ndarray) -> np.ndarray:
    """wxyz quaternion(s) (..., 4) of rotation vectors r (..., 3) [rad]."""
    from scipy.spatial.transform import Rotation  # here, not at import: the runtime never loads scipy.spatial

    return Rotation.from_rotvec(np.asarray(r, dtype=np.float64)).as_quat(scalar_first=True)


def quat_to_rpy(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """Roll, pitch, yaw [rad] (ZYX Euler angles) of one wxyz quaternion, as the G1's IMU reports them."""
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (qw * qy - qz * qx))))
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return roll, pitch, yaw
