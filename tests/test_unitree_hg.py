"""The G1 wire format: unitree_hg types, byte layouts, CRC, remote codec, and one real DDS round trip."""

from __future__ import annotations

import dataclasses
import math
import os
import struct
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gvhc.bridges import unitree_hg as hg
from gvhc.bridges.crc import crc32_words, crc32_words_table
from gvhc.bridges.remote import BUTTONS, RemoteEdges, RemoteState, decode_remote, encode_remote, is_zero
from gvhc.runtime.errors import BridgeError, ConfigError
from gvhc.runtime.records import JointCommand, RobotState
from tests.wire_helpers import LOOPBACK_XML

FAST = settings(max_examples=40, deadline=None)


# -------------------------------------------------------------------------------------------- CRC
def crc_bitloop(data: bytes) -> int:
    """Independent reference: the CRC as specified, one bit at a time over LE u32 words, MSB first."""
    crc = 0xFFFFFFFF
    for i in range(0, len(data), 4):
        word = data[i] | data[i + 1] << 8 | data[i + 2] << 16 | data[i + 3] << 24
        for bit in range(31, -1, -1):
            feedback = (crc >> 31) ^ ((word >> bit) & 1)
            crc = (crc << 1) & 0xFFFFFFFF
            if feedback:
                crc ^= 0x04C11DB7
    return crc


@FAST
@given(st.integers(0, 48).flatmap(lambda n: st.binary(min_size=4 * n, max_size=4 * n)))
def test_crc_matches_bitloop(data: bytes) -> None:
    ref = crc_bitloop(data)
    assert crc32_words(data) == ref
    assert crc32_words_table(data) == ref


def test_crc_known_vectors() -> None:
    assert crc32_words(b"") == 0xFFFFFFFF  # init, no final xor
    # CRC-32/MPEG-2 check value ("123456789" is not whole words; "12345678" byte-swapped per word is)
    assert crc32_words(b"4321" + b"8765") == crc_bitloop(b"4321" + b"8765")
    rng = np.random.default_rng(1)
    for size in (hg.LOWCMD_SIZE - 4, hg.LOWSTATE_SIZE - 4):
        data = rng.bytes(size)
        assert crc32_words(data) == crc_bitloop(data)
        assert crc32_words(np.frombuffer(data, "<u4")) == crc_bitloop(data)


def test_crc_all_zero_lowcmd_and_every_single_bit_flip() -> None:
    zero = hg.LowCmd_(0, 0, [hg.MotorCmd_(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0) for _ in range(hg.N_SLOTS)], [0] * 4, 0)
    body = hg.lowcmd_bytes(zero)[:-4]
    assert body == bytes(1000)
    c0 = crc_bitloop(body)
    assert hg.lowcmd_crc(zero) == c0
    assert not hg.crc_ok(zero)  # crc field 0 is wrong for an all-zero message
    zero_ok = dataclasses.replace(zero, crc=c0)
    assert hg.crc_ok(zero_ok)
    # a CRC catches every single-bit error: flip each of the 8000 bits once
    buf = bytearray(body)
    seen = set()
    for i in range(len(buf)):
        for b in range(8):
            buf[i] ^= 1 << b
            c = crc32_words(buf)
            buf[i] ^= 1 << b
            assert c != c0
            seen.add(c)
    assert len(seen) == 8 * len(buf)  # and distinct positions give distinct CRCs


