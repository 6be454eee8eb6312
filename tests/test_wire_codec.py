"""The bytes <-> numpy codecs of the G1 wire, held to cyclonedds' generic IDL serialiser and to the pure-Python
table CRC on random messages; the transports' bytes path; invalid DDS samples; the G1 bridge on the codecs.

The expected messages are built here from their parts (float32 rounding, the C layout the CRC covers as a
struct format of this file, ``crc32_words_table``), and serialised by ``idl.IdlStruct.serialize``, the
generic machinery, not the project's fast ``serialize`` overrides.
"""

from __future__ import annotations

import gc
import math
import os
import socket
import struct
import time

import cyclonedds.idl as idl
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gvhc.bridges import unitree_hg as hg
from gvhc.bridges.crc import crc32_words_table
from gvhc.bridges.sim_messages import GroundTruth_, ground_truth_from_cdr, ground_truth_to_cdr
from gvhc.runtime.errors import BridgeError, ConfigError
from gvhc.runtime.records import BasePose, JointCommand, RobotState
from gvhc.runtime.spatial import quat_to_rpy
from tests.wire_helpers import LOOPBACK_XML, until

FAST = settings(max_examples=40, deadline=None)
N35 = 35
# the C layouts as Unitree's C++ structs pack them (4-byte aligned): what the CRC is defined over
C_LOWCMD = struct.Struct("<2B2x" + "B3x5fI" * N35 + "5I")
C_LOWSTATE = struct.Struct("<2I2B2xI" + "13fh2x" + "B3x4f2hf7I" * N35 + "40s5I")


def f32(x: float) -> float:
    return float(np.float32(x))


def generic(msg) -> bytes:
    """cyclonedds' own serialiser (IdlStruct's, not the override on LowCmd_ / LowState_)."""
    return idl.IdlStruct.serialize(msg)


def table_crc(c_struct: struct.Struct, flat: list) -> int:
    return crc32_words_table(c_struct.pack(*flat)[:-4])


# ---------------------------------------------------------------------------------------- messages
def expected_lowcmd(cmd: JointCommand, modes: list[int], mm: int, mp: int) -> hg.LowCmd_:
    """The LowCmd_ a command should become: first n slots from cmd (float32), the rest off and zero."""
    n = cmd.n
    rows = [(modes[i], *(f32(getattr(cmd, k)[i]) for k in ("q", "dq", "tau", "kp", "kd")), 0) if i < n
            else (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0) for i in range(N35)]  # fmt: skip
    crc = table_crc(C_LOWCMD, [mp, mm, *(v for r in rows for v in r), 0, 0, 0, 0, 0])
    return hg.LowCmd_(mp, mm, [hg.MotorCmd_(*r) for r in rows], [0, 0, 0, 0], crc)


def expected_temp(x: float) -> int:
    return 0 if math.isnan(x) else int(min(max(round(x), -32768), 32767))  # round: half to even, as rint


def expected_lowstate(s: RobotState, mm: int, mp: int, tick: int, version: tuple[int, int], imu_temp: int,
                      motor_mode: list[int]) -> hg.LowState_:
    n = s.n
    rpy = quat_to_rpy(*[float(v) for v in s.quat_wxyz])
    imu = [*map(f32, s.quat_wxyz), *map(f32, s.gyro), *map(f32, s.acc), *map(f32, rpy)]
    motors = []
    for i in range(N35):
        if i < n:
            t = expected_temp(float(s.motor_temp[i]))
            motors.append((motor_mode[i], f32(s.q[i]), f32(s.dq[i]), 0.0, f32(s.tau_est[i]), [t, t], 0.0, [0, 0],
                           int(s.motor_fault[i]) & 0xFFFFFFFF, [0, 0, 0, 0]))
        else:
            motors.append((0, 0.0, 0.0, 0.0, 0.0, [0, 0], 0.0, [0, 0], 0, [0, 0, 0, 0]))
    flat = [*version, mp, mm, tick, *imu, imu_temp]
    for m in motors:
        flat += [m[0], *m[1:5], *m[5], m[6], *m[7], m[8], *m[9]]
    flat += [s.remote, 0, 0, 0, 0, 0]
    crc = table_crc(C_LOWSTATE, flat)
    return hg.LowState_(list(version), mp, mm, tick, hg.IMUState_(imu[0:4], imu[4:7], imu[7:10], imu[10:13], imu_temp),
                        [hg.MotorState_(*m) for m in motors], s.remote, [0, 0, 0, 0], crc)  # fmt: skip


