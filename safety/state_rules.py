"""Checks of the measured state: is it fit to act on, and is the robot still up?

Each rule is built once from the robot config and returns a Verdict or None; a DAMP verdict makes the
loop force damping. Costs a few microseconds each: they run every tick.
"""

from __future__ import annotations

import math

import numpy as np

from gvhc.runtime.records import RobotState
from gvhc.robot.config import RobotConfig
from gvhc.runtime.small_arrays import all_true, any_true, max_of
from gvhc.runtime.spatial import tilt_angle
from gvhc.safety.verdict import Level, Verdict


def all_finite(*arrays: np.ndarray) -> bool:
    """True when no element is NaN or inf. A sum propagates both, and costs one pass per array."""
    return math.isfinite(sum(float(a.sum()) for a in arrays))


def joint_names(cfg: RobotConfig, mask: np.ndarray) -> tuple[str, ...]:
    return tuple(cfg.joint_names[i] for i in np.flatnonzero(mask))


class MaskNames:
    """Joint names of a boolean (n,) mask, each distinct mask's tuple built once: a clamp that fires on one
    tick in ten names the same few joints every time (3 us to build, 0.3 us to look up)."""

    LIMIT = 256  # distinct masks kept; past that the cache starts over (a pathological controller)

    def __init__(self, cfg: RobotConfig) -> None:
        self._cfg = cfg
        self._cache: dict[bytes, tuple[str, ...]] = {}

    def __call__(self, mask: np.ndarray) -> tuple[str, ...]:
        key = mask.tobytes()
        names = self._cache.get(key)
        if names is None:
            if len(self._cache) >= self.LIMIT:
                self._cache.clear()
            names = self._cache[key] = joint_names(self._cfg, mask)
        return names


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
            hot = ~(st.motor_temp <= self._tmax) & self._active  # a NaN reading is no reading: damp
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
        if st.base_height_m is not None and not st.base_height_m >= self._min_height:  # NaN too
            return Verdict(Level.DAMP, "base_height", f"pelvis height {st.base_height_m:.2f} m below "
                           f"{self._min_height:.2f} m", values={"height_m": float(st.base_height_m)})
        return None


class QuickStateCheck:
    """One pass over the state that says "nothing to report" for the common tick: every StateSanity and
    FallDetector check at once, in ~8 numpy calls over preallocated scratch instead of ~25. It is
    conservative: when it returns False, the full rules (which name what is wrong) must run; when it
    returns True, they would all have returned None."""

    def __init__(self, cfg: RobotConfig) -> None:
        s = cfg.safety
        n = cfg.n
        active = ~cfg.locked_mask
        lo = cfg.q_lower - s.hard_limit_margin_rad
        hi = cfg.q_upper + s.hard_limit_margin_rad
        # |x - mid| <= half over [q; dq]: NaN compares False, so it also catches non-finite readings; a
        # locked joint gets a huge but finite half so that +-inf there is still caught
        self._mid = np.concatenate([np.where(active, 0.5 * (lo + hi), 0.0), np.zeros(n)])
        half = np.where(active, 0.5 * (hi - lo) * (1.0 - 1e-12), 1e300)
        self._half = np.concatenate([half, cfg.velocity_limit * s.velocity_limit_factor])
        self._x = np.empty(2 * n)
        self._ok = np.empty(2 * n, dtype=bool)
        self._n = n
        self._all_active = bool(active.all())
        self._active = active
        self._quat_tol = s.quat_norm_tol
        self._cos_tilt = math.cos(s.max_tilt_rad)
        self._rate2 = s.max_base_rate_rad_s**2
        self._tmax = s.max_motor_temp_c
        self._min_height = s.min_base_height_m

    def ok(self, st: RobotState) -> bool:
        n, x = self._n, self._x
        if st.qdq is not None:
            np.subtract(st.qdq.reshape(-1), self._mid, out=x)
        else:
            np.subtract(st.q, self._mid[:n], out=x[:n])
            np.copyto(x[n:], st.dq)
        np.abs(x, out=x)
        np.less_equal(x, self._half, out=self._ok)
        if not all_true(self._ok):
            return False
        w, qx, qy, qz = st.quat_wxyz.tolist()
        gx, gy, gz = st.gyro.tolist()
        ax, ay, az = st.acc.tolist()
        n2 = w * w + qx * qx + qy * qy + qz * qz
        if not math.isfinite(n2 + gx + gy + gz + ax + ay + az):
            return False
        if abs(math.sqrt(n2) - 1.0) > self._quat_tol * (1.0 - 1e-9):
            return False
        # tilt = acos(1 - 2 (x^2 + y^2) / |q|^2) <= max  <=>  1 - 2 (x^2 + y^2) / |q|^2 >= cos(max)
        if 1.0 - 2.0 * (qx * qx + qy * qy) / max(n2, 1e-12) < self._cos_tilt + 1e-12:
            return False
        if gx * gx + gy * gy + gz * gz > self._rate2 * (1.0 - 1e-12):
            return False
        if st.base_height_m is not None and not st.base_height_m >= self._min_height:  # NaN too
            return False
        if st.motor_fault is not None:
            f = st.motor_fault if self._all_active else st.motor_fault[self._active]
            if any_true(f):
                return False
        if st.motor_temp is not None:
            t = st.motor_temp if self._all_active else st.motor_temp[self._active]
            if not max_of(t) <= self._tmax:  # NaN temperatures go to the full rule too
                return False
        return True


