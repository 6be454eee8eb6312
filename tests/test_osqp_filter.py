"""The optional OSQP safety filter (safety/osqp_filter.py) with real OSQP and Pinocchio.

Constraint checks are independent of the filter's own bookkeeping where it matters: joint limits, torques and
the rate bound from the config and the command; collision rows from ``PinModel.distance_jacobians``; the true
distances from ``PinModel.self_collision``; the support linearization against finite differences of the CoM
expressed in the stance feet's frames.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gvhc.runtime.errors import GvhcError
from gvhc.runtime.records import JointCommand, Mode, RobotState
from gvhc.safety.command_rules import torque_bounds
from gvhc.safety.layer import SafetyLayer
from gvhc.safety.osqp_filter import OsqpFilter
from gvhc.safety.qp_problem import QpBuildError, QpContext, QpLayout, RowKind, build_qp, reduce_polygon
from gvhc.robot.pin_model import PinModel
from gvhc.safety.support import point_in_polygon_margin, support_polygon
from gvhc.safety.verdict import Level
from tests.safety_helpers import filtered

CLEARANCE = -0.02  # capsules over-approximate the links: a little penetration allowed (the shipped config: -0.06)
ROW_CLEARANCE = CLEARANCE + 0.005  # what the collision rows keep: the filter's default clearance_margin_m
SUPPORT_MARGIN = 0.02
TOL = 1e-6  # on the linearized rows after filtering [m or rad]
FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def cfg(g1_cfg):
    """The G1 config with the filter's thresholds pinned (independent of later config edits)."""
    safety = g1_cfg.safety.model_copy(update={"self_collision_clearance_m": CLEARANCE,
                                              "support_margin_m": SUPPORT_MARGIN, "soft_limit_margin_rad": 0.01,
                                              "max_target_step_rad": 0.5})
    return g1_cfg.model_copy(update={"safety": safety})


@pytest.fixture(scope="module")
def pm(cfg) -> PinModel:
    return PinModel(cfg)


@pytest.fixture(scope="module")
def filt(cfg, pm) -> OsqpFilter:
    return OsqpFilter(cfg, pm, time_budget_s=None)  # timing is the bench's business; the budget has its own test


def _state(cfg, q, dq=None) -> RobotState:
    s = RobotState.zeros(cfg.n)
    s.q = np.array(q, dtype=np.float64)
    if dq is not None:
        s.dq = np.array(dq, dtype=np.float64)
    return s


def _cmd(cfg, q, *, kp=None, tau=None) -> JointCommand:
    kp_s, kd_s = cfg.gain_arrays("stand")
    n = cfg.n
    return JointCommand(np.array(q, dtype=np.float64), np.zeros(n), np.zeros(n) if tau is None else np.array(tau),
                        kp_s if kp is None else np.array(kp, dtype=np.float64), kd_s)


def _arm(cfg, roll, elbow=0.6, **others):
    q = cfg.q_default.copy()
    q[cfg.index_of("left_shoulder_roll_joint")] = roll
    q[cfg.index_of("left_elbow_joint")] = elbow
    for name, v in others.items():
        q[cfg.index_of(name)] = v
    return q


def _assert_limits(cfg, state, cmd_in, x, ref, tol=1e-9):
    """x (n,) satisfies the joint, torque and rate bounds of the driven joints of cmd_in, independently."""
    s = cfg.safety
    d = cmd_in.kp > 0
    lo, hi = cfg.q_lower + s.soft_limit_margin_rad, cfg.q_upper - s.soft_limit_margin_rad
    assert np.all(x[d] >= lo[d] - tol) and np.all(x[d] <= hi[d] + tol)
    assert np.all(np.abs(x - ref)[d] <= s.max_target_step_rad + tol)
    tau = cmd_in.kp * (x - state.q) + cmd_in.kd * (cmd_in.dq - state.dq) + cmd_in.tau
    t_lo, t_hi = torque_bounds(state, cmd_in, cfg.effort_limit)
    step = s.max_target_step_rad
    hard_ok = (t_hi >= np.maximum(lo, ref - step)) & (t_lo <= np.minimum(hi, ref + step))
    m = d & hard_ok  # torque bounds that can be met together with the hard ones
    assert np.all(np.abs(tau[m]) <= cfg.effort_limit[m] * (1 + 1e-9) + 1e-9)


def _assert_collision_rows(pm, state, x, pairs, clearance, tol=TOL):
    if not pairs:
        return
    dj = pm.distance_jacobians(state.q, list(pairs))
    lin = dj.distance + dj.gradient @ (x - state.q)
    assert np.all(lin >= clearance - tol), (pairs, lin)


def _area(p):
    return 0.5 * abs(np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1)))