def random_state(rng: np.random.Generator, n: int) -> RobotState:
    q = rng.standard_normal(4)
    temp = rng.uniform(-40000.0, 40000.0, n)
    temp[rng.random(n) < 0.2] = np.nan
    temp[rng.random(n) < 0.1] = 40.5  # half-way: rounds to even
    return RobotState(t=0.0, tick=0, q=rng.standard_normal(n), dq=rng.standard_normal(n) * 10,
                      tau_est=rng.standard_normal(n) * 50, quat_wxyz=q / np.linalg.norm(q), gyro=rng.standard_normal(3),
                      acc=rng.standard_normal(3) * 9.81, remote=rng.bytes(40), motor_temp=temp,
                      motor_fault=rng.integers(0, 2**32, n))  # fmt: skip


def random_lowcmd(rng: np.random.Generator, good_crc: bool) -> hg.LowCmd_:
    """Every field random, padding aside: modes 0..255, reserve words, float32 values."""
    u32 = lambda k: [int(v) for v in rng.integers(0, 2**32, k)]  # noqa: E731
    fl = lambda k: [f32(v) for v in rng.standard_normal(k) * 30]  # noqa: E731
    mode = lambda: int(rng.integers(0, 256)) if rng.random() < 0.7 else 0  # noqa: E731
    motors = [hg.MotorCmd_(mode(), *fl(5), u32(1)[0]) for _ in range(N35)]
    msg = hg.LowCmd_(int(rng.integers(0, 256)), int(rng.integers(0, 256)), motors, u32(4), u32(1)[0])
    if good_crc:
        msg.crc = crc32_words_table(hg.lowcmd_bytes(msg)[:-4])
    return msg


def random_lowstate(rng: np.random.Generator, good_crc: bool) -> hg.LowState_:
    u32 = lambda k: [int(v) for v in rng.integers(0, 2**32, k)]  # noqa: E731
    fl = lambda k: [f32(v) for v in rng.standard_normal(k) * 30]  # noqa: E731
    i16 = lambda k: [int(v) for v in rng.integers(-32768, 32768, k)]  # noqa: E731
    imu = hg.IMUState_(fl(4), fl(3), fl(3), fl(3), i16(1)[0])
    motors = [hg.MotorState_(int(rng.integers(0, 256)), *fl(4), i16(2), fl(1)[0], u32(2), u32(1)[0], u32(4))
              for _ in range(N35)]  # fmt: skip
    msg = hg.LowState_(u32(2), int(rng.integers(0, 256)), int(rng.integers(0, 256)), u32(1)[0], imu, motors,
                       rng.bytes(40), u32(4), u32(1)[0])  # fmt: skip
    if good_crc:
        msg.crc = crc32_words_table(hg.lowstate_bytes(msg)[:-4])
    return msg


# ------------------------------------------------------------------------------------------ LowCmd_
@FAST
@given(n=st.integers(0, 35), seed=st.integers(0, 2**31), mm=st.integers(0, 255), mp=st.integers(0, 255),
       packed=st.booleans(), codec_mask=st.booleans(), given_masks=st.lists(st.booleans(), min_size=3, max_size=3))
