"""Rules on the command about to be sent. Each may change the command in place and says by how much.

Order matters and is fixed in ``SafetyLayer.filter``: target rate limit, velocity feed-forward clamp,
torque clamp, then the joint-limit clamp last, so a target always ends inside the (soft) joint limits.
"""

from __future__ import annotations

import numpy as np

from gvhc_runtime.records import JointCommand, RobotState
from gvhc_runtime.robot_config import RobotConfig
from safety.state_rules import joint_names
from safety.verdict import Level, Verdict


def torque_bounds(state: RobotState, cmd: JointCommand, effort: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interval of q* [rad] for which kp (q* - q) + kd (dq* - dq) + tau stays within +-effort (kp > 0 only)."""
    rest = cmd.kd * (cmd.dq - state.dq) + cmd.tau
    kp = np.where(cmd.kp > 0, cmd.kp, 1.0)
    return state.q + (-effort - rest) / kp, state.q + (effort - rest) / kp


class TargetRateLimit:
    """A driven target (kp > 0) moves at most ``max_step`` rad per tick from the last sent target, or from
    the measured position when the joint was not driven (after damping)."""

    def __init__(self, cfg: RobotConfig) -> None:
        self.cfg = cfg
        self._step = cfg.safety.max_target_step_rad
        self._prev_q = np.zeros(cfg.n)
        self._prev_driven = np.zeros(cfg.n, dtype=bool)

    def apply(self, state: RobotState, cmd: JointCommand) -> Verdict | None:
        ref = np.where(self._prev_driven, self._prev_q, state.q)
        step = cmd.q - ref
        over = (np.abs(step) > self._step) & (cmd.kp > 0)
        verdict = None
        if over.any():
            worst = float(np.abs(step[over]).max())
            np.copyto(cmd.q, ref + np.clip(step, -self._step, self._step), where=over)
            verdict = Verdict(Level.CLAMPED, "target_step", f"target step of {worst:.3f} rad in one tick limited "
                              f"to {self._step:.3f} rad", joint_names(self.cfg, over), {"max_step_rad": worst})
        return verdict

    def sent(self, cmd: JointCommand) -> None:
        """Remember what finally went out (after every other rule)."""
        self._prev_q[:] = cmd.q
        np.greater(cmd.kp, 0.0, out=self._prev_driven)


class VelocityClamp:
    """Velocity feed-forward dq* within each motor's velocity limit."""

    def __init__(self, cfg: RobotConfig) -> None:
        self.cfg = cfg
        self._vmax = cfg.velocity_limit

    def apply(self, state: RobotState, cmd: JointCommand) -> Verdict | None:
        over = np.abs(cmd.dq) > self._vmax
        if not over.any():
            return None
        worst = float(np.abs(cmd.dq[over]).max())
        np.clip(cmd.dq, -self._vmax, self._vmax, out=cmd.dq)
        return Verdict(Level.CLAMPED, "velocity_limit", f"velocity feed-forward {worst:.1f} rad/s clamped to the "
                       f"motor limit", joint_names(self.cfg, over), {"max_rad_s": worst})


class TorqueClamp:
    """Keep the motor torque at the current state within the effort limit, and say by how much.

    Driven joints (kp > 0): move q*. Joints without stiffness (damping, at speed): scale kd and the
    feed-forward down to the limit, which is what the saturating motor would do anyway.
    """

    def __init__(self, cfg: RobotConfig) -> None:
        self.cfg = cfg
        self._effort = cfg.effort_limit

    def apply(self, state: RobotState, cmd: JointCommand) -> Verdict | None:
        tau = cmd.kp * (cmd.q - state.q) + cmd.kd * (cmd.dq - state.dq) + cmd.tau
        over = np.abs(tau) > self._effort
        if not over.any():
            return None
        driven = cmd.kp > 0
        lo, hi = torque_bounds(state, cmd, self._effort)
        q = cmd.q
        move = driven & ((q < lo) | (q > hi))
        shift = float(np.maximum(lo - q, q - hi)[move].max()) if move.any() else 0.0
        np.copyto(q, np.clip(q, lo, hi), where=move)
        soft = over & ~driven
        if soft.any():
            scale = np.where(soft, self._effort / np.maximum(np.abs(tau), 1e-12), 1.0)
            cmd.kd *= scale
            cmd.tau *= scale
        mask = move | soft
        return Verdict(Level.CLAMPED, "torque_limit", f"command reduced to keep the torque inside the effort limit "
                       f"(target moved up to {shift:.3f} rad)", joint_names(self.cfg, mask),
                       {"max_shift_rad": shift, "max_torque_nm": float(np.abs(tau[over]).max())})


class JointLimitClamp:
    """Targets inside the joint limits shrunk by the soft margin."""

    def __init__(self, cfg: RobotConfig) -> None:
        self.cfg = cfg
        m = cfg.safety.soft_limit_margin_rad
        self._lo = cfg.q_lower + m
        self._hi = cfg.q_upper - m

    def apply(self, state: RobotState, cmd: JointCommand) -> Verdict | None:
        q = cmd.q
        over = np.maximum(self._lo - q, q - self._hi)
        worst = float(over.max())
        if worst <= 0.0:
            return None
        np.clip(q, self._lo, self._hi, out=q)
        return Verdict(Level.CLAMPED, "joint_limit", f"target outside the soft joint limits by up to {worst:.3f} rad",
                       joint_names(self.cfg, over > 0.0), {"max_excess_rad": worst})
