"""A Bridge for bench rigs: one or a few MIT-mode actuators on one CAN bus (python-can, any interface).

    cfg = load_can_config("configs/can/bench_rig.yaml")
    bridge = CanBridge(cfg)          # opens the bus, enters motor mode, waits for every motor's first reply
    bridge.write(cmd)                # one MIT command frame per configured motor, from cmd's slot
    state = bridge.read()            # drains the replies without blocking; None when none arrived
    bridge.close()                   # exit motor mode, shut the bus down

The config maps motor slots (indices into the runtime's motor-order arrays, width ``n_slots``) to CAN ids
and each motor's firmware ranges (see ``bridges.can_mit``). Motors answer on ``host_id`` with their id in
byte 0 of the reply, as Mini-Cheetah style drivers do.

Freshness: ``read`` returns a RobotState when at least one reply arrived since the last read (the loop's
watchdog handles a bus that went quiet: it gets None); the first read after construction returns the state
from the startup replies, since MIT drivers only ever answer a frame and the loop writes only once it has
a state. A configured motor whose last reply is older than
``state_timeout_s`` gets ``FAULT_NO_REPLY`` set in ``motor_fault`` for its slot, so the safety layer damps
even while the other motors still answer; ``silent_motors()`` names them. Slots without a motor read 0;
the rig has no IMU, so the state carries an upright, resting one (identity quaternion, zero rates,
``acc = (0, 0, 9.81)``).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Annotated, Any

import can
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from gvhc.bridges import can_mit as mit
from gvhc.runtime.clock import WallClock
from gvhc.runtime.errors import BridgeError
from gvhc.runtime.records import BasePose, JointCommand, RobotState
from gvhc.runtime.config_files import load_validated

FAULT_NO_REPLY = 1 << 8  # above the motor's own 8-bit error code


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MitRangesConfig(_Strict):
    """The motor firmware's ranges (its P_MIN/P_MAX ... constants): rad, rad/s, N m/rad, N m s/rad, N m."""

    p_min: float
    p_max: float
    v_min: float
    v_max: float
    kp_max: Annotated[float, Field(gt=0)]
    kd_max: Annotated[float, Field(gt=0)]
    t_min: float
    t_max: float

    def to_ranges(self) -> mit.MitRanges:
        return mit.MitRanges(self.p_min, self.p_max, self.v_min, self.v_max, self.kp_max, self.kd_max,
                             self.t_min, self.t_max)


class CanMotorConfig(_Strict):
    name: str
    slot: Annotated[int, Field(ge=0)]  # index in the runtime's motor-order arrays
    can_id: Annotated[int, Field(ge=0, le=0xFF)]  # the reply carries the id in one byte
    ranges: MitRangesConfig

    @model_validator(mode="after")
    def _check_ranges(self) -> CanMotorConfig:
        r = self.ranges
        for lo, hi in (("p_min", "p_max"), ("v_min", "v_max"), ("t_min", "t_max")):
            a, b = getattr(r, lo), getattr(r, hi)
            if not (math.isfinite(a) and math.isfinite(b) and a < b):
                raise ValueError(f"motor {self.name} (can id {self.can_id}): ranges.{lo} {a} must be < "
                                 f"ranges.{hi} {b} (both finite)")
        return self


class CanBridgeConfig(_Strict):
    name: str
    interface: str = "virtual"  # any python-can interface: virtual, socketcan, pcan, slcan, gs_usb, ...
    channel: str
    bitrate: Annotated[int, Field(gt=0)] = 1_000_000
    bus_options: dict[str, Any] = {}  # further keyword arguments for can.Bus
    host_id: Annotated[int, Field(ge=0, le=0x7FF)] = 0  # arbitration id the motors reply on
    n_slots: Annotated[int, Field(ge=1)] = 29  # width of RobotState / JointCommand (the robot's motor order)
    state_timeout_s: Annotated[float, Field(gt=0)] = 0.1  # a motor silent this long -> FAULT_NO_REPLY
    startup_timeout_s: Annotated[float, Field(gt=0)] = 1.0  # first reply after enter-motor-mode
    set_zero_on_start: bool = False  # send SET_ZERO after entering motor mode (the rig's pose becomes 0)
    motors: Annotated[list[CanMotorConfig], Field(min_length=1)]
    source: Path | None = Field(default=None, exclude=True)

    @model_validator(mode="after")
    def _check_motors(self) -> CanBridgeConfig:
        seen: dict[str, dict[Any, str]] = {"name": {}, "slot": {}, "can_id": {}}
        for m in self.motors:
            for key in seen:
                v = getattr(m, key)
                if v in seen[key]:
                    raise ValueError(f"motors: {key} {v!r} used by both {seen[key][v]} and {m.name}")
                seen[key][v] = m.name
            if m.slot >= self.n_slots:
                raise ValueError(f"motor {m.name} (can id {m.can_id}): slot {m.slot} must be < n_slots {self.n_slots}")
            if m.can_id == self.host_id:
                raise ValueError(f"motor {m.name}: can_id {m.can_id} equals host_id (the id replies arrive on)")
        return self