def test_lowcmd_encode_is_the_generic_serialisation(n, seed, mm, mp, packed, codec_mask, given_masks) -> None:
    """Three encodes through one codec (the buffer is reused: nothing of one may linger in the next), each
    with a mask of its own or the codec's (given at construction, or all on)."""
    rng = np.random.default_rng(seed)
    default = rng.integers(0, 2, n).astype(bool) if codec_mask else np.ones(n, dtype=bool)
    codec = hg.LowCmdCodec(n, enabled=default if codec_mask else None)
    for own_mask in given_masks:
        data = rng.standard_normal((5, n)) * np.array([[1.0], [5.0], [20.0], [100.0], [3.0]])
        cmd = JointCommand.from_packed(data) if packed else JointCommand(*(row.copy() for row in data))
        enabled = rng.integers(0, 2, n).astype(bool) if own_mask else None
        view = codec.encode(cmd, mode_machine=mm, mode_pr=mp, enabled=enabled)
        on = default if enabled is None else enabled
        want = expected_lowcmd(cmd, [int(e) for e in on], mm, mp)
        assert isinstance(view, memoryview) and len(view) == 1004
        assert bytes(view) == generic(want)
        assert struct.unpack_from("<I", view, 1000)[0] == want.crc  # the table CRC over the C layout
        assert bytes(view) == hg.make_lowcmd(cmd, mode_machine=mm, mode_pr=mp, enabled=on).serialize()


@FAST
@given(seed=st.integers(0, 2**31), n=st.integers(0, 35), good=st.booleans(), packed=st.booleans())
def test_lowcmd_decode_recovers_every_field(seed, n, good, packed) -> None:
    rng = np.random.default_rng(seed)
    msg = random_lowcmd(rng, good)
    codec = hg.LowCmdCodec(n)
    out = JointCommand.from_packed(np.full((5, n), 7.0))
    if not packed:
        out = JointCommand(*(row.copy() for row in out.packed))
    info = codec.decode_into(generic(msg), out)
    assert info.crc_ok is good and (info.mode_machine, info.mode_pr) == (msg.mode_machine, msg.mode_pr)
    np.testing.assert_array_equal(info.modes, [m.mode for m in msg.motor_cmd[:n]])
    if not good:
        assert all(np.all(a == 7.0) for a in (out.q, out.dq, out.tau, out.kp, out.kd)), "a bad crc leaves out as it was"
        info = codec.decode_into(generic(msg), out, check_crc=False)
        assert info.crc_ok is None
    on = np.array([m.mode != 0 for m in msg.motor_cmd[:n]], dtype=bool)
    for k in ("q", "dq"):
        np.testing.assert_array_equal(getattr(out, k), [getattr(m, k) for m in msg.motor_cmd[:n]])
    for k in ("tau", "kp", "kd"):  # a motor with mode 0 comes back limp
        np.testing.assert_array_equal(getattr(out, k), np.where(on, [getattr(m, k) for m in msg.motor_cmd[:n]], 0.0))
    ref = hg.lowcmd_to_command(msg, n)
    np.testing.assert_array_equal(np.stack([out.q, out.dq, out.tau, out.kp, out.kd]),
                                  np.stack([ref.q, ref.dq, ref.tau, ref.kp, ref.kd]))  # fmt: skip


def test_lowcmd_decode_limp_even_for_nan_and_other_encodings() -> None:
    from cyclonedds.idl._support import Endianness

    rng = np.random.default_rng(5)
    msg = random_lowcmd(rng, True)
    msg.motor_cmd[0] = hg.MotorCmd_(0, 1.0, 2.0, math.nan, math.inf, -math.inf, 0)
    msg.crc = crc32_words_table(hg.lowcmd_bytes(msg)[:-4])
    codec = hg.LowCmdCodec(35)
    le = JointCommand.zero_torque(35)
    assert codec.decode_into(generic(msg), le).crc_ok
    assert (le.q[0], le.dq[0], le.tau[0], le.kp[0], le.kd[0]) == (1.0, 2.0, 0.0, 0.0, 0.0)
    for other in (idl.IdlStruct.serialize(msg, endianness=Endianness.Big),
                  idl.IdlStruct.serialize(msg, use_version_2=True)):
        assert other[:2] != b"\x00\x01"
        out = JointCommand.zero_torque(35)
        assert codec.decode_into(other, out).crc_ok
        np.testing.assert_array_equal(out.packed, le.packed)
    for bad in (generic(msg)[:600], b"\x00\x01\x00\x00", b"", b"\x00\x00\x00\x00" + bytes(20)):
        with pytest.raises(BridgeError):
            codec.decode_into(bad, JointCommand.zero_torque(35))


