"""The MIT-mode CAN codec, the simulated motor and CanBridge, on python-can's in-process virtual bus."""

from __future__ import annotations

import itertools
import math
import os
import time
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gvhc.bridges import can_mit as mit
from gvhc.bridges.can_bridge import FAULT_NO_REPLY, CanBridge, CanBridgeConfig, load_can_config
from gvhc.bridges.can_sim_motor import SimMotor
from gvhc.runtime.contracts import Bridge
from gvhc.runtime.clock import WallClock
from gvhc.runtime.errors import BridgeError, ConfigError
from gvhc.runtime.records import JointCommand

ROOT = Path(__file__).resolve().parents[1]
BENCH_YAML = ROOT / "configs" / "can" / "bench_rig.yaml"
R = mit.MitRanges(p_min=-12.5, p_max=12.5, v_min=-50.0, v_max=50.0, kp_max=500.0, kd_max=5.0,
                  t_min=-18.0, t_max=18.0)
EPS = 1e-9

_counter = itertools.count()


@pytest.fixture
def channel() -> str:
    """A virtual channel name no other test uses."""
    return f"gvhc_test_{os.getpid()}_{next(_counter)}"


def rig_config(channel: str, **update) -> CanBridgeConfig:
    cfg = load_can_config(BENCH_YAML)
    return cfg.model_copy(update={"channel": channel, **update})


def start_motors(cfg: CanBridgeConfig, **kw) -> list[SimMotor]:
    return [SimMotor(m.can_id, m.ranges.to_ranges(), channel=cfg.channel, host_id=cfg.host_id, **kw).start()
            for m in cfg.motors]


# ------------------------------------------------------------------------------------------------------
# codec

@st.composite
def ranges(draw) -> mit.MitRanges:
    def pair(lo_max: float, span_min: float, span_max: float) -> tuple[float, float]:
        lo = draw(st.floats(-lo_max, 0.0))
        return lo, lo + draw(st.floats(span_min, span_max))

    p = pair(100.0, 0.5, 200.0)
    v = pair(100.0, 1.0, 200.0)
    t = pair(200.0, 1.0, 400.0)
    return mit.MitRanges(p[0], p[1], v[0], v[1], draw(st.floats(1.0, 1000.0)), draw(st.floats(0.1, 50.0)),
                         t[0], t[1])


def _within(r: mit.MitRanges, lo: float, hi: float, data) -> float:
    return data.draw(st.floats(lo, hi, allow_nan=False))


@settings(max_examples=300, deadline=None)
@given(r=ranges(), data=st.data())
def test_command_round_trip_within_half_a_step(r: mit.MitRanges, data) -> None:
    vals = mit.MitCommand(
        q=_within(r, r.p_min, r.p_max, data), dq=_within(r, r.v_min, r.v_max, data),
        kp=_within(r, r.kp_min, r.kp_max, data), kd=_within(r, r.kd_min, r.kd_max, data),
        tau=_within(r, r.t_min, r.t_max, data))
    frame = mit.encode_command(r, vals.q, vals.dq, vals.kp, vals.kd, vals.tau)
    assert len(frame) == 8 and mit.special_frame(frame) is None
    back = mit.decode_command(r, frame)
    res = mit.resolution(r)
    for f in mit.MitCommand._fields:
        step = getattr(res, f)
        # kd may be one step lower in the one corner that would collide with a special frame
        tol = step if (f == "kd" and frame[:7] == b"\xff" * 6 + b"\xef") else step / 2
        assert abs(getattr(back, f) - getattr(vals, f)) <= tol * (1 + 1e-9) + EPS, f


@settings(max_examples=300, deadline=None)
@given(r=ranges(), data=st.data(), motor_id=st.integers(0, 255), extra=st.booleans(),
       temp=st.integers(-128, 127), err=st.integers(0, 255))
