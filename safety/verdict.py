"""Typed safety verdicts: every decision says how severe, why, which joints, and by how much."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum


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
