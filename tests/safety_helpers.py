"""The safety layer's filter as a function for tests: the command is corrected in place, so the tests
hand it a copy and keep their inputs to compare against."""

from __future__ import annotations

from gvhc.runtime.records import JointCommand, Mode, RobotState


def filtered(layer, state: RobotState, cmd: JointCommand, mode: Mode = Mode.RUN) -> tuple[JointCommand, list]:
    """(the command that may be sent, the verdicts): layer.filter on a copy of cmd."""
    out = cmd.copy()
    return out, list(layer.filter(state, out, mode).verdicts)
