"""The drive a tracking policy trains and deploys with: a gain set of the robot config, or PD gains from
each motor's reflected inertia.

kp = armature w^2 and kd = 2 zeta armature w put every joint at the same natural frequency w = 2 pi f
whatever its load (BeyondMimic's choice: 10 Hz, zeta 2); the action scale 0.25 effort / kp lets a unit
action ask a quarter of the motor's torque.
"""

from __future__ import annotations

import numpy as np

from gvhc.robot.config import RobotConfig


def tracking_drive(robot: RobotConfig, natural_freq_hz: float, damping_ratio: float,
                   action_scale_factor: float, gains: str = "armature") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kp [N m/rad], kd [N m s/rad], action_scale [rad]), each (n,) in motor order. gains: "armature"
    (from natural_freq_hz and damping_ratio) or the name of one of the robot config's gain sets."""
    if gains != "armature":
        kp, kd = (np.asarray(a, dtype=np.float64).copy() for a in robot.gain_arrays(gains))
        return kp, kd, action_scale_factor * robot.effort_limit / kp
    w = 2.0 * np.pi * natural_freq_hz
    arm = robot.armature
    if np.any(arm <= 0):
        bad = [robot.joint_names[i] for i in np.flatnonzero(arm <= 0)]
        raise ValueError(f"{robot.source}: joints {bad} have no armature: the tracking drive needs it")
    kp = arm * w * w
    kd = 2.0 * damping_ratio * arm * w
    return kp, kd, action_scale_factor * robot.effort_limit / kp
