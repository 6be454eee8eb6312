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

The hot path: ``LowCmdCodec`` and ``LowStateCodec`` go from records to CDR bytes and back directly,
CRC included, through preallocated numpy buffers (no Python object per motor, no IDL object at all):
``LowCmdCodec(n).encode(cmd, mode_machine=..)`` -> the CDR sample to publish,
``LowStateCodec(n).decode_into(data, state, t)`` fills a preallocated RobotState in place; and the
other direction of each for the simulated robot. Same bytes and values as the typed constructors (the
tests hold them to cyclonedds' generic serialiser on random messages). The transports carry such bytes
(``publisher_bytes``, ``subscribe_latest_bytes``); the IDL types remain for the tests, tools and the
interop with Unitree's SDK.

Speed of the object path: cyclonedds-python's generic (de)serialiser walks the 35 nested structs in
Python, about 250 us for a LowCmd_ each way here. ``LowCmd_`` and ``LowState_`` therefore override
``serialize`` / ``deserialize`` (which ``DataWriter.write`` and ``DataReader.take`` call) with one
``struct`` call for the common case (XCDR1, little endian) and fall back to the generic machinery
otherwise; the tests check that both produce identical bytes and objects.

The robot ignores commands whose crc is wrong or whose ``mode_machine`` differs from the one it reports
in LowState_: read it from LowState_ and pass it to ``make_lowcmd`` / ``LowCmdCodec.encode``.
"""

# no "from __future__ import annotations": cyclonedds resolves the field annotations at run time
import struct
import sys
from dataclasses import dataclass
from typing import NamedTuple

import cyclonedds.idl as idl
import cyclonedds.idl.annotations as annotate
import cyclonedds.idl.types as types
import numpy as np
from cyclonedds.idl._support import Endianness
from cyclonedds.internal import InvalidSample

from gvhc.bridges.crc import crc32_words, crc32_words_be
from gvhc.runtime.errors import BridgeError, ConfigError
from gvhc.runtime.records import REMOTE_BYTES, JointCommand, RobotState
from gvhc.runtime.spatial import quat_to_rpy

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


def crc_ok(msg: LowCmd_ | LowState_ | InvalidSample) -> bool:
    """True when the message's crc field matches its content. False for a DDS ``InvalidSample`` (a
    notice that the sender's writer went away: no message, so no valid crc; transports filter them out,
    but a caller reading DDS samples itself must not crash on one)."""
    if isinstance(msg, LowCmd_):
        return msg.crc == lowcmd_crc(msg)
    if isinstance(msg, LowState_):
        return msg.crc == lowstate_crc(msg)
    if isinstance(msg, InvalidSample):
        return False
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


# ------------------------------------------------------------------------------------------------
# Codecs: CDR bytes <-> numpy, with the CRC, and no Python object per motor (the runtime's hot path).
#
# Each CDR sample (4-byte header + body) is exactly as long as its C layout (1004 / 2092 bytes), and from
# motor 0's q on the two hold the same bytes at the same offsets: the header's 4 bytes make up for the
# 4 padding bytes the C layout has before motor 0 and CDR has not. A codec keeps one buffer per direction
# and views it as little-endian u32 words; the C-layout words the CRC covers are those words with a fixed
# shift at the start (LowCmd_: words 0-1, LowState_: words 0-18) and a plain copy for the rest.

_LC_CDR_WORDS = 251  # 0 header; 1 mode_pr | mode_machine << 8 | motor 0's mode << 16; motors from 1; crc 250
_LC_MOT = slice(1, 1 + _CMD_W * N_SLOTS)  # motor i: words 1 + 7 i .. 7 + 7 i (mode, q, dq, tau, kp, kd, reserve)
# each motor's mode byte: motor 0's follows mode_machine directly (CDR has no padding there)
_LC_MODE_BYTE = np.array([6] + [4 + 28 * i for i in range(1, N_SLOTS)])

_LS_CDR_WORDS = 523  # 0 header; 1-2 version; 3 mode_pr | mode_machine << 8; 4 tick; 5-17 IMU floats;
#                      18 IMU temperature | motor 0's mode << 16; motors from 18; remote 508-517; crc 522
_LS_QUAT, _LS_GYRO, _LS_ACC, _LS_RPY = slice(5, 9), slice(9, 12), slice(12, 15), slice(15, 18)
_LS_QUAT_TO_ACC = slice(5, 15)
_LS_MOT = slice(_LS_M0, _LS_REMOTE)  # motor i: words 18 + 14 i .. 31 + 14 i, same as the C layout
_LS_MODE_BYTE = np.array([74] + [72 + 56 * i for i in range(1, N_SLOTS)])
_LS_IMU_TEMP_I16 = 36  # the IMU's int16 temperature: bytes 72-73
_LS_REMOTE_BYTES = slice(4 * _LS_REMOTE, 4 * _LS_REMOTE + REMOTE_BYTES)


def _pad_mask(words: int, partial: dict[int, int], mode_words: slice) -> np.ndarray:
    """(words,) <u4: all ones, except 0 over the padding bytes of the CDR sample (pads are no data)."""
    m = np.full(words, 0xFFFFFFFF, dtype="<u4")
    for i, v in partial.items():
        m[i] = v
    m[mode_words] = 0xFF  # a u8 mode followed by 3 padding bytes
    return m


# LowCmd_: byte 7 (after motor 0's mode), the 3 bytes after every other motor's mode
_LC_PADS = _pad_mask(_LC_CDR_WORDS, {1: 0x00FFFFFF}, slice(1 + _CMD_W, _LC_MOT.stop, _CMD_W))
# LowState_: 2 bytes after mode_machine, byte 75 (after motor 0's mode), 3 after every other motor's mode
_LS_PADS = _pad_mask(_LS_CDR_WORDS, {3: 0x0000FFFF, 18: 0x00FFFFFF}, slice(_LS_M0 + _LS_MW, _LS_REMOTE, _LS_MW))


class _Sample:
    """One CDR sample buffer (header set, pads zero) and its views, plus the C-layout words its CRC
    covers: u8, w (<u4 words), f (<f4 words), mv (a memoryview of the whole sample), crc_in (>u4)."""

    __slots__ = ("u8", "w", "f", "mv", "crc_in")

    def __init__(self, words: int) -> None:
        self.u8 = np.zeros(4 * words, dtype=np.uint8)
        self.u8[:4] = np.frombuffer(_CDR_LE_HEADER, dtype=np.uint8)
        self.w = self.u8.view("<u4")
        self.f = self.u8.view("<f4")
        self.mv = memoryview(self.u8)
        self.crc_in = np.zeros(words - 1, dtype=">u4")  # big-endian: filling it is the CRC's byte swap

    def load(self, data: bytes | bytearray | memoryview, typ: type, pads: np.ndarray) -> None:
        """Copy a received sample in (XCDR1 little endian; anything else goes through typ's generic
        reader once) and zero its padding, which the C layout the CRC covers packs as zeros."""
        size = self.u8.shape[0]
        if len(data) < size or data[0] != 0 or data[1] != 1:
            data = _to_xcdr1_le(data, typ, size)
        self.mv[:] = data if len(data) == size else memoryview(data)[:size]
        np.bitwise_and(self.w, pads, out=self.w)


def _to_xcdr1_le(data, typ: type, size: int) -> bytes:
    """A sample in another valid CDR encoding (big endian, XCDR2) as XCDR1 little endian (slow path)."""
    if len(data) < 4:
        raise BridgeError(f"{typ.__name__} sample: {len(data)} bytes, no CDR header")
    try:
        msg = typ.__idl__.deserialize(bytes(data))  # cyclonedds' generic reader: reads the header
    except Exception as e:  # a truncated or foreign sample: cyclonedds raises struct.error, IndexError, ...
        raise BridgeError(f"{typ.__name__} sample of {len(data)} bytes (header {bytes(data[:4]).hex()}) "
                          f"does not decode: {e}") from None
    out = lowcmd_to_cdr(msg) if typ is LowCmd_ else lowstate_to_cdr(msg)
    assert len(out) == size
    return out


def _lowcmd_crc(s: _Sample, w1: int) -> int:
    """The CRC of the LowCmd_ sample in s (w1: its word 1, padding zero) over its C layout: mode_pr,
    mode_machine, 2 pad; motor 0's mode, 3 pad; from motor 0's q on the CDR words as they are."""
    c = s.crc_in
    c[0] = w1 & 0xFFFF
    c[1] = w1 >> 16
    c[2:] = s.w[2:-1]
    return crc32_words_be(c)


def _lowstate_crc(s: _Sample) -> int:
    """The CRC of the LowState_ sample in s (padding zero) over its C layout: the CDR words one word
    earlier up to the IMU's int16 temperature, which the C layout pads to a word before motor 0's mode;
    from motor 0's q on the CDR words as they are."""
    c, w = s.crc_in, s.w
    c[:17] = w[1:18]
    w18 = int(w[18])
    c[17] = w18 & 0xFFFF
    c[18] = w18 >> 16
    c[19:] = w[19:-1]
    return crc32_words_be(c)