def _feet_frame_com(pm, q, quat):
    """CoM relative to each foot, in that foot's frame: (n_feet, 3), and the feet's rotations."""
    m, d = pm.model, pm.data
    pin.centerOfMass(m, d, pm.q_pin(q, None, quat))
    out, rots = [], []
    for foot in pm.cfg.foot_bodies:
        jid = m.frames[m.getFrameId(foot, pin.FrameType.BODY)].parentJoint
        o = d.oMi[jid]
        out.append(o.rotation.T @ (d.com[0] - o.translation))
        rots.append(o.rotation.copy())
    return np.array(out), rots


# ------------------------------------------------------------------------------------------ (d) build, no solver


def test_build_qp_shapes_labels_and_fixed_pattern(cfg, pm):
    ctx = QpContext(pm)
    lay = ctx.layout
    n, m = cfg.n, lay.m
    assert m == n + lay.n_collision + lay.n_support and lay.nnz == n * (1 + lay.n_collision + lay.n_support)
    st0 = _state(cfg, cfg.q_default)
    p_run = build_qp(st0, _cmd(cfg, cfg.q_default + 0.01), Mode.RUN, pm, cfg, cfg.q_default, context=ctx)
    q_arm = _arm(cfg, -0.12)
    p_stand = build_qp(_state(cfg, q_arm), _cmd(cfg, q_arm), Mode.STAND, pm, cfg, q_arm, context=ctx)
    for p in (p_run, p_stand):
        assert p.P.shape == (n, n) and (p.P != sp.identity(n, format="csc")).nnz == 0
        np.testing.assert_array_equal(p.q, -p.x_ref)
        assert p.A.shape == (m, n) and p.A.nnz == lay.nnz  # explicit zeros kept: the pattern never changes
        np.testing.assert_array_equal(p.A.indices, lay.indices)
        np.testing.assert_array_equal(p.A.indptr, lay.indptr)
        assert p.l.shape == p.u.shape == (m,) and np.all(p.l <= p.u)
        assert len(p.labels) == m and len(p.kinds) == m
        assert p.labels[:n] == tuple(f"limits:{j}" for j in cfg.joint_names)
        assert list(p.kinds) == [RowKind.LIMITS] * n + [RowKind.COLLISION] * lay.n_collision + \
            [RowKind.SUPPORT] * lay.n_support
        np.testing.assert_allclose(p.A @ p.x_ref, p.row_values(p.x_ref))
    # RUN at the default pose: no pair near the clearance, no support rows: padded, inactive.
    assert p_run.pairs == () and not p_run.support_active
    assert set(p_run.labels[n:]) == {"collision:unused", "support:unused"}
    assert np.all(p_run.l[n:] == -np.inf) and np.all(p_run.u[n:] == np.inf) and not p_run.coupling.any()
    # STAND with the arm near the torso: collision rows from distance_jacobians, support rows.
    assert p_stand.pairs and p_stand.support_active and 3 <= p_stand.n_edges <= lay.n_support
    k = len(p_stand.pairs)
    labels = p_stand.labels
    assert labels[n:n + k] == tuple(f"collision:{a}/{b}" for a, b in p_stand.pairs)
    assert all(lab == "collision:unused" for lab in labels[n + k:n + lay.n_collision])
    assert labels[n + lay.n_collision:n + lay.n_collision + p_stand.n_edges] == \
        tuple(f"support:edge{i}" for i in range(p_stand.n_edges))
    dj = pm.distance_jacobians(q_arm, list(p_stand.pairs))
    np.testing.assert_allclose(p_stand.coupling[:k], dj.gradient)
    np.testing.assert_allclose(p_stand.l[n:n + k], ROW_CLEARANCE - dj.distance + dj.gradient @ q_arm)
    assert np.all(dj.distance < ROW_CLEARANCE + ctx.near_m)
    # every pair within the window at the measured pose has a row (checked against a full scan)
    within = {(a, b) for a, b, _ in pm.self_collision(q_arm, ROW_CLEARANCE + ctx.near_m).below}
    assert within == set(p_stand.pairs)