# ------------------------------------------------------------------------------- types and layouts
def test_types_match_unitree_idl() -> None:
    """Member names, order and types as in unitree_sdk2_python's unitree_hg IDL; final, sequential ids."""
    import cyclonedds.idl.types as t

    expect = {
        hg.MotorCmd_: [("mode", t.uint8), ("q", t.float32), ("dq", t.float32), ("tau", t.float32),
                       ("kp", t.float32), ("kd", t.float32), ("reserve", t.uint32)],
        hg.LowCmd_: [("mode_pr", t.uint8), ("mode_machine", t.uint8), ("motor_cmd", t.array[hg.MotorCmd_, 35]),
                     ("reserve", t.array[t.uint32, 4]), ("crc", t.uint32)],
        hg.IMUState_: [("quaternion", t.array[t.float32, 4]), ("gyroscope", t.array[t.float32, 3]),
                       ("accelerometer", t.array[t.float32, 3]), ("rpy", t.array[t.float32, 3]),
                       ("temperature", t.int16)],
        hg.MotorState_: [("mode", t.uint8), ("q", t.float32), ("dq", t.float32), ("ddq", t.float32),
                         ("tau_est", t.float32), ("temperature", t.array[t.int16, 2]), ("vol", t.float32),
                         ("sensor", t.array[t.uint32, 2]), ("motorstate", t.uint32),
                         ("reserve", t.array[t.uint32, 4])],
        hg.LowState_: [("version", t.array[t.uint32, 2]), ("mode_pr", t.uint8), ("mode_machine", t.uint8),
                       ("tick", t.uint32), ("imu_state", hg.IMUState_), ("motor_state", t.array[hg.MotorState_, 35]),
                       ("wireless_remote", t.array[t.uint8, 40]), ("reserve", t.array[t.uint32, 4]),
                       ("crc", t.uint32)],
    }  # fmt: skip
    for cls, members in expect.items():
        name = cls.__name__
        assert cls.__idl_typename__ == f"unitree_hg.msg.dds_.{name}"
        assert cls.__idl__.idl_transformed_typename == f"unitree_hg::msg::dds_::{name}"
        assert cls.__idl_annotations__["extensibility"] == "final"
        assert cls.__idl_annotations__["autoid"] == "sequential"
        assert list(cls.__annotations__.items()) == members, name


def _random_cmd(rng: np.random.Generator, n: int = 29) -> JointCommand:
    return JointCommand(*(rng.standard_normal(n) * s for s in (1.0, 5.0, 20.0, 100.0, 3.0)))


def _random_state(rng: np.random.Generator, n: int = 29) -> RobotState:
    q = rng.standard_normal(4)
    return RobotState(t=1.5, tick=0, q=rng.standard_normal(n), dq=rng.standard_normal(n), tau_est=rng.standard_normal(n),
                      quat_wxyz=q / np.linalg.norm(q), gyro=rng.standard_normal(3), acc=rng.standard_normal(3),
                      remote=rng.bytes(40), motor_temp=rng.integers(20, 90, n).astype(float),
                      motor_fault=rng.integers(0, 2**32, n))  # fmt: skip