def test_padding_bytes_on_the_wire_do_not_count_as_in_the_object_path() -> None:
    """The C layout packs padding as zeros; a sender's padding bytes are no data (nor are they in the CRC)."""
    rng = np.random.default_rng(6)
    cmd_msg, state_msg = random_lowcmd(rng, True), random_lowstate(rng, True)
    cmd_b, state_b = bytearray(generic(cmd_msg)), bytearray(generic(state_msg))
    for off in (7, 4 + 28 + 1, 4 + 28 * 34 + 3):  # after motor 0's mode; after motors 1 and 34's
        cmd_b[off] = 0xA5
    for off in (4 + 10, 4 + 11, 75, 72 + 56 + 2, 72 + 56 * 34 + 3):  # after mode_machine; after the modes
        state_b[off] = 0x5A
    assert hg.crc_ok(hg.LowCmd_.deserialize(bytes(cmd_b))) and hg.crc_ok(hg.LowState_.deserialize(bytes(state_b)))
    out = JointCommand.zero_torque(35)
    assert hg.LowCmdCodec(35).decode_into(cmd_b, out).crc_ok
    np.testing.assert_array_equal(hg.LowCmdCodec(35).decode_into(cmd_b, out).modes, [m.mode for m in cmd_msg.motor_cmd])
    codec = hg.LowStateCodec(35)
    s = codec.new_state()
    assert codec.decode_into(state_b, s, 0.0).crc_ok
    assert s.motor_fault[0] == state_msg.motor_state[0].motorstate


def test_lowcmd_codec_errors() -> None:
    codec = hg.LowCmdCodec(29)
    cmd = JointCommand.zero_torque(29)
    with pytest.raises(ConfigError, match="35"):
        hg.LowCmdCodec(36)
    with pytest.raises(ConfigError, match="mode_machine"):
        codec.encode(cmd, mode_machine=256)
    with pytest.raises(ConfigError, match="mode_pr"):
        codec.encode(cmd, mode_machine=5, mode_pr=-1)
    with pytest.raises(ConfigError, match="enabled"):
        codec.encode(cmd, mode_machine=5, enabled=np.ones(12, bool))
    with pytest.raises(ConfigError):
        codec.encode(JointCommand.zero_torque(12), mode_machine=5)
    with pytest.raises(ConfigError):
        codec.decode_into(bytes(codec.encode(cmd, mode_machine=5)), JointCommand.zero_torque(12))
    # a packed command whose field was replaced by another array: the field's values go out
    stale = JointCommand.from_packed(np.zeros((5, 29)))
    stale.kp = np.full(29, 40.0)
    assert bytes(codec.encode(stale, mode_machine=5)) == hg.make_lowcmd(stale, mode_machine=5).serialize()
    back = JointCommand.from_packed(np.zeros((5, 29)))
    back.kd = np.zeros(29)
    codec.decode_into(bytes(codec.encode(JointCommand.damping(np.zeros(29), np.full(29, 3.0)), mode_machine=5)), back)
    assert np.all(back.kd == 3.0)
    # enabled given as numbers: nonzero is on, as make_lowcmd reads it
    en = np.arange(29) % 3
    want = hg.make_lowcmd(cmd, mode_machine=5, enabled=en).serialize()
    assert bytes(codec.encode(cmd, mode_machine=5, enabled=en)) == want


# ---------------------------------------------------------------------------------------- LowState_
@FAST
@given(n=st.integers(1, 35), seed=st.integers(0, 2**31), mm=st.integers(0, 255), mp=st.integers(0, 255),
       tick=st.integers(0, 2**32 - 1), imu_temp=st.integers(-32768, 32767), with_mode=st.booleans())  # fmt: skip