def test_build_qp_limit_rows_and_undriven_slots(cfg, pm):
    rng = np.random.default_rng(3)
    q = np.clip(cfg.q_default + rng.normal(0, 0.05, cfg.n), cfg.q_lower, cfg.q_upper)
    state = _state(cfg, q, dq=rng.normal(0, 1.0, cfg.n))
    kp = cfg.gain_arrays("stand")[0].copy()
    kp[[3, 18, 25]] = 0.0  # not driven
    cmd = _cmd(cfg, q + rng.normal(0, 0.3, cfg.n), kp=kp, tau=rng.normal(0, 2.0, cfg.n))
    prev = q + rng.normal(0, 0.1, cfg.n)
    p = build_qp(state, cmd, Mode.STAND, pm, cfg, prev)
    n = cfg.n
    s = cfg.safety
    d = kp > 0
    t_lo, t_hi = torque_bounds(state, cmd, cfg.effort_limit)
    lo = np.maximum.reduce([cfg.q_lower + s.soft_limit_margin_rad, t_lo, prev - s.max_target_step_rad])
    hi = np.minimum.reduce([cfg.q_upper - s.soft_limit_margin_rad, t_hi, prev + s.max_target_step_rad])
    relaxed = p.relaxed
    assert not relaxed.any()
    np.testing.assert_allclose(p.l[:n][d], lo[d])
    np.testing.assert_allclose(p.u[:n][d], hi[d])
    assert np.all(p.l[:n][~d] == -np.inf) and np.all(p.u[:n][~d] == np.inf)
    assert not p.coupling[:, ~d].any()  # undriven columns: the filter never moves them
    np.testing.assert_array_equal(p.torque_lo[d], t_lo[d])
    assert p.support_active


def test_build_qp_relaxes_only_torque_bounds_that_cannot_be_met(cfg, pm):
    """At speed near a limit the torque interval can lie entirely past the joint limit: that joint's torque
    bound is dropped (the motor saturates), the joint limit stays."""
    i = cfg.index_of("left_elbow_joint")
    q = cfg.q_default.copy()
    q[i] = cfg.q_lower[i] + 0.02
    dq = np.zeros(cfg.n)
    dq[i] = -15.0  # towards the lower limit; kd (0 - dq) = +30 N m > 25 N m: only targets past the limit fit
    state = _state(cfg, q, dq)
    p = build_qp(state, _cmd(cfg, q), Mode.RUN, pm, cfg, q)
    t_lo, t_hi = torque_bounds(state, _cmd(cfg, q), cfg.effort_limit)
    assert t_hi[i] < cfg.q_lower[i]
    assert np.flatnonzero(p.relaxed).tolist() == [i]
    assert p.torque_lo[i] == -np.inf and p.torque_hi[i] == np.inf
    assert p.l[i] == pytest.approx(cfg.q_lower[i] + 0.01) and p.l[i] <= p.u[i]


def test_build_qp_support_rows_only_standing_on_both_feet(cfg, pm):
    q = cfg.q_default.copy()
    assert build_qp(_state(cfg, q), _cmd(cfg, q), Mode.STAND, pm, cfg, q).support_active
    assert not build_qp(_state(cfg, q), _cmd(cfg, q), Mode.RUN, pm, cfg, q).support_active
    lifted = q.copy()
    lifted[cfg.index_of("right_hip_pitch_joint")] = -0.6  # knee up: the right foot leaves the ground
    lifted[cfg.index_of("right_knee_joint")] = 1.2
    p = build_qp(_state(cfg, lifted), _cmd(cfg, lifted), Mode.STAND, pm, cfg, lifted)
    assert not p.support_active and np.all(p.l[cfg.n + p.layout.n_collision:] == -np.inf)
    assert np.isnan(p.com_margin)


def test_support_polygon_is_inside_the_feet_hull_and_margin_matches(cfg, pm):
    ctx = QpContext(pm)
    quat = np.array([0.998, 0.03, -0.05, 0.01])
    quat /= np.linalg.norm(quat)
    rng = np.random.default_rng(5)
    for k in range(6):
        q = np.clip(cfg.q_default + rng.normal(0, 0.01, cfg.n), cfg.q_lower, cfg.q_upper)
        state = _state(cfg, q)
        state.quat_wxyz = quat
        p = build_qp(state, _cmd(cfg, q), Mode.STAND, pm, cfg, q, context=ctx)
        assert p.support_active
        feet = pm.foot_points(pm.q_pin(q, None, quat))
        pts = np.concatenate([v[:, :2] for v in feet.values()])
        hull = support_polygon(pts)
        for v in p.polygon:  # vertices are foot points
            assert np.min(np.abs(pts - v).sum(axis=1)) < 1e-9
            assert point_in_polygon_margin(v, hull) >= -1e-9
        assert _area(p.polygon) > 0.9 * _area(hull)
        com = pm.com(pm.q_pin(q, None, quat))
        assert p.com_margin == pytest.approx(point_in_polygon_margin(com[:2], p.polygon), abs=1e-9)
        assert p.com_margin <= point_in_polygon_margin(com[:2], hull) + 1e-9


