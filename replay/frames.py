"""One tick of a run as a viewer sees it: what every per-tick channel of the log held on that tick.

The same record comes from a log being replayed (``frame_from_log``) and from a run going on (a row of
the log writer's layout, ``frame_from_row``), so a consumer — the live view, a test's callback — cannot
tell the two apart. Arrays in motor order, SI units, quaternions wxyz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gvhc.runtime.log_reader import LogData
from gvhc.runtime.log_schema import F_BASE, F_HEIGHT, F_POLICY, Layout
from gvhc.runtime.records import Mode


@dataclass(frozen=True, slots=True)
class Frame:
    t: float  # [s], the bridge's clock
    tick: int
    mode: int
    safety_level: int
    q: np.ndarray  # (n_motor,) [rad]
    dq: np.ndarray
    tau_est: np.ndarray  # [N m]
    quat_wxyz: np.ndarray  # (4,) IMU orientation
    gyro: np.ndarray  # (3,) [rad/s]
    acc: np.ndarray  # (3,) [m/s^2]
    base_height_m: float | None
    cmd_q: np.ndarray
    cmd_dq: np.ndarray
    cmd_tau: np.ndarray
    cmd_kp: np.ndarray
    cmd_kd: np.ndarray
    lateness_s: float
    compute_s: float
    overrun: bool
    base_pos_w: np.ndarray | None = None  # (3,) simulator ground truth, when there is one
    base_quat_wxyz: np.ndarray | None = None
    base_lin_vel_b: np.ndarray | None = None
    obs: np.ndarray | None = None  # only on ticks where the policy ran
    action: np.ndarray | None = None

    @property
    def mode_name(self) -> str:
        try:
            return Mode(self.mode).name
        except ValueError:
            return str(self.mode)


def frame_from_log(log: LogData, i: int, policy_row: int | None = None) -> Frame:
    """Tick i of a read log (rows of /state, /command, /timing, /mode pair up by index); ``policy_row``:
    the /policy row of this tick, if the policy ran on it. Ground truth is matched by tick."""
    s, c, tm, md, gt = log.state, log.command, log.timing, log.mode, log.ground_truth
    tick = int(s["tick"][i])
    height = float(s["base_height_m"][i])
    base = (None, None, None)
    if len(gt["tick"]):
        j = i if i < len(gt["tick"]) and gt["tick"][i] == tick else int(np.searchsorted(gt["tick"], tick))
        if j < len(gt["tick"]) and gt["tick"][j] == tick:
            base = (gt["pos_w"][j], gt["quat_wxyz"][j], gt["lin_vel_b"][j])
    obs = action = None
    if policy_row is not None:
        obs, action = log.policy["obs"][policy_row], log.policy["action"][policy_row]
    return Frame(
        t=float(s["t"][i]), tick=tick, mode=int(md["mode"][i]), safety_level=int(md["safety_level"][i]),
        q=s["q"][i], dq=s["dq"][i], tau_est=s["tau_est"][i], quat_wxyz=s["quat_wxyz"][i], gyro=s["gyro"][i],
        acc=s["acc"][i], base_height_m=height if math.isfinite(height) else None,
        cmd_q=c["q"][i], cmd_dq=c["dq"][i], cmd_tau=c["tau"][i], cmd_kp=c["kp"][i], cmd_kd=c["kd"][i],
        lateness_s=float(tm["lateness_s"][i]), compute_s=float(tm["compute_s"][i]),
        overrun=bool(tm["overrun"][i]), base_pos_w=base[0], base_quat_wxyz=base[1], base_lin_vel_b=base[2],
        obs=obs, action=action,
    )  # fmt: skip


def frame_from_row(layout: Layout, row: np.ndarray) -> Frame:
    """A tick row of the log writer's layout (``gvhc.runtime.log_schema.Layout``) as a Frame (copies)."""
    c = layout.cols
    flags = int(row[c["flags"].start]) if math.isfinite(row[c["flags"].start]) else 0

    def col(name: str) -> np.ndarray:
        return row[c[name]].copy()

    def num(name: str) -> float:
        return float(row[c[name].start])

    has_base = bool(flags & F_BASE)
    has_policy = bool(flags & F_POLICY)
    return Frame(
        t=num("t"), tick=int(num("tick")), mode=int(num("mode")), safety_level=int(num("safety_level")),
        q=col("q"), dq=col("dq"), tau_est=col("tau_est"), quat_wxyz=col("quat_wxyz"), gyro=col("gyro"),
        acc=col("acc"), base_height_m=num("base_height_m") if flags & F_HEIGHT else None,
        cmd_q=col("cmd_q"), cmd_dq=col("cmd_dq"), cmd_tau=col("cmd_tau"), cmd_kp=col("cmd_kp"),
        cmd_kd=col("cmd_kd"), lateness_s=num("lateness_s"), compute_s=num("compute_s"),
        overrun=bool(num("overrun")),
        base_pos_w=col("base_pos_w") if has_base else None,
        base_quat_wxyz=col("base_quat_wxyz") if has_base else None,
        base_lin_vel_b=col("base_lin_vel_b") if has_base else None,
        obs=col("obs") if has_policy else None, action=col("action") if has_policy else None,
    )  # fmt: skip
