"""Typed, numpy-backed records exchanged between bridge, controllers, safety and the log.

All joint arrays are in SDK motor order (G1: 29 slots), SI units, angles in radians.
Quaternions are ``wxyz``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from gvhc.runtime.small_arrays import all_finite

REMOTE_BYTES = 40


class Mode(IntEnum):
    """Operating modes of the runtime. Safety can force DAMP from any mode; only a reset leaves ESTOP."""

    PASSIVE = 0  # zero torque
    DAMP = 1  # kp 0, kd > 0
    STAND = 2  # move to the default pose, then hold
    RUN = 3  # the policy (or another task controller) is in charge
    ESTOP = 4  # latched damping


def _zeros(n: int) -> np.ndarray:
    return np.zeros(n, dtype=np.float64)


@dataclass(slots=True)
class RobotState:
    """What the robot (or a simulator) reports once per tick.

    q, dq, tau_est: (n,) joint position [rad], velocity [rad/s], estimated torque [N m], motor order.
    quat_wxyz: (4,) pelvis IMU orientation, world <- body, ``wxyz``.
    gyro: (3,) IMU angular velocity in the body frame [rad/s]; acc: (3,) specific force, body frame [m/s^2].
    remote: the 40 wireless-remote bytes of the G1 LowState (zeros when absent).
    motor_temp: (n,) winding temperature [deg C]; motor_fault: (n,) fault bits (0 = healthy).
    t: seconds on the bridge's clock (sim or wall); tick: the bridge's own counter.
    """

    t: float
    tick: int
    q: np.ndarray
    dq: np.ndarray
    tau_est: np.ndarray
    quat_wxyz: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    remote: bytes = bytes(REMOTE_BYTES)
    motor_temp: np.ndarray | None = None
    motor_fault: np.ndarray | None = None
    base_height_m: float | None = None  # only from a bridge with a height estimate (the G1 has none)
    mode_machine: int | None = None  # the G1's LowState_.mode_machine (None: a bridge without one)
    bad_crc: int | None = None  # states the bridge dropped for a bad CRC so far (None: no CRC on this bridge)
    # (3,) the IMU's linear velocity in its own frame [m/s]: privileged, from a simulator asked for it (None
    # on a robot, which cannot measure it)
    base_lin_vel_b: np.ndarray | None = None
    # (2, n) with rows q, dq when q and dq are views of it (a bridge that packs them), so the safety checks
    # handle both in one numpy call; None otherwise
    qdq: np.ndarray | None = None

    @classmethod
    def packed_zeros(cls, n: int) -> RobotState:
        """A zero state whose q and dq are the rows of one (2, n) array ``qdq``."""
        st = cls.zeros(n)
        qdq = np.zeros((2, n))
        st.q, st.dq, st.qdq = qdq[0], qdq[1], qdq
        return st

    @classmethod
    def zeros(cls, n: int) -> RobotState:
        return cls(
            t=0.0,
            tick=0,
            q=_zeros(n),
            dq=_zeros(n),
            tau_est=_zeros(n),
            quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
            gyro=_zeros(3),
            acc=np.array([0.0, 0.0, 9.81]),
        )

    @property
    def n(self) -> int:
        return int(self.q.shape[0])

    def copy(self) -> RobotState:
        """A state that owns its arrays (a bridge may refill the one it returned at the next read)."""
        c = lambda a: None if a is None else a.copy()  # noqa: E731
        return RobotState(self.t, self.tick, self.q.copy(), self.dq.copy(), self.tau_est.copy(),
                          self.quat_wxyz.copy(), self.gyro.copy(), self.acc.copy(), self.remote,
                          c(self.motor_temp), c(self.motor_fault), self.base_height_m, self.mode_machine,
                          self.bad_crc, base_lin_vel_b=c(self.base_lin_vel_b))


@dataclass(slots=True)
class JointCommand:
    """Per-motor command: the motor driver computes kp (q - q_meas) + kd (dq - dq_meas) + tau.

    All (n,) in motor order: q [rad], dq [rad/s], tau feed-forward [N m], kp [N m/rad], kd [N m s/rad].
    Commands made on the hot path are *packed*: the five arrays are rows of one (5, n) array ``packed``,
    so copying or checking a command is one numpy call instead of five.
    """

    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    packed: np.ndarray | None = None

    @classmethod
    def from_packed(cls, data: np.ndarray) -> JointCommand:
        """A command whose fields are views of ``data`` (5, n): rows q, dq, tau, kp, kd."""
        return cls(data[0], data[1], data[2], data[3], data[4], data)

    @classmethod
    def zero_torque(cls, n: int) -> JointCommand:
        """PASSIVE: every gain and torque zero, the motors are limp."""
        return cls.from_packed(np.zeros((5, n)))

    @classmethod
    def damping(cls, q_now: np.ndarray, kd: np.ndarray) -> JointCommand:
        """A new DAMP command (no stiffness, only viscous damping towards zero velocity): ``set_damping``
        with no limits on q."""
        out = cls.zero_torque(q_now.shape[0])
        out.set_damping(q_now, kd, -np.inf, np.inf)
        return out

    def assign(self, other: JointCommand) -> None:
        """Overwrite this command's values with other's (in place: whoever holds this object sees them)."""
        if self.packed is not None and other.packed is not None:
            np.copyto(self.packed, other.packed)
            return
        for dst, src in zip((self.q, self.dq, self.tau, self.kp, self.kd), (other.q, other.dq, other.tau, other.kp,
                                                                           other.kd)):
            np.copyto(dst, src)

    def set_damping(self, q_now: np.ndarray, kd: np.ndarray, q_lo: np.ndarray, q_hi: np.ndarray) -> None:
        """In place: DAMP (kp 0, tau 0, dq 0, kd), q the measured pose clipped into [q_lo, q_hi] with NaN
        made 0 (q is irrelevant at kp 0, but must be finite: 0 * NaN is NaN in a motor driver too)."""
        self.dq.fill(0.0)
        self.tau.fill(0.0)
        self.kp.fill(0.0)
        np.copyto(self.kd, kd)
        np.clip(np.nan_to_num(q_now, nan=0.0, posinf=0.0, neginf=0.0), q_lo, q_hi, out=self.q)

    def copy(self) -> JointCommand:
        if self.packed is not None:
            return JointCommand.from_packed(self.packed.copy())
        return JointCommand.from_packed(np.stack([self.q, self.dq, self.tau, self.kp, self.kd]).astype(np.float64))

    def is_finite(self) -> bool:
        if self.packed is not None:
            return all_finite(self.packed.ravel())
        return bool(
            np.isfinite(self.q).all()
            and np.isfinite(self.dq).all()
            and np.isfinite(self.tau).all()
            and np.isfinite(self.kp).all()
            and np.isfinite(self.kd).all()
        )

    @property
    def n(self) -> int:
        return int(self.q.shape[0])


@dataclass(slots=True)
class StepInfo:
    """What a controller tells the loop about the tick it just filled (the loop logs it).

    policy_ran: a policy was evaluated this tick; then obs (n_obs,), action (n_action,) are its input and
    raw output and recurrent (n_recurrent,) the recurrent state it was given (None: feed-forward). The
    arrays belong to the controller and stay valid until its next step. event: one log event
    (kind, data) to record this tick, e.g. a reference motion that ran out."""

    policy_ran: bool = False
    obs: np.ndarray | None = None
    action: np.ndarray | None = None
    recurrent: np.ndarray | None = None
    event: tuple[str, dict] | None = None


NO_STEP_INFO = StepInfo()  # a tick without a policy; never mutated


@dataclass(slots=True)
class BasePose:
    """Ground-truth base pose and velocity from a simulator, for evaluation only (never for controllers).

    pos_w: (3,) pelvis position in the world [m]; quat_wxyz: (4,) world <- pelvis;
    lin_vel_b: (3,) pelvis linear velocity in the pelvis frame [m/s].
    """

    pos_w: np.ndarray = field(default_factory=lambda: _zeros(3))
    quat_wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    lin_vel_b: np.ndarray = field(default_factory=lambda: _zeros(3))