def test_support_linearization_matches_finite_differences(cfg, pm):
    """jac . dq predicts the CoM's motion relative to the feet (each foot held fixed, averaged): finite
    differences of the CoM in each foot's frame, rotated back to the measured world axes."""
    ctx = QpContext(pm)
    quat = np.array([0.999, 0.02, 0.03, 0.0])
    quat /= np.linalg.norm(quat)
    q0 = cfg.q_default.copy()
    _, jac, _ = ctx.support(q0, quat)
    c0, rots0 = _feet_frame_com(pm, q0, quat)
    rng = np.random.default_rng(11)
    h = 1e-6
    for _ in range(5):
        dq = rng.normal(0, 1.0, cfg.n)
        cp, _ = _feet_frame_com(pm, q0 + h * dq, quat)
        cm, _ = _feet_frame_com(pm, q0 - h * dq, quat)
        fd = np.mean([r @ (a - b) / (2 * h) for r, a, b in zip(rots0, cp, cm)], axis=0)
        np.testing.assert_allclose(jac @ dq, fd[:2], atol=1e-6, rtol=1e-5)
    # the ankles move the CoM relative to the feet (~0.7 m lever), which a base-fixed J_com would miss
    ankles = np.zeros(cfg.n)
    ankles[[cfg.index_of("left_ankle_pitch_joint"), cfg.index_of("right_ankle_pitch_joint")]] = 1.0
    assert abs((jac @ ankles)[0]) > 0.5


def test_pair_motion_bound_is_rigorous(cfg, pm):
    w = QpContext(pm).motion_bound
    assert w.shape == (len(pm.active_pairs), cfg.n) and np.all(w >= 0)
    rng = np.random.default_rng(7)
    for scale in (0.01, 0.1, 1.0):
        for _ in range(8):
            q0 = rng.uniform(cfg.q_lower, cfg.q_upper)
            q1 = np.clip(q0 + rng.normal(0, scale, cfg.n), cfg.q_lower, cfg.q_upper)
            dd = np.abs(pm.pair_distances(q1) - pm.pair_distances(q0))
            assert np.all(dd <= w @ np.abs(q1 - q0) + 1e-9)


def test_reduce_polygon_keeps_a_subset_inside():
    t = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    poly = np.stack([np.cos(t) * 2.0, np.sin(t)], axis=1)
    red = reduce_polygon(poly, 8)
    assert len(red) == 8
    assert all(any(np.array_equal(v, p) for p in poly) for v in red)
    assert np.all(np.cross(np.roll(red, -1, 0) - red, np.roll(red, -2, 0) - np.roll(red, -1, 0)) > 0)  # still CCW
    assert reduce_polygon(poly[:5], 8).shape == (5, 2)
    with pytest.raises(ValueError):
        reduce_polygon(poly, 2)


def test_build_qp_rejects_bad_inputs_with_typed_errors(cfg, pm):
    q = cfg.q_default.copy()
    st0 = _state(cfg, q)
    good = _cmd(cfg, q)
    bad_q = _cmd(cfg, q)
    bad_q.q[4] = np.nan
    neg = _cmd(cfg, q)
    neg.kp[2] = -1.0
    short = _state(cfg, q[:-1])
    zero_quat = _state(cfg, q)
    zero_quat.quat_wxyz = np.zeros(4)
    cases = [(st0, bad_q, q, "cmd.q"), (st0, neg, q, "negative"), (short, good, q, "state.q"),
             (zero_quat, good, q, "quat"), (st0, good, q[:-2], "q_prev_target")]
    for state, cmd, prev, match in cases:
        with pytest.raises(QpBuildError, match=match) as e:
            build_qp(state, cmd, Mode.RUN, pm, cfg, prev)
        assert isinstance(e.value, ValueError) and isinstance(e.value, GvhcError)
    with pytest.raises(QpBuildError, match="context"):
        build_qp(st0, good, Mode.RUN, pm, cfg, q, context=QpContext(PinModel(cfg)))
    with pytest.raises(QpBuildError):
        QpLayout(cfg.n, 4, 2)
    # the rule itself turns a bad input into a verdict, never an exception
    v = OsqpFilter(cfg, pm, time_budget_s=None).check(st0, bad_q, Mode.RUN)
    assert v.level == Level.DAMP and v.code == "osqp_bad_input" and "cmd.q" in v.message


# ------------------------------------------------------------------------------------------ (b) feasible: untouched


