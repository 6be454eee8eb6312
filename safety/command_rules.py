"""Rules on the command about to be sent. Each may change the command in place and says by how much.

Order matters and is fixed in ``SafetyLayer.filter``: target rate limit, velocity feed-forward clamp,
torque clamp, then the joint-limit clamp last, so a target always ends inside the (soft) joint limits.
"""

from __future__ import annotations

import numpy as np

from gvhc.runtime.records import JointCommand, RobotState
from gvhc.robot.config import RobotConfig
from gvhc.runtime.small_arrays import all_finite, all_true, any_true, max_of, min_of
from gvhc.safety.state_rules import MaskNames, joint_names
from gvhc.safety.verdict import CLEAR, Decision, Level, Verdict, decide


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
        self.all_driven = False  # every joint was driven (kp > 0) in the last sent command
        self._ref = np.empty(cfg.n)  # scratch of apply()
        self._dq = np.empty(cfg.n)
        self._size = np.empty(cfg.n)
        self._over = np.empty(cfg.n, dtype=bool)
        self._driven = np.empty(cfg.n, dtype=bool)
        self._names = MaskNames(cfg)
        self.version = 0  # counts ``sent`` calls: a memory of the last target is valid only while it holds

    def reference(self, state: RobotState, out: np.ndarray) -> np.ndarray:
        """(n,) where each target steps from: the last sent target where it was driven, else the measured q."""
        np.copyto(out, state.q)
        np.copyto(out, self._prev_q, where=self._prev_driven)
        return out

    def apply(self, state: RobotState, cmd: JointCommand) -> Verdict | None:
        ref, step, size, over = self.reference(state, self._ref), self._dq, self._size, self._over
        np.subtract(cmd.q, ref, out=step)
        np.abs(step, out=size)
        np.greater(size, self._step, out=over)
        np.logical_and(over, np.greater(cmd.kp, 0.0, out=self._driven), out=over)
        if not any_true(over):
            return None
        np.copyto(size, 0.0, where=np.logical_not(over, out=self._driven))  # only the limited joints count
        worst = max_of(size)
        np.minimum(step, self._step, out=step)
        np.maximum(step, -self._step, out=step)
        np.add(ref, step, out=step)
        np.copyto(cmd.q, step, where=over)
        return Verdict(Level.CLAMPED, "target_step", f"target step of {worst:.3f} rad in one tick limited "
                       f"to {self._step:.3f} rad", self._names(over), {"max_step_rad": worst})

    def sent(self, cmd: JointCommand) -> None:
        """Remember what finally went out (after every other rule)."""
        self.version += 1
        np.copyto(self._prev_q, cmd.q)
        self.all_driven = min_of(cmd.kp) > 0.0
        if self.all_driven:
            self._prev_driven.fill(True)
        else:
            np.greater(cmd.kp, 0.0, out=self._prev_driven)

    @property
    def prev_q(self) -> np.ndarray:
        """(n,) the last sent target [rad] (read-only for callers)."""
        return self._prev_q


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
        self._neg_effort = -self._effort
        self._names = MaskNames(cfg)
        n = cfg.n
        # scratch: the engage of a policy can need this clamp on one tick in four for half a second
        self._tau, self._rest, self._gain, self._size, self._lo, self._hi = (np.empty(n) for _ in range(6))
        self._over, self._driven, self._move, self._b = (np.empty(n, dtype=bool) for _ in range(4))

    def apply(self, state: RobotState, cmd: JointCommand) -> Verdict | None:
        # the arithmetic of torque_bounds, operation for operation (a walk is chaotic in the last bits),
        # over preallocated scratch
        tau, rest, gain, size, lo, hi = self._tau, self._rest, self._gain, self._size, self._lo, self._hi
        over, driven, move, b = self._over, self._driven, self._move, self._b
        q = cmd.q
        np.subtract(q, state.q, out=tau)
        np.multiply(cmd.kp, tau, out=tau)
        np.subtract(cmd.dq, state.dq, out=rest)
        np.multiply(cmd.kd, rest, out=rest)
        np.add(tau, rest, out=tau)
        np.add(tau, cmd.tau, out=tau)
        np.abs(tau, out=size)
        np.greater(size, self._effort, out=over)
        if not any_true(over):
            return None
        np.copyto(size, 0.0, where=np.logical_not(over, out=b))
        max_torque = max_of(size)
        np.add(rest, cmd.tau, out=rest)  # kd (dq* - dq) + tau_ff
        np.greater(cmd.kp, 0.0, out=driven)
        np.copyto(gain, cmd.kp)
        np.copyto(gain, 1.0, where=np.logical_not(driven, out=b))
        np.subtract(self._neg_effort, rest, out=lo)
        np.divide(lo, gain, out=lo)
        np.add(state.q, lo, out=lo)
        np.subtract(self._effort, rest, out=hi)
        np.divide(hi, gain, out=hi)
        np.add(state.q, hi, out=hi)
        np.less(q, lo, out=move)
        np.logical_or(move, np.greater(q, hi, out=b), out=move)
        np.logical_and(move, driven, out=move)
        shift = 0.0
        if any_true(move):
            np.subtract(lo, q, out=size)
            np.maximum(size, np.subtract(q, hi, out=gain), out=size)
            np.copyto(size, -np.inf, where=np.logical_not(move, out=b))
            shift = max_of(size)
            np.maximum(q, lo, out=gain)
            np.minimum(gain, hi, out=gain)
            np.copyto(q, gain, where=move)
        soft = np.logical_and(over, np.logical_not(driven, out=b), out=b)
        if any_true(soft):
            scale = np.where(soft, self._effort / np.maximum(np.abs(tau), 1e-12), 1.0)
            cmd.kd *= scale
            cmd.tau *= scale
        return Verdict(Level.CLAMPED, "torque_limit", f"command reduced to keep the torque inside the effort limit "
                       f"(target moved up to {shift:.3f} rad)", self._names(np.logical_or(move, soft, out=move)),
                       {"max_shift_rad": shift, "max_torque_nm": max_torque})


