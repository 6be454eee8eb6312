"""``gvhc replay --mode sim``: MuJoCo driven open-loop by the logged commands, against the logged joints.

The simulated G1 is built as the run built it (physics step, PD model, scene from the run options) and
put in the logged start state: joint positions and velocities of the first tick, the pelvis pose and
velocity from the simulator's ground truth when the log has it, else the IMU orientation and rate with
the feet on the floor. Then each logged command is applied for as long as it was in force (until the
next logged tick's time), exactly as the bridge applies one, and the simulated joints are compared with
the logged ones at every tick.

A log from this simulator replays to (near) zero difference: the check that replay and run agree. A log
from the robot shows how far simulation and hardware part, per joint and over time: the sim-to-real gap.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from gvhc.runtime.errors import LogFormatError
from gvhc.runtime.log_reader import LogData
from gvhc.runtime.records import JointCommand
from gvhc.replay.run_meta import RunMeta

HORIZONS_S = (0.1, 0.5, 1.0, 2.0, 5.0, 10.0)  # error reported this long after the start
DIVERGED_RAD = 0.1  # "diverged": some joint is this far from the log


@dataclass(frozen=True)
class JointError:
    joint: str
    rms_rad: float
    max_rad: float
    t_max_s: float  # since the start
    at_horizon_rad: dict[str, float]  # "1.0" -> |error| at that many seconds (when the log lasts that long)


@dataclass
class SimCheck:
    ticks: int
    duration_s: float
    start_from: str  # "ground truth" or "IMU + feet on the floor"
    pd_model: str
    physics_dt: float
    joints: list[JointError]
    max_rad: float
    rms_rad: float  # over all joints and ticks
    diverged_at_s: float | None  # first time some joint was DIVERGED_RAD away (None: never)
    base_pos_max_m: float | None  # pelvis position error, when the log has ground truth
    replay_s: float
    # error over time, for plots and --json: t [s] since the start and |q_sim - q_log| (S, n_motor) [rad]
    t_s: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    abs_err_rad: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))

    def to_dict(self, every_s: float = 0.1) -> dict:
        """JSON-able; the error time series decimated to one sample every ``every_s`` seconds."""
        step = max(1, int(round(every_s / (self.duration_s / max(self.ticks - 1, 1))))) if self.ticks > 1 else 1
        return {
            "ticks": self.ticks, "duration_s": self.duration_s, "start_from": self.start_from,
            "pd_model": self.pd_model, "physics_dt": self.physics_dt, "max_rad": self.max_rad,
            "rms_rad": self.rms_rad, "diverged_at_s": self.diverged_at_s, "diverged_threshold_rad": DIVERGED_RAD,
            "base_pos_max_m": self.base_pos_max_m, "replay_s": self.replay_s,
            "joints": [j.__dict__ for j in self.joints],
            "error_over_time": {"t_s": self.t_s[::step].tolist(),
                                "abs_err_rad": self.abs_err_rad[::step].tolist()},
        }  # fmt: skip

    def format(self, top: int = 8) -> str:
        div = "never" if self.diverged_at_s is None else f"{self.diverged_at_s:.3f} s"
        lines = [
            f"sim replay: {self.ticks} ticks ({self.duration_s:.2f} s) open-loop in MuJoCo ({self.pd_model} PD, "
            f"dt {self.physics_dt:g} s) from the logged start state ({self.start_from}); "
            f"{self.ticks / max(self.replay_s, 1e-9):.0f} ticks/s",
            f"  joint position error: max {self.max_rad:.3g} rad, RMS {self.rms_rad:.3g} rad; some joint "
            f"{DIVERGED_RAD} rad off: {div}",
        ]
        if self.base_pos_max_m is not None:
            lines.append(f"  pelvis position error: max {self.base_pos_max_m:.3g} m")
        hz = [h for h in HORIZONS_S if str(h) in (self.joints[0].at_horizon_rad if self.joints else {})]
        head = f"  {'joint':<28} {'RMS':>9} {'max':>9} {'at [s]':>7}" + "".join(f" {f'@{h:g}s':>9}" for h in hz)
        lines.append(head)
        for j in sorted(self.joints, key=lambda j: -j.max_rad)[:top]:
            lines.append(f"  {j.joint:<28} {j.rms_rad:9.3g} {j.max_rad:9.3g} {j.t_max_s:7.2f}"
                         + "".join(f" {j.at_horizon_rad[str(h)]:9.3g}" for h in hz))
        if len(self.joints) > top:
            lines.append(f"  ({len(self.joints) - top} more joints; --json has them all)")
        return "\n".join(lines)


def _sim_options(meta: RunMeta):
    from gvhc.robot.mujoco_model import SimOptions

    o = meta.options
    kw = {}
    scene = o.get("scene")
    if scene:
        if not Path(scene).is_file():
            raise LogFormatError(f"{meta.log_path}: the run's scene file {scene} is not on this machine")
        kw["scene"] = Path(scene)
    return SimOptions(dt=float(o.get("physics_dt", 0.002)), pd_model=o.get("pd_model", "explicit"), **kw)


def _set_start_state(bridge, log: LogData) -> str:
    """Put the simulator in the state of the log's first tick; returns where the pelvis pose came from."""
    from gvhc.robot.mujoco_model import standing_height

    d, m, idx = bridge.data, bridge.model, bridge.idx
    act = idx.active
    s = log.state
    q0, dq0 = s["q"][0], s["dq"][0]
    mujoco.mj_resetData(m, d)
    d.qpos[idx.qpos_adr[act]] = q0[act]
    d.qvel[idx.dof_adr[act]] = dq0[act]
    gt = log.ground_truth
    if len(gt["tick"]) and gt["tick"][0] == s["tick"][0]:
        d.qpos[0:3] = gt["pos_w"][0]
        d.qpos[3:7] = gt["quat_wxyz"][0]
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, d.qpos[3:7])
        d.qvel[0:3] = R.reshape(3, 3) @ gt["lin_vel_b"][0]  # free joint: world-frame linear velocity
        source = "ground truth"
    else:
        height = float(s["base_height_m"][0])
        if not math.isfinite(height):
            height = standing_height(m, idx, q0, bridge.cfg.foot_bodies)
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, bridge.cfg.imu_site)
        q_base_imu = m.site_quat[site].copy()
        q_imu_base = np.empty(4)
        mujoco.mju_negQuat(q_imu_base, q_base_imu)
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, s["quat_wxyz"][0], q_imu_base)  # world <- imu <- base
        d.qpos[0:3] = [0.0, 0.0, height]
        d.qpos[3:7] = quat / np.linalg.norm(quat)
        source = "IMU + feet on the floor"
    R_base_imu = np.empty(9)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, bridge.cfg.imu_site)
    mujoco.mju_quat2Mat(R_base_imu, m.site_quat[site])
    d.qvel[3:6] = R_base_imu.reshape(3, 3) @ s["gyro"][0]  # free joint: body-frame angular velocity
    mujoco.mj_forward(m, d)
    return source