class LowCmdInfo(NamedTuple):
    """What LowCmdCodec.decode_into read besides the command.

    crc_ok: the crc matched (None: not checked); on False the command was left untouched.
    modes: (n,) uint8, each motor's mode (0 = off): the codec's array, valid until its next decode."""

    crc_ok: bool | None
    mode_machine: int
    mode_pr: int
    modes: np.ndarray


class LowStateInfo(NamedTuple):
    """What LowStateCodec.decode_into read besides the state. crc_ok: the crc matched (None: not
    checked); on False the state was left untouched. crc: the sample's crc word (0 from a simulator that
    leaves it unset)."""

    crc_ok: bool | None
    mode_machine: int
    mode_pr: int
    tick: int
    crc: int = -1


def _u8(v: int, name: str, where: str) -> int:
    if not 0 <= v <= 255:
        raise ConfigError(f"{where}: {name} must be 0..255 (uint8), got {v}")
    return int(v)


def _need_n(cmd_or_state_n: int, n: int, where: str) -> None:
    if cmd_or_state_n != n:
        raise ConfigError(f"{where}: built for {n} motors, got {cmd_or_state_n}")


class LowCmdCodec:
    """JointCommand <-> the LowCmd_ CDR sample (XCDR1 little endian, 1004 bytes, crc included) for the
    first n motor slots, through preallocated buffers: the same bytes as ``make_lowcmd(...).serialize()``.

    ``encode`` returns a memoryview of the codec's send buffer: it stays valid until the next ``encode``
    and the codec owns it. A transport's ``publisher_bytes`` copies it before returning (DDS write, Zenoh
    put), so hand it straight over; keep ``bytes(view)`` to hold on to it. ``decode_into`` copies a
    received sample into the codec's receive buffer and fills the caller's command: it keeps neither.

    enabled: (n,) bool, the motors ``encode`` switches on when it is given no mask of its own (default:
    all n). A fixed mask given here is written once, not at every encode.
    """

    def __init__(self, n: int, enabled: np.ndarray | None = None) -> None:
        _check_n(n, "LowCmdCodec")
        self.n = n
        self._tx, self._rx = _Sample(_LC_CDR_WORDS), _Sample(_LC_CDR_WORDS)
        # (n, 5) float32 views of q, dq, tau, kp, kd in the motor slots
        self._tx_cmd = self._tx.f[_LC_MOT].reshape(N_SLOTS, _CMD_W)[:n, 1:6]
        self._rx_cmd = self._rx.f[_LC_MOT].reshape(N_SLOTS, _CMD_W)[:n, 1:6]
        self._mode_byte = _LC_MODE_BYTE[:n].copy()
        self._modes = np.zeros(n, dtype=np.uint8)
        self._off = np.zeros(n, dtype=bool)
        self._default_on = np.ones(n, dtype=bool) if enabled is None else self._mask(enabled).copy()
        self._tx.u8[self._mode_byte] = self._default_on
        self._tx_default = True  # the send buffer's modes are those of the default mask

    def _mask(self, enabled: np.ndarray) -> np.ndarray:
        if enabled.shape != (self.n,):
            raise ConfigError(f"LowCmdCodec: enabled has shape {enabled.shape}, expected ({self.n},)")
        return enabled if enabled.dtype == bool else enabled.astype(bool)

    def encode(self, cmd: JointCommand, *, mode_machine: int, enabled: np.ndarray | None = None,
               mode_pr: int = 0) -> memoryview:
        """The CDR sample of cmd with its crc set; semantics of ``make_lowcmd`` (enabled: (n,) bool,
        which motors get mode 1, default the codec's mask; slots n..34 are off and zero; values rounded
        to float32; non-finite values are not filtered: that is the safety layer's job)."""
        n, tx = self.n, self._tx
        mm = _u8(mode_machine, "mode_machine", "LowCmdCodec.encode")
        mp = _u8(mode_pr, "mode_pr", "LowCmdCodec.encode")
        on = None if enabled is None else self._mask(enabled)
        p = _packed_rows(cmd, n)
        if p is not None:
            np.copyto(self._tx_cmd, p.T)
        else:
            for k, a in enumerate(_command_fields(cmd, n)):
                self._tx_cmd[:, k] = a
        if on is not None:
            tx.u8[self._mode_byte] = on
            self._tx_default = False
        elif not self._tx_default:
            tx.u8[self._mode_byte] = self._default_on
            self._tx_default = True
        w1 = mp | mm << 8 | int(tx.u8[6]) << 16
        tx.w[1] = w1
        tx.w[-1] = _lowcmd_crc(tx, w1)
        return tx.mv

    def decode_into(self, data: bytes | bytearray | memoryview, out: JointCommand, *,
                    check_crc: bool = True) -> LowCmdInfo:
        """A received LowCmd_ sample -> out (n motors, float64), as ``lowcmd_to_command``: a motor with mode
        0 comes back limp (kp, kd, tau 0; q and dq as sent). With check_crc and a wrong crc, out is left
        as it was. Raises BridgeError on a sample that is no LowCmd_."""
        n, rx = self.n, self._rx
        _need_n(out.n, n, "LowCmdCodec.decode_into")
        rx.load(data, LowCmd_, _LC_PADS)
        w1 = int(rx.w[1])
        np.take(rx.u8, self._mode_byte, out=self._modes)
        ok = None
        if check_crc:
            ok = _lowcmd_crc(rx, w1) == int(rx.w[-1])
            if not ok:
                return LowCmdInfo(False, (w1 >> 8) & 0xFF, w1 & 0xFF, self._modes)
        np.equal(self._modes, 0, out=self._off)
        p = _packed_rows(out, n)
        if p is not None:
            np.copyto(p, self._rx_cmd.T)
            np.copyto(p[2:5], 0.0, where=self._off)
        else:
            fields = _command_fields(out, n)
            for k, a in enumerate(fields):
                np.copyto(a, self._rx_cmd[:, k])
            for a in fields[2:]:
                np.copyto(a, 0.0, where=self._off)
        return LowCmdInfo(ok, (w1 >> 8) & 0xFF, w1 & 0xFF, self._modes)


