"""Checks of the measured state: is it fit to act on, and is the robot still up?

Each rule is built once from the robot config and returns a Verdict or None; a DAMP verdict makes the
loop force damping. Costs a few microseconds each: they run every tick.
"""

from __future__ import annotations

import math

import numpy as np

from gvhc_runtime.records import RobotState
from gvhc_runtime.robot_config import RobotConfig
from safety.verdict import Level, Verdict


def all_finite(*arrays: np.ndarray) -> bool:
    """True when no element is NaN or inf. A sum propagates both, and costs one pass per array."""
    return math.isfinite(sum(float(a.sum()) for a in arrays))


def tilt_angle(quat_wxyz: np.ndarray) -> float:
    """Angle [rad] between the body z axis and the world vertical (quaternion need not be unit)."""
    w, x, y, z = quat_wxyz.tolist()  # plain floats: numpy scalar arithmetic costs ~10x more here
    n2 = max(w * w + x * x + y * y + z * z, 1e-12)
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y) / n2)))


def joint_names(cfg: RobotConfig, mask: np.ndarray) -> tuple[str, ...]:
    return tuple(cfg.joint_names[i] for i in np.flatnonzero(mask))


class StateSanity:
    """NaN/inf, quaternion norm, joint readings outside limits by more than the hard margin, runaway joint
    velocity, motor fault bits and winding temperature."""

    def __init__(self, cfg: RobotConfig) -> None:
        s = cfg.safety
        self.cfg = cfg
        active = ~cfg.locked_mask
        self._active = active
        self._lo = np.where(active, cfg.q_lower - s.hard_limit_margin_rad, -np.inf)
        self._hi = np.where(active, cfg.q_upper + s.hard_limit_margin_rad, np.inf)
        self._vmax = cfg.velocity_limit * s.velocity_limit_factor
        self._quat_tol = s.quat_norm_tol
        self._tmax = s.max_motor_temp_c

    def check(self, st: RobotState) -> Verdict | None:
        # one pass for NaN/inf and one for the joint limits: this runs every tick
        if not math.isfinite(float(st.q.sum()) + float(st.dq.sum()) + float(st.quat_wxyz.sum())
                             + float(st.gyro.sum()) + float(st.acc.sum())):
            bad = ~np.isfinite(st.q) | ~np.isfinite(st.dq)
            return Verdict(Level.DAMP, "nan_state", "state holds NaN or inf", joint_names(self.cfg, bad))
        w, x, y, z = st.quat_wxyz.tolist()
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if abs(norm - 1.0) > self._quat_tol:
            return Verdict(Level.DAMP, "quat_norm", f"IMU quaternion norm {norm:.3f} is not 1",
                           values={"norm": norm})
        if (st.q < self._lo).any() or (st.q > self._hi).any():
            over = np.maximum(self._lo - st.q, st.q - self._hi)
            m = over > 0.0
            return Verdict(Level.DAMP, "joint_reading", f"measured joint beyond its limit by more than the hard "
                           f"margin, by up to {float(over[m].max()):.3f} rad", joint_names(self.cfg, m),
                           {"max_excess_rad": float(over[m].max())})
        if (np.abs(st.dq) > self._vmax).any():
            fast = np.abs(st.dq) > self._vmax
            return Verdict(Level.DAMP, "joint_velocity", f"joint velocity {float(np.abs(st.dq[fast]).max()):.1f} "
                           f"rad/s beyond the limit", joint_names(self.cfg, fast),
                           {"max_rad_s": float(np.abs(st.dq[fast]).max())})
        if st.motor_fault is not None:
            fault = (st.motor_fault != 0) & self._active
            if fault.any():
                return Verdict(Level.DAMP, "motor_fault", "motor reports fault bits", joint_names(self.cfg, fault),
                               {"bits": float(int(st.motor_fault[fault][0]))})
        if st.motor_temp is not None:
            hot = (st.motor_temp > self._tmax) & self._active
            if hot.any():
                return Verdict(Level.DAMP, "motor_temperature", f"motor at {float(st.motor_temp[hot].max()):.0f} C "
                               f"exceeds {self._tmax:.0f} C", joint_names(self.cfg, hot),
                               {"max_c": float(st.motor_temp[hot].max())})
        return None


class FallDetector:
    """Pelvis tilt, pelvis angular rate, and base height where the bridge knows it."""

    def __init__(self, cfg: RobotConfig) -> None:
        s = cfg.safety
        self._max_tilt = s.max_tilt_rad
        self._max_rate = s.max_base_rate_rad_s
        self._min_height = s.min_base_height_m

    def check(self, st: RobotState) -> Verdict | None:
        tilt = tilt_angle(st.quat_wxyz)
        if tilt > self._max_tilt:
            return Verdict(Level.DAMP, "tilt", f"pelvis tilt {math.degrees(tilt):.1f} deg exceeds "
                           f"{math.degrees(self._max_tilt):.1f} deg", values={"tilt_rad": tilt})
        rate = math.sqrt(float(st.gyro @ st.gyro))
        if rate > self._max_rate:
            return Verdict(Level.DAMP, "base_rate", f"pelvis angular rate {rate:.1f} rad/s exceeds "
                           f"{self._max_rate:.1f} rad/s", values={"rate_rad_s": rate})
        if st.base_height_m is not None and st.base_height_m < self._min_height:
            return Verdict(Level.DAMP, "base_height", f"pelvis height {st.base_height_m:.2f} m below "
                           f"{self._min_height:.2f} m", values={"height_m": float(st.base_height_m)})
        return None


class Watchdog:
    """No fresh state for ``timeout_ticks`` ticks, or ``streak`` consecutive late ticks -> damp."""

    def __init__(self, timeout_ticks: int, streak: int) -> None:
        self.timeout_ticks = timeout_ticks
        self.streak = streak
        self.stale_ticks = 0
        self.late_ticks = 0

    def update(self, fresh: bool, late: bool) -> Verdict | None:
        self.stale_ticks = 0 if fresh else self.stale_ticks + 1
        self.late_ticks = self.late_ticks + 1 if late else 0
        if self.stale_ticks >= self.timeout_ticks:
            return Verdict(Level.DAMP, "stale_state", f"no fresh state for {self.stale_ticks} ticks",
                           values={"ticks": float(self.stale_ticks)})
        if self.late_ticks >= self.streak:
            return Verdict(Level.DAMP, "overrun_streak", f"{self.late_ticks} consecutive ticks overran their period",
                           values={"ticks": float(self.late_ticks)})
        return None