def test_lowstate_encode_is_the_generic_serialisation(n, seed, mm, mp, tick, imu_temp, with_mode) -> None:
    rng = np.random.default_rng(seed)
    codec = hg.LowStateCodec(n)
    for _ in range(2):  # the second encode reuses the buffer
        s = random_state(rng, n)
        version = (int(rng.integers(0, 2**32)), int(rng.integers(0, 2**32)))
        motor_mode = rng.integers(0, 256, n) if with_mode else None
        view = codec.encode(s, mode_machine=mm, tick=tick, mode_pr=mp, version=version, imu_temperature=imu_temp,
                            motor_mode=motor_mode)  # fmt: skip
        modes = [0] * n if motor_mode is None else list(motor_mode)
        want = expected_lowstate(s, mm, mp, tick, version, imu_temp, modes)
        assert isinstance(view, memoryview) and len(view) == 2092
        assert bytes(view) == generic(want)
        assert struct.unpack_from("<I", view, 2088)[0] == want.crc
        assert bytes(view) == hg.make_lowstate(s, mode_machine=mm, tick=tick, mode_pr=mp, version=version,
                                               imu_temperature=imu_temp, motor_mode=motor_mode).serialize()  # fmt: skip
        with_mode = not with_mode


def test_lowstate_encode_without_temperatures_or_faults_is_zero_there() -> None:
    rng = np.random.default_rng(7)
    codec = hg.LowStateCodec(29)
    codec.encode(random_state(rng, 29), mode_machine=5, tick=1)  # leaves temperatures and faults in the buffer
    s = random_state(rng, 29)
    s.motor_temp = s.motor_fault = None
    msg = hg.LowState_.deserialize(bytes(codec.encode(s, mode_machine=5, tick=2)))
    assert all(m.temperature == [0, 0] and m.motorstate == 0 and m.mode == 0 for m in msg.motor_state)
    assert hg.crc_ok(msg)
    with pytest.raises(BridgeError, match="40 bytes"):
        s.remote = bytes(39)
        codec.encode(s, mode_machine=5, tick=2)
    s.remote = bytes(40)
    with pytest.raises(BridgeError, match="uint32"):
        codec.encode(s, mode_machine=5, tick=2**32)
    with pytest.raises(ConfigError, match="mode_machine"):
        codec.encode(s, mode_machine=300, tick=2)
    with pytest.raises(ConfigError):
        codec.encode(RobotState.zeros(12), mode_machine=5, tick=2)


@FAST
@given(seed=st.integers(0, 2**31), n=st.integers(1, 35), good=st.booleans(), own=st.booleans())
def test_lowstate_decode_recovers_every_field(seed, n, good, own) -> None:
    rng = np.random.default_rng(seed)
    msg = random_lowstate(rng, good)
    codec = hg.LowStateCodec(n)
    out = codec.new_state() if own else RobotState.zeros(n)  # the fast path and the general one
    before = out.q.copy(), out.quat_wxyz.copy()
    info = codec.decode_into(generic(msg), out, 2.5)
    assert info.crc_ok is good
    assert (info.mode_machine, info.mode_pr, info.tick) == (msg.mode_machine, msg.mode_pr, msg.tick)
    if not good:
        np.testing.assert_array_equal(out.q, before[0])
        np.testing.assert_array_equal(out.quat_wxyz, before[1])
        assert codec.decode_into(generic(msg), out, 2.5, check_crc=False).crc_ok is None
    mot = msg.motor_state[:n]
    np.testing.assert_array_equal(out.q, [m.q for m in mot])
    np.testing.assert_array_equal(out.dq, [m.dq for m in mot])
    np.testing.assert_array_equal(out.tau_est, [m.tau_est for m in mot])
    np.testing.assert_array_equal(out.motor_temp, [max(m.temperature) for m in mot])
    np.testing.assert_array_equal(out.motor_fault, [m.motorstate for m in mot])
    assert out.motor_fault.dtype == np.int64 and out.q.dtype == np.float64
    np.testing.assert_array_equal(out.quat_wxyz, msg.imu_state.quaternion)
    np.testing.assert_array_equal(out.gyro, msg.imu_state.gyroscope)
    np.testing.assert_array_equal(out.acc, msg.imu_state.accelerometer)
    assert out.remote == msg.wireless_remote and out.tick == msg.tick and out.t == 2.5
    ref = hg.lowstate_to_state(msg, n, 2.5)
    for k in ("q", "dq", "tau_est", "quat_wxyz", "gyro", "acc", "motor_temp", "motor_fault"):
        np.testing.assert_array_equal(getattr(out, k), getattr(ref, k), err_msg=k)


