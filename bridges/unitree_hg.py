"""The Unitree G1 (``unitree_hg``) low-level messages: DDS types, typed constructors, byte layouts, CRC.

Types: ``MotorCmd_``, ``LowCmd_``, ``IMUState_``, ``MotorState_``, ``LowState_`` as Cyclone DDS IDL
structs with the names, field order and field types of Unitree's IDL (``unitree_hg::msg::dds_``),
``@final`` with sequential member ids, i.e. plain XCDR1 without extensibility header, which is what the
robot's types are. Never build these messages by setting attributes by hand (a dataclass accepts a
misspelt field silently): use the typed constructors

* ``make_lowcmd(cmd, mode_machine=..)`` JointCommand -> LowCmd_ (crc set);
  ``lowcmd_to_command(msg, n)`` the other way (the simulated robot's side);
* ``lowstate_to_state(msg, n, t)`` LowState_ -> RobotState;
  ``make_lowstate(state, mode_machine=.., tick=..)`` RobotState -> LowState_ (crc set; simulated robot).

Two byte layouts exist and both are here:

* the **C layout** the CRC is computed over (Unitree's C++ struct, 4-byte aligned): LowCmd_ 1004 bytes,
  LowState_ 2092 bytes; ``lowcmd_bytes`` / ``lowcmd_from_bytes`` / ``lowstate_bytes`` /
  ``lowstate_from_bytes``;
* the **CDR bytes** Cyclone DDS puts on the wire (4-byte encapsulation header 00 01 00 00 = XCDR1
  little endian, then the members packed with CDR alignment, which differs from the C layout around the
  first motor: the C struct pads ``mode_pr, mode_machine`` to 4 bytes, CDR does not). ``lowcmd_to_cdr``
  / ``lowcmd_from_cdr`` / ``lowstate_to_cdr`` / ``lowstate_from_cdr`` give those bytes, e.g. for a Zenoh
  transport that carries the same bytes as DDS.

Speed: cyclonedds-python's generic (de)serialiser walks the 35 nested structs in Python, about 250 us
for a LowCmd_ each way here. ``LowCmd_`` and ``LowState_`` therefore override ``serialize`` /
``deserialize`` (which ``DataWriter.write`` and ``DataReader.take`` call) with one ``struct`` call for
the common case (XCDR1, little endian) and fall back to the generic machinery otherwise; the tests check
that both produce identical bytes and objects.

The robot ignores commands whose crc is wrong or whose ``mode_machine`` differs from the one it reports
in LowState_: read it from LowState_ and pass it to ``make_lowcmd``.
"""

# no "from __future__ import annotations": cyclonedds resolves the field annotations at run time
import math
import struct
import sys
from dataclasses import dataclass

import cyclonedds.idl as idl
import cyclonedds.idl.annotations as annotate
import cyclonedds.idl.types as types
import numpy as np
from cyclonedds.idl._support import Endianness

from bridges.crc import crc32_words
from gvhc_runtime.errors import BridgeError, ConfigError
from gvhc_runtime.records import REMOTE_BYTES, JointCommand, RobotState

N_SLOTS = 35  # motor slots in LowCmd_ / LowState_ (the G1 uses 29, or 23)
LOWCMD_SIZE = 1004  # bytes, C layout (what the CRC covers, minus the last word)
LOWSTATE_SIZE = 2092
TOPIC_LOWCMD = "rt/lowcmd"
TOPIC_LOWSTATE = "rt/lowstate"
TOPIC_SECONDARY_IMU = "rt/secondary_imu"
TOPIC_ARM_SDK = "rt/arm_sdk"

_LE_HOST = sys.byteorder == "little"
_CDR_LE_HEADER = b"\x00\x01\x00\x00"  # XCDR1 (plain CDR), little endian, no options


# ------------------------------------------------------------------------------------------------
# DDS types. Field order and types as in Unitree's unitree_hg IDL; do not reorder.


@dataclass
@annotate.final
@annotate.autoid("sequential")
class MotorCmd_(idl.IdlStruct, typename="unitree_hg.msg.dds_.MotorCmd_"):
    mode: types.uint8  # 1 enable, 0 disable
    q: types.float32
    dq: types.float32
    tau: types.float32
    kp: types.float32
    kd: types.float32
    reserve: types.uint32


