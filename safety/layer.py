"""What may reach the motors. The loop asks twice per tick: ``check_state`` and ``filter``.

This is the always-on minimal set: non-finite state or command -> damp, pelvis tilt past the robot's
threshold -> damp, position targets clamped into the joint limits and into what the motor's effort
limit allows. Each check is a small function returning a Verdict or None; nothing is clamped silently.
"""

from __future__ import annotations

import math

import numpy as np

from gvhc_runtime.records import JointCommand, RobotState
from gvhc_runtime.robot_config import RobotConfig
from safety.verdict import Level, Verdict


def tilt_angle(quat_wxyz: np.ndarray) -> float:
    """Angle [rad] between the body z axis and the world vertical (quaternion need not be unit)."""
    w, x, y, z = quat_wxyz.tolist()  # plain floats: numpy scalar arithmetic costs ~10x more here
    n2 = max(w * w + x * x + y * y + z * z, 1e-12)
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y) / n2)))


def all_finite(*arrays: np.ndarray) -> bool:
    """True when no element is NaN or inf. A sum propagates both, and costs one pass per array."""
    return math.isfinite(sum(float(a.sum()) for a in arrays))


def _names(cfg: RobotConfig, mask: np.ndarray) -> tuple[str, ...]:
    return tuple(cfg.joint_names[i] for i in np.flatnonzero(mask))


def torque_bounds(state: RobotState, cmd: JointCommand, effort: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interval of q* [rad] for which kp (q* - q) + kd (dq* - dq) + tau stays within +-effort (kp > 0 only)."""
    rest = cmd.kd * (cmd.dq - state.dq) + cmd.tau
    kp = np.where(cmd.kp > 0, cmd.kp, 1.0)
    return state.q + (-effort - rest) / kp, state.q + (effort - rest) / kp


class SafetyLayer:
    def __init__(self, cfg: RobotConfig) -> None:
        self.cfg = cfg
        self._lo = cfg.q_lower
        self._hi = cfg.q_upper
        self._effort = cfg.effort_limit
        self._max_tilt = cfg.fall.max_tilt_rad
        self._damp = JointCommand.damping(np.zeros(cfg.n), np.array(cfg.damping_kd))

    def damping(self, state: RobotState | None) -> JointCommand:
        q = state.q if state is not None else np.zeros(self.cfg.n)
        return JointCommand.damping(q, self._damp.kd)

    def check_state(self, state: RobotState) -> Verdict | None:
        """None when the state is fit to act on; a DAMP verdict otherwise."""
        s = state
        if not all_finite(s.q, s.dq, s.quat_wxyz, s.gyro):
            bad = ~np.isfinite(s.q) | ~np.isfinite(s.dq)
            return Verdict(Level.DAMP, "nan_state", "state holds NaN or inf", _names(self.cfg, bad))
        tilt = tilt_angle(s.quat_wxyz)
        if tilt > self._max_tilt:
            return Verdict(Level.DAMP, "tilt", f"pelvis tilt {np.degrees(tilt):.1f} deg exceeds "
                           f"{np.degrees(self._max_tilt):.1f} deg", values={"tilt_rad": tilt, "limit_rad": self._max_tilt})
        return None

    def filter(self, state: RobotState, cmd: JointCommand) -> tuple[JointCommand, list[Verdict]]:
        """The command that may be sent (a new object), and what was changed.

        A non-finite command becomes damping. The torque clamp comes first and the joint-limit clamp last,
        so the target always ends inside the joint limits (the motor saturates if both cannot hold).
        """
        if not all_finite(cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd):
            return self.damping(state), [Verdict(Level.DAMP, "nan_command", "controller produced NaN or inf")]
        cmd = cmd.copy()
        verdicts = [v for v in (self._clamp_torque(state, cmd), self._clamp_joint_limits(cmd)) if v is not None]
        return cmd, verdicts

    def _clamp_torque(self, state: RobotState, cmd: JointCommand) -> Verdict | None:
        """Move q* (in place) so the motor torque at the current state stays within the effort limit."""
        tau = cmd.kp * (cmd.q - state.q) + cmd.kd * (cmd.dq - state.dq) + cmd.tau
        if not (np.abs(tau) > self._effort).any():
            return None
        lo, hi = torque_bounds(state, cmd, self._effort)
        q = cmd.q
        mask = (cmd.kp > 0) & ((q < lo) | (q > hi))
        if not mask.any():
            return None  # only damping or feed-forward is over the limit: the motor saturates it
        shift = float(np.maximum(lo - q, q - hi)[mask].max())
        np.copyto(q, np.clip(q, lo, hi), where=mask)
        return Verdict(Level.CLAMPED, "torque_limit", f"target moved up to {shift:.3f} rad to keep the torque "
                       f"inside the effort limit", _names(self.cfg, mask), {"max_shift_rad": shift})

    def _clamp_joint_limits(self, cmd: JointCommand) -> Verdict | None:
        q = cmd.q
        over = np.maximum(self._lo - q, q - self._hi)
        worst = float(over.max())
        if worst <= 0.0:
            return None
        np.clip(q, self._lo, self._hi, out=q)
        return Verdict(Level.CLAMPED, "joint_limit", f"target outside joint limits by up to {worst:.3f} rad",
                       _names(self.cfg, over > 0.0), {"max_excess_rad": worst})