def test_reply_round_trip_within_half_a_step(r, data, motor_id, extra, temp, err) -> None:
    q, dq, tau = _within(r, r.p_min, r.p_max, data), _within(r, r.v_min, r.v_max, data), \
        _within(r, r.t_min, r.t_max, data)
    frame = mit.encode_reply(r, motor_id, q, dq, tau, *((temp, err) if extra else ()))
    assert len(frame) == (8 if extra else 6)
    back = mit.decode_reply(r, frame)
    res = mit.resolution(r)
    assert back.motor_id == motor_id
    assert abs(back.q - q) <= res.q / 2 * (1 + 1e-9) + EPS
    assert abs(back.dq - dq) <= res.dq / 2 * (1 + 1e-9) + EPS
    assert abs(back.tau - tau) <= res.tau / 2 * (1 + 1e-9) + EPS
    assert (back.temperature_c, back.error) == ((temp, err) if extra else (None, None))


def test_bit_layout_matches_the_reference_byte_assignments() -> None:
    """Codes chosen so every nibble differs; bytes as the reference C code assigns them."""
    p, v, kp, kd, t = 0x1234, 0xABC, 0x567, 0x89A, 0xBCD
    vals = [mit.uint_to_float(p, R.p_min, R.p_max, 16), mit.uint_to_float(v, R.v_min, R.v_max, 12),
            mit.uint_to_float(kp, 0.0, R.kp_max, 12), mit.uint_to_float(kd, 0.0, R.kd_max, 12),
            mit.uint_to_float(t, R.t_min, R.t_max, 12)]
    frame = mit.encode_command(R, vals[0], vals[1], vals[2], vals[3], vals[4])
    expected = bytes([p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (kp >> 8), kp & 0xFF, kd >> 4,
                      ((kd & 0xF) << 4) | (t >> 8), t & 0xFF])
    assert frame == expected == bytes.fromhex("1234abc56789abcd")
    reply = mit.encode_reply(R, 0x42, vals[0], vals[1], vals[4])
    assert reply == bytes([0x42, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF])
    r = mit.decode_reply(R, reply)
    assert r.q == vals[0] and r.dq == vals[1] and r.tau == vals[4]


def test_clamping_at_the_range_ends() -> None:
    lo = mit.encode_command(R, -1e6, -1e6, -5.0, -5.0, -1e6)
    assert lo == bytes(8)
    assert mit.decode_command(R, lo) == mit.MitCommand(R.p_min, R.v_min, 0.0, 0.0, R.t_min)
    hi = mit.decode_command(R, mit.encode_command(R, 1e6, 1e6, 1e6, 1e6, 0.0))
    assert (hi.q, hi.dq, hi.kp, hi.kd) == (R.p_max, R.v_max, R.kp_max, R.kd_max)
    exact = mit.decode_command(R, mit.encode_command(R, R.p_min, R.v_max, R.kp_max, 0.0, R.t_max))
    assert exact == mit.MitCommand(R.p_min, R.v_max, R.kp_max, 0.0, R.t_max)
    rep = mit.decode_reply(R, mit.encode_reply(R, 7, 99.0, -99.0, 99.0))
    assert (rep.q, rep.dq, rep.tau) == (R.p_max, R.v_min, R.t_max)
    assert mit.float_to_uint(0.0, -1.0, 1.0, 16) in (32767, 32768)
    assert mit.float_to_uint(1.0, -1.0, 1.0, 12) == 4095


def test_resolution() -> None:
    res = mit.resolution(R)
    assert res.q == pytest.approx(25.0 / 65535)
    assert res.dq == pytest.approx(100.0 / 4095)
    assert res.kp == pytest.approx(500.0 / 4095)
    assert res.kd == pytest.approx(5.0 / 4095)
    assert res.tau == pytest.approx(36.0 / 4095)


def test_special_frames() -> None:
    assert mit.ENTER_MOTOR_MODE == bytes([0xFF] * 7 + [0xFC])
    assert mit.EXIT_MOTOR_MODE == bytes([0xFF] * 7 + [0xFD])
    assert mit.SET_ZERO == bytes([0xFF] * 7 + [0xFE])
    assert mit.special_frame(mit.ENTER_MOTOR_MODE) is mit.Special.ENTER_MOTOR_MODE
    assert mit.special_frame(mit.EXIT_MOTOR_MODE) is mit.Special.EXIT_MOTOR_MODE
    assert mit.special_frame(mit.SET_ZERO) is mit.Special.SET_ZERO
    assert mit.special_frame(bytes([0xFF] * 8)) is None
    assert mit.special_frame(bytes(6)) is None
    # every gain and target saturated, torque near its top: would read as a special frame; it never does
    for tau in np.linspace(R.t_max - 4 * mit.resolution(R).tau, R.t_max, 40):
        frame = mit.encode_command(R, 99.0, 99.0, 999.0, 99.0, float(tau))
        assert mit.special_frame(frame) is None
        back = mit.decode_command(R, frame)
        assert abs(back.kd - R.kd_max) <= mit.resolution(R).kd * (1 + 1e-9)