@dataclass
@annotate.final
@annotate.autoid("sequential")
class IMUState_(idl.IdlStruct, typename="unitree_hg.msg.dds_.IMUState_"):
    quaternion: types.array[types.float32, 4]  # w x y z
    gyroscope: types.array[types.float32, 3]
    accelerometer: types.array[types.float32, 3]
    rpy: types.array[types.float32, 3]
    temperature: types.int16


@dataclass
@annotate.final
@annotate.autoid("sequential")
class MotorState_(idl.IdlStruct, typename="unitree_hg.msg.dds_.MotorState_"):
    mode: types.uint8
    q: types.float32
    dq: types.float32
    ddq: types.float32
    tau_est: types.float32
    temperature: types.array[types.int16, 2]
    vol: types.float32
    sensor: types.array[types.uint32, 2]
    motorstate: types.uint32  # fault bits, 0 = healthy
    reserve: types.array[types.uint32, 4]


@dataclass
@annotate.final
@annotate.autoid("sequential")
class LowCmd_(idl.IdlStruct, typename="unitree_hg.msg.dds_.LowCmd_"):
    mode_pr: types.uint8
    mode_machine: types.uint8
    motor_cmd: types.array[MotorCmd_, N_SLOTS]
    reserve: types.array[types.uint32, 4]
    crc: types.uint32

    def serialize(self, buffer=None, endianness: Endianness | None = None, use_version_2: bool | None = None) -> bytes:
        if buffer is None and not use_version_2 and _native_le(endianness):
            return lowcmd_to_cdr(self)
        return super().serialize(buffer=buffer, endianness=endianness, use_version_2=use_version_2)

    @classmethod
    def deserialize(cls, data, has_header: bool = True, use_version_2: bool | None = None) -> "LowCmd_":
        if has_header and len(data) >= _LOWCMD_CDR_LEN and bytes(data[:2]) == _CDR_LE_HEADER[:2]:
            return lowcmd_from_cdr(data)
        return super().deserialize(data, has_header=has_header, use_version_2=use_version_2)


@dataclass
@annotate.final
@annotate.autoid("sequential")
class LowState_(idl.IdlStruct, typename="unitree_hg.msg.dds_.LowState_"):
    version: types.array[types.uint32, 2]
    mode_pr: types.uint8
    mode_machine: types.uint8
    tick: types.uint32
    imu_state: IMUState_
    motor_state: types.array[MotorState_, N_SLOTS]
    wireless_remote: types.array[types.uint8, REMOTE_BYTES]
    reserve: types.array[types.uint32, 4]
    crc: types.uint32

    def serialize(self, buffer=None, endianness: Endianness | None = None, use_version_2: bool | None = None) -> bytes:
        if buffer is None and not use_version_2 and _native_le(endianness):
            return lowstate_to_cdr(self)
        return super().serialize(buffer=buffer, endianness=endianness, use_version_2=use_version_2)

    @classmethod
    def deserialize(cls, data, has_header: bool = True, use_version_2: bool | None = None) -> "LowState_":
        if has_header and len(data) >= _LOWSTATE_CDR_LEN and bytes(data[:2]) == _CDR_LE_HEADER[:2]:
            return lowstate_from_cdr(data)
        return super().deserialize(data, has_header=has_header, use_version_2=use_version_2)


def _native_le(endianness: Endianness | None) -> bool:
    return endianness == Endianness.Little or (endianness is None and _LE_HOST)


# ------------------------------------------------------------------------------------------------
# Byte layouts. Both give the same flat tuple of values, in IDL member order:
#   LowCmd_:   mode_pr, mode_machine, 35 x (mode, q, dq, tau, kp, kd, reserve), reserve[4], crc
#   LowState_: version[2], mode_pr, mode_machine, tick, quaternion[4], gyroscope[3], accelerometer[3],
#              rpy[3], imu temperature, 35 x (mode, q, dq, ddq, tau_est, temperature[2], vol, sensor[2],
#              motorstate, reserve[4]), wireless_remote (one 40-byte bytes), reserve[4], crc

_LOWCMD_C = struct.Struct("<2B2x" + "B3x5fI" * N_SLOTS + "5I")
# CDR: no padding after mode_machine, so the first motor's mode sits at offset 2 and needs one pad byte
_LOWCMD_CDR = struct.Struct("<2B" + "Bx5fI" + "B3x5fI" * (N_SLOTS - 1) + "5I")