class JointLimitClamp:
    """Targets inside the joint limits shrunk by the soft margin.

    A walking policy can ask for an ankle target past its limit on one tick in ten, so the clamp itself is a
    hot path: scratch is preallocated, and the joint names of each distinct set of clamped joints are
    built once."""

    def __init__(self, cfg: RobotConfig) -> None:
        self.cfg = cfg
        self._lo, self._hi = cfg.q_soft_lower, cfg.q_soft_upper
        self._below = np.empty(cfg.n)
        self._over = np.empty(cfg.n)
        self._mask = np.empty(cfg.n, dtype=bool)
        self._names = MaskNames(cfg)

    def apply(self, state: RobotState, cmd: JointCommand) -> Verdict | None:
        q, over = cmd.q, self._over
        np.subtract(self._lo, q, out=self._below)
        np.subtract(q, self._hi, out=over)
        np.maximum(self._below, over, out=over)
        worst = max_of(over)
        if worst <= 0.0:
            return None
        np.maximum(q, self._lo, out=q)
        np.minimum(q, self._hi, out=q)
        return Verdict(Level.CLAMPED, "joint_limit", f"target outside the soft joint limits by up to {worst:.3f} rad",
                       self._names(np.greater(over, 0.0, out=self._mask)), {"max_excess_rad": worst})


