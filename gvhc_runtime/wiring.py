"""Wires a run together from options: robot config, bridge, controllers, mode machine, safety, log.

The only module of ``gvhc_runtime`` that imports ``bridges``, ``controllers`` and ``safety``; the CLI and
the tests build runs through it, so a run in a test is the run a user gets.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from gvhc_runtime.errors import ConfigError
from gvhc_runtime.loop import Runtime
from gvhc_runtime.onnx_policy import OnnxPolicy
from gvhc_runtime.policy_config import PolicyConfig, load_policy_config
from gvhc_runtime.records import Mode
from gvhc_runtime.robot_config import RobotConfig, load_robot_config


@dataclass(slots=True)
class RunOptions:
    robot: str = "g1_29dof"
    bridge: str = "mujoco"
    policy: Path | None = None
    policy_config: Path | None = None
    command: tuple[float, float, float] = (0.0, 0.0, 0.0)
    duration_s: float = 10.0
    lockstep: bool = True
    tick_dt: float = 0.002
    physics_dt: float = 0.002
    pd_model: str = "explicit"
    initial_pose: str = "default"
    schedule: str = "stand@0,run@2"
    log: Path | None = None
    status: bool = False
    extra: dict = field(default_factory=dict)


def parse_command(items: list[str] | str | None) -> tuple[float, float, float]:
    """``["vx=0.5", "wz=0.2"]`` or ``"vx=0.5,wz=0.2"`` -> (vx, vy, wz)."""
    if not items:
        return (0.0, 0.0, 0.0)
    if isinstance(items, str):
        items = items.split(",")
    out = {"vx": 0.0, "vy": 0.0, "wz": 0.0}
    for it in items:
        for part in it.split(","):
            key, sep, val = part.strip().partition("=")
            if not sep or key not in out:
                raise ConfigError(f"--command {part!r}: expected vx=, vy= or wz= followed by a number")
            try:
                out[key] = float(val)
            except ValueError:
                raise ConfigError(f"--command {part!r}: {val!r} is not a number") from None
    return (out["vx"], out["vy"], out["wz"])


@dataclass(slots=True)
class Run:
    """Everything one run holds; close() releases the bridge and the log."""

    robot: RobotConfig
    runtime: Runtime
    bridge: object
    policy_cfg: PolicyConfig | None
    log: object | None

    def close(self, summary: dict | None = None) -> None:
        try:
            if self.log is not None:
                self.log.close(summary)
        finally:
            self.bridge.close()


def load_policy(robot: RobotConfig, path: Path, config: Path | None) -> OnnxPolicy:
    cfg = load_policy_config(config) if config is not None else None
    policy = OnnxPolicy(path, cfg)
    for name in policy.cfg.joint_names + (policy.cfg.hold.joint_names if policy.cfg.hold else []):
        robot.index_of(name, where=f"policy config {policy.cfg.source}")
    return policy


def build_run(opts: RunOptions) -> Run:
    from bridges.mujoco_bridge import MujocoBridge
    from bridges.mujoco_model import SimOptions
    from controllers.damping import DampingController, PassiveController
    from controllers.modes import ModeMachine, ScheduledOperator, parse_schedule
    from controllers.policy import PolicyController, stand_pose
    from controllers.stand import StandController
    from safety.layer import SafetyLayer
    from safety.model_rules import BalanceRule, SelfCollisionRule
    from safety.pin_model import PinModel

    robot = load_robot_config(opts.robot)
    schedule = parse_schedule(opts.schedule)
    policy = load_policy(robot, opts.policy, opts.policy_config) if opts.policy else None
    if any(m == Mode.RUN for _, m in schedule) and policy is None:
        raise ConfigError("--schedule asks for run but no --policy was given")
    if opts.bridge != "mujoco":
        raise ConfigError(f"--bridge {opts.bridge!r}: valid bridges here: mujoco")
    bridge = MujocoBridge(robot, SimOptions(dt=opts.physics_dt, pd_model=opts.pd_model),  # type: ignore[arg-type]
                          lockstep=opts.lockstep, initial_pose=opts.initial_pose)  # type: ignore[arg-type]
    kp, kd = robot.gain_arrays("stand")
    q_stand = robot.q_default
    controllers: dict = {Mode.PASSIVE: PassiveController(robot.n), Mode.DAMP: DampingController(np.array(robot.damping_kd)),
                         Mode.ESTOP: DampingController(np.array(robot.damping_kd))}
    policy_ctl = None
    if policy is not None:
        policy_ctl = PolicyController(robot, policy, opts.tick_dt, np.array(opts.command, dtype=np.float64))
        q_stand = stand_pose(robot, policy.cfg)
        controllers[Mode.RUN] = policy_ctl
    controllers[Mode.STAND] = StandController(q_stand, kp, kd, robot.stand, opts.tick_dt)
    machine = ModeMachine(controllers)
    log = None
    if opts.log is not None:
        from gvhc_runtime.log_writer import McapLogWriter

        n_obs = policy_ctl.obs_builder.dim if policy_ctl else 0
        n_act = policy.cfg.n_action if policy else 0
        meta = {"robot_config": json.dumps(robot.model_dump(mode="json")),
                "run_options": json.dumps(asdict(opts), default=str)}
        if policy is not None:
            meta["policy_config"] = policy.cfg.to_json()
            meta["policy_obs_layout"] = json.dumps(policy_ctl.obs_builder.layout)
        log = McapLogWriter(opts.log, n_motor=robot.n, n_obs=n_obs, n_action=n_act, metadata=meta)
    pin_model = PinModel(robot)
    rules = [SelfCollisionRule(pin_model, robot.safety.self_collision_clearance_m),
             BalanceRule(pin_model, robot.safety.support_margin_m)]
    runtime = Runtime(bridge, machine, SafetyLayer(robot, rules), tick_dt=opts.tick_dt,
                      operators=[ScheduledOperator(schedule)], policy=policy_ctl, log=log,
                      fall_tilt_rad=robot.safety.max_tilt_rad, status=opts.status)
    return Run(robot, runtime, bridge, policy.cfg if policy else None, log)