def test_non_finite_and_malformed_input_raise() -> None:
    for i, f in enumerate(("q", "dq", "kp", "kd", "tau")):
        vals = [0.0] * 5
        vals[i] = math.nan
        with pytest.raises(ValueError, match=f"^{f} nan"):
            mit.encode_command(R, *vals)
    with pytest.raises(ValueError, match="8 bytes"):
        mit.decode_command(R, bytes(7))
    with pytest.raises(ValueError, match="at least 6"):
        mit.decode_reply(R, bytes(5))
    with pytest.raises(ValueError, match="p_min"):
        mit.MitRanges(1.0, 1.0, -1, 1, 1, 1, -1, 1)


# ------------------------------------------------------------------------------------------------------
# config

def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "rig.yaml"
    p.write_text(text)
    return p


def _bench_text() -> str:
    return BENCH_YAML.read_text()


def test_bench_rig_config_loads() -> None:
    cfg = load_can_config(BENCH_YAML)
    assert [(m.name, m.slot, m.can_id) for m in cfg.motors] == [("left_knee_joint", 3, 1), ("right_knee_joint", 9, 2)]
    assert cfg.interface == "virtual" and cfg.n_slots == 29


@pytest.mark.parametrize("edit, where", [
    (("can_id: 2", "can_id: 1"), "can_id 1 used by both left_knee_joint and right_knee_joint"),
    (("slot: 9", "slot: 29"), "motor right_knee_joint (can id 2): slot 29 must be < n_slots 29"),
    (("can_id: 2", "can_id: 0"), "motor right_knee_joint: can_id 0 equals host_id"),
    (("can_id: 2", "can_id: 300"), "motors.1.can_id"),
    (("      p_max: 12.5", "      p_max: -13.0"), "motor left_knee_joint (can id 1): ranges.p_min -12.5 must be <"),
    (("bitrate: 1000000", "bitrate: 1000000\nbitrat: 5"), "bitrat: unknown key"),
    (("      kd_max: 5.0", "      kd_max: 0.0"), "motors.0.ranges.kd_max"),
])
def test_bad_config_names_file_and_key(tmp_path: Path, edit: tuple[str, str], where: str) -> None:
    text = _bench_text()
    assert edit[0] in text
    path = _write(tmp_path, text.replace(edit[0], edit[1], 1))
    with pytest.raises(ConfigError) as ei:
        load_can_config(path)
    msg = str(ei.value)
    assert str(path) in msg and where in msg, msg


def test_missing_config_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_can_config(tmp_path / "nope.yaml")


# ------------------------------------------------------------------------------------------------------
# bridge errors

def test_missing_bus_is_a_bridge_error(channel: str) -> None:
    for interface, chan in (("socketcan", "gvhc_no_such_if0"), ("no_such_interface", channel)):
        cfg = rig_config(chan, interface=interface)
        with pytest.raises(BridgeError) as ei:
            CanBridge(cfg)
        msg = str(ei.value)
        assert f"interface {interface!r} channel {chan!r}" in msg and "bench_rig" in msg, msg


def test_motor_that_never_replies_names_it(channel: str) -> None:
    cfg = rig_config(channel, startup_timeout_s=0.3)
    only_first = SimMotor(1, cfg.motors[0].ranges.to_ranges(), channel=channel).start()
    try:
        t0 = time.perf_counter()
        with pytest.raises(BridgeError) as ei:
            CanBridge(cfg)
        assert time.perf_counter() - t0 < 1.0
        msg = str(ei.value)
        assert "right_knee_joint (can id 2, slot 9) never replied within 0.3 s" in msg, msg
        assert "left_knee_joint" not in msg
        # the motor that did answer was taken out of motor mode again
        deadline = time.perf_counter() + 1.0
        while only_first.motor_mode and time.perf_counter() < deadline:
            time.sleep(0.001)
        assert only_first.specials[0] is mit.Special.ENTER_MOTOR_MODE
        assert only_first.specials[-1] is mit.Special.EXIT_MOTOR_MODE and not only_first.motor_mode
    finally:
        only_first.stop()