class QuickCommandCheck:
    """Does the command need any of the rules above? One pass for the common tick (nothing to clamp).

    All four rules are of the form |x - c| <= b, so they are checked as one (4, n) comparison over
    preallocated scratch, ~17 numpy calls instead of ~45. Rows: target step from the rate limit's
    reference (driven joints only), velocity feed-forward, motor torque at the current state, target
    against the soft joint limits. NaN or inf anywhere in the command makes some row NaN, which compares
    False. Conservative: False means "run the rules" (they may still find nothing); True means each of
    them would have returned None."""

    def __init__(self, cfg: RobotConfig, rate: TargetRateLimit) -> None:
        n = cfg.n
        lo, hi = cfg.q_soft_lower, cfg.q_soft_upper
        self._rate = rate
        self._mid = 0.5 * (lo + hi)
        shrink = 1.0 - 1e-12  # rounding of the centred form must never pass what the rules would clamp
        self._bound = np.stack([np.full(n, cfg.safety.max_target_step_rad), cfg.velocity_limit,
                                cfg.effort_limit, 0.5 * (hi - lo)]) * shrink
        self._x = np.empty((4, n))
        self._tmp = np.empty(n)
        self._ref = np.empty(n)
        self._driven = np.empty(n)
        self._d = np.empty((2, n))
        self._compared = False
        self._ok = np.empty((4, n), dtype=bool)

    def ok(self, state: RobotState, cmd: JointCommand) -> bool:
        # non-finite values or negative gains: the layer's own checks decide (and inf never reaches the
        # arithmetic below, where inf * 0 would warn)
        self._compared = False
        if cmd.packed is not None:
            if not all_finite(cmd.packed.ravel()) or min_of(cmd.packed[4]) < 0.0:
                return False
        elif not cmd.is_finite() or min_of(cmd.kd) < 0.0:
            return False
        kp_min = min_of(cmd.kp)
        if kp_min < 0.0:
            return False
        self._compared = True
        x, tmp = self._x, self._tmp
        if self._rate.all_driven:
            np.subtract(cmd.q, self._rate.prev_q, out=x[0])
        else:
            np.subtract(cmd.q, self._rate.reference(state, self._ref), out=x[0])
        if kp_min <= 0.0:  # undriven joints have no step limit (x 0; NaN stays NaN)
            np.greater(cmd.kp, 0.0, out=self._driven)
            np.multiply(x[0], self._driven, out=x[0])
        np.copyto(x[1], cmd.dq)
        if cmd.packed is not None and state.qdq is not None:  # both packed: (q - q_meas, dq - dq_meas) at once
            d = self._d
            np.subtract(cmd.packed[0:2], state.qdq, out=d)
            np.multiply(d, cmd.packed[3:5], out=d)
            np.add(d[0], d[1], out=x[2])
        else:
            np.subtract(cmd.q, state.q, out=x[2])
            np.multiply(x[2], cmd.kp, out=x[2])
            np.subtract(cmd.dq, state.dq, out=tmp)
            np.multiply(tmp, cmd.kd, out=tmp)
            np.add(x[2], tmp, out=x[2])
        np.add(x[2], cmd.tau, out=x[2])
        np.subtract(cmd.q, self._mid, out=x[3])
        np.abs(x, out=x)
        np.less_equal(x, self._bound, out=self._ok)
        return all_true(self._ok.ravel())

    @property
    def compared(self) -> bool:
        """The last ``ok`` got as far as the limits: the command was finite with no negative gain."""
        return self._compared

    def rules_needed(self) -> tuple[bool, bool, bool, bool]:
        """After ``ok`` said False: which of (rate, velocity, torque, joint limit) can change the command.
        A rule whose row passed returns None, unless an earlier rule changed what it reads: the rate limit
        moves q (torque, joint limit), the velocity clamp moves dq (torque, and through it the joint limit),
        the torque clamp moves q (joint limit)."""
        if not self._compared:  # ok() stopped before comparing: every rule runs
            return True, True, True, True
        ok = self._ok
        rate, vel, torque, limit = all_true(ok[0]), all_true(ok[1]), all_true(ok[2]), all_true(ok[3])
        torque_needed = not (rate and vel and torque)
        # the joint-limit clamp runs whenever the torque clamp does (a changed dq can make it move q)
        return not rate, not vel, torque_needed, torque_needed or not limit


