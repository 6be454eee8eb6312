"""Safety rules on their own: pure functions and small objects, no simulator needed."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gvhc.runtime.records import JointCommand, Mode, RobotState
from gvhc.robot.config import load_robot_config
from gvhc.safety.layer import SafetyLayer
from gvhc.runtime.spatial import tilt_angle
from gvhc.safety.state_rules import Watchdog
from gvhc.safety.verdict import Level
from tests.safety_helpers import filtered

CFG = load_robot_config("g1_29dof")
N = CFG.n
wild = st.floats(min_value=-1e6, max_value=1e6) | st.sampled_from(
    [float("nan"), float("inf"), -float("inf"), 0.0, 1e9, -1e9])
sane = st.floats(-50.0, 50.0, allow_nan=False)


def _state(q, dq) -> RobotState:
    return RobotState(t=0.0, tick=1, q=q, dq=dq, tau_est=np.zeros(N), quat_wxyz=np.array([1.0, 0, 0, 0]),
                      gyro=np.zeros(3), acc=np.array([0, 0, 9.81]))


@settings(max_examples=300, deadline=None)
@given(q=arrays(np.float64, N, elements=sane), dq=arrays(np.float64, N, elements=sane),
       cq=arrays(np.float64, N, elements=wild), cdq=arrays(np.float64, N, elements=wild),
       ctau=arrays(np.float64, N, elements=wild), ckp=arrays(np.float64, N, elements=wild),
       ckd=arrays(np.float64, N, elements=wild))
def test_filtered_command_is_always_finite_and_inside_limits(q, dq, cq, cdq, ctau, ckp, ckd):
    layer = SafetyLayer(CFG)
    out, verdicts = filtered(layer, _state(q, dq), JointCommand(cq, cdq, ctau, ckp, ckd), Mode.RUN)
    for a in (out.q, out.dq, out.tau, out.kp, out.kd):
        assert np.isfinite(a).all()
    assert np.all(out.q >= CFG.q_lower) and np.all(out.q <= CFG.q_upper)
    assert np.all(np.abs(out.dq) <= CFG.velocity_limit)
    assert np.all(out.kp >= 0) and np.all(out.kd >= 0)
    changed = not (np.array_equal(out.q, cq) and np.array_equal(out.kp, ckp) and np.array_equal(out.kd, ckd)
                   and np.array_equal(out.dq, cdq) and np.array_equal(out.tau, ctau))
    assert changed == bool(verdicts), "a command is changed if and only if a verdict says so"


def test_feasible_command_passes_unchanged():
    layer = SafetyLayer(CFG)
    kp, kd = CFG.gain_arrays("stand")
    state = _state(CFG.q_default.copy(), np.zeros(N))
    cmd = JointCommand(CFG.q_default + 0.01, np.zeros(N), np.zeros(N), kp, kd)
    out, verdicts = filtered(layer, state, cmd, Mode.STAND)
    assert verdicts == []
    np.testing.assert_array_equal(out.q, cmd.q)


def test_state_sanity_and_fall_verdicts():
    layer = SafetyLayer(CFG)
    ok = _state(CFG.q_default.copy(), np.zeros(N))
    assert layer.check_state(ok).verdicts == ()
    bad_q = _state(CFG.q_default.copy(), np.zeros(N))
    bad_q.q[3] = float("nan")
    (v,) = layer.check_state(bad_q).verdicts
    assert v.level == Level.DAMP and v.code == "nan_state" and v.joints == ("left_knee_joint",)
    beyond = _state(CFG.q_default.copy(), np.zeros(N))
    beyond.q[3] = CFG.q_upper[3] + 0.2
    assert [v.code for v in layer.check_state(beyond).verdicts] == ["joint_reading"]
    hot = _state(CFG.q_default.copy(), np.zeros(N))
    hot.motor_temp = np.full(N, 40.0)
    hot.motor_temp[20] = 120.0
    assert layer.check_state(hot).verdicts[0].joints == ("left_wrist_pitch_joint",)
    fault = _state(CFG.q_default.copy(), np.zeros(N))
    fault.motor_fault = np.zeros(N, dtype=np.uint32)
    fault.motor_fault[7] = 0x4
    assert layer.check_state(fault).verdicts[0].code == "motor_fault"
    tipped = _state(CFG.q_default.copy(), np.zeros(N))
    a = 1.2  # rad about x
    tipped.quat_wxyz = np.array([math.cos(a / 2), math.sin(a / 2), 0, 0])
    assert math.isclose(tilt_angle(tipped.quat_wxyz), a, rel_tol=1e-9)
    assert [v.code for v in layer.check_state(tipped).verdicts] == ["tilt"]
    low = _state(CFG.q_default.copy(), np.zeros(N))
    low.base_height_m = 0.2
    assert [v.code for v in layer.check_state(low).verdicts] == ["base_height"]
    unnorm = _state(CFG.q_default.copy(), np.zeros(N))
    unnorm.quat_wxyz = np.array([1.2, 0, 0, 0])
    assert [v.code for v in layer.check_state(unnorm).verdicts] == ["quat_norm"]


def test_watchdog_counts_stale_and_late_ticks():
    wd = Watchdog(timeout_ticks=3, streak=4)
    assert wd.update(True, False) is None
    assert wd.update(False, False) is None and wd.update(False, False) is None
    v = wd.update(False, False)
    assert v is not None and v.code == "stale_state"
    assert wd.update(True, False) is None
    for _ in range(3):
        assert wd.update(True, True) is None
    assert wd.update(True, True).code == "overrun_streak"


def test_target_rate_limit_ramps_a_jump():
    layer = SafetyLayer(CFG)
    kp, kd = CFG.gain_arrays("stand")
    state = _state(CFG.q_default.copy(), np.zeros(N))
    target = CFG.q_default.copy()
    target[0] += 1.2
    qs = []
    for _ in range(4):
        out, _ = filtered(layer, state, JointCommand(target.copy(), np.zeros(N), np.zeros(N), kp, kd))
        qs.append(out.q[0])
    d0 = CFG.q_default[0]
    # first tick: the step limit (0.5 rad); then the torque limit of the motor (88 N m at kp 150) binds
    assert qs[0] == np.float64(d0 + CFG.safety.max_target_step_rad)
    np.testing.assert_allclose(qs[1:], d0 + CFG.effort_limit[0] / kp[0], atol=1e-12)


def test_the_state_stream_frozen_backwards_mode_machine_and_crc_rate():
    from gvhc.safety.state_rules import StreamCheck

    def st(tick, mm=5, bad=0):
        s = _state(CFG.q_default.copy(), np.zeros(N))
        s.tick, s.mode_machine, s.bad_crc = tick, mm, bad
        return s

    c = StreamCheck(CFG)
    assert all(c.check(st(k)) is None for k in range(1, 100))
    codes = [v.code if v else None for v in (c.check(st(99)) for _ in range(CFG.safety.frozen_tick_states))]
    assert codes[:-1] == [None] * (CFG.safety.frozen_tick_states - 1) and codes[-1] == "frozen_tick"
    assert c.check(st(50)).code == "tick_backwards" and c.backwards == 1
    assert c.check(st(51)) is None
    assert c.check(st(52, mm=6)).code == "mode_machine_changed"
    assert c.check(st(1000, mm=6)) is None  # a jump forward (lost samples) is not backwards
    c = StreamCheck(CFG)
    assert c.check(st(0xFFFFFFFF)) is None and c.check(st(0)) is None  # the uint32 wrap moves on
    c = StreamCheck(CFG)
    verdicts = [c.check(st(k, bad=k // 4)) for k in range(1, 2 * StreamCheck.WINDOW)]  # 20 % bad
    assert any(v is not None and v.code == "bad_crc_rate" for v in verdicts)
    c = StreamCheck(CFG)
    assert all(c.check(st(k, bad=k // 50)) is None for k in range(1, 3 * StreamCheck.WINDOW))  # 2 %: fine


def test_stream_verdicts_reach_the_loop_only_for_fresh_states():
    layer = SafetyLayer(CFG)
    s = _state(CFG.q_default.copy(), np.zeros(N))
    s.tick = 7
    for _ in range(3 * CFG.safety.frozen_tick_states):  # the last state repeated on late ticks: no verdict
        assert layer.check_state(s, fresh=False).verdicts == ()
    d = None
    for _ in range(CFG.safety.frozen_tick_states + 1):
        d = layer.check_state(s, fresh=True)
    assert [v.code for v in d.verdicts] == ["frozen_tick"] and d.force == Mode.DAMP


def test_a_velocity_clamp_that_makes_the_torque_clamp_move_q_still_ends_inside_the_limits():
    # found by review: the fast path's rule selection once skipped the joint-limit clamp here
    j = CFG.joint_names.index("left_wrist_pitch_joint")
    soft_hi = CFG.q_upper[j] - CFG.safety.soft_limit_margin_rad
    q = CFG.q_default.copy()
    q[j] = soft_hi - 0.05
    dq = np.zeros(N)
    dq[j] = 1.4 * CFG.velocity_limit[j]  # allowed as a reading (velocity_limit_factor 1.5)
    kp, kd = np.zeros(N), np.zeros(N)
    kp[j], kd[j] = 20.0, 1.0
    target = q.copy()
    target[j] = soft_hi - 0.01
    cmd = JointCommand(target, dq.copy(), np.zeros(N), kp, kd)
    layer = SafetyLayer(CFG)
    layer.filter(_state(q, dq), JointCommand(q.copy(), np.zeros(N), np.zeros(N), kp, kd), Mode.RUN)  # a reference
    out, verdicts = filtered(layer, _state(q, dq), cmd)
    assert out.q[j] <= soft_hi + 1e-12, (out.q[j], soft_hi)
    assert "joint_limit" in [v.code for v in verdicts]