def _hold(n: int, q: dict[int, float], kp: float = 20.0, kd: float = 0.5) -> JointCommand:
    data = np.zeros((5, n))
    for slot, v in q.items():
        data[0, slot] = v
        data[3, slot] = kp
        data[4, slot] = kd
    return JointCommand.from_packed(data)


def _read_fresh(bridge: CanBridge, timeout: float = 0.5):
    end = time.perf_counter() + timeout
    while time.perf_counter() < end:
        s = bridge.read()
        if s is not None:
            return s
        time.sleep(0.0002)
    return None


def test_motor_going_silent_sets_its_fault_then_read_is_none(channel: str) -> None:
    cfg = rig_config(channel, state_timeout_s=0.05)
    motors = start_motors(cfg)
    try:
        with CanBridge(cfg) as bridge:
            first = bridge.read()  # the startup replies
            assert first is not None and not first.motor_fault.any()
            assert bridge.read() is None  # nothing new since
            cmd = _hold(29, {3: 0.1, 9: -0.1})
            motors[1].respond = False
            t_end = time.perf_counter() + 0.12
            while time.perf_counter() < t_end:
                bridge.write(cmd)
                s = _read_fresh(bridge)
                assert s is not None  # motor 1 still answers
                time.sleep(0.005)
            assert s.motor_fault[9] & FAULT_NO_REPLY and s.motor_fault[3] == 0
            assert bridge.silent_motors() == ["right_knee_joint"]
            motors[0].respond = False
            bridge.write(cmd)
            time.sleep(0.02)
            assert bridge.read() is None
    finally:
        for m in motors:
            m.stop()


def test_bad_commands_are_bridge_errors(channel: str) -> None:
    cfg = rig_config(channel)
    motors = start_motors(cfg)
    try:
        with CanBridge(cfg) as bridge:
            with pytest.raises(BridgeError, match="command has 12 slots, config n_slots is 29"):
                bridge.write(JointCommand.zero_torque(12))
            bad = _hold(29, {3: 0.0, 9: 0.0})
            bad.packed[4, 9] = math.nan
            with pytest.raises(BridgeError, match=r"motor right_knee_joint \(can id 2, slot 9\): command kd nan"):
                bridge.write(bad)
        with pytest.raises(BridgeError, match="after close"):
            bridge.read()
        with pytest.raises(BridgeError, match="after close"):
            bridge.write(JointCommand.zero_torque(29))
        bridge.close()  # idempotent
    finally:
        for m in motors:
            m.stop()


# ------------------------------------------------------------------------------------------------------
# bridge on the wire

