"""The safety layer's repeat path (``RepeatedCommand``): a command handed over again between policy steps
is judged as the rules would judge it, to the bit, while only its torque is recomputed."""

from __future__ import annotations

import numpy as np

from gvhc.robot.config import load_robot_config
from gvhc.runtime.records import JointCommand, Mode, RobotState
from gvhc.safety.layer import SafetyLayer

CFG = load_robot_config("g1_29dof")
N = CFG.n


def _state(rng: np.random.Generator, q_around: np.ndarray, spread: float, tick: int) -> RobotState:
    st = RobotState.packed_zeros(N)
    st.q[:] = q_around + rng.normal(0.0, spread, N)
    st.dq[:] = rng.normal(0.0, 3.0 * spread, N)
    st.t, st.tick = tick * 0.002, tick
    st.quat_wxyz[:] = [1.0, 0.0, 0.0, 0.0]
    st.acc[:] = [0.0, 0.0, 9.81]
    return st


def _raw(rng: np.random.Generator, kind: str) -> np.ndarray:
    """(5, n) a controller's command: inside the limits, past a joint limit, a jump, limp joints, NaN, a
    feed-forward velocity past the limit."""
    kp, kd = CFG.gain_arrays("stand")
    q = CFG.q_default + rng.normal(0.0, 0.05, N)
    if kind == "past_limit":  # one or two joints past their soft limit, as a walking policy's ankle
        j = rng.choice(N, size=rng.integers(1, 3), replace=False)
        q[j] = CFG.q_soft_upper[j] + rng.uniform(0.001, 0.3, j.size)
    elif kind == "jump":
        q += rng.normal(0.0, 0.5, N)
    kp = kp.copy()
    if kind == "limp":
        kp[rng.choice(N, size=5, replace=False)] = 0.0
    if kind == "nan":
        q[rng.integers(N)] = np.nan
    dq = np.zeros(N)
    if kind == "fast":  # a feed-forward past the velocity limit on a few joints
        dq[rng.choice(N, size=3, replace=False)] = rng.choice([-1.0, 1.0], 3) * 60.0
    tau = rng.normal(0.0, 1.0, N)
    return np.stack([q, dq, tau, kp, kd])


def test_a_repeated_command_is_judged_exactly_as_the_rules_judge_it():
    rng = np.random.default_rng(7)
    fast, full = SafetyLayer(CFG), SafetyLayer(CFG)
    full._repeat.repeat = lambda state, cmd: None  # the reference: every tick through the rules
    kinds = ["inside", "past_limit", "jump", "limp", "nan", "fast", "inside", "past_limit", "past_limit"]
    tick, repeats = 0, [0]
    judge = fast._repeat.repeat

    def counted(state, cmd):
        out = judge(state, cmd)
        repeats[0] += out is not None
        return out

    fast._repeat.repeat = counted
    for block in range(400):
        raw = _raw(rng, kinds[block % len(kinds)])
        spread = rng.choice([0.002, 0.01, 0.1])  # 0.1: the torque at the state fails on some ticks
        for _ in range(rng.integers(1, 11)):  # a policy holds its target for up to 10 ticks
            tick += 1
            state = _state(rng, np.nan_to_num(raw[0]), spread, tick)
            a, b = JointCommand.from_packed(raw.copy()), JointCommand.from_packed(raw.copy())
            da = fast.filter(state, a, Mode.RUN)
            db = full.filter(state, b, Mode.RUN)
            np.testing.assert_array_equal(a.packed, b.packed)
            assert [(v.code, v.message, v.joints) for v in da.verdicts] == \
                [(v.code, v.message, v.joints) for v in db.verdicts]
            assert da.force == db.force
            np.testing.assert_array_equal(fast._rate.prev_q, full._rate.prev_q)
        if block % 37 == 0:  # damping in between (the stop path): the memory of the last target changes
            for layer in (fast, full):
                d = layer.damping(state)
                layer.filter(state, d, Mode.DAMP)
    assert repeats[0] > 500, "the sequence must exercise the repeat path"


def test_the_repeat_path_follows_a_joint_limit_clamp_and_gives_it_up_when_the_torque_fails():
    fast = SafetyLayer(CFG)
    kp, kd = CFG.gain_arrays("stand")
    q = CFG.q_default.copy()
    q[4] = CFG.q_soft_upper[4] + 0.05  # past the left ankle's limit
    raw = np.stack([q, np.zeros(N), np.zeros(N), kp, kd])
    state = RobotState.packed_zeros(N)
    state.q[:] = CFG.q_default
    state.q[4] = CFG.q_soft_upper[4]
    state.quat_wxyz[:] = [1.0, 0.0, 0.0, 0.0]
    codes = []
    for tick in range(1, 4):
        state.tick = tick
        cmd = JointCommand.from_packed(raw.copy())
        codes.append([v.code for v in fast.filter(state, cmd).verdicts])
        assert cmd.q[4] == CFG.q_soft_upper[4]
    assert codes == [["joint_limit"]] * 3
    assert fast._repeat._valid
    state.q[4] = CFG.q_soft_upper[4] + 10.0  # a torque past the effort limit: the rules judge again
    cmd = JointCommand.from_packed(raw.copy())
    assert "torque_limit" in [v.code for v in fast.filter(state, cmd).verdicts]
