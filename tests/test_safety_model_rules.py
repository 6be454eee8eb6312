"""Model-based rules: a self-colliding command is flagged before it is sent; balance is watched in STAND."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gvhc.runtime.records import JointCommand, Mode, RobotState
from gvhc.robot.config import load_robot_config
from gvhc.deploy.wiring import RunOptions, build_run
from gvhc.safety.layer import SafetyLayer
from gvhc.safety.model_rules import BalanceRule, SelfCollisionRule
from gvhc.robot.pin_model import PinModel
from gvhc.safety.verdict import Level
from tests.safety_helpers import filtered

CFG = load_robot_config("g1_29dof")


@pytest.fixture(scope="module")
def pm() -> PinModel:
    return PinModel(CFG)


def _state(q: np.ndarray, quat=(1.0, 0.0, 0.0, 0.0)) -> RobotState:
    n = CFG.n
    return RobotState(t=0.0, tick=1, q=q.copy(), dq=np.zeros(n), tau_est=np.zeros(n), quat_wxyz=np.array(quat),
                      gyro=np.zeros(3), acc=np.array([0, 0, 9.81]))


def _arm_through_torso() -> np.ndarray:
    q = CFG.q_default.copy()
    q[CFG.index_of("left_shoulder_pitch_joint")] = -1.0
    q[CFG.index_of("left_shoulder_roll_joint")] = -1.2  # inward: the upper arm enters the torso
    q[CFG.index_of("left_elbow_joint")] = 1.5
    return q


def test_arm_through_torso_is_flagged_before_it_is_sent(pm):
    sc = CFG.safety
    layer = SafetyLayer(CFG, [SelfCollisionRule(pm, sc.self_collision_clearance_m, hard_m=sc.self_collision_hard_m,
                                                persist=sc.self_collision_persist)])
    kp, kd = CFG.gain_arrays("stand")
    bad = _arm_through_torso()
    state = _state(bad)  # already there: no rate or torque clamp moves the target away
    out, verdicts = filtered(layer, state, JointCommand(bad, np.zeros(CFG.n), np.zeros(CFG.n), kp, kd), Mode.STAND)
    v = next(v for v in verdicts if v.code == "self_collision")
    assert v.level == Level.DAMP
    assert set(v.joints) == {"torso_link", "left_shoulder_yaw_link"}
    assert v.values["distance_m"] < CFG.safety.self_collision_hard_m
    assert np.all(out.kp == 0.0), "the colliding command is replaced by damping, on the first tick"


def test_a_shallow_overlap_is_flagged_and_damps_only_when_it_persists(pm):
    rule = SelfCollisionRule(pm, -0.02, hard_m=-0.08, persist=3)
    kp, kd = CFG.gain_arrays("stand")
    q = CFG.q_default.copy()
    q[CFG.index_of("left_shoulder_roll_joint")] = 0.0  # the hand capsule overlaps the hip capsule a little
    levels = []
    for k in range(4):
        q[CFG.index_of("left_wrist_roll_joint")] = 0.01 * k  # a new target each time, still overlapping
        v = rule.check(_state(q), JointCommand(q.copy(), np.zeros(29), np.zeros(29), kp, kd), Mode.RUN)
        assert v is not None and -0.08 < v.values["distance_m"] < -0.02
        levels.append(v.level)
    assert levels == [Level.CLAMPED, Level.CLAMPED, Level.DAMP, Level.DAMP]


def test_default_pose_and_walking_hold_pass(pm):
    rule = SelfCollisionRule(pm, CFG.safety.self_collision_clearance_m)
    kp, kd = CFG.gain_arrays("stand")
    assert rule.check(_state(CFG.q_default), JointCommand(CFG.q_default.copy(), np.zeros(29), np.zeros(29), kp, kd),
                      Mode.STAND) is None


def test_stand_towards_a_colliding_pose_is_damped_in_the_run(pm):
    deepest = []

    class Log:  # the depth of every stiff command sent, on a model of the same MJCF
        def append(self, state, cmd, mode, **kw):
            if cmd.kp.max() > 0:
                deepest.append(pm.self_collision(cmd.q, -1.0).min_distance)

        def event(self, t, kind, data):
            pass

    run = build_run(RunOptions(schedule="stand@0"), log=Log())
    stand = run.runtime.machine.controller(Mode.STAND)
    stand.q_target[:] = _arm_through_torso()
    stand._inp.target_position = stand.q_target.tolist()
    try:
        run.runtime.run(3.0)
    finally:
        run.close()
    assert run.runtime.machine.mode == Mode.DAMP
    assert min(deepest) >= CFG.safety.self_collision_hard_m, "no command beyond the hard limit was sent"


def test_balance_rule_flags_a_com_outside_the_feet_only_while_standing(pm):
    rule = BalanceRule(pm, CFG.safety.support_margin_m)
    upright = _state(CFG.q_default)
    assert rule.margin(upright) > 0.02
    a = 0.35  # pitched forward about y: the CoM projects ahead of the toes
    leaning = _state(CFG.q_default, (math.cos(a / 2), 0.0, math.sin(a / 2), 0.0))
    kp, kd = CFG.gain_arrays("stand")
    cmd = JointCommand(CFG.q_default.copy(), np.zeros(29), np.zeros(29), kp, kd)
    v = rule.check(leaning, cmd, Mode.STAND)
    assert v is not None and v.code == "balance" and v.level == Level.DAMP and v.values["margin_m"] < 0
    assert rule.check(leaning, cmd, Mode.RUN) is None


def test_reach_bounds_bound_every_pair_distance_change_on_random_moves(pm):
    """The bound the rule skips checks by: no pair's distance changes by more than sum_j R_j |dq_j|."""
    reach = pm.reach_bounds()
    assert reach.shape == (CFG.n,) and np.all(reach > 0.0)
    rng = np.random.default_rng(3)
    lo, hi = CFG.q_soft_lower, CFG.q_soft_upper
    worst = 0.0
    for _ in range(200):
        q0 = rng.uniform(lo, hi)
        dq = rng.normal(0.0, rng.choice([0.01, 0.1, 0.5]), CFG.n)
        d0 = pm.distance_jacobians(q0).distance
        d1 = pm.distance_jacobians(q0 + dq).distance
        bound = float(np.abs(dq) @ reach)
        worst = max(worst, float(np.abs(d1 - d0).max()) / bound)
    assert worst <= 1.0, f"a pair moved {worst:.2f} times the bound"


def test_a_target_nudged_within_the_margin_is_clear_without_a_new_check_and_a_larger_move_is_checked(pm):
    rule = SelfCollisionRule(pm, -0.02)
    kp, kd = CFG.gain_arrays("stand")
    q = CFG.q_default.copy()
    cmd = JointCommand(q.copy(), np.zeros(CFG.n), np.zeros(CFG.n), kp, kd)
    assert rule.check(_state(q), cmd, Mode.RUN) is None and rule.checks == 1
    cmd.q[CFG.index_of("left_ankle_roll_joint")] += 0.002  # a clamp's nudge: 0.3 mm at most
    assert rule.check(_state(q), cmd, Mode.RUN) is None and rule.checks == 1
    cmd.q[:] = _arm_through_torso()  # far beyond the margin: checked, and flagged
    v = rule.check(_state(q), cmd, Mode.RUN)
    assert rule.checks == 2 and v is not None and v.code == "self_collision"
    cmd.q[CFG.index_of("left_ankle_roll_joint")] += 0.002  # after a flagged target, every change is checked
    assert rule.check(_state(q), cmd, Mode.RUN) is not None and rule.checks == 3