def test_feasible_commands_pass_bit_for_bit(cfg, pm, filt):
    rng = np.random.default_rng(1)
    cases = [(cfg.q_default, Mode.STAND), (cfg.q_default, Mode.RUN), (_arm(cfg, -0.11), Mode.RUN),
             (_arm(cfg, -0.11), Mode.STAND)]
    for q, mode in cases:
        for _ in range(5):
            filt.reset()
            state = _state(cfg, q)
            cmd = _cmd(cfg, q + rng.normal(0, 0.003, cfg.n))
            before = [a.copy() for a in (cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd)]
            q_obj = cmd.q
            assert filt.check(state, cmd, mode) is None
            assert cmd.q is q_obj
            for a, b in zip((cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd), before):
                assert a.tobytes() == b.tobytes()
            p = filt.last_problem
            assert p.violation(p.x_ref).max() <= 0.0
    assert filt.last_problem.pairs and filt.last_problem.support_active  # rows were there, and held
    damping = JointCommand.damping(cfg.q_default + 5.0, np.ones(cfg.n))  # kp 0: nothing to filter, q irrelevant
    assert filt.check(_state(cfg, cfg.q_default), damping, Mode.DAMP) is None


# ------------------------------------------------------------------------------------------ (a) infeasible -> filtered


@FAST
@given(seed=st.integers(0, 2**31 - 1))
def test_targets_beyond_joint_and_torque_limits_are_projected(cfg, pm, filt, seed):
    rng = np.random.default_rng(seed)
    q = np.clip(cfg.q_default + rng.normal(0, 0.05, cfg.n), cfg.q_lower + 0.05, cfg.q_upper - 0.05)
    state = _state(cfg, q, dq=rng.normal(0, 0.5, cfg.n))
    target = q.copy()
    j = rng.choice(cfg.n, 6, replace=False)
    target[j[:3]] = np.where(rng.random(3) < 0.5, cfg.q_lower[j[:3]], cfg.q_upper[j[:3]]) + rng.normal(0, 0.3, 3)
    target[j[3:]] += rng.choice([-1, 1], 3) * rng.uniform(0.3, 1.0, 3)  # torque- and rate-infeasible
    cmd = _cmd(cfg, target, tau=rng.normal(0, 1.0, cfg.n))
    cmd_in = cmd.copy()
    filt.reset()
    v = filt.check(state, cmd, Mode.RUN)
    assert v is not None and v.level == Level.CLAMPED and v.code == "osqp_filter"
    x = cmd.q
    _assert_limits(cfg, state, cmd_in, x, ref=state.q)
    p = filt.last_problem
    assert p.violation(x).max() <= TOL
    if not p.pairs:  # box constraints only: the result is exactly the projection
        np.testing.assert_array_equal(x, np.clip(cmd_in.q, p.box_lo, p.box_hi))
    changed = x != cmd_in.q
    assert set(v.joints) == {cfg.joint_names[i] for i in np.flatnonzero(changed)}
    assert v.values["max_change_rad"] == pytest.approx(np.abs(x - cmd_in.q).max())
    np.testing.assert_array_equal(cmd.kp, cmd_in.kp)  # only q is changed
    np.testing.assert_array_equal(cmd.tau, cmd_in.tau)


@FAST
@given(roll=st.floats(-0.14, -0.06), push=st.floats(0.12, 0.3), pitch=st.floats(-0.15, 0.15),
       elbow=st.floats(-0.1, 0.1), mode=st.sampled_from([Mode.RUN, Mode.STAND]))
def test_arm_commanded_into_the_torso_is_stopped(cfg, pm, filt, roll, push, pitch, elbow, mode):
    """Measured a few cm from the torso, commanded into it: the filtered target satisfies the linearized
    rows, and the TRUE distance improves, to the clearance itself: the rows' 5 mm margin covers the
    first-order error of these modest violations, so SelfCollisionRule (true distance >= clearance) would
    not damp the filtered command."""
    q = _arm(cfg, roll, left_shoulder_pitch_joint=0.2 + pitch)
    target = q.copy()
    target[cfg.index_of("left_shoulder_roll_joint")] -= push
    target[cfg.index_of("left_elbow_joint")] += elbow
    state = _state(cfg, q)
    cmd = _cmd(cfg, target)
    cmd_in = cmd.copy()
    d_in = pm.self_collision(target).min_distance
    filt.reset()
    v = filt.check(state, cmd, mode)
    p = filt.last_problem
    if v is None:  # the linearized rows already held (with the margin): the true distance is fine too
        assert d_in >= CLEARANCE
        return
    assert v.level == Level.CLAMPED, v.message
    x = cmd.q
    _assert_limits(cfg, state, cmd_in, x, ref=state.q)
    _assert_collision_rows(pm, state, x, p.pairs, ROW_CLEARANCE)
    assert p.violation(x).max() <= TOL
    d_out = pm.self_collision(x).min_distance
    assert d_out >= min(d_in, CLEARANCE) - 1e-9  # no worse than commanded
    if d_in < CLEARANCE:
        assert d_out > d_in
    assert d_out >= CLEARANCE


