"""The safety layer's repeat path (``RepeatedCommand``): a command handed over again between policy steps
is judged as the rules would judge it, to the bit, while only its torque is recomputed."""

from __future__ import annotations

import numpy as np
import pytest

from gvhc.robot.config import load_robot_config
from gvhc.runtime.records import JointCommand, Mode, RobotState
from gvhc.safety.layer import SafetyLayer
from gvhc.safety.verdict import Level, Verdict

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
    tau[rng.choice(N, size=3, replace=False)] = 0.0  # zeros whose sign a controller may flip between ticks
    return np.stack([q, dq, tau, kp, kd])


class _Shift:
    """A model rule that corrects the command in place on some ticks (as the OSQP filter does), from the
    state, and damps now and then."""

    def check(self, state: RobotState, cmd: JointCommand, mode: Mode) -> Verdict | None:
        if state.tick % 5 == 0 and np.isfinite(state.q[15]) and cmd.kp[15] > 0:
            cap = state.q[15] - 0.7  # more than the rate limit's step: a repeat from a stale memory would show
            if cmd.q[15] > cap:
                cmd.q[15] = cap
                return Verdict(Level.CLAMPED, "shift", "moved the waist target")
        if state.tick % 97 == 0:
            return Verdict(Level.DAMP, "balance", "a damping verdict")
        return None


@pytest.mark.parametrize("model_rules", [False, True], ids=["command rules", "a model rule that clamps"])
def test_a_repeated_command_is_judged_exactly_as_the_rules_judge_it(model_rules):
    rng = np.random.default_rng(7)
    rules = (lambda: [_Shift()]) if model_rules else (lambda: [])
    fast, full = SafetyLayer(CFG, rules()), SafetyLayer(CFG, rules())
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
            given = raw.copy()
            if rng.random() < 0.2:  # equal in value, not to the bit: judged again
                given[2][given[2] == 0.0] = -0.0
            a, b = JointCommand.from_packed(given.copy()), JointCommand.from_packed(given.copy())
            da = fast.filter(state, a, Mode.RUN)
            db = full.filter(state, b, Mode.RUN)
            assert a.packed.tobytes() == b.packed.tobytes()  # to the bit, signed zeros included
            assert [(v.code, v.message, v.joints) for v in da.verdicts] == \
                [(v.code, v.message, v.joints) for v in db.verdicts]
            assert da.force == db.force
            assert fast._rate.prev_q.tobytes() == full._rate.prev_q.tobytes()
        if block % 37 == 0:  # damping in between (the stop path): the memory of the last target changes
            for layer in (fast, full):
                d = layer.damping(state)
                layer.filter(state, d, Mode.DAMP)
    assert repeats[0] > 300, "the sequence must exercise the repeat path"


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
