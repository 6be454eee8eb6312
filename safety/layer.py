"""What may reach the motors. The loop asks twice per tick: ``check_state`` and ``filter``.

check_state: state sanity and fall detection (and a latched e-stop) -> a DAMP/ESTOP verdict makes the
loop force that mode. filter: a non-finite command becomes damping; then the command rules clamp the
target (rate, velocity, torque, joint limits), and optional model-based rules (self-collision, balance)
may replace it by damping. Nothing is changed silently: every change is a Verdict with its numbers.

Both answer with a ``Decision`` (what was found, which mode the machine must take now) and work in place
on the loop's one command buffer. The common tick (nothing to report) takes a fast path each
(``QuickStateCheck``, ``QuickCommandCheck``); only when it says "maybe" do the named rules run. Between
policy steps the controller repeats its command: ``RepeatedCommand`` then reuses the last judgement and
computes only the torque at the new state.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from gvhc.runtime.records import JointCommand, Mode, RobotState
from gvhc.robot.config import RobotConfig
from gvhc.runtime.small_arrays import min_of
from gvhc.safety.command_rules import (JointLimitClamp, QuickCommandCheck, RepeatedCommand, TargetRateLimit, TorqueClamp,
                                       VelocityClamp)
from gvhc.safety.state_rules import FallDetector, QuickStateCheck, StateSanity, StreamCheck, Watchdog
from gvhc.safety.verdict import CLEAR, Decision, Level, Verdict, decide


class CommandRule(Protocol):
    def apply(self, state: RobotState, cmd: JointCommand) -> Verdict | None: ...


class ModelRule(Protocol):
    """A rule that needs the mode (e.g. balance only while standing). It flags; one that also corrects the
    command in place (the OSQP filter) says so with a verdict, so a tick it changed is never repeated. A rule
    with a ``bind_rate_reference(fn)`` method is given the layer's own last-sent-target reference (one memory
    of what went out, kept by the rate limit)."""

    def check(self, state: RobotState, cmd: JointCommand, mode: Mode) -> Verdict | None: ...


class SafetyLayer:
    def __init__(self, cfg: RobotConfig, model_rules: list[ModelRule] | None = None, *,
                 state_tick_counts: bool = True) -> None:
        """state_tick_counts: the peer's state tick moves on with every state (False: unitree_mujoco's 0;
        see ``bridges/peers.py``): the frozen-tick and tick-backwards checks apply only then."""
        self.cfg = cfg
        self._kd = np.array(cfg.damping_kd, dtype=np.float64)
        self._soft_lo, self._soft_hi = cfg.q_soft_lower, cfg.q_soft_upper
        self.sanity = StateSanity(cfg)
        self.fall = FallDetector(cfg)
        self._quick_state = QuickStateCheck(cfg)
        self.stream = StreamCheck(cfg, tick_counts=state_tick_counts)
        self.watchdog = Watchdog(cfg.safety.watchdog_ticks, cfg.safety.overrun_streak)
        self._rate = TargetRateLimit(cfg)
        self._torque = TorqueClamp(cfg)
        self._rules: list[CommandRule] = [self._rate, VelocityClamp(cfg), self._torque, JointLimitClamp(cfg)]
        self._quick_cmd = QuickCommandCheck(cfg, self._rate)
        self._repeat = RepeatedCommand(cfg, self._rate)
        self.model_rules = list(model_rules or [])
        for rule in self.model_rules:
            bind = getattr(rule, "bind_rate_reference", None)
            if bind is not None:
                bind(self.rate_reference)
        self._estop: str | None = None

    def rate_reference(self, state: RobotState) -> np.ndarray:
        """(n,) [rad] where each driven target steps from this tick: the last target that went out where that
        joint was driven, else the measured position (a new array)."""
        return self._rate.reference(state, np.empty(self.cfg.n))

    # -- e-stop: latched until reset ------------------------------------------------------------------
    def estop(self, reason: str) -> None:
        if self._estop is None:
            self._estop = reason

    def reset_estop(self) -> None:
        self._estop = None

    @property
    def estopped(self) -> bool:
        return self._estop is not None

    def counters(self) -> dict:
        """What the state stream looked like, for the run summary."""
        return {"frozen_tick_states": self.stream.frozen_states, "tick_backwards": self.stream.backwards}

    # -- damping --------------------------------------------------------------------------------------
    def damp_into(self, state: RobotState | None, out: JointCommand) -> None:
        """In place: kp 0, kd per motor; q (irrelevant at kp 0) is the measured pose, made finite and
        inside the soft limits, so a damping command never trips the joint-limit clamp."""
        q = state.q if state is not None else np.zeros(self.cfg.n)
        out.set_damping(q, self._kd, self._soft_lo, self._soft_hi)

    def damping(self, state: RobotState | None) -> JointCommand:
        """A new damping command (the stop path; the tick uses damp_into)."""
        out = JointCommand.zero_torque(self.cfg.n)
        self.damp_into(state, out)
        return out

    # -- the two questions ----------------------------------------------------------------------------
    def check_timing(self, fresh: bool, late: bool) -> Verdict | None:
        """The watchdog: call once per tick with whether a fresh state arrived and the tick was late."""
        return self.watchdog.update(fresh, late)

    def check_state(self, state: RobotState, found: tuple[Verdict, ...] = (), fresh: bool = True) -> Decision:
        """The state's verdicts (after ``found``: the watchdog's and the bridge's own checks', when they
        fired) and the mode to force. fresh: the state just arrived (False: the last one, repeated on a
        tick without a new state)."""
        stream = self.stream.check(state) if fresh else None
        if not found and stream is None and self._estop is None and self._quick_state.ok(state):
            return CLEAR
        out = list(found)
        if stream is not None:
            out.append(stream)
        if self._estop is not None:
            out.append(Verdict(Level.ESTOP, "estop", f"e-stop latched: {self._estop}"))
        for v in (self.sanity.check(state), self.fall.check(state)):
            if v is not None:
                out.append(v)
        return decide(tuple(out))

    def fault(self, state: RobotState, cmd: JointCommand, error: BaseException, source: str = "controller"
              ) -> Decision:
        """A controller (or a safety check itself: ``source="safety"``) raised: ``cmd`` becomes damping (in
        place) and the machine must damp. Code ``<source>_exception``."""
        self.damp_into(state, cmd)
        msg = f"{type(error).__name__}: {error}"
        v = Verdict(Level.DAMP, f"{source}_exception", msg)
        return Decision((v,), Mode.DAMP, f"{source} exception: {msg}")

    def filter(self, state: RobotState, cmd: JointCommand, mode: Mode = Mode.RUN) -> Decision:
        """Make ``cmd`` (in place) a command that may be sent; say what was changed and what to force."""
        repeated = self._repeat.repeat(state, cmd)
        if repeated is not None:  # last tick's command again, judged then; its torque passes now
            if not self.model_rules:
                return repeated
            verdicts = list(repeated.verdicts)
        else:
            self._repeat.start(cmd)
            judged = self._command_rules(state, cmd)
            if isinstance(judged, Decision):  # not a command at all: damped
                return judged
            verdicts = judged
        n_rules = len(verdicts)
        for rule in self.model_rules:
            v = rule.check(state, cmd, mode)
            if v is not None:
                verdicts.append(v)
                if v.level >= Level.DAMP:
                    self.damp_into(state, cmd)
                    self._torque.apply(state, cmd)
                    self._rate.sent(cmd)
                    return decide(tuple(verdicts))
        if len(verdicts) == n_rules:  # the model rules left cmd as the command rules made it
            if repeated is not None:
                return repeated
            self._rate.sent(cmd)
            self._repeat.remember(cmd, verdicts)
            return decide(tuple(verdicts)) if verdicts else CLEAR
        # a model rule flagged, and may have moved cmd (the OSQP filter does): remember what goes out, and
        # judge the next tick in full
        self._rate.sent(cmd)
        return decide(tuple(verdicts))

    def _command_rules(self, state: RobotState, cmd: JointCommand) -> list[Verdict] | Decision:
        """The four command rules on ``cmd`` in place (the quick check first): their verdicts, or the
        Decision that damped a command that is no command (NaN, a negative gain)."""
        if self._quick_cmd.ok(state, cmd):
            return []
        bad = None
        if self._quick_cmd.compared:  # it found the command finite with gains >= 0: only a limit failed
            pass
        elif not cmd.is_finite():
            bad = Verdict(Level.DAMP, "nan_command", "controller produced NaN or inf")
        elif min_of(cmd.kp) < 0.0 or min_of(cmd.kd) < 0.0:
            bad = Verdict(Level.DAMP, "negative_gain", "controller produced a negative kp or kd")
        if bad is not None:
            self.damp_into(state, cmd)
            extra = self._torque.apply(state, cmd)
            self._rate.sent(cmd)
            return decide((bad,) if extra is None else (bad, extra))
        verdicts = []
        for rule, use in zip(self._rules, self._quick_cmd.rules_needed()):
            if use:
                v = rule.apply(state, cmd)
                if v is not None:
                    verdicts.append(v)
        return verdicts