_LOWSTATE_C = struct.Struct("<2I2B2xI" + "13fh2x" + "B3x4f2hf7I" * N_SLOTS + f"{REMOTE_BYTES}s5I")
# CDR: the IMU's int16 temperature is followed directly by the first motor's uint8 mode (offset 70)
_LOWSTATE_CDR = struct.Struct("<2I2B2xI" + "13fh" + "Bx4f2hf7I" + "B3x4f2hf7I" * (N_SLOTS - 1) + f"{REMOTE_BYTES}s5I")

_LOWCMD_CDR_LEN = 4 + _LOWCMD_CDR.size
_LOWSTATE_CDR_LEN = 4 + _LOWSTATE_CDR.size
_CMD_W = 7  # values per motor in the flat tuple
_STATE_W = 15
_STATE_M0 = 19  # index of motor 0's mode in the LowState_ flat tuple

assert _LOWCMD_C.size == LOWCMD_SIZE and _LOWSTATE_C.size == LOWSTATE_SIZE
assert _LOWCMD_CDR.size == 1000 and _LOWSTATE_CDR.size == 2088

# word indices in the C layout (u32 words), for the numpy fast paths
_LC_WORDS = LOWCMD_SIZE // 4  # 251
_LC_M0 = 1  # motor i occupies words 1 + 7 i .. 7 + 7 i: mode, q, dq, tau, kp, kd, reserve
_LS_WORDS = LOWSTATE_SIZE // 4  # 523
_LS_IMU = 4  # words 4..16: quaternion, gyroscope, accelerometer, rpy; 17: temperature (int16)
_LS_M0 = 18  # motor i: 14 words from 18 + 14 i
_LS_MW = 14
_LS_REMOTE = _LS_M0 + _LS_MW * N_SLOTS  # 508..517


def _lowcmd_flat(msg: LowCmd_) -> list:
    flat = [msg.mode_pr, msg.mode_machine]
    for m in msg.motor_cmd:
        flat += (m.mode, m.q, m.dq, m.tau, m.kp, m.kd, m.reserve)
    flat += msg.reserve
    flat.append(msg.crc)
    return flat


def _lowcmd_from_flat(t: tuple) -> LowCmd_:
    e = 2 + _CMD_W * N_SLOTS
    cols = [t[j:e:_CMD_W] for j in range(2, 2 + _CMD_W)]  # one tuple of 35 per MotorCmd_ member
    return LowCmd_(t[0], t[1], list(map(MotorCmd_, *cols)), list(t[e : e + 4]), t[e + 4])


def _lowstate_flat(msg: LowState_) -> list:
    imu = msg.imu_state
    flat = [*msg.version, msg.mode_pr, msg.mode_machine, msg.tick,
            *imu.quaternion, *imu.gyroscope, *imu.accelerometer, *imu.rpy, imu.temperature]  # fmt: skip
    for m in msg.motor_state:
        flat += (m.mode, m.q, m.dq, m.ddq, m.tau_est, *m.temperature, m.vol, *m.sensor, m.motorstate, *m.reserve)
    flat.append(bytes(msg.wireless_remote))
    flat += msg.reserve
    flat.append(msg.crc)
    return flat


def _lowstate_from_flat(t: tuple) -> LowState_:
    imu = IMUState_(list(t[5:9]), list(t[9:12]), list(t[12:15]), list(t[15:18]), t[18])
    e = _STATE_M0 + _STATE_W * N_SLOTS
    c = [t[j:e:_STATE_W] for j in range(_STATE_M0, _STATE_M0 + _STATE_W)]  # one tuple of 35 per value
    temperature = list(map(list, zip(c[5], c[6])))
    sensor = list(map(list, zip(c[8], c[9])))
    reserve = list(map(list, zip(c[11], c[12], c[13], c[14])))
    motors = list(map(MotorState_, c[0], c[1], c[2], c[3], c[4], temperature, c[7], sensor, c[10], reserve))
    return LowState_([t[0], t[1]], t[2], t[3], t[4], imu, motors, t[e], list(t[e + 1 : e + 5]), t[e + 5])