def test_arm_into_torso_values_and_labels(cfg, pm, filt):
    q = _arm(cfg, -0.1)
    target = _arm(cfg, -0.3)
    state = _state(cfg, q)
    cmd = _cmd(cfg, target)
    filt.reset()
    v = filt.check(state, cmd, Mode.RUN)
    assert v.level == Level.CLAMPED and v.code == "osqp_filter"
    assert v.values["active_collision"] >= 1 and v.values["solved"] == 1.0
    assert "collision:" in v.message and "left_shoulder_roll_joint" in v.joints
    assert pm.self_collision(target).min_distance < CLEARANCE - 0.01
    assert pm.self_collision(cmd.q).min_distance >= CLEARANCE
    labels = filt.last_problem.binding(cmd.q, 1e-6, 2.5e-3)
    assert any(lab.startswith("collision:") and "torso_collision" in lab for lab in labels)


@FAST
@given(ankle=st.floats(0.1, 0.16), waist=st.floats(0.0, 0.3), seed=st.integers(0, 1000))
def test_com_shifting_command_while_standing_is_limited(cfg, pm, filt, ankle, waist, seed):
    rng = np.random.default_rng(seed)
    q = np.clip(cfg.q_default + rng.normal(0, 0.01, cfg.n), cfg.q_lower, cfg.q_upper)
    state = _state(cfg, q)
    target = q.copy()
    target[[cfg.index_of("left_ankle_pitch_joint"), cfg.index_of("right_ankle_pitch_joint")]] += ankle
    target[cfg.index_of("waist_pitch_joint")] += waist
    cmd = _cmd(cfg, target)
    cmd_in = cmd.copy()
    filt.reset()
    v = filt.check(state, cmd, Mode.STAND)
    p = filt.last_problem
    assert p.support_active
    ctx = QpContext(pm)
    com, jac, (verts, _) = ctx.support(q, state.quat_wxyz)
    pred_in = point_in_polygon_margin(com[:2] + jac @ (cmd_in.q - q), verts)
    if v is None:
        assert pred_in >= SUPPORT_MARGIN - 1e-9
        return
    assert v.level == Level.CLAMPED, v.message
    x = cmd.q
    _assert_limits(cfg, state, cmd_in, x, ref=state.q)
    assert p.violation(x).max() <= TOL
    pred = point_in_polygon_margin(com[:2] + jac @ (x - q), verts)
    assert pred >= min(SUPPORT_MARGIN, p.com_margin) - 1e-6  # the predicted CoM stays inside by the margin
    # and to first order in truth: the CoM relative to the (fixed) feet at the filtered target
    c0, rots0 = _feet_frame_com(pm, q, state.quat_wxyz)
    c1, _ = _feet_frame_com(pm, x, state.quat_wxyz)
    shift = np.mean([r @ (b - a) for r, a, b in zip(rots0, c0, c1)], axis=0)
    assert point_in_polygon_margin(com[:2] + shift[:2], verts) >= SUPPORT_MARGIN - 0.005


def test_rate_bound_uses_the_last_target(cfg, pm):
    f = OsqpFilter(cfg, pm, time_budget_s=None)
    q = cfg.q_default.copy()
    state = _state(cfg, q)
    assert f.check(state, _cmd(cfg, q), Mode.RUN) is None  # remembered as the last target
    i = cfg.index_of("left_hip_yaw_joint")
    prev = q.copy()
    prev[i] += 0.4
    f.sent(_cmd(cfg, prev))
    target = prev.copy()
    target[i] = q[i] - 0.3  # 0.7 rad from the last target, 0.3 from the measured joint
    cmd = _cmd(cfg, target)
    v = f.check(state, cmd, Mode.RUN)
    assert v.level == Level.CLAMPED and v.values["active_rate"] == 1.0
    assert cmd.q[i] == pytest.approx(prev[i] - cfg.safety.max_target_step_rad)


# ------------------------------------------------------------------------------------------ (c) impossible -> DAMP


def test_contradictory_bounds_give_damp_not_an_exception(cfg, pm):
    f = OsqpFilter(cfg, pm, time_budget_s=None)
    q = cfg.q_default.copy()
    i = cfg.index_of("left_knee_joint")
    prev = q.copy()
    prev[i] = cfg.q_upper[i] + 1.0  # last target beyond the limit by more than one step: no admissible x
    f.sent(_cmd(cfg, prev))
    cmd = _cmd(cfg, q)
    before = cmd.q.copy()
    v = f.check(_state(cfg, q), cmd, Mode.RUN)
    assert v.level == Level.DAMP and v.code == "osqp_infeasible" and "left_knee_joint" in v.joints
    np.testing.assert_array_equal(cmd.q, before)
    # the layer turns it into damping
    layer = SafetyLayer(cfg, [f])
    f.sent(_cmd(cfg, prev))
    layer._rate._prev_q[:] = prev  # the layer's own rate clamp agrees on the last target
    layer._rate._prev_driven[:] = True
    out, verdicts = filtered(layer, _state(cfg, q), _cmd(cfg, q), Mode.RUN)
    assert any(v.code == "osqp_infeasible" and v.level == Level.DAMP for v in verdicts)
    assert not out.kp.any()