def load_can_config(path: str | Path) -> CanBridgeConfig:
    """Load and validate a CAN rig config; errors name the file and the key."""
    return load_validated(Path(path), CanBridgeConfig)


def open_bus(cfg: CanBridgeConfig) -> can.BusABC:
    """``can.Bus`` for the config; any failure becomes a BridgeError naming interface and channel."""
    try:
        return can.Bus(interface=cfg.interface, channel=cfg.channel, bitrate=cfg.bitrate, **cfg.bus_options)
    except Exception as e:  # python-can raises CanError, ImportError, OSError, ValueError, ... by interface
        raise BridgeError(
            f"CAN rig {cfg.name}: could not open python-can interface {cfg.interface!r} channel {cfg.channel!r} "
            f"at {cfg.bitrate} bit/s: {type(e).__name__}: {e}"
        ) from None


class CanBridge:
    """The Bridge contract over MIT-mode CAN actuators. Not thread-safe: one loop owns it."""

    def __init__(self, config: CanBridgeConfig | str | Path, bus: can.BusABC | None = None, *,
                 shutdown_bus: bool = True) -> None:
        cfg = config if isinstance(config, CanBridgeConfig) else load_can_config(config)
        self.config = cfg
        self._clock = WallClock()
        self._motors = list(cfg.motors)
        self._ranges = [m.ranges.to_ranges() for m in self._motors]
        self._slots = [m.slot for m in self._motors]
        self._index_by_id = {m.can_id: i for i, m in enumerate(self._motors)}
        self.resolution = {m.name: mit.resolution(r) for m, r in zip(self._motors, self._ranges, strict=True)}
        n = cfg.n_slots
        self._q = np.zeros(n)
        self._dq = np.zeros(n)
        self._tau = np.zeros(n)
        self._temp = np.zeros(n)
        self._err = np.zeros(n, dtype=np.int64)
        self._has_temp = False
        self._last_reply = [-math.inf] * len(self._motors)  # clock time of each motor's last reply
        self._tick = 0
        self.replies = 0  # counters, for diagnostics
        self.ignored_frames = 0
        self.sent_frames = 0
        self._closed = False
        self._startup_pending = False  # the startup replies are the first read's state
        self._bus = bus if bus is not None else open_bus(cfg)
        self._shutdown_bus = shutdown_bus
        try:
            self._start()
        except BaseException:
            try:  # motors that did answer leave motor mode again
                self.close()
            except BridgeError:
                pass
            raise

    # -- the Bridge contract ------------------------------------------------------------------------------
    @property
    def clock(self) -> WallClock:
        return self._clock

    def read(self) -> RobotState | None:
        if self._closed:
            raise BridgeError(f"CAN rig {self.config.name}: read() after close()")
        now = self._clock.now()
        fresh = self._drain(now) or self._startup_pending
        self._startup_pending = False
        if not fresh:
            return None
        fault = self._err.copy()
        limit = self.config.state_timeout_s
        for i, slot in enumerate(self._slots):
            if now - self._last_reply[i] > limit:
                fault[slot] |= FAULT_NO_REPLY
        self._tick += 1
        return RobotState(
            t=now,
            tick=self._tick,
            q=self._q.copy(),
            dq=self._dq.copy(),
            tau_est=self._tau.copy(),
            quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
            gyro=np.zeros(3),
            acc=np.array([0.0, 0.0, 9.81]),
            motor_temp=self._temp.copy() if self._has_temp else None,
            motor_fault=fault,
        )

    def write(self, cmd: JointCommand) -> None:
        if self._closed:
            raise BridgeError(f"CAN rig {self.config.name}: write() after close()")
        if cmd.n != self.config.n_slots:
            raise BridgeError(f"CAN rig {self.config.name}: command has {cmd.n} slots, config n_slots is "
                              f"{self.config.n_slots}")
        rows = cmd.packed if cmd.packed is not None else np.stack([cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd])
        cols = rows[:, self._slots].T.tolist()  # one python list of 5 floats per motor
        for i, (q, dq, tau, kp, kd) in enumerate(cols):
            try:
                data = mit.encode_command(self._ranges[i], q, dq, kp, kd, tau)
            except ValueError as e:
                m = self._motors[i]
                raise BridgeError(f"CAN rig {self.config.name}: motor {m.name} (can id {m.can_id}, slot {m.slot}): "
                                  f"command {e}; nothing sent to it") from None
            self._send(i, data)

    def ground_truth(self) -> BasePose | None:
        return None

    def close(self) -> None:
        """Exit motor mode on every motor (the drivers go limp), then shut the bus down. Idempotent."""
        if self._closed:
            return
        errors = []
        for i in range(len(self._motors)):
            try:
                self._send(i, mit.EXIT_MOTOR_MODE)
            except BridgeError as e:
                errors.append(str(e))
        self._close_quietly()
        if errors:
            raise BridgeError("; ".join(errors))

    # -- extras ---------------------------------------------------------------------------------------------
    def __enter__(self) -> CanBridge:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def silent_motors(self) -> list[str]:
        """Names of the motors whose last reply is older than state_timeout_s."""
        now = self._clock.now()
        lim = self.config.state_timeout_s
        return [m.name for i, m in enumerate(self._motors) if now - self._last_reply[i] > lim]

    def set_zero(self) -> None:
        """Make every motor's current position its zero (SET_ZERO frame)."""
        for i in range(len(self._motors)):
            self._send(i, mit.SET_ZERO)

    # -- internals ------------------------------------------------------------------------------------------
    def _describe_bus(self) -> str:
        c = self.config
        return f"python-can {c.interface!r} channel {c.channel!r}, replies expected on id {c.host_id:#x}"

    def _send(self, i: int, data: bytes) -> None:
        m = self._motors[i]
        try:
            self._bus.send(can.Message(arbitration_id=m.can_id, data=data, is_extended_id=False))
        except Exception as e:  # CanError on a real bus; ValueError etc. once shut down
            raise BridgeError(f"CAN rig {self.config.name}: sending to motor {m.name} (can id {m.can_id}) failed "
                              f"on {self._describe_bus()}: {type(e).__name__}: {e}") from None
        self.sent_frames += 1

    def _drain(self, now: float) -> bool:
        """Take every pending frame; True when at least one reply of a configured motor was among them."""
        bus = self._bus
        host = self.config.host_id
        by_id = self._index_by_id
        fresh = False
        while True:
            try:
                msg = bus.recv(0.0)
            except Exception as e:
                raise BridgeError(f"CAN rig {self.config.name}: receive failed on {self._describe_bus()}: "
                                  f"{type(e).__name__}: {e}") from None
            if msg is None:
                return fresh
            data = msg.data
            if (msg.arbitration_id != host or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame
                    or len(data) < mit.REPLY_LEN):
                self.ignored_frames += 1
                continue
            i = by_id.get(data[0])
            if i is None:
                self.ignored_frames += 1
                continue
            r = mit.decode_reply(self._ranges[i], data)
            slot = self._slots[i]
            self._q[slot] = r.q
            self._dq[slot] = r.dq
            self._tau[slot] = r.tau
            if r.temperature_c is not None:
                self._temp[slot] = r.temperature_c
                self._has_temp = True
            if r.error is not None:
                self._err[slot] = r.error
            self._last_reply[i] = now
            self.replies += 1
            fresh = True

    def _start(self) -> None:
        """Enter motor mode on every motor and wait for each one's first reply."""
        self._drain(self._clock.now())  # stale frames from before
        for i in range(len(self._motors)):
            self._send(i, mit.ENTER_MOTOR_MODE)
        if self.config.set_zero_on_start:
            self.set_zero()
        deadline = time.perf_counter() + self.config.startup_timeout_s
        while True:
            self._drain(self._clock.now())
            missing = [i for i, t in enumerate(self._last_reply) if t == -math.inf]
            if not missing:
                self._startup_pending = True  # motors answer commands only: the loop needs a first state
                return
            if time.perf_counter() > deadline:
                break
            time.sleep(0.0005)
        names = ", ".join(f"{self._motors[i].name} (can id {self._motors[i].can_id}, slot {self._motors[i].slot})"
                          for i in missing)
        raise BridgeError(
            f"CAN rig {self.config.name}: motor {names} never replied within {self.config.startup_timeout_s} s "
            f"after enter-motor-mode on {self._describe_bus()}; check power, wiring, bitrate and the motor's CAN id"
        )

    def _close_quietly(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._shutdown_bus:
            try:
                self._bus.shutdown()
            except Exception:
                pass