def test_lowstate_decode_other_encodings_and_garbage() -> None:
    from cyclonedds.idl._support import Endianness

    rng = np.random.default_rng(8)
    msg = random_lowstate(rng, True)
    codec = hg.LowStateCodec(29)
    le = codec.new_state()
    codec.decode_into(generic(msg), le, 0.0)
    for other in (idl.IdlStruct.serialize(msg, endianness=Endianness.Big),
                  idl.IdlStruct.serialize(msg, use_version_2=True)):
        out = RobotState.zeros(29)
        assert codec.decode_into(other, out, 0.0).crc_ok
        np.testing.assert_array_equal(out.q, le.q)
        assert out.remote == le.remote
    data = bytearray(generic(msg))
    data[2000] ^= 0x10
    assert codec.decode_into(data, RobotState.zeros(29), 0.0).crc_ok is False
    for bad in (generic(msg)[:1000], bytes(3), b"\x00\x01\x00\x00" + bytes(100)):
        with pytest.raises(BridgeError):
            codec.decode_into(bad, RobotState.zeros(29), 0.0)


def test_decode_keeps_no_reference_to_the_sample() -> None:
    codec = hg.LowStateCodec(29)
    s = random_state(np.random.default_rng(9), 29)
    data = bytearray(codec.encode(s, mode_machine=5, tick=3))
    out = codec.new_state()
    codec.decode_into(data, out, 0.0)
    q = out.q.copy()
    data[:] = bytes(len(data))
    codec.encode(RobotState.zeros(29), mode_machine=5, tick=4)
    np.testing.assert_array_equal(out.q, q)


def test_crc_ok_on_an_invalid_sample_is_false() -> None:
    from cyclonedds.internal import InvalidSample

    assert hg.crc_ok(InvalidSample(None, None)) is False
    with pytest.raises(TypeError):
        hg.crc_ok(b"not a message")  # type: ignore[arg-type]


def test_ground_truth_bytes_are_the_generic_serialisation() -> None:
    from cyclonedds.idl._support import Endianness

    gt = BasePose(np.array([1.5, -2.0, 0.78]), np.array([0.9, 0.1, -0.2, 0.3]), np.array([0.5, 0.0, -0.1]))
    b = ground_truth_to_cdr(123, gt)
    msg = GroundTruth_(123, gt.pos_w.tolist(), gt.quat_wxyz.tolist(), gt.lin_vel_b.tolist())
    assert b == generic(msg)
    for data in (b, idl.IdlStruct.serialize(msg, endianness=Endianness.Big)):
        tick, back = ground_truth_from_cdr(data)
        assert tick == 123
        np.testing.assert_array_equal(back.pos_w, gt.pos_w)
        np.testing.assert_array_equal(back.quat_wxyz, gt.quat_wxyz)
        np.testing.assert_array_equal(back.lin_vel_b, gt.lin_vel_b)
    with pytest.raises(BridgeError):
        ground_truth_from_cdr(b"\x00\x00\x00\x00" + bytes(8))


# --------------------------------------------------------------------------------- real transports
def _domain(offset: int) -> int:
    return 100 + (os.getpid() + offset) % 100  # per pytest process, apart from test_unitree_hg's


def test_dds_bytes_path_is_the_object_path_on_the_wire(monkeypatch: pytest.MonkeyPatch) -> None:
    """Bytes written raw arrive as the same LowCmd_ object; objects written arrive as the same bytes."""
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK_XML)
    from gvhc.bridges.transport import DdsTransport

    dom = _domain(0)
    a, b = DdsTransport(dom), DdsTransport(dom)  # two participants in one process
    try:
        raw_pub, obj_pub = a.publisher_bytes(hg.TOPIC_LOWCMD, hg.LowCmd_), a.publisher(hg.TOPIC_LOWSTATE, hg.LowState_)
        obj_sub = b.subscribe(hg.TOPIC_LOWCMD, hg.LowCmd_)
        raw_sub = b.subscribe_latest_bytes(hg.TOPIC_LOWSTATE, hg.LowState_)
        rng = np.random.default_rng(10)
        cmd = JointCommand.from_packed(rng.standard_normal((5, 29)))
        view = hg.LowCmdCodec(29).encode(cmd, mode_machine=5)
        got = until(lambda: (raw_pub(view), obj_sub.take())[1])
        assert got == hg.make_lowcmd(cmd, mode_machine=5) and hg.crc_ok(got)
        state_msg = random_lowstate(rng, True)
        data = until(lambda: (obj_pub(state_msg), raw_sub.take())[1])
        assert data == generic(state_msg)
        assert obj_sub.invalid == raw_sub.invalid == 0
    finally:
        a.close()
        b.close()