def test_infeasible_qp_detected_by_osqp_gives_damp(cfg, pm):
    """Each row alone is satisfiable, together not: the arm is deep in the torso and the rate bound (1 mrad
    per tick here) cannot take it out in one step. OSQP reports infeasibility; the rule says DAMP."""
    safety = cfg.safety.model_copy(update={"max_target_step_rad": 1e-3})
    tight = cfg.model_copy(update={"safety": safety})
    f = OsqpFilter(tight, pm, time_budget_s=None)
    q = _arm(cfg, -0.35)
    assert pm.self_collision(q).min_distance < CLEARANCE - 0.015
    cmd = _cmd(cfg, q)
    before = cmd.q.copy()
    v = f.check(_state(cfg, q), cmd, Mode.RUN)
    assert v.level == Level.DAMP and v.code == "osqp_infeasible", v.message
    assert "collision:" in v.message
    np.testing.assert_array_equal(cmd.q, before)
    assert f.solves == 1


def test_solve_over_the_time_budget_gives_damp(cfg, pm):
    f = OsqpFilter(cfg, pm, time_budget_s=1e-7)
    q = _arm(cfg, -0.1)
    v = f.check(_state(cfg, q), _cmd(cfg, _arm(cfg, -0.3)), Mode.RUN)
    assert v.level == Level.DAMP and v.code == "osqp_slow" and v.values["solve_us"] > 0.1
    with pytest.raises(QpBuildError):
        OsqpFilter(cfg, pm, time_budget_s=0.0)


# ------------------------------------------------------------------------------------------ solver plumbing


def test_one_osqp_setup_and_raw_path_matches_public_api(cfg, pm):
    a = OsqpFilter(cfg, pm, time_budget_s=None)
    b = OsqpFilter(cfg, pm, time_budget_s=None)
    b._osqp.raw = None  # force the public osqp.OSQP API
    assert a._osqp.raw is not None
    solver = a._osqp.public
    rng = np.random.default_rng(2)
    for k in range(6):
        q = _arm(cfg, -0.1 + 0.01 * k)
        target = _arm(cfg, -0.3 - 0.02 * k, left_shoulder_pitch_joint=0.2 + rng.normal(0, 0.05))
        ca, cb = _cmd(cfg, target), _cmd(cfg, target)
        va, vb = a.check(_state(cfg, q), ca, Mode.STAND), b.check(_state(cfg, q), cb, Mode.STAND)
        assert va.code == vb.code == "osqp_filter"
        np.testing.assert_allclose(ca.q, cb.q, atol=1e-6)
    assert a._osqp.public is solver and a.solves == 6  # set up once, updated every tick


def test_layer_integration_clamps_with_a_verdict(cfg, pm):
    f = OsqpFilter(cfg, pm, time_budget_s=None)
    layer = SafetyLayer(cfg, [f])
    q = _arm(cfg, -0.1)
    out, verdicts = filtered(layer, _state(cfg, q), _cmd(cfg, _arm(cfg, -0.3)), Mode.RUN)
    codes = [v.code for v in verdicts]
    assert "osqp_filter" in codes and out.kp.any()
    assert pm.self_collision(out.q).min_distance >= CLEARANCE


def test_after_the_layer_clamps_the_filter_has_nothing_to_add(cfg, pm):
    """The layer clamps rate, torque and joint limits first, to the same bounds the filter's limit rows use
    (bit for bit): the filter only acts for a collision row (random leg targets do make the legs collide),
    never damps, and leaves the box clamps' output alone otherwise."""
    f = OsqpFilter(cfg, pm, time_budget_s=None)
    layer = SafetyLayer(cfg, [f])
    rng = np.random.default_rng(4)
    q = cfg.q_default.copy()
    clamp_codes = set()
    acted = 0
    for tick in range(40):
        q = np.clip(q + rng.normal(0, 0.01, cfg.n), cfg.q_lower + 0.05, cfg.q_upper - 0.05)
        q[15:29] = cfg.q_default[15:29]  # arms away from the torso
        state = _state(cfg, q, dq=rng.normal(0, 0.5, cfg.n))
        target = q + rng.normal(0, 0.4, cfg.n)
        target[15:29] = np.clip(target[15:29], cfg.q_default[15:29] - 0.05, cfg.q_default[15:29] + 0.05)
        out, verdicts = filtered(layer, state, _cmd(cfg, target), Mode.RUN)
        codes = {v.code for v in verdicts}
        for v in verdicts:
            if v.code.startswith("osqp"):
                assert v.code == "osqp_filter" and v.values.get("active_collision", 0) >= 1, v
                acted += 1
        clamp_codes |= codes
    assert {"torque_limit", "target_step"} <= clamp_codes  # the clamps did act
    assert acted < 40