def test_contract_frames_and_ignored_frames(channel: str) -> None:
    """Raw frames on the bus: ids, bytes, enter/exit motor mode; junk replies are ignored."""
    cfg = rig_config(channel)
    motors = start_motors(cfg)
    spy = can.Bus(interface="virtual", channel=channel)
    try:
        bridge = CanBridge(cfg)
        assert isinstance(bridge, Bridge)
        assert isinstance(bridge.clock, WallClock)
        assert bridge.ground_truth() is None
        startup = bridge.read()
        assert startup is not None and startup.n == 29 and startup.tick == 1
        assert np.array_equal(startup.quat_wxyz, [1, 0, 0, 0]) and not startup.gyro.any()
        assert startup.motor_temp is not None and startup.motor_temp[3] == 30 and startup.motor_temp[0] == 0
        cmd = _hold(29, {3: 0.25, 9: -0.5})
        cmd.packed[1, 3] = 0.5
        cmd.packed[2, 9] = 1.5
        cmd.packed[0, 0] = 7.0  # an unconfigured slot: never sent
        bridge.write(cmd)
        frames = []
        while (m := spy.recv(0.2)) is not None:
            if m.arbitration_id in (1, 2) and len(m.data) == 8 and mit.special_frame(bytes(m.data)) is None:
                frames.append(m)
                if len(frames) == 2:
                    break
        assert [f.arbitration_id for f in frames] == [1, 2]
        assert not any(f.is_extended_id for f in frames)
        assert bytes(frames[0].data) == mit.encode_command(R, 0.25, 0.5, 20.0, 0.5, 0.0)
        assert bytes(frames[1].data) == mit.encode_command(R, -0.5, 0.0, 20.0, 0.5, 1.5)
        s = _read_fresh(bridge)
        assert s is not None and s.tick == 2
        # junk: wrong arbitration id, too short, unknown motor id, extended id
        ignored0 = bridge.ignored_frames
        good = mit.encode_reply(R, 1, 0.0, 0.0, 0.0)
        spy.send(can.Message(arbitration_id=5, data=good, is_extended_id=False))
        spy.send(can.Message(arbitration_id=0, data=good[:5], is_extended_id=False))
        spy.send(can.Message(arbitration_id=0, data=mit.encode_reply(R, 9, 0.0, 0.0, 0.0), is_extended_id=False))
        spy.send(can.Message(arbitration_id=0, data=good, is_extended_id=True))
        deadline = time.perf_counter() + 2.0  # on a loaded machine the virtual bus may take a while
        while bridge.ignored_frames - ignored0 < 4 and time.perf_counter() < deadline:
            assert bridge.read() is None, "junk frames must never make a state"
            time.sleep(0.005)
        assert bridge.ignored_frames - ignored0 >= 4
        bridge.close()
        deadline = time.perf_counter() + 1.0
        while any(m.motor_mode for m in motors) and time.perf_counter() < deadline:
            time.sleep(0.001)
        assert not any(m.motor_mode for m in motors)
        for m in motors:
            assert m.specials == [mit.Special.ENTER_MOTOR_MODE, mit.Special.EXIT_MOTOR_MODE]
    finally:
        spy.shutdown()
        for m in motors:
            m.stop()


def test_set_zero_on_start(channel: str) -> None:
    cfg = rig_config(channel, set_zero_on_start=True)
    motors = start_motors(cfg, q0=1.0)
    try:
        with CanBridge(cfg) as bridge:
            deadline = time.perf_counter() + 1.0
            while len(motors[1].specials) < 2 and time.perf_counter() < deadline:
                time.sleep(0.001)
            assert motors[1].specials[:2] == [mit.Special.ENTER_MOTOR_MODE, mit.Special.SET_ZERO]
            bridge.read()
            bridge.write(JointCommand.zero_torque(29))
            s = _read_fresh(bridge)
            assert abs(s.q[9]) <= mit.resolution(R).q and abs(s.q[3]) <= mit.resolution(R).q
    finally:
        for m in motors:
            m.stop()


def test_sim_motor_ignores_commands_outside_motor_mode_and_limits_torque(channel: str) -> None:
    r = mit.MitRanges(-12.5, 12.5, -50, 50, 500, 5, -2.0, 2.0)
    host = can.Bus(interface="virtual", channel=channel)
    with SimMotor(3, r, channel=channel, torque_limit=1.0) as m:
        host.send(can.Message(arbitration_id=3, data=mit.encode_command(r, 5.0, 0, 100, 1, 0), is_extended_id=False))
        assert host.recv(0.5) is not None  # it answers, but does not act
        time.sleep(0.02)
        assert m.true_state().q == 0.0
        host.send(can.Message(arbitration_id=3, data=mit.ENTER_MOTOR_MODE, is_extended_id=False))
        host.send(can.Message(arbitration_id=3, data=mit.encode_command(r, 5.0, 0, 100, 1, 0), is_extended_id=False))
        assert host.recv(0.5) is not None and host.recv(0.5) is not None
        time.sleep(0.02)
        s = m.true_state()
        assert s.tau == pytest.approx(1.0) and s.q > 0
    host.shutdown()