def check_sim(log: LogData, meta: RunMeta) -> SimCheck:
    """Open-loop replay of the logged commands; see the module doc."""
    from gvhc.bridges.mujoco_bridge import MujocoBridge

    robot = meta.require_robot("--mode sim")
    s, c = log.state, log.command
    n_ticks = min(len(s["tick"]), len(c["tick"]))
    if n_ticks == 0:
        raise LogFormatError(f"{meta.log_path}: no ticks to replay")
    if not np.array_equal(s["tick"][:n_ticks], c["tick"][:n_ticks]):
        raise LogFormatError(f"{meta.log_path}: /state and /command ticks do not pair up")
    opts = _sim_options(meta)
    bridge = MujocoBridge(robot, opts, lockstep=True)
    start_from = _set_start_state(bridge, log)
    dt = float(bridge.model.opt.timestep)
    t_rel = s["t"][:n_ticks] - s["t"][0]
    # physics steps done before each tick, the bridge's own rounding (half a step of tolerance)
    steps_before = np.ceil(t_rel / dt - 0.5).astype(np.int64)
    q_sim = np.empty((n_ticks, robot.n))
    base_sim = np.empty((n_ticks, 3))
    cq, cdq, ctau, ckp, ckd = (c[k] for k in ("q", "dq", "tau", "kp", "kd"))
    done = 0
    t0 = time.perf_counter()
    for k in range(n_ticks):
        while done < steps_before[k]:
            bridge.step()
            done += 1
        q_sim[k] = bridge.read().q
        base_sim[k] = bridge.data.qpos[0:3]
        bridge.write(JointCommand(cq[k], cdq[k], ctau[k], ckp[k], ckd[k]))
    replay_s = time.perf_counter() - t0
    bridge.close()
    err = np.abs(q_sim - s["q"][:n_ticks])
    err[:, ~bridge.idx.active] = 0.0  # locked joints are not simulated
    return _summarise(err, t_rel, robot.joint_names, log, base_sim, start_from, opts, replay_s)


def _summarise(err: np.ndarray, t_rel: np.ndarray, names: tuple[str, ...], log: LogData, base_sim: np.ndarray,
               start_from: str, opts, replay_s: float) -> SimCheck:
    n_ticks = len(t_rel)
    duration = float(t_rel[-1]) if n_ticks else 0.0
    joints = []
    for j, name in enumerate(names):
        e = err[:, j]
        at = {str(h): float(e[np.searchsorted(t_rel, h)]) for h in HORIZONS_S if h <= duration}
        k = int(np.argmax(e))
        joints.append(JointError(name, float(np.sqrt(np.mean(e * e))), float(e[k]), float(t_rel[k]), at))
    worst = err.max(axis=1)
    over = np.flatnonzero(worst > DIVERGED_RAD)
    gt = log.ground_truth
    base_err = None
    if len(gt["tick"]) >= n_ticks and np.array_equal(gt["tick"][:n_ticks], log.state["tick"][:n_ticks]):
        base_err = float(np.max(np.linalg.norm(base_sim - gt["pos_w"][:n_ticks], axis=1)))
    return SimCheck(
        ticks=n_ticks, duration_s=duration, start_from=start_from, pd_model=opts.pd_model, physics_dt=opts.dt,
        joints=joints, max_rad=float(err.max()), rms_rad=float(np.sqrt(np.mean(err * err))),
        diverged_at_s=float(t_rel[over[0]]) if len(over) else None, base_pos_max_m=base_err, replay_s=replay_s,
        t_s=t_rel, abs_err_rad=err,
    )