class RepeatedCommand:
    """The common tick between policy steps: the controller hands over, to the bit, the command it handed
    over last tick, which the rules judged then. Of the four rules only the torque clamp reads the state, so
    only the torque at the current state needs computing (~9 numpy calls instead of ~20).

    Exact, not approximate: a repeat is taken only when the last tick's rules found nothing, or only the
    joint-limit clamp (which depends on the target alone) and the rate limit would pass the raw target again
    from what that clamp sent; the layer's last-sent memory must be the one left by that tick
    (``TargetRateLimit.version``). Anything else (a different or non-finite command, a torque row that no
    longer passes, a damping in between) goes through the rules in full."""

    def __init__(self, cfg: RobotConfig, rate: TargetRateLimit) -> None:
        n = cfg.n
        self._rate = rate
        shrink = 1.0 - 1e-12  # the quick check's bounds, so a repeat passes exactly what it would pass
        self._effort = cfg.effort_limit * shrink
        self._max_step = cfg.safety.max_target_step_rad * shrink
        self._raw = np.empty((5, n))  # the controller's command as the last full judgement received it
        self._raw_bits = self._raw.view(np.uint64)
        self._cmd_packed: np.ndarray | None = None
        self._cmd_bits = self._raw_bits
        self._sent = np.empty((5, n))  # what that judgement sent
        self._decision: Decision = CLEAR  # the last judgement's, handed out again by every repeat
        self._valid = False
        self._version = -1
        self._same = np.empty((5, n), dtype=bool)
        self._d = np.empty((2, n))
        self._tau = np.empty(n)
        self._step = np.empty(n)
        self._ok = np.empty(n, dtype=bool)

    def start(self, cmd: JointCommand) -> None:
        """The rules are about to judge ``cmd`` in full: keep it as it came."""
        self._valid = False
        if cmd.packed is not None:
            np.copyto(self._raw, cmd.packed)

    def remember(self, cmd: JointCommand, verdicts: list[Verdict]) -> None:
        """After the rules (and ``TargetRateLimit.sent``): may the next tick repeat this judgement?"""
        self._valid = False
        if cmd.packed is None:
            return
        if verdicts:
            if len(verdicts) != 1 or verdicts[0].code != "joint_limit":
                return
            # the rate limit steps from what the clamp sent: the raw target must pass it from there
            raw = self._raw
            np.subtract(raw[0], cmd.q, out=self._step)
            np.abs(self._step, out=self._step)
            np.multiply(self._step, np.greater(raw[3], 0.0, out=self._ok), out=self._step)
            if not max_of(self._step) <= self._max_step:
                return
        np.copyto(self._sent, cmd.packed)
        self._decision = decide(tuple(verdicts))
        self._version = self._rate.version
        self._valid = True

    def repeat(self, state: RobotState, cmd: JointCommand) -> Decision | None:
        """The last judgement's Decision, with ``cmd`` made what it sent, when this is a repeat whose torque
        at ``state`` passes; None: the rules must judge it."""
        if not self._valid or self._version != self._rate.version or cmd.packed is None or state.qdq is None:
            return None
        raw = self._raw
        # to the bit (+0.0 and -0.0 differ, NaN equals nothing it could be judged by: it is never remembered)
        if cmd.packed is not self._cmd_packed:  # the loop hands over one buffer: its bit view is made once
            self._cmd_packed, self._cmd_bits = cmd.packed, cmd.packed.view(np.uint64)
        if not all_true(np.equal(self._cmd_bits, self._raw_bits, out=self._same).ravel()):
            return None
        # the torque row of QuickCommandCheck, operation for operation
        d, tau = self._d, self._tau
        np.subtract(raw[0:2], state.qdq, out=d)
        np.multiply(d, raw[3:5], out=d)
        np.add(d[0], d[1], out=tau)
        np.add(tau, raw[2], out=tau)
        np.abs(tau, out=tau)
        if not all_true(np.less_equal(tau, self._effort, out=self._ok)):
            return None
        if self._decision.verdicts:
            np.copyto(cmd.packed, self._sent)
        return self._decision