def _packed_rows(cmd: JointCommand, n: int) -> np.ndarray | None:
    """cmd.packed, (5, n), when cmd's five arrays are still views of its buffer (one numpy call then copies
    them all); None when it has none, or when a field was replaced by another array since (its values
    are in that array, not in packed)."""
    p = cmd.packed
    if p is None or p.shape != (5, n):
        return None
    owner = p if p.base is None else p.base  # a view's base is the array that owns the memory
    if cmd.q.base is owner and cmd.dq.base is owner and cmd.tau.base is owner and cmd.kp.base is owner \
            and cmd.kd.base is owner:  # fmt: skip
        return p
    return None


def _command_fields(cmd: JointCommand, n: int) -> tuple[np.ndarray, ...]:
    fields = (cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd)
    if any(a.shape != (n,) for a in fields):
        raise ConfigError(f"JointCommand arrays must all be ({n},): q {cmd.q.shape}, dq {cmd.dq.shape}, "
                          f"tau {cmd.tau.shape}, kp {cmd.kp.shape}, kd {cmd.kd.shape}")
    return fields


class LowStateCodec:
    """RobotState <-> the LowState_ CDR sample (XCDR1 little endian, 2092 bytes, crc included) for the
    first n motor slots, through preallocated buffers: the same bytes as ``make_lowstate(...).serialize()``
    and the same values as ``lowstate_to_state``. Buffer ownership as in LowCmdCodec: ``encode``'s
    memoryview is valid until the next ``encode``; ``decode_into`` keeps nothing of ``data``.
    """

    def __init__(self, n: int) -> None:
        _check_n(n, "LowStateCodec")
        self.n = n
        self._tx, self._rx = _Sample(_LS_CDR_WORDS), _Sample(_LS_CDR_WORDS)
        self._tx_mot = self._tx.w[_LS_MOT].reshape(N_SLOTS, _LS_MW)[:n]  # (n, 14) u32 words of each motor
        self._rx_mot = self._rx.w[_LS_MOT].reshape(N_SLOTS, _LS_MW)[:n]
        self._tx_motf, self._rx_motf = self._tx_mot.view("<f4"), self._rx_mot.view("<f4")
        self._tx_temp = self._tx_mot.view("<i2")[:, 10:12]  # (n, 2) the two int16 temperatures (word 5)
        self._rx_temp = self._rx_mot.view("<i2")[:, 10:12]
        self._tx_i16 = self._tx.u8.view("<i2")
        self._mode_byte = _LS_MODE_BYTE[:n].copy()
        self._temp = np.zeros(n)  # scratch: temperatures rounded and clipped before the int16 cast
        self._nan = np.zeros(n, dtype=bool)
        self._own: tuple[np.ndarray, ...] = ()  # the arrays of the last new_state(), see decode_into
        self._own_joints = self._own_imu = np.zeros(0)

    def encode(self, state: RobotState, *, mode_machine: int, tick: int, mode_pr: int = 0,
               version: tuple[int, int] = (0, 0), imu_temperature: int = 0,
               motor_mode: np.ndarray | None = None) -> memoryview:
        """The CDR sample of state with its crc set; semantics of ``make_lowstate`` (rpy from the
        quaternion; both int16 temperatures from motor_temp, rounded, NaN 0, 0 when absent; motorstate
        from motor_fault; mode from motor_mode, default 0; the 40 remote bytes; ddq, vol, sensor 0)."""
        n, tx, mot = self.n, self._tx, self._tx_mot
        _need_n(state.n, n, "LowStateCodec.encode")
        mm = _u8(mode_machine, "mode_machine", "LowStateCodec.encode")
        mp = _u8(mode_pr, "mode_pr", "LowStateCodec.encode")
        if not 0 <= tick <= 0xFFFFFFFF:
            raise BridgeError(f"LowStateCodec.encode: tick must fit uint32, got {tick}")
        if not -32768 <= imu_temperature <= 32767:
            raise BridgeError(f"LowStateCodec.encode: imu_temperature must fit int16, got {imu_temperature}")
        remote = state.remote
        if len(remote) != REMOTE_BYTES:
            raise BridgeError(f"LowStateCodec.encode: RobotState.remote must be {REMOTE_BYTES} bytes, "
                              f"got {len(remote)}")
        w, f = tx.w, tx.f
        w[1], w[2] = int(version[0]), int(version[1])
        w[3] = mp | mm << 8
        w[4] = int(tick)
        quat = np.asarray(state.quat_wxyz, dtype=np.float64)
        f[_LS_QUAT] = quat
        f[_LS_GYRO] = state.gyro
        f[_LS_ACC] = state.acc
        f[_LS_RPY] = quat_to_rpy(*quat.tolist())
        self._tx_i16[_LS_IMU_TEMP_I16] = imu_temperature
        tx.u8[self._mode_byte] = 0 if motor_mode is None else motor_mode
        mf = self._tx_motf
        mf[:, 1] = state.q
        mf[:, 2] = state.dq
        mf[:, 4] = state.tau_est
        if state.motor_temp is None:
            self._tx_temp[:] = 0
        else:
            t = self._temp
            np.rint(state.motor_temp, out=t)
            np.maximum(t, -32768.0, out=t)  # np.clip would cost three times these two
            np.minimum(t, 32767.0, out=t)
            np.copyto(t, 0.0, where=np.isnan(t, out=self._nan))
            self._tx_temp[:] = t[:, None]
        if state.motor_fault is None:
            mot[:, 9] = 0
        else:
            np.copyto(mot[:, 9], state.motor_fault, casting="unsafe")  # fault bits: u32 on the wire
        tx.mv[_LS_REMOTE_BYTES] = remote
        w[-1] = _lowstate_crc(tx)
        return tx.mv

    def new_state(self) -> RobotState:
        """A RobotState with every array decode_into fills (motor_temp and motor_fault included), laid
        out so that decode_into fills it with fewer numpy calls: q, dq, tau_est are rows of one (4, n)
        array (in the wire's order q, dq, ddq, tau_est) and quat_wxyz, gyro, acc parts of one (10,) array.
        That holds for the state the latest new_state() returned, while its arrays are not replaced."""
        n = self.n
        joints, imu = np.zeros((4, n)), np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 9.81])
        s = RobotState(t=0.0, tick=0, q=joints[0], dq=joints[1], tau_est=joints[3], quat_wxyz=imu[0:4],
                       gyro=imu[4:7], acc=imu[7:10], motor_temp=np.zeros(n), motor_fault=np.zeros(n, dtype=np.int64))
        self._own = (s.q, s.dq, s.tau_est, s.quat_wxyz, s.gyro, s.acc)
        self._own_joints, self._own_imu = joints, imu
        return s

    def decode_into(self, data: bytes | bytearray | memoryview, out: RobotState, t: float, *,
                    check_crc: bool = True, zero_crc_ok: bool = False) -> LowStateInfo:
        """A received LowState_ sample -> out, in place (q, dq, tau_est, quat_wxyz, gyro, acc, motor_temp,
        motor_fault arrays filled; remote, tick, t set), as ``lowstate_to_state``: float64, motor_temp the
        larger of the two int16 temperatures, motor_fault the motorstate bits. motor_temp / motor_fault
        are allocated once when out has none. With check_crc and a wrong crc, out is left as it was, unless
        zero_crc_ok and the crc word is 0 (a simulator that never sets it: decoded, crc_ok None).
        Raises BridgeError on a sample that is no LowState_."""
        n, rx = self.n, self._rx
        _need_n(out.n, n, "LowStateCodec.decode_into")
        rx.load(data, LowState_, _LS_PADS)
        w = rx.w
        w3, tick = int(w[3]), int(w[4])
        ok = None
        if check_crc:
            ok = _lowstate_crc(rx) == int(w[-1])
            if not ok:
                if not (zero_crc_ok and int(w[-1]) == 0):
                    return LowStateInfo(False, (w3 >> 8) & 0xFF, w3 & 0xFF, tick, int(w[-1]))
                ok = None
        f, mf = rx.f, self._rx_motf
        own = self._own
        if own and out.q is own[0] and out.dq is own[1] and out.tau_est is own[2] and out.quat_wxyz is own[3] \
                and out.gyro is own[4] and out.acc is own[5]:  # fmt: skip
            np.copyto(self._own_joints, mf[:, 1:5].T)  # q, dq, ddq, tau_est in one call
            np.copyto(self._own_imu, f[_LS_QUAT_TO_ACC])  # quaternion, gyroscope, accelerometer
        else:
            np.copyto(out.q, mf[:, 1])
            np.copyto(out.dq, mf[:, 2])
            np.copyto(out.tau_est, mf[:, 4])
            np.copyto(out.quat_wxyz, f[_LS_QUAT])
            np.copyto(out.gyro, f[_LS_GYRO])
            np.copyto(out.acc, f[_LS_ACC])
        if out.motor_temp is None:
            out.motor_temp = np.zeros(n)
        if out.motor_fault is None:
            out.motor_fault = np.zeros(n, dtype=np.int64)
        np.maximum(self._rx_temp[:, 0], self._rx_temp[:, 1], out=out.motor_temp)
        np.copyto(out.motor_fault, self._rx_mot[:, 9])
        out.remote = rx.mv[_LS_REMOTE_BYTES].tobytes()
        out.tick = tick
        out.t = float(t)
        return LowStateInfo(ok, (w3 >> 8) & 0xFF, w3 & 0xFF, tick, int(w[-1]))