def test_rate_reference_hook(cfg, pm):
    q = cfg.q_default.copy()
    i = cfg.index_of("left_hip_yaw_joint")
    prev = q.copy()
    prev[i] += 0.4
    f = OsqpFilter(cfg, pm, time_budget_s=None, rate_reference=lambda state: prev)
    target = q.copy()
    target[i] -= 0.3
    cmd = _cmd(cfg, target)
    v = f.check(_state(cfg, q), cmd, Mode.RUN)
    assert v.level == Level.CLAMPED and cmd.q[i] == pytest.approx(prev[i] - cfg.safety.max_target_step_rad)


def test_locked_joints_variant(cfg):
    """The 23-DoF G1 (locked waist roll / pitch and wrists): locked slots get no coupling, the rest works."""
    from gvhc.robot.config import load_robot_config

    c23 = load_robot_config("g1_23dof")
    pm23 = PinModel(c23)
    f = OsqpFilter(c23, pm23, time_budget_s=None)
    assert not f.context.motion_bound[:, c23.locked_mask].any()
    q = c23.q_default.copy()
    assert f.check(_state(c23, q), _cmd(c23, q), Mode.STAND) is None
    qa, target = _arm(c23, -0.4), _arm(c23, -0.6)
    f.reset()
    cmd = _cmd(c23, target)
    v = f.check(_state(c23, qa), cmd, Mode.STAND)
    assert v.level == Level.CLAMPED and v.values.get("active_collision", 0) >= 1
    p = f.last_problem
    assert not p.coupling[:, c23.locked_mask].any()
    clearance = c23.safety.self_collision_clearance_m
    assert pm23.self_collision(cmd.q).min_distance >= clearance > pm23.self_collision(target).min_distance


def test_an_internal_failure_is_a_damp_verdict_not_an_exception(cfg, pm):
    f = OsqpFilter(cfg, pm, time_budget_s=None)

    def broken(*args, **kwargs):
        raise RuntimeError("solver exploded")

    f._osqp.run = broken
    q = _arm(cfg, -0.1)
    cmd = _cmd(cfg, _arm(cfg, -0.3))
    before = cmd.q.copy()
    v = f.check(_state(cfg, q), cmd, Mode.RUN)
    assert v.level == Level.DAMP and v.code == "osqp_error" and "solver exploded" in v.message
    np.testing.assert_array_equal(cmd.q, before)


def test_in_the_safety_layer_the_filter_steps_from_what_finally_went_out(cfg, pm):
    """One memory of the last target: the layer binds the filter's rate reference to the rate limit's, which
    remembers the command after every rule (the filter's own memory is for the filter alone)."""
    f = OsqpFilter(cfg, pm, time_budget_s=None)
    layer = SafetyLayer(cfg, [f])
    st = _state(cfg, cfg.q_default)
    np.testing.assert_array_equal(f.rate_reference(st), cfg.q_default)  # nothing driven yet: the measured pose
    q = cfg.q_default.copy()
    q[3] += 0.2
    cmd = _cmd(cfg, q)
    layer.filter(st, cmd, Mode.RUN)
    np.testing.assert_array_equal(f.rate_reference(st), cmd.q)  # what went out, as the layer's rate limit has it
    np.testing.assert_array_equal(layer.rate_reference(st), cmd.q)


def test_a_run_with_the_filter_walks(tmp_path):
    """`gvhc run --osqp-filter` end to end in lockstep: the walking policy through the filter stays up in RUN."""
    from gvhc.deploy.wiring import RunOptions, build_run
    from tests.conftest import ROOT

    run = build_run(RunOptions(policy=ROOT / "policies" / "unitree_rl_gym_g1.onnx", command=(0.4, 0.0, 0.0),
                               schedule="stand@0,run@1.5", osqp_filter=True, status=False))
    try:
        run.runtime.run(4.0)
        summary = run.runtime.summary()
    finally:
        run.close()
    f = run.runtime.safety.model_rules[0]
    assert isinstance(f, OsqpFilter) and f.solves >= 0
    assert summary["ok"] and not summary["fell"] and summary["final_mode"] == "RUN", summary["exit_reason"]