class StreamCheck:
    """The state stream as a stream: the robot's tick must move on and never go back, ``mode_machine``
    must not change under a running controller, and bad-CRC states must stay rare. Fed fresh states only
    (a repeated last state on a late tick is not the robot repeating itself).

    A uint32 tick wrapping around (99 days at 500 Hz) is moving on, not going back. tick_counts=False: a peer
    whose tick never moves (unitree_mujoco sends 0): the tick is not judged, the rest is."""

    WINDOW = 250  # fresh states in the bad-CRC window: 0.5 s at 500 Hz

    def __init__(self, cfg: RobotConfig, *, tick_counts: bool = True) -> None:
        s = cfg.safety
        self.tick_counts = tick_counts
        self._frozen_max = s.frozen_tick_states
        self._crc_share = s.max_bad_crc_share
        self._tick: int | None = None
        self._same = 0
        self._mm: int | None = None
        self._crc0: int | None = None  # bad_crc counter at the start of the window
        self._n = 0
        self.frozen_states = 0  # counters for the summary
        self.backwards = 0

    def check(self, st: RobotState) -> Verdict | None:
        v = None
        tick = st.tick
        if self._tick is not None and self.tick_counts:
            if tick == self._tick:
                self._same += 1
                self.frozen_states += 1
                if self._same >= self._frozen_max:
                    v = Verdict(Level.DAMP, "frozen_tick", f"the robot's tick stayed {tick} over {self._same + 1} "
                                f"fresh states: its state is not moving on", values={"states": float(self._same + 1)})
            else:
                self._same = 0
                back = (self._tick - tick) % (1 << 32)
                if 0 < back < (1 << 31):  # tick behind the last one (not a wrap-around)
                    self.backwards += 1
                    v = Verdict(Level.DAMP, "tick_backwards", f"the robot's tick went back from {self._tick} to {tick} "
                                f"(a restarted robot or another publisher)", values={"from": float(self._tick),
                                                                                     "to": float(tick)})
        self._tick = tick
        mm = st.mode_machine
        if mm is not None:
            if self._mm is not None and mm != self._mm and v is None:
                v = Verdict(Level.DAMP, "mode_machine_changed", f"mode_machine changed from {self._mm} to {mm} "
                            f"while running", values={"from": float(self._mm), "to": float(mm)})
            self._mm = mm
        if st.bad_crc is not None:
            if self._crc0 is None:
                self._crc0 = st.bad_crc
            self._n += 1
            if self._n >= self.WINDOW:
                bad = st.bad_crc - self._crc0
                share = bad / (bad + self._n)
                self._crc0, self._n = st.bad_crc, 0
                if share > self._crc_share and v is None:
                    v = Verdict(Level.DAMP, "bad_crc_rate", f"{bad} of the last {bad + self.WINDOW} states had a "
                                f"bad CRC ({100 * share:.0f} %)", values={"bad": float(bad), "share": share})
        return v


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