def test_dds_invalid_samples_are_skipped_and_counted(monkeypatch: pytest.MonkeyPatch, g1_cfg) -> None:
    """The writer of a second participant goes away: Cyclone hands the readers a sample without data.
    The readers (bytes, objects, and the G1 bridge on them) skip it, count it, and raise nothing."""
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK_XML)
    from gvhc.bridges.g1_bridge import G1Bridge
    from gvhc.bridges.transport import DdsTransport

    dom = _domain(1)
    robot_side, runtime_side = DdsTransport(dom), DdsTransport(dom)
    try:
        bridge = G1Bridge(g1_cfg, runtime_side)
        obj_sub = runtime_side.subscribe(hg.TOPIC_LOWSTATE, hg.LowState_)
        pub = robot_side.publisher_bytes(hg.TOPIC_LOWSTATE, hg.LowState_)
        cmd_sub = robot_side.subscribe_latest_bytes(hg.TOPIC_LOWCMD, hg.LowCmd_)
        codec = hg.LowStateCodec(g1_cfg.n)
        sent = random_state(np.random.default_rng(11), g1_cfg.n)
        view = codec.encode(sent, mode_machine=g1_cfg.mode_machine, tick=7)
        state = until(lambda: (pub(view), bridge.read())[1])
        assert state is not None and state.tick == 7 and bridge.mode_machine == g1_cfg.mode_machine
        np.testing.assert_array_equal(state.q, np.float32(sent.q))
        assert until(lambda: (pub(view), obj_sub.take())[1]) is not None
        # the bridge's command: the codec's bytes, every unlocked motor on
        cmd = JointCommand.from_packed(np.random.default_rng(12).standard_normal((5, g1_cfg.n)))
        got = until(lambda: (bridge.write(cmd), cmd_sub.take())[1])
        assert got == hg.make_lowcmd(cmd, mode_machine=g1_cfg.mode_machine, enabled=~g1_cfg.locked_mask).serialize()
        # one state object, refilled in place
        again = until(lambda: (pub(codec.encode(sent, mode_machine=g1_cfg.mode_machine, tick=8)), bridge.read())[1])
        assert again is state and state.tick == 8
        while bridge.read() is not None or obj_sub.take() is not None:
            pass
        del pub  # the writer goes away (its participant stays)
        gc.collect()
        reads = []

        def both_saw_it() -> bool:
            reads.extend((bridge.read(), obj_sub.take()))
            return bridge.invalid_samples >= 1 and obj_sub.invalid >= 1

        assert until(both_saw_it)
        assert all(r is None for r in reads) and bridge.bad_crc == 0
        assert state.tick == 8  # a read() that returned None left the state as it was
    finally:
        robot_side.close()
        runtime_side.close()