def _pack(s: struct.Struct, flat: list, what: str) -> bytes:
    try:
        return s.pack(*flat)
    except (struct.error, OverflowError) as e:
        raise BridgeError(f"{what}: a field is out of range for its wire type ({e})") from None


def lowcmd_bytes(msg: LowCmd_) -> bytes:
    """The C layout (1004 bytes) the CRC is defined over, crc word included."""
    return _pack(_LOWCMD_C, _lowcmd_flat(msg), "LowCmd_")


def lowcmd_from_bytes(b: bytes | bytearray | memoryview) -> LowCmd_:
    _need(b, LOWCMD_SIZE, "LowCmd_ (C layout)")
    return _lowcmd_from_flat(_LOWCMD_C.unpack_from(b))


def lowstate_bytes(msg: LowState_) -> bytes:
    """The C layout (2092 bytes) the CRC is defined over, crc word included."""
    return _pack(_LOWSTATE_C, _lowstate_flat(msg), "LowState_")


def lowstate_from_bytes(b: bytes | bytearray | memoryview) -> LowState_:
    _need(b, LOWSTATE_SIZE, "LowState_ (C layout)")
    return _lowstate_from_flat(_LOWSTATE_C.unpack_from(b))


def lowcmd_to_cdr(msg: LowCmd_) -> bytes:
    """The serialized sample exactly as Cyclone DDS sends it (XCDR1 LE header + 1000 bytes)."""
    return _CDR_LE_HEADER + _pack(_LOWCMD_CDR, _lowcmd_flat(msg), "LowCmd_")


def lowcmd_from_cdr(b: bytes | bytearray | memoryview) -> LowCmd_:
    _need_cdr(b, _LOWCMD_CDR_LEN, "LowCmd_")
    return _lowcmd_from_flat(_LOWCMD_CDR.unpack_from(b, 4))


def lowstate_to_cdr(msg: LowState_) -> bytes:
    """The serialized sample exactly as Cyclone DDS sends it (XCDR1 LE header + 2088 bytes)."""
    return _CDR_LE_HEADER + _pack(_LOWSTATE_CDR, _lowstate_flat(msg), "LowState_")


def lowstate_from_cdr(b: bytes | bytearray | memoryview) -> LowState_:
    _need_cdr(b, _LOWSTATE_CDR_LEN, "LowState_")
    return _lowstate_from_flat(_LOWSTATE_CDR.unpack_from(b, 4))


def _need(b, size: int, what: str) -> None:
    if len(b) != size:
        raise BridgeError(f"{what}: expected {size} bytes, got {len(b)}")


def _need_cdr(b, size: int, what: str) -> None:
    if len(b) < size:
        raise BridgeError(f"{what} CDR sample: expected {size} bytes, got {len(b)}")
    if bytes(b[:2]) != _CDR_LE_HEADER[:2]:
        # big endian or XCDR2 is still valid CDR: <type>.deserialize() falls back to the generic reader
        raise BridgeError(f"{what} CDR sample: header {bytes(b[:4]).hex()} is not XCDR1 little endian; "
                          f"use {what}.deserialize()")  # fmt: skip


# ------------------------------------------------------------------------------------------------
# CRC


def lowcmd_crc(msg: LowCmd_) -> int:
    """The crc ``msg`` should carry (computed over its C layout, its own crc field excluded)."""
    return crc32_words(memoryview(lowcmd_bytes(msg))[: LOWCMD_SIZE - 4])


def lowstate_crc(msg: LowState_) -> int:
    return crc32_words(memoryview(lowstate_bytes(msg))[: LOWSTATE_SIZE - 4])


def crc_ok(msg: LowCmd_ | LowState_) -> bool:
    """True when the message's crc field matches its content."""
    if isinstance(msg, LowCmd_):
        return msg.crc == lowcmd_crc(msg)
    if isinstance(msg, LowState_):
        return msg.crc == lowstate_crc(msg)
    raise TypeError(f"crc_ok: expected LowCmd_ or LowState_, got {type(msg).__name__}")


# ------------------------------------------------------------------------------------------------
# Typed constructors: records <-> messages


def _check_n(n: int, what: str) -> None:
    if not 0 <= n <= N_SLOTS:
        raise ConfigError(f"{what}: {n} motors do not fit the {N_SLOTS} slots of a unitree_hg message")


