"""The mode machine PASSIVE -> DAMP -> STAND -> RUN -> DAMP, and scripted operator schedules.

Transitions come from the operator (schedule, remote, keyboard, a topic) or from safety. Safety may
always force DAMP or ESTOP; nothing leaves ESTOP but ``reset_estop``, which lands in DAMP.
"""

from __future__ import annotations

from dataclasses import dataclass

from gvhc.runtime.contracts import Controller
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.records import JointCommand, Mode, RobotState, StepInfo

# which operator requests are honoured from each mode (DAMP and ESTOP are always allowed)
_ALLOWED: dict[Mode, set[Mode]] = {
    Mode.PASSIVE: {Mode.DAMP, Mode.STAND},
    Mode.DAMP: {Mode.STAND, Mode.PASSIVE},
    Mode.STAND: {Mode.RUN},
    Mode.RUN: {Mode.STAND},
    Mode.ESTOP: set(),
}


@dataclass(frozen=True, slots=True)
class Transition:
    t: float
    src: Mode
    dst: Mode
    reason: str


class ModeMachine:
    """Holds one controller per mode and the current mode. ``step`` runs the active controller."""

    def __init__(self, controllers: dict[Mode, Controller], initial: Mode = Mode.PASSIVE) -> None:
        missing = {Mode.PASSIVE, Mode.DAMP, Mode.ESTOP} - set(controllers)
        if missing:
            raise ConfigError(f"mode machine: controllers for {sorted(m.name for m in missing)} are required")
        self._ctl = controllers
        self.mode = initial
        self._pending: tuple[Mode, str] | None = None
        self._entered = False  # the active controller has been reset for this mode
        self.transitions: list[Transition] = []  # appended on every change; the loop logs and drains it

    def request(self, mode: Mode, reason: str) -> bool:
        """Ask for a mode; False (and no change) when it is not allowed from the current one."""
        if mode == self.mode:
            return True
        if mode not in (Mode.DAMP, Mode.ESTOP) and mode not in _ALLOWED[self.mode]:
            return False
        if mode not in self._ctl:
            return False
        if self.mode == Mode.ESTOP:
            return False
        # a safety request (DAMP/ESTOP) outranks an operator request made in the same tick
        if self._pending and self._pending[0] in (Mode.DAMP, Mode.ESTOP) and mode not in (Mode.DAMP, Mode.ESTOP):
            return False
        self._pending = (mode, reason)
        return True

    def force(self, mode: Mode, reason: str) -> None:
        """Safety's path: DAMP or ESTOP, taken this very tick, never refused (ESTOP stays ESTOP)."""
        if mode not in (Mode.DAMP, Mode.ESTOP):
            raise ValueError(f"force() is for DAMP or ESTOP, not {mode.name}")
        if self.mode == Mode.ESTOP or (self.mode == mode and self._pending is None):
            return
        self._pending = (mode, reason)

    def reset_estop(self, reason: str = "operator reset") -> bool:
        if self.mode != Mode.ESTOP:
            return False
        self._pending = None
        self._enter(Mode.DAMP, reason, None)
        return True

    def _enter(self, mode: Mode, reason: str, state: RobotState | None, t: float = float("nan")) -> None:
        self.transitions.append(Transition(t if state is None else state.t, self.mode, mode, reason))
        self.mode = mode
        self._entered = False

    def step(self, state: RobotState, out: JointCommand) -> StepInfo:
        """Take a pending transition, then let the active controller fill ``out``."""
        if self._pending is not None:
            mode, reason = self._pending
            self._pending = None
            if mode != self.mode:
                self._enter(mode, reason, state)
        ctl = self._ctl[self.mode]
        if not self._entered:
            ctl.reset(state)
            self._entered = True
        return ctl.step(state, out)

    def controller(self, mode: Mode) -> Controller | None:
        return self._ctl.get(mode)


def parse_schedule(text: str) -> list[tuple[float, Mode]]:
    """``"stand@0,run@3"`` -> [(0.0, STAND), (3.0, RUN)], sorted by time."""
    out: list[tuple[float, Mode]] = []
    if not text.strip():
        return out
    for item in text.split(","):
        name, sep, at = item.strip().partition("@")
        if not sep:
            raise ConfigError(f"--schedule item {item!r}: expected MODE@SECONDS, e.g. stand@0")
        try:
            mode = Mode[name.strip().upper()]
        except KeyError:
            raise ConfigError(
                f"--schedule item {item!r}: unknown mode {name!r}; valid: {', '.join(m.name.lower() for m in Mode)}"
            ) from None
        try:
            t = float(at)
        except ValueError:
            raise ConfigError(f"--schedule item {item!r}: {at!r} is not a time in seconds") from None
        if t < 0:
            raise ConfigError(f"--schedule item {item!r}: time must be >= 0")
        out.append((t, mode))
    return sorted(out, key=lambda x: x[0])


def check_schedule(schedule: list[tuple[float, Mode]], initial: Mode = Mode.PASSIVE) -> None:
    """Every item must be a transition the mode machine honours from the mode the items before it leave it
    in (DAMP always is; ESTOP is for safety, not for a script): an item that would be ignored is an error."""
    mode = initial
    for at, want in schedule:
        if want == Mode.ESTOP:
            raise ConfigError(f"--schedule estop@{at:g}: ESTOP is safety's latch, not a scheduled mode; use damp")
        if want != mode and want != Mode.DAMP and want not in _ALLOWED[mode]:
            allowed = sorted(m.name.lower() for m in _ALLOWED[mode] | {Mode.DAMP})
            raise ConfigError(f"--schedule {want.name.lower()}@{at:g}: not reachable from {mode.name} (the mode "
                              f"at that time); from {mode.name} the machine goes to {', '.join(allowed)}")
        mode = want


class ScheduledOperator:
    """Issues scripted mode requests when their time comes (time since the run started)."""

    def __init__(self, schedule: list[tuple[float, Mode]]) -> None:
        self._items = list(schedule)
        self._next = 0

    def poll(self, t: float, machine: ModeMachine, state: RobotState | None = None) -> None:
        while self._next < len(self._items) and self._items[self._next][0] <= t + 1e-9:
            at, mode = self._items[self._next]
            machine.request(mode, f"schedule {mode.name.lower()}@{at:g}")
            self._next += 1
