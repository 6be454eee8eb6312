"""Build the simulated G1 from the robot's one MJCF: actuators, armature, floor and IMU added via MjSpec.

The MJCF shipped with the robot has no actuators. Each unlocked joint gets one actuator with gain 1 and an
affine bias, which serves both PD models:
- explicit: bias 0, ``ctrl`` = the PD torque computed from the state at every physics step (legged_gym).
- implicit: bias ``[0, -kp, -kd]`` set from each command, ``ctrl = kp q* + kd dq* + tau``, force clipped
  by ``forcerange``; with the ``implicitfast`` integrator the damping is integrated implicitly (Isaac Lab).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np

from gvhc.robot.assets import mjcf_path
from gvhc.runtime.errors import ConfigError
from gvhc.robot.config import RobotConfig

PdModel = Literal["explicit", "implicit"]
IMU_QUAT, IMU_GYRO, IMU_ACC = "gvhc_imu_quat", "gvhc_imu_gyro", "gvhc_imu_acc"


@dataclass(frozen=True, slots=True)
class SimOptions:
    """Physics settings of one simulated run. dt [s]; friction: sliding coefficient of the floor."""

    dt: float = 0.002
    pd_model: PdModel = "explicit"
    floor: bool = True
    floor_friction: float = 1.0
    armature_scale: float = 1.0
    # Visual meshes are only for rendering: without them the model compiles in ~1 ms instead of ~1 s and
    # the process stays ~400 MB smaller. They have no mass and no contacts, so physics is the same.
    visual: bool = False
    # a scene file (robot/scene_file.py): terrain added to the floor, and where the G1 starts
    scene: Path | None = None

    def __post_init__(self) -> None:
        if not 0 < self.dt <= 0.02:
            raise ConfigError(f"physics dt {self.dt} s: expected 0 < dt <= 0.02")
        if self.pd_model not in ("explicit", "implicit"):
            raise ConfigError(f"pd_model {self.pd_model!r}: expected 'explicit' or 'implicit'")


@dataclass(frozen=True, slots=True)
class MotorIndex:
    """Where each motor slot lives in the compiled model; -1 for locked (absent) joints.

    qpos_adr, dof_adr, act_id: (n,) int arrays in motor order; ``active``: (n,) bool.
    """

    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    act_id: np.ndarray
    active: np.ndarray
    base_body: int
    imu_quat_adr: int
    imu_gyro_adr: int
    imu_acc_adr: int


def build_spec(cfg: RobotConfig, opts: SimOptions) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(mjcf_path(cfg.mjcf)))
    spec.option.timestep = opts.dt
    spec.compiler.discardvisual = not opts.visual
    if opts.pd_model == "implicit":
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for jc in cfg.joints:
        js = spec.joint(jc.name)
        if js is None:
            raise ConfigError(f"{cfg.source}: joint {jc.name!r} is not in the MJCF {cfg.mjcf.mjcf}")
        if jc.name in cfg.locked_joints:
            spec.delete(js)
            continue
        js.armature = jc.armature * opts.armature_scale
        js.frictionloss = jc.coulomb_friction
        js.damping = [jc.viscous_friction, 0.0, 0.0]  # (linear, and two higher-order terms MuJoCo 4 adds)
        act = spec.add_actuator()
        act.name = f"motor_{jc.name}"
        act.target = jc.name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.gainprm[0] = 1.0
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-jc.effort_limit, jc.effort_limit]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    site = spec.site(cfg.imu_site)
    if site is None:
        raise ConfigError(f"{cfg.source}: imu_site {cfg.imu_site!r} is not a site in the MJCF")
    for name, stype in (
        (IMU_QUAT, mujoco.mjtSensor.mjSENS_FRAMEQUAT),
        (IMU_GYRO, mujoco.mjtSensor.mjSENS_GYRO),
        (IMU_ACC, mujoco.mjtSensor.mjSENS_ACCELEROMETER),
    ):
        s = spec.add_sensor()
        s.name = name
        s.type = stype
        s.objtype = mujoco.mjtObj.mjOBJ_SITE
        s.objname = cfg.imu_site
    if opts.floor:
        floor = spec.worldbody.add_geom()
        floor.name = "floor"
        floor.type = mujoco.mjtGeom.mjGEOM_PLANE
        floor.size = [0, 0, 0.05]
        floor.friction = [opts.floor_friction, 0.005, 0.0001]
        floor.rgba = [0.35, 0.4, 0.45, 1]
        floor.priority = 1  # MuJoCo takes the higher-priority geom's friction: the floor's decides
    if opts.scene is not None:
        from gvhc.robot.scene_file import attach_terrain, load_scene

        attach_terrain(spec, load_scene(opts.scene))
    light = spec.worldbody.add_light()
    light.pos = [0, 0, 3]
    light.dir = [0, 0, -1]
    light.castshadow = False
    return spec


def build_model(cfg: RobotConfig, opts: SimOptions) -> tuple[mujoco.MjModel, MotorIndex]:
    model = build_spec(cfg, opts).compile()
    n = cfg.n
    qpos_adr = np.full(n, -1, dtype=np.int64)
    dof_adr = np.full(n, -1, dtype=np.int64)
    act_id = np.full(n, -1, dtype=np.int64)
    for i, jc in enumerate(cfg.joints):
        if jc.name in cfg.locked_joints:
            continue
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, jc.name)
        qpos_adr[i] = model.jnt_qposadr[jid]
        dof_adr[i] = model.jnt_dofadr[jid]
        act_id[i] = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"motor_{jc.name}")

    def sensor_adr(name: str) -> int:
        return int(model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)])

    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, cfg.base_body)
    if base < 0:
        raise ConfigError(f"{cfg.source}: base_body {cfg.base_body!r} is not a body in the MJCF")
    idx = MotorIndex(qpos_adr, dof_adr, act_id, act_id >= 0, int(base),
                     sensor_adr(IMU_QUAT), sensor_adr(IMU_GYRO), sensor_adr(IMU_ACC))
    return model, idx


def standing_height(model: mujoco.MjModel, idx: MotorIndex, q_motor: np.ndarray, foot_bodies: list[str]) -> float:
    """Pelvis height [m] that puts the lowest foot collision geom 1 mm above z = 0 for joint pose q_motor."""
    data = mujoco.MjData(model)
    data.qpos[:] = 0
    data.qpos[3] = 1.0
    act = idx.active
    data.qpos[idx.qpos_adr[act]] = q_motor[act]
    mujoco.mj_kinematics(model, data)
    feet = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in foot_bodies}
    lows = [data.geom_xpos[g, 2] - model.geom_size[g, 0] for g in range(model.ngeom)
            if model.geom_bodyid[g] in feet and model.geom_contype[g]]
    return float(-min(lows) + 0.001)
