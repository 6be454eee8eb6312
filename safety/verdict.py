"""Typed safety verdicts: every decision says how severe, why, which joints, and by how much."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

from gvhc.runtime.records import Mode


class Level(IntEnum):
    OK = 0
    CLAMPED = 1  # the command was changed to stay inside a limit
    DAMP = 2  # the command is replaced by damping and the mode machine forced to DAMP
    ESTOP = 3  # latched damping until an explicit reset


@dataclass(frozen=True, slots=True)
class Verdict:
    level: Level
    code: str  # stable reason code, e.g. "nan_state", "tilt", "joint_limit", "torque_limit"
    message: str  # one human sentence with the numbers
    joints: tuple[str, ...] = ()
    values: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"level": self.level.name, "code": self.code, "message": self.message,
                "joints": list(self.joints), "values": self.values}


@dataclass(frozen=True, slots=True)
class Decision:
    """The layer's answer to one question of one tick: what it found, and the mode the machine must take
    now because of it (None: carry on). The loop forces ``force`` and logs ``verdicts``; it never reads
    levels itself."""

    verdicts: tuple[Verdict, ...] = ()
    force: Mode | None = None  # DAMP or ESTOP
    reason: str = ""

    @property
    def level(self) -> int:
        return max((int(v.level) for v in self.verdicts), default=0)


CLEAR = Decision()  # nothing found (immutable, shared)


def decide(verdicts: tuple[Verdict, ...]) -> Decision:
    """verdicts -> Decision: ESTOP if any verdict is ESTOP level, else DAMP if any is DAMP level; the
    reason names the first verdict that decided it."""
    if not verdicts:
        return CLEAR
    force, reason = None, ""
    for v in verdicts:
        if v.level >= Level.ESTOP:
            force, reason = Mode.ESTOP, f"safety: {v.code}"
            break
        if v.level >= Level.DAMP and force is None:
            force, reason = Mode.DAMP, f"safety: {v.code}"
    return Decision(verdicts, force, reason)