def _check_u8(v: int, name: str) -> int:
    if not 0 <= int(v) <= 255:
        raise ConfigError(f"{name} must be 0..255 (uint8), got {v}")
    return int(v)


def make_lowcmd(
    cmd: JointCommand, *, mode_machine: int, mode_pr: int = 0, enabled: np.ndarray | None = None
) -> LowCmd_:
    """JointCommand (n motors, motor order) -> LowCmd_ with its crc set.

    mode_machine: echo LowState_.mode_machine (the robot ignores commands with another value).
    mode_pr: 0 = PR (ankle and waist pitch/roll as joints), 1 = AB (the parallel motors A/B directly).
    enabled: (n,) bool, which motors get mode 1 (default: all n). Slots n..34 get mode 0 and zeros.
    Values are rounded to float32 (the wire type); the message holds exactly the values sent.
    Non-finite values are NOT filtered here: that is the safety layer's job.
    """
    n = cmd.q.shape[0]
    if n > N_SLOTS or cmd.dq.shape != cmd.q.shape or cmd.tau.shape != cmd.q.shape or cmd.kp.shape != cmd.q.shape \
            or cmd.kd.shape != cmd.q.shape:  # fmt: skip
        _check_n(n, "make_lowcmd")
        raise ConfigError(f"make_lowcmd: JointCommand arrays disagree in shape: q {cmd.q.shape}, dq {cmd.dq.shape}, "
                          f"tau {cmd.tau.shape}, kp {cmd.kp.shape}, kd {cmd.kd.shape}")  # fmt: skip
    if not (0 <= mode_machine <= 255 and 0 <= mode_pr <= 255):
        raise ConfigError(
            f"make_lowcmd: mode_machine and mode_pr must be 0..255 (uint8), got {mode_machine}, {mode_pr}"
        )
    mm, mp = int(mode_machine), int(mode_pr)

    w = np.zeros(_LC_WORDS, dtype="<u4")
    motors = w[_LC_M0 : _LC_M0 + _CMD_W * N_SLOTS].reshape(N_SLOTS, _CMD_W)
    f = motors.view("<f4")
    f[:n, 1] = cmd.q
    f[:n, 2] = cmd.dq
    f[:n, 3] = cmd.tau
    f[:n, 4] = cmd.kp
    f[:n, 5] = cmd.kd
    if enabled is None:
        motors[:n, 0] = 1
        modes = _MODES_FIRST[n]
    else:
        en = np.asarray(enabled)
        if en.shape != (n,):
            raise ConfigError(f"make_lowcmd: enabled has shape {en.shape}, expected ({n},)")
        motors[:n, 0] = en.astype(bool)
        modes = motors[:, 0].tolist()
    w[0] = mp | (mm << 8)
    crc = crc32_words(w[: _LC_WORDS - 1])
    q, dq, tau, kp, kd = f[:, 1:6].T.tolist()
    return LowCmd_(mp, mm, list(map(MotorCmd_, modes, q, dq, tau, kp, kd, _ZEROS35)), [0, 0, 0, 0], crc)


_MODES_FIRST = [(1,) * k + (0,) * (N_SLOTS - k) for k in range(N_SLOTS + 1)]  # mode per slot, first k enabled
_ZEROS35 = (0,) * N_SLOTS


def lowcmd_to_command(msg: LowCmd_, n: int) -> JointCommand:
    """LowCmd_ -> JointCommand of its first n slots (float64), for the simulated robot.

    A motor with mode 0 is switched off: its kp, kd and tau come back as 0 (limp); q and dq as sent.
    """
    _check_n(n, "lowcmd_to_command")
    rows = [(m.q, m.dq, m.tau, m.kp, m.kd, m.mode) for m in msg.motor_cmd[:n]]
    a = np.array(rows, dtype=np.float64).reshape(n, 6).T.copy()
    off = a[5] == 0
    a[2:5, off] = 0.0
    return JointCommand(a[0], a[1], a[2], a[3], a[4])


