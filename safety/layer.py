"""What may reach the motors. The loop asks twice per tick: ``check_state`` and ``filter``.

check_state: state sanity and fall detection (and a latched e-stop) -> a DAMP/ESTOP verdict makes the
loop force that mode. filter: a non-finite command becomes damping; then the command rules clamp the
target (rate, velocity, torque, joint limits), and optional model-based rules (self-collision, balance)
may replace it by damping. Nothing is changed silently: every change is a Verdict with its numbers.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from gvhc_runtime.records import JointCommand, Mode, RobotState
from gvhc_runtime.robot_config import RobotConfig
from safety.command_rules import JointLimitClamp, TargetRateLimit, TorqueClamp, VelocityClamp
from safety.state_rules import FallDetector, StateSanity, Watchdog
from safety.verdict import Level, Verdict


class CommandRule(Protocol):
    def apply(self, state: RobotState, cmd: JointCommand) -> Verdict | None: ...


class ModelRule(Protocol):
    """A rule that needs the mode (e.g. balance only while standing) and may only flag, never clamp."""

    def check(self, state: RobotState, cmd: JointCommand, mode: Mode) -> Verdict | None: ...


class SafetyLayer:
    def __init__(self, cfg: RobotConfig, model_rules: list[ModelRule] | None = None) -> None:
        self.cfg = cfg
        self._kd = np.array(cfg.damping_kd, dtype=np.float64)
        self._soft_lo = cfg.q_lower + cfg.safety.soft_limit_margin_rad
        self._soft_hi = cfg.q_upper - cfg.safety.soft_limit_margin_rad
        self.sanity = StateSanity(cfg)
        self.fall = FallDetector(cfg)
        self.watchdog = Watchdog(cfg.safety.watchdog_ticks, cfg.safety.overrun_streak)
        self._rate = TargetRateLimit(cfg)
        self._torque = TorqueClamp(cfg)
        self._rules: list[CommandRule] = [self._rate, VelocityClamp(cfg), self._torque, JointLimitClamp(cfg)]
        self.model_rules = list(model_rules or [])
        self._estop: str | None = None

    # -- e-stop: latched until reset ------------------------------------------------------------------
    def estop(self, reason: str) -> None:
        if self._estop is None:
            self._estop = reason

    def reset_estop(self) -> None:
        self._estop = None

    @property
    def estopped(self) -> bool:
        return self._estop is not None

    # -- the two questions ----------------------------------------------------------------------------
    def damping(self, state: RobotState | None) -> JointCommand:
        """kp 0, kd per motor; q (irrelevant at kp 0) is the measured pose, made finite and inside the soft
        limits, so a damping command never trips the joint-limit clamp."""
        q = state.q if state is not None else np.zeros(self.cfg.n)
        cmd = JointCommand.damping(q, self._kd)
        np.clip(cmd.q, self._soft_lo, self._soft_hi, out=cmd.q)
        return cmd

    def check_timing(self, fresh: bool, late: bool) -> Verdict | None:
        """The watchdog: call once per tick with whether a fresh state arrived and the tick was late."""
        return self.watchdog.update(fresh, late)

    def check_state(self, state: RobotState) -> list[Verdict]:
        out = []
        if self._estop is not None:
            out.append(Verdict(Level.ESTOP, "estop", f"e-stop latched: {self._estop}"))
        for v in (self.sanity.check(state), self.fall.check(state)):
            if v is not None:
                out.append(v)
        return out

    def filter(self, state: RobotState, cmd: JointCommand, mode: Mode = Mode.RUN) -> tuple[JointCommand, list[Verdict]]:
        """The command that may be sent (a new object), and what was changed."""
        bad = None
        if not cmd.is_finite():
            bad = Verdict(Level.DAMP, "nan_command", "controller produced NaN or inf")
        elif cmd.kp.min() < 0.0 or cmd.kd.min() < 0.0:
            bad = Verdict(Level.DAMP, "negative_gain", "controller produced a negative kp or kd")
        if bad is not None:
            out = self.damping(state)
            extra = self._torque.apply(state, out)
            self._rate.sent(out)
            return out, [bad] + ([extra] if extra is not None else [])
        cmd = cmd.copy()
        verdicts = [v for v in (r.apply(state, cmd) for r in self._rules) if v is not None]
        for rule in self.model_rules:
            v = rule.check(state, cmd, mode)
            if v is not None:
                verdicts.append(v)
                if v.level >= Level.DAMP:
                    cmd = self.damping(state)
                    self._torque.apply(state, cmd)
                    break
        self._rate.sent(cmd)
        return cmd, verdicts