def test_position_sweep_reaches_the_simulated_motor_and_replies_decode_within_resolution(channel: str) -> None:
    """The must-show: a sweep through CanBridge.write on a virtual bus drives two simulated motors; each
    command arrives as sent (within the fixed-point resolution), each reply decodes to the motor's true
    state (within the resolution), and the motors track the sweep."""
    cfg = rig_config(channel)
    motors = start_motors(cfg)
    res = mit.resolution(R)
    slots = [m.slot for m in cfg.motors]
    period, duration, amp, freq = 0.004, 1.2, 0.8, 0.6
    kp, kd = 20.0, 0.5
    w = 2 * math.pi * freq
    data = np.zeros((5, cfg.n_slots))
    data[3, slots] = kp
    data[4, slots] = kd
    cmd = JointCommand.from_packed(data)
    rows = []  # (wall time, target q of each motor, true q behind each reply, bridge q)

    def settled_ticks() -> np.ndarray:
        """Ticks k >= 50 whose previous 15 intervals were all on time (a starved thread lets the target step
        while the motor holds the old one; the PD needs ~50 ms to catch up: no tracking claim then)."""
        t = np.array([r[0] for r in rows])
        ok = np.diff(t, prepend=t[0]) <= 2.5 * period
        return np.array([k for k in range(50, len(t)) if ok[k - 15:k + 1].all()], dtype=int)

    try:
        with CanBridge(cfg) as bridge:
            assert bridge.read() is not None  # startup state
            n0 = [len(m.replies) for m in motors]
            c0 = [len(m.commands) for m in motors]
            t0 = next_t = time.perf_counter()
            k = 0
            # normally `duration`; on a loaded machine longer, until enough on-time ticks (at most 6 s)
            while (k * period < duration or len(settled_ticks()) < 150) and time.perf_counter() - t0 < 6.0:
                t = time.perf_counter() - t0  # the sweep follows wall time, as the motor's physics does
                targets = [amp * math.sin(w * t), -0.5 * amp * math.sin(w * t)]
                vels = [amp * w * math.cos(w * t), -0.5 * amp * w * math.cos(w * t)]
                data[0, slots] = targets
                data[1, slots] = vels
                bridge.write(cmd)
                for i, m in enumerate(motors):
                    assert m.wait_replies(n0[i] + k + 1), f"motor {i} did not answer command {k}"
                s = bridge.read()
                assert s is not None
                for i, m in enumerate(motors):
                    got = m.commands[c0[i] + k][1]  # what the motor decoded
                    assert abs(got.q - targets[i]) <= res.q / 2 + EPS
                    assert abs(got.dq - vels[i]) <= res.dq / 2 + EPS
                    assert abs(got.kp - kp) <= res.kp / 2 + EPS and abs(got.kd - kd) <= res.kd / 2 + EPS
                    true = m.replies[n0[i] + k]  # the true state behind the reply the bridge decoded
                    assert abs(s.q[slots[i]] - true.q) <= res.q / 2 + EPS
                    assert abs(s.dq[slots[i]] - true.dq) <= res.dq / 2 + EPS
                    assert abs(s.tau_est[slots[i]] - true.tau) <= res.tau / 2 + EPS
                rows.append((t, targets, [m.replies[n0[i] + k].q for i, m in enumerate(motors)],
                             [s.q[j] for j in slots]))
                k += 1
                # pace on the wall clock (sleep, no spinning: the motor threads need the GIL); after a
                # stall carry on from now rather than catch up in a burst
                next_t = max(next_t + period, time.perf_counter())
                rest = next_t - time.perf_counter()
                if rest > 0:
                    time.sleep(rest)
            for i, m in enumerate(motors):
                assert len(m.commands) - c0[i] == k  # every command arrived, none extra
    finally:
        for m in motors:
            m.stop()
    targets = np.array([r[1] for r in rows])
    true_q = np.array([r[2] for r in rows])
    bridge_q = np.array([r[3] for r in rows])
    assert np.abs(bridge_q - true_q).max() <= res.q / 2 + EPS
    # the motors track the sweep: reply k carries the state just before command k acts, i.e. while the
    # motor follows target k-1
    good = settled_ticks()
    assert len(good) >= 150, f"only {len(good)} on-time ticks in 6 s: machine too loaded"
    err = np.abs(true_q[good] - targets[good - 1])
    assert (err.max(axis=0) < 0.1).all(), err.max(axis=0)
    assert (np.median(err, axis=0) < 0.02).all(), np.median(err, axis=0)
    assert np.ptp(true_q[:, 0]) > 1.5 * amp  # and it did move through most of the sweep
