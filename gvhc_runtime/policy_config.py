"""Typed policy configuration: everything the runtime needs to run an ONNX policy it did not train.

Read from a YAML file, or from the ONNX file's own metadata (key ``gvhc_policy_config``, JSON of the
same document). The policy names its joints; they are mapped to motor slots by name, once, at load.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from gvhc.runtime.errors import ConfigError
from gvhc.runtime.config_files import format_validation_error, load_mapping
from gvhc.runtime.holosoma_inference_config import SOURCE_SUFFIX as INFERENCE_SOURCE_SUFFIX
from gvhc.runtime.holosoma_inference_config import inference_policy_config, is_inference_config, onnx_metadata
from gvhc.runtime.unitree_rl_lab_deploy import SOURCE_SUFFIX as DEPLOY_SOURCE_SUFFIX
from gvhc.runtime.unitree_rl_lab_deploy import deploy_policy_config, is_deploy_yaml

METADATA_KEY = "gvhc_policy_config"

ObsTermName = Literal[
    "base_ang_vel",  # IMU gyro, body frame [rad/s] (3)
    "projected_gravity",  # gravity unit vector in the pelvis frame (3)
    "velocity_command",  # (vx, vy, wz) command [m/s, m/s, rad/s] (3)
    "velocity_command_lin",  # (vx, vy) of the command [m/s] (2)
    "velocity_command_yaw",  # wz of the command [rad/s] (1)
    "joint_pos_rel",  # q - default for the policy's joints [rad] (n_policy)
    "joint_vel",  # dq for the policy's joints [rad/s] (n_policy)
    "last_action",  # previous raw policy output (n_action)
    "gait_phase",  # (sin, cos) of 2 pi (t mod period) / period (2)
    "foot_phase_sin",  # sin of the two feet's gait clocks (left, right), half a period apart; both held at
                       # pi while the command is still, restarted at (0, pi) when it moves (holosoma's) (2)
    "foot_phase_cos",  # cos of the same clocks (2)
    "motion_joint_pos",  # the reference's joint positions at this step's frame, absolute [rad] (n_policy)
    "motion_joint_vel",  # the reference's joint velocities at this step's frame [rad/s] (n_policy)
    "motion_anchor_ori_b",  # reference anchor orientation in the robot anchor's frame, R[:, :2] row-major (6)
    "base_lin_vel",  # IMU linear velocity, IMU frame [m/s] (3): privileged, a simulator's ground truth only
]

MOTION_TERMS = ("motion_joint_pos", "motion_joint_vel", "motion_anchor_ori_b")
VELOCITY_TERMS = ("velocity_command", "velocity_command_lin", "velocity_command_yaw")  # what --follow steers
PHASE_TERMS = ("gait_phase", "foot_phase_sin", "foot_phase_cos")  # a clock of a period [s]
PRIVILEGED_TERMS = ("base_lin_vel",)  # a G1 cannot measure them: simulation with --sim-privileged only


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ObsTerm(_Strict):
    """One observation term. Processing order (Isaac Lab's): compute, clip, scale, then history.

    history_start: what a fresh history holds before it has ``history`` values: its first value repeated
    (Isaac Lab's circular buffer) or zeros (holosoma's)."""

    name: ObsTermName
    scale: float | list[float] = 1.0
    clip: Annotated[float, Field(gt=0)] | tuple[float, float] | None = None  # +-c, or [lo, hi]
    history: Annotated[int, Field(ge=1)] = 1
    period: Annotated[float, Field(gt=0)] | None = None  # the phase terms only [s]
    history_start: Literal["first", "zeros"] = "first"

    @property
    def bounds(self) -> tuple[float, float] | None:
        """(lo, hi) the term is clipped to, or None."""
        if self.clip is None:
            return None
        return (-self.clip, self.clip) if isinstance(self.clip, (int, float)) else (self.clip[0], self.clip[1])

    @model_validator(mode="after")
    def _period(self) -> ObsTerm:
        if isinstance(self.clip, tuple) and not self.clip[0] < self.clip[1]:
            raise ValueError(f"{self.name}: clip [lo, hi] = {list(self.clip)} needs lo < hi")
        if self.name in PHASE_TERMS and self.period is None:
            raise ValueError(f"{self.name} needs a period [s]")
        if self.name not in PHASE_TERMS and self.period is not None:
            raise ValueError(f"{self.name}: period applies to {', '.join(PHASE_TERMS)} only")
        return self


class ActionConfig(_Strict):
    """target q = offset + scale * clip(action); offset defaults to the policy's default pose.

    clip: +-c for every joint, or one [lo, hi] per joint (Isaac Lab's per-joint clip)."""

    scale: float | list[float] = 1.0
    clip: Annotated[float, Field(gt=0)] | list[tuple[float, float]] | None = None
    offset: list[float] | None = None


class RecurrentTensor(_Strict):
    """A state tensor the policy returns and expects back on the next call (zeros at start)."""

    input: str
    output: str
    shape: list[Annotated[int, Field(ge=1)]]


class OnnxIO(_Strict):
    obs_input: str = "obs"
    action_output: str = "actions"
    recurrent: list[RecurrentTensor] = []


class HoldConfig(_Strict):
    """Motors the policy does not drive: PD-held at q with kp, kd (one entry per joint name)."""

    joint_names: list[str]
    q: list[float]
    kp: list[float]
    kd: list[float]

    @model_validator(mode="after")
    def _lengths(self) -> HoldConfig:
        n = len(self.joint_names)
        for key in ("q", "kp", "kd"):
            if len(getattr(self, key)) != n:
                raise ValueError(f"{key}: expected {n} values (one per hold joint), got {len(getattr(self, key))}")
        return self


class CommandConfig(_Strict):
    """Velocity command range (vx, vy, wz): [min, max] per axis (min defaults to -max); stick input is
    scaled by max; max_rate [unit/s]: how fast the command the policy sees may change."""

    max: list[float] = [1.0, 0.5, 1.0]
    min: list[float] | None = None
    default: list[float] = [0.0, 0.0, 0.0]
    max_rate: list[float] = [4.0, 4.0, 8.0]

    @property
    def lo(self) -> list[float]:
        return list(self.min) if self.min is not None else [-m for m in self.max]


class SmoothingConfig(_Strict):
    """Ruckig jerk-limited smoothing of the policy's position targets between policy updates."""

    enabled: bool = False
    max_velocity: Annotated[float, Field(gt=0)] = 30.0  # [rad/s]
    max_acceleration: Annotated[float, Field(gt=0)] = 3000.0  # [rad/s^2]
    max_jerk: Annotated[float, Field(gt=0)] = 1.0e6  # [rad/s^3]


class MotionConfig(_Strict):
    """A motion-tracking policy (mjlab/BeyondMimic ONNX convention): the reference motion lives in the ONNX
    graph, read out by feeding a frame index ``time_step_input`` (1, 1) float32; the outputs give the
    reference at frame clamp(time_step, 0, n_frames - 1): joints (1, n_policy) in the policy's joint order,
    body orientations (1, B, 4) wxyz in world. The runtime reads the whole table once at load."""

    time_step_input: str = "time_step"
    joint_pos_output: str = "joint_pos"
    joint_vel_output: str = "joint_vel"
    body_quat_output: str = "body_quat_w"
    anchor_body: str  # the body motion_anchor_ori_b compares (the robot's base body: the IMU measures it)
    anchor_body_index: Annotated[int, Field(ge=0)]  # its index among the B bodies of body_quat_output
    n_frames: Annotated[int, Field(ge=1)]  # frames in the reference (T)


class PolicyConfig(_Strict):
    name: str
    joint_names: list[str]  # the policy's action/observation joint order, mapped to motors by name
    default_joint_pos: list[float]
    kp: list[float]
    kd: list[float]
    policy_dt: Annotated[float, Field(gt=0)] = 0.02  # [s]; must be a multiple of the runtime tick
    observations: list[ObsTerm]
    action: ActionConfig = ActionConfig()
    onnx: OnnxIO = OnnxIO()
    hold: HoldConfig | None = None
    command: CommandConfig = CommandConfig()
    smoothing: SmoothingConfig = SmoothingConfig()
    motion: MotionConfig | None = None  # set for a motion-tracking policy
    source: str | None = Field(default=None, exclude=True)

    @model_validator(mode="after")
    def _lengths(self) -> PolicyConfig:
        n = len(self.joint_names)
        for key in ("default_joint_pos", "kp", "kd"):
            if len(getattr(self, key)) != n:
                raise ValueError(f"{key}: expected {n} values (one per joint in joint_names), got {len(getattr(self, key))}")
        if isinstance(self.action.scale, list) and len(self.action.scale) != n:
            raise ValueError(f"action.scale: expected 1 or {n} values, got {len(self.action.scale)}")
        if self.action.offset is not None and len(self.action.offset) != n:
            raise ValueError(f"action.offset: expected {n} values (one per joint), got {len(self.action.offset)}")
        if isinstance(self.action.clip, list):
            if len(self.action.clip) != n:
                raise ValueError(f"action.clip: expected one [lo, hi] per joint ({n}), got {len(self.action.clip)}")
            bad = [self.joint_names[i] for i, (lo, hi) in enumerate(self.action.clip) if not lo < hi]
            if bad:
                raise ValueError(f"action.clip: lo >= hi for {bad}")
        if len(set(self.joint_names)) != n:
            raise ValueError("joint_names: duplicate names")
        if self.hold and set(self.hold.joint_names) & set(self.joint_names):
            raise ValueError("hold.joint_names: a joint cannot be both driven and held")
        if len(self.command.max) != 3 or len(self.command.default) != 3 or len(self.command.max_rate) != 3 \
                or (self.command.min is not None and len(self.command.min) != 3):
            raise ValueError("command.max, .min, .default and .max_rate: expected 3 values (vx, vy, wz)")
        if any(lo > hi for lo, hi in zip(self.command.lo, self.command.max)) or min(self.command.max_rate) <= 0:
            raise ValueError(f"command: min {self.command.lo} above max {self.command.max}, or max_rate <= 0")
        feet = {t.period for t in self.observations if t.name in ("foot_phase_sin", "foot_phase_cos")}
        if len(feet) > 1:
            raise ValueError(f"foot_phase_sin and foot_phase_cos read one clock: periods {sorted(feet)} differ")
        for t in self.observations:
            if t.name in MOTION_TERMS and self.motion is None:
                raise ValueError(f"observation {t.name}: needs a reference motion (set motion: in the config)")
        if self.motion is not None and self.onnx.recurrent:
            raise ValueError("motion: a motion-tracking policy must be feed-forward (onnx.recurrent must be empty)")
        return self

    @property
    def n_action(self) -> int:
        return len(self.joint_names)

    def to_json(self) -> str:
        return json.dumps(self.model_dump(mode="json"), separators=(",", ":"))


def policy_config_from_data(data: dict, where: str) -> PolicyConfig:
    """Validate config data (from a YAML, a metadata entry, a foreign format's reader); ``where`` names it."""
    try:
        cfg = PolicyConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(where, e)) from None
    return cfg.model_copy(update={"source": where})


def load_policy_config(path: str | Path, sdk_joint_names: list[str] | None = None,
                       onnx_path: str | Path | None = None) -> PolicyConfig:
    """The project's policy YAML, unitree_rl_lab's deploy.yaml (which names joints by the robot's motor slots:
    sdk_joint_names, the robot config's motor order, is then needed) or holosoma_inference's config (its
    InferenceConfig written out; the gains are the ONNX's metadata: onnx_path, the policy it configures)."""
    p = Path(path)
    data = load_mapping(p)
    if is_deploy_yaml(data):
        if sdk_joint_names is None:
            raise ConfigError(f"{p}: a unitree_rl_lab deploy.yaml names joints by motor slot; the robot is needed")
        return policy_config_from_data(deploy_policy_config(p, data, sdk_joint_names), f"{p}{DEPLOY_SOURCE_SUFFIX}")
    if is_inference_config(data):
        if onnx_path is None:
            raise ConfigError(f"{p}: a holosoma_inference config takes the gains from its ONNX's metadata; the "
                              f"ONNX is needed")
        return policy_config_from_data(inference_policy_config(p, data, onnx_path, onnx_metadata(onnx_path)),
                                       f"{p}{INFERENCE_SOURCE_SUFFIX}")
    return policy_config_from_data(data, str(p))


def policy_config_from_metadata(onnx_path: str | Path, metadata: dict[str, str]) -> PolicyConfig:
    if METADATA_KEY not in metadata:
        raise ConfigError(
            f"{onnx_path}: no policy config given, and the ONNX metadata has neither a {METADATA_KEY!r} entry "
            f"nor mjlab's keys (joint_names, joint_stiffness, observation_names, ...) nor holosoma's (dof_names, kp, "
            f"kd, experiment_config); pass --policy-config C.yaml"
        )
    try:
        data = json.loads(metadata[METADATA_KEY])
    except json.JSONDecodeError as e:
        raise ConfigError(f"{onnx_path}: metadata {METADATA_KEY!r} is not valid JSON: {e}") from None
    return policy_config_from_data(data, f"{onnx_path}[metadata {METADATA_KEY}]")