def lowstate_to_state(msg: LowState_, n: int, t: float) -> RobotState:
    """LowState_ -> RobotState with the first n motors (float64, SI, motor order).

    motor_temp is the larger of the two int16 temperatures each motor reports (which of the two is
    the winding is not documented in the public SDK: the larger is the conservative reading);
    motor_fault is ``motorstate`` (0 = healthy). tick is the robot's tick; t the caller's clock.
    """
    _check_n(n, "lowstate_to_state")
    rows = [(m.q, m.dq, m.tau_est, max(m.temperature), m.motorstate) for m in msg.motor_state[:n]]
    a = np.array(rows, dtype=np.float64).reshape(n, 5).T.copy()
    imu = msg.imu_state
    return RobotState(
        t=float(t),
        tick=int(msg.tick),
        q=a[0],
        dq=a[1],
        tau_est=a[2],
        quat_wxyz=np.array(imu.quaternion, dtype=np.float64),
        gyro=np.array(imu.gyroscope, dtype=np.float64),
        acc=np.array(imu.accelerometer, dtype=np.float64),
        remote=bytes(msg.wireless_remote),
        motor_temp=a[3],
        motor_fault=a[4].astype(np.int64),
    )


def quat_to_rpy(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """wxyz quaternion (world <- body) -> roll, pitch, yaw (Z-Y-X Euler angles) [rad]."""
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (qw * qy - qz * qx))))
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def make_lowstate(
    state: RobotState,
    *,
    mode_machine: int,
    tick: int,
    mode_pr: int = 0,
    version: tuple[int, int] = (0, 0),
    imu_temperature: int = 0,
    motor_mode: np.ndarray | None = None,
) -> LowState_:
    """RobotState -> LowState_ with its crc set (for the simulated robot).

    IMU rpy is computed from the quaternion; motor temperature (both int16 entries) from
    state.motor_temp (rounded, 0 when absent); motorstate from state.motor_fault (0 when absent);
    motor mode from motor_mode (default 0, as unitree_mujoco leaves it); the remote from state.remote.
    ddq, vol and sensor are 0. Slots n..34 are zeros. Values are rounded to float32.
    """
    n = state.n
    _check_n(n, "make_lowstate")
    mm = _check_u8(mode_machine, "mode_machine")
    mp = _check_u8(mode_pr, "mode_pr")
    if not 0 <= int(tick) <= 0xFFFFFFFF:
        raise BridgeError(f"make_lowstate: tick must fit uint32, got {tick}")
    remote = bytes(state.remote)
    if len(remote) != REMOTE_BYTES:
        raise BridgeError(f"make_lowstate: RobotState.remote must be {REMOTE_BYTES} bytes, got {len(remote)}")

    w = np.zeros(_LS_WORDS, dtype="<u4")
    w[0], w[1] = int(version[0]), int(version[1])
    w[2] = mp | (mm << 8)
    w[3] = int(tick)
    f = w.view("<f4")
    qwxyz = np.asarray(state.quat_wxyz, dtype=np.float64)
    f[_LS_IMU : _LS_IMU + 4] = qwxyz
    f[_LS_IMU + 4 : _LS_IMU + 7] = state.gyro
    f[_LS_IMU + 7 : _LS_IMU + 10] = state.acc
    f[_LS_IMU + 10 : _LS_IMU + 13] = quat_to_rpy(*qwxyz.tolist())
    w[_LS_IMU + 13] = np.uint16(np.int16(imu_temperature))
    motors = w[_LS_M0:_LS_REMOTE].reshape(N_SLOTS, _LS_MW)
    mf = motors.view("<f4")
    mf[:n, 1] = state.q
    mf[:n, 2] = state.dq
    mf[:n, 4] = state.tau_est
    if motor_mode is not None:
        motors[:n, 0] = np.asarray(motor_mode).astype(np.uint8)
    if state.motor_temp is not None:
        temp = np.clip(np.rint(np.asarray(state.motor_temp, dtype=np.float64)), -32768.0, 32767.0)
        temp[np.isnan(temp)] = 0.0
        t16 = motors.view("<i2")  # the two int16 temperatures are the halves of word 5
        t16[:n, 10] = temp
        t16[:n, 11] = temp
    if state.motor_fault is not None:
        motors[:n, 9] = np.asarray(state.motor_fault).astype(np.uint32)
    w.view(np.uint8)[_LS_REMOTE * 4 : _LS_REMOTE * 4 + REMOTE_BYTES] = np.frombuffer(remote, np.uint8)
    w[-1] = crc32_words(w[:-1])
    return _lowstate_from_flat(_LOWSTATE_C.unpack(w.tobytes()))
