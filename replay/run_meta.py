"""What a log says about the run that wrote it: robot, timing, simulator settings, policy.

``gvhc run`` stores these as metadata (``gvhc.deploy.wiring``): the robot config and the run options as
JSON, and with a policy its config, observation layout and file (path and SHA-256). Replays and reports
read them through ``RunMeta`` so a missing or damaged entry is one clear error naming the log.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from gvhc.runtime.errors import LogFormatError
from gvhc.runtime.log_reader import LogData
from gvhc.runtime.policy_config import PolicyConfig
from gvhc.runtime.config_files import format_validation_error
from gvhc.robot.config import RobotConfig


@dataclass(frozen=True)
class RunMeta:
    """The run's context; ``options`` is the run options dict as logged ({} if the log has none)."""

    log_path: Path
    robot: RobotConfig | None
    options: dict[str, Any]
    policy_cfg: PolicyConfig | None
    obs_layout: list[tuple[str, int, int]]  # (term, dim, history) in observation order
    policy_file: dict[str, str]  # {"path", "sha256"} when the log recorded them

    @property
    def tick_dt(self) -> float:
        """Tick period [s] from the run options (0.002, the default rate, if the log has none)."""
        return float(self.options.get("tick_dt", 0.002))

    @property
    def bridge(self) -> str:
        return str(self.options.get("bridge", "unknown"))

    def require_robot(self, what: str) -> RobotConfig:
        if self.robot is None:
            raise LogFormatError(f"{self.log_path}: {what} needs the robot config, and the log has no "
                                 "'robot_config' metadata (not written by gvhc run?)")
        return self.robot

    def obs_slice(self, term: str) -> tuple[slice, int] | None:
        """(slice of the newest value of an observation term in the obs vector, its dim), or None."""
        at = 0
        for name, dim, history in self.obs_layout:
            if name == term:
                return slice(at + (history - 1) * dim, at + history * dim), dim
            at += dim * history
        return None


def _json(log: LogData, path: Path, key: str) -> Any:
    text = log.metadata.get(key)
    if text is None:
        return None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise LogFormatError(f"{path}: metadata {key!r} is not valid JSON: {e}") from None


def run_meta(log: LogData, path: str | Path) -> RunMeta:
    """Parse the run's metadata from a read log (``path``: the file, for messages)."""
    path = Path(path)
    robot = None
    raw = _json(log, path, "robot_config")
    if raw is not None:
        try:
            robot = RobotConfig.model_validate(raw)
        except ValidationError as e:
            raise LogFormatError(format_validation_error(f"{path}[metadata robot_config]", e)) from None
    policy_cfg = None
    raw = _json(log, path, "policy_config")
    if raw is not None:
        try:
            policy_cfg = PolicyConfig.model_validate(raw).model_copy(
                update={"source": f"{path}[metadata policy_config]"})
        except ValidationError as e:
            raise LogFormatError(format_validation_error(f"{path}[metadata policy_config]", e)) from None
    layout = [(str(n), int(d), int(h)) for n, d, h in (_json(log, path, "policy_obs_layout") or [])]
    return RunMeta(path, robot, _json(log, path, "run_options") or {}, policy_cfg, layout,
                   _json(log, path, "policy_onnx") or {})