def test_g1_bridge_drops_bad_crc_and_garbage(monkeypatch: pytest.MonkeyPatch, g1_cfg) -> None:
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK_XML)
    from gvhc.bridges.g1_bridge import G1Bridge
    from gvhc.bridges.transport import DdsTransport

    dom = _domain(2)
    robot_side, runtime_side = DdsTransport(dom), DdsTransport(dom)
    try:
        bridge = G1Bridge(g1_cfg, runtime_side, publish=False)
        pub = robot_side.publisher_bytes(hg.TOPIC_LOWSTATE, hg.LowState_)
        good = bytes(hg.LowStateCodec(g1_cfg.n).encode(RobotState.zeros(g1_cfg.n), mode_machine=5, tick=1))
        bad = bytearray(good)
        bad[100] ^= 1
        reads = []
        assert until(lambda: (pub(bad), reads.append(bridge.read()), bridge.bad_crc)[2] >= 1)
        assert bridge.states == 0 and bridge.mode_machine is None and not any(reads)
        state = until(lambda: (pub(good), bridge.read())[1])
        assert state.tick == 1 and bridge.last_msg == hg.LowState_.deserialize(good)
        bridge.write(JointCommand.zero_torque(g1_cfg.n))  # publish=False: nothing, no error
        assert bridge.sent == 0
    finally:
        robot_side.close()
        runtime_side.close()


def test_zenoh_bytes_path() -> None:
    from gvhc.bridges.transport import ZenohEndpoints, ZenohTransport

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = f"tcp/127.0.0.1:{port}"
    a = ZenohTransport(ZenohEndpoints("peer", (ep,), ()))
    b = ZenohTransport(ZenohEndpoints("peer", (), (ep,)))
    try:
        raw_sub = b.subscribe_latest_bytes(hg.TOPIC_LOWCMD, hg.LowCmd_)
        obj_sub = b.subscribe(hg.TOPIC_LOWSTATE, hg.LowState_)
        pub = a.publisher_bytes(hg.TOPIC_LOWCMD, hg.LowCmd_)
        spub = a.publisher_bytes(hg.TOPIC_LOWSTATE, hg.LowState_)
        codec = hg.LowCmdCodec(29)
        view = codec.encode(JointCommand.zero_torque(29), mode_machine=5)  # a memoryview: zenoh needs bytes
        first = bytes(view)
        data = until(lambda: (pub(view), raw_sub.take())[1])
        codec.encode(JointCommand.from_packed(np.ones((5, 29))), mode_machine=5)  # the buffer is reused
        assert data == first and raw_sub.invalid == 0
        msg = random_lowstate(np.random.default_rng(13), True)
        got = until(lambda: (spub(generic(msg)), obj_sub.take())[1])
        assert got == msg
    finally:
        a.close()
        b.close()


def test_virtual_g1_survives_a_commanding_writer_going_away(monkeypatch: pytest.MonkeyPatch, g1_cfg) -> None:
    """The runtime's writer goes away mid-run (as when `gvhc run` exits): the virtual G1 skips the sample
    without data, counts it, and keeps serving (it used to die on a TypeError in crc_ok)."""
    import signal
    import threading

    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK_XML)
    from gvhc.bridges.transport import DdsTransport
    from gvhc.bridges.virtual_g1 import VirtualG1

    dom = _domain(3)
    server_side, runtime_side = DdsTransport(dom), DdsTransport(dom)
    vg = VirtualG1(g1_cfg, server_side, hang=False)
    sent = threading.Event()

    def runtime() -> None:
        pub = runtime_side.publisher_bytes(hg.TOPIC_LOWCMD, hg.LowCmd_)
        codec = hg.LowCmdCodec(g1_cfg.n)
        cmd = JointCommand.damping(np.zeros(g1_cfg.n), np.full(g1_cfg.n, 2.0))
        for _ in range(150):  # 0.3 s of commands at 500 Hz
            pub(codec.encode(cmd, mode_machine=vg.mode_machine))
            time.sleep(0.002)
        del pub  # its writer is deleted: the virtual G1 gets a sample without data
        gc.collect()
        sent.set()

    th = threading.Thread(target=runtime, daemon=True)
    sigterm = signal.getsignal(signal.SIGTERM)
    try:
        th.start()
        st = vg.run(duration_s=1.5)  # in the main thread: run() installs a SIGTERM handler
        th.join(5.0)
    finally:
        signal.signal(signal.SIGTERM, sigterm)
        vg.close()
        runtime_side.close()
    assert sent.is_set()
    assert st.commands_applied > 0 and st.dropped_bad_crc == 0 and st.invalid_samples >= 1
    assert st.timeouts >= 1 and st.zero_torque  # and it went limp when the commands stopped