def _f32(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def test_packed_sizes_and_offsets() -> None:
    rng = np.random.default_rng(2)
    cmd = hg.make_lowcmd(_random_cmd(rng), mode_machine=5, mode_pr=1)
    b = hg.lowcmd_bytes(cmd)
    assert len(b) == hg.LOWCMD_SIZE == 1004
    assert struct.calcsize("<2B2x" + "B3x5fI" * 35 + "5I") == 1004  # the reference doc's C layout
    assert b[0] == 1 and b[1] == 5 and b[2:4] == b"\0\0"
    for i in (0, 1, 28, 34):
        off = 4 + 28 * i  # MotorCmd_ is 28 bytes, 4-byte aligned after the 4-byte header
        m = cmd.motor_cmd[i]
        assert b[off] == m.mode
        assert struct.unpack_from("<5fI", b, off + 4) == (m.q, m.dq, m.tau, m.kp, m.kd, 0)
    assert struct.unpack_from("<I", b, 1000)[0] == cmd.crc

    s = hg.make_lowstate(_random_state(rng), mode_machine=5, tick=123)
    b = hg.lowstate_bytes(s)
    assert len(b) == hg.LOWSTATE_SIZE == 2092
    assert struct.calcsize("<2I2B2xI" + "13fh2x" + "B3x4f2hf7I" * 35 + "40B5I") == 2092
    assert struct.unpack_from("<I", b, 12)[0] == 123  # tick after version[2], mode_pr, mode_machine, 2 pad
    assert list(struct.unpack_from("<4f", b, 16)) == s.imu_state.quaternion  # IMUState_ at 16, 56 bytes
    off = 72 + 56 * 3  # MotorState_ i at 72 + 56 i
    assert struct.unpack_from("<f", b, off + 4)[0] == s.motor_state[3].q
    assert b[72 + 56 * 35 : 72 + 56 * 35 + 40] == s.wireless_remote  # remote at 2032
    assert struct.unpack_from("<I", b, 2088)[0] == s.crc


def test_cdr_matches_cyclonedds_generic_serializer() -> None:
    """The fast serialize/deserialize overrides give exactly what cyclonedds' own machinery gives."""
    from cyclonedds.idl._support import Endianness

    rng = np.random.default_rng(3)
    for _ in range(3):
        cmd = hg.make_lowcmd(_random_cmd(rng, int(rng.integers(0, 36))), mode_machine=int(rng.integers(0, 256)))
        cmd = dataclasses.replace(cmd, reserve=[int(x) for x in rng.integers(0, 2**32, 4)])
        generic = hg.LowCmd_.__idl__.serialize(cmd)
        assert generic[:4] == b"\x00\x01\x00\x00"  # XCDR1 little endian: final, no DHEADER
        assert cmd.serialize() == hg.lowcmd_to_cdr(cmd) == generic
        assert len(generic) == 1004
        assert hg.LowCmd_.deserialize(generic) == hg.LowCmd_.__idl__.deserialize(generic) == cmd
        big = cmd.serialize(endianness=Endianness.Big)  # falls back to the generic machinery
        assert big[:2] == b"\x00\x00" and hg.LowCmd_.deserialize(big) == cmd
        v2 = cmd.serialize(use_version_2=True)
        assert v2[:2] == b"\x00\x07"  # XCDR2 final (no DHEADER) little endian
        assert hg.LowCmd_.deserialize(v2) == cmd

        s = hg.make_lowstate(_random_state(rng), mode_machine=6, tick=int(rng.integers(0, 2**32)),
                             version=(7, 8), imu_temperature=-3, motor_mode=rng.integers(0, 256, 29))  # fmt: skip
        generic = hg.LowState_.__idl__.serialize(s)
        assert s.serialize() == hg.lowstate_to_cdr(s) == generic
        assert len(generic) == 2092
        assert hg.LowState_.deserialize(generic) == hg.LowState_.__idl__.deserialize(generic) == s
        assert hg.LowState_.deserialize(s.serialize(endianness=Endianness.Big)) == s


@FAST
@given(
    n=st.integers(0, 35),
    seed=st.integers(0, 2**31),
    mode_machine=st.integers(0, 255),
    mode_pr=st.integers(0, 1),
)
def test_lowcmd_round_trip(n: int, seed: int, mode_machine: int, mode_pr: int) -> None:
    rng = np.random.default_rng(seed)
    cmd = _random_cmd(rng, n)
    enabled = rng.integers(0, 2, n).astype(bool)
    msg = hg.make_lowcmd(cmd, mode_machine=mode_machine, mode_pr=mode_pr, enabled=enabled)
    assert hg.crc_ok(msg)
    assert msg.crc == crc_bitloop(hg.lowcmd_bytes(msg)[:-4])
    assert (msg.mode_machine, msg.mode_pr) == (mode_machine, mode_pr)
    assert [m.mode for m in msg.motor_cmd] == [int(e) for e in enabled] + [0] * (35 - n)
    for m in msg.motor_cmd[n:]:
        assert (m.q, m.dq, m.tau, m.kp, m.kd, m.reserve) == (0.0,) * 5 + (0,)
    # bytes and CDR round trips are exact
    assert hg.lowcmd_from_bytes(hg.lowcmd_bytes(msg)) == msg
    assert hg.lowcmd_from_cdr(hg.lowcmd_to_cdr(msg)) == msg
    back = hg.lowcmd_to_command(hg.lowcmd_from_bytes(hg.lowcmd_bytes(msg)), n)
    on = enabled
    np.testing.assert_array_equal(back.q, _f32(cmd.q))
    np.testing.assert_array_equal(back.dq, _f32(cmd.dq))
    for name in ("tau", "kp", "kd"):  # a disabled motor is limp
        np.testing.assert_array_equal(getattr(back, name), np.where(on, _f32(getattr(cmd, name)), 0.0))


def test_lowcmd_defaults_and_errors() -> None:
    cmd = JointCommand.damping(np.zeros(29), np.full(29, 3.0))
    msg = hg.make_lowcmd(cmd, mode_machine=5)
    assert [m.mode for m in msg.motor_cmd] == [1] * 29 + [0] * 6
    assert msg.mode_pr == 0 and msg.reserve == [0, 0, 0, 0]
    back = hg.lowcmd_to_command(msg, 29)
    np.testing.assert_array_equal(back.kd, cmd.kd)
    with pytest.raises(ConfigError, match="35"):
        hg.make_lowcmd(JointCommand.zero_torque(36), mode_machine=5)
    with pytest.raises(ConfigError, match="mode_machine"):
        hg.make_lowcmd(cmd, mode_machine=256)
    with pytest.raises(ConfigError, match="enabled"):
        hg.make_lowcmd(cmd, mode_machine=5, enabled=np.ones(12, bool))
    bad = cmd.copy()
    bad.kp = np.zeros(12)
    with pytest.raises(ConfigError, match="shape"):
        hg.make_lowcmd(bad, mode_machine=5)
    with pytest.raises(BridgeError, match="1004"):
        hg.lowcmd_from_bytes(bytes(1000))
    with pytest.raises(BridgeError, match="out of range"):
        hg.lowcmd_bytes(dataclasses.replace(msg, mode_pr=300))


@FAST
@given(n=st.integers(1, 35), seed=st.integers(0, 2**31), tick=st.integers(0, 2**32 - 1))
def test_lowstate_round_trip(n: int, seed: int, tick: int) -> None:
    rng = np.random.default_rng(seed)
    state = _random_state(rng, n)
    msg = hg.make_lowstate(state, mode_machine=5, tick=tick)
    assert hg.crc_ok(msg)
    assert msg.crc == crc_bitloop(hg.lowstate_bytes(msg)[:-4])
    assert hg.lowstate_from_bytes(hg.lowstate_bytes(msg)) == msg
    assert hg.lowstate_from_cdr(hg.lowstate_to_cdr(msg)) == msg
    back = hg.lowstate_to_state(hg.LowState_.deserialize(msg.serialize()), n, t=2.5)
    assert back.t == 2.5 and back.tick == tick and back.n == n
    for name in ("q", "dq", "tau_est", "quat_wxyz", "gyro", "acc"):
        np.testing.assert_array_equal(getattr(back, name), _f32(getattr(state, name)), err_msg=name)
    assert back.remote == state.remote
    np.testing.assert_array_equal(back.motor_temp, state.motor_temp)
    np.testing.assert_array_equal(back.motor_fault, state.motor_fault)
    assert back.motor_fault.dtype == np.int64
    for m in msg.motor_state[n:]:
        assert (m.q, m.dq, m.tau_est, m.temperature, m.motorstate) == (0.0, 0.0, 0.0, [0, 0], 0)


def test_lowstate_details() -> None:
    state = RobotState.zeros(29)
    yaw = 0.7
    state.quat_wxyz = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    state.motor_temp = np.array([40.4, 40.6, np.nan] + [-1e9] + [1e9] * 25)
    msg = hg.make_lowstate(state, mode_machine=5, tick=1)
    assert msg.imu_state.rpy == pytest.approx([0.0, 0.0, yaw], abs=1e-6)
    assert [m.temperature for m in msg.motor_state[:5]] == [[40, 40], [41, 41], [0, 0], [-32768, -32768],
                                                            [32767, 32767]]  # fmt: skip
    # motor_temp reads the larger of the two entries; a flipped bit breaks the crc
    msg.motor_state[0].temperature = [35, 52]
    assert hg.lowstate_to_state(msg, 29, 0.0).motor_temp[0] == 52
    assert not hg.crc_ok(msg)
    with pytest.raises(BridgeError, match="2092"):
        hg.lowstate_from_bytes(bytes(2088))
    with pytest.raises(BridgeError, match="not XCDR1"):
        hg.lowstate_from_cdr(b"\x00\x00" + bytes(2090))


# ---------------------------------------------------------------------------------------- remote
_f32s = st.floats(width=32, allow_nan=False)


@st.composite
def remote_states(draw) -> RemoteState:
    bits = draw(st.lists(st.booleans(), min_size=16, max_size=16))
    return RemoteState(*bits, lx=draw(_f32s), rx=draw(_f32s), ry=draw(_f32s), ly=draw(_f32s),
                       l2_analog=draw(_f32s), head=draw(st.binary(min_size=2, max_size=2)),
                       idle=draw(st.binary(min_size=16, max_size=16)))  # fmt: skip


@FAST
@given(remote_states())
def test_remote_round_trip(r: RemoteState) -> None:
    b = encode_remote(r)
    assert len(b) == 40
    assert decode_remote(b) == r
    assert encode_remote(decode_remote(b)) == b


@FAST
@given(st.binary(min_size=40, max_size=40))
def test_remote_bytes_round_trip(b: bytes) -> None:
    if any(math.isnan(x) for x in struct.unpack_from("<5f", b, 4)):
        return  # NaN payloads need not survive float conversion
    assert encode_remote(decode_remote(b)) == b


def test_remote_layout() -> None:
    b = bytearray(40)
    b[2:4] = (1 << 8 | 1 << 2).to_bytes(2, "little")  # A and Start
    struct.pack_into("<5f", b, 4, 0.25, -0.5, 0.75, 1.0, -1.0)  # lx rx ry L2 ly
    r = decode_remote(bytes(b))
    assert r.held() == {"A", "Start"}
    assert (r.lx, r.rx, r.ry, r.l2_analog, r.ly) == (0.25, -0.5, 0.75, 1.0, -1.0)
    assert [BUTTONS.index(k) for k in ("R1", "Select", "L2", "B", "Left")] == [0, 3, 5, 9, 15]
    assert is_zero(bytes(40)) and not is_zero(bytes(b))
    with pytest.raises(BridgeError, match="40"):
        decode_remote(bytes(39))


def test_remote_edges_and_loss() -> None:
    e = RemoteEdges()
    held_a = encode_remote(RemoteState(A=True, lx=0.1))
    assert e.lost
    assert e.update(held_a, 0.0) == frozenset()  # held at start is not a press
    assert not e.lost
    assert e.update(encode_remote(RemoteState(lx=0.1)), 0.1) == frozenset()
    assert e.update(RemoteState(A=True, B=True, L2=True), 0.2) == {"A", "B", "L2"}
    assert e.pressed == {"A", "B", "L2"} and e.held("L2")
    assert e.update(RemoteState(A=True, B=True, L2=True), 0.3) == frozenset()  # still held: no edge
    assert e.update(RemoteState(Select=True), 0.4) == {"Select"}
    for t in (1.0, 2.0, 3.9):
        e.update(bytes(40), t)
        assert not e.lost  # all zero, but not for 3 s yet
    e.update(bytes(40), 4.1)
    assert e.lost
    assert e.update(RemoteState(Start=True), 4.2) == {"Start"} and not e.lost
    with pytest.raises(KeyError):
        e.held("Z")
    fresh = RemoteEdges(lost_after_s=3.0)
    fresh.update(bytes(40), 0.0)
    assert fresh.lost  # never seen a joystick


# ------------------------------------------------------------------------------------ real DDS


def test_lowcmd_over_cyclone_dds_loopback(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK_XML)
    from cyclonedds.core import Policy, Qos
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    domain = 42 + os.getpid() % 50  # a non-default domain; pid spread keeps parallel runs apart
    qos = Qos(Policy.Reliability.Reliable(max_blocking_time=100_000_000), Policy.History.KeepLast(depth=1))
    pub_dp, sub_dp = DomainParticipant(domain), DomainParticipant(domain)
    writer = DataWriter(pub_dp, Topic(pub_dp, hg.TOPIC_LOWCMD, hg.LowCmd_), qos=qos)
    reader = DataReader(sub_dp, Topic(sub_dp, hg.TOPIC_LOWCMD, hg.LowCmd_), qos=qos)

    rng = np.random.default_rng(4)
    sent = hg.make_lowcmd(_random_cmd(rng), mode_machine=5)
    got = []
    deadline = time.monotonic() + 10.0
    while not got and time.monotonic() < deadline:
        writer.write(sent)
        time.sleep(0.02)
        got = reader.take(N=4)
    assert got, "no LowCmd_ received over Cyclone DDS on loopback within 10 s"
    rx = got[0]
    assert isinstance(rx, hg.LowCmd_)
    assert hg.crc_ok(rx) and rx.crc == crc_bitloop(hg.lowcmd_bytes(rx)[:-4])
    assert rx == sent
