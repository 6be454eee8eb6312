"""The tour's protocol and scoring maths (robustness/tour.py, tour_score.py, tour_steer.segment_path): no simulator."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from gvhc.robustness.tour import GVHC, PUBLISHED, TourProtocol, Waypoint, force_ceiling, make_tour, punch_schedule, \
    segment_of, to_world, unit_sphere, wrap
from gvhc.robustness.tour_score import SegmentScore, score_run, segment_errors, summarize
from gvhc.robustness.tour_steer import MIN_SPEED, reference_speed, segment_path
from gvhc.runtime.errors import ConfigError


def test_the_default_protocol_is_the_published_one():
    p = PUBLISHED
    assert (p.walk_s, p.waypoints, p.segment_s, p.stance_s, p.total_s) == (60.0, 12, 5.0, 3.0, 63.0)
    assert (p.punch_s, p.force_max_n, p.punch_delay_s) == (0.08, 600.0, 0.1)
    # gvhc's differs in the stance only: the runtime's 2 s STAND on the ground for the crane's 3 s
    assert GVHC.stance_s == 2.0 and replace(GVHC, stance_s=3.0) == PUBLISHED


def test_waypoints_fill_the_disc_and_a_seed_is_one_tour():
    tours = [make_tour(s) for s in range(300)]
    assert make_tour(7) == make_tour(7) and make_tour(7) != make_tour(8)
    pts = np.array([(w.x, w.y) for t in tours for w in t])
    r = np.linalg.norm(pts - np.array(PUBLISHED.centre_m), axis=1)
    assert r.max() <= PUBLISHED.radius_m + 1e-12
    # uniform in area: half the points inside radius / sqrt(2)
    assert abs(np.mean(r < PUBLISHED.radius_m / math.sqrt(2)) - 0.5) < 0.03
    yaw = np.array([w.yaw for t in tours for w in t])
    assert yaw.min() >= -math.pi and yaw.max() < math.pi and abs(yaw.mean()) < 0.15


def test_force_ceiling_ramps_from_a_third_to_600_n():
    assert force_ceiling(0.1) == pytest.approx(200.0)
    assert force_ceiling(30.1) == pytest.approx(400.0)
    assert force_ceiling(60.1) == pytest.approx(600.0) == force_ceiling(90.0)


def test_punch_schedule_one_per_segment_within_the_ceiling():
    ps = punch_schedule(3, 29)
    assert [p.t_s for p in ps] == pytest.approx([0.1 + 5 * i for i in range(12)])
    for p in ps:
        assert 0.5 * force_ceiling(p.t_s) - 1e-9 <= p.force_n <= force_ceiling(p.t_s) + 1e-9
        assert 0 <= p.joint < 29 and np.linalg.norm(p.direction) == pytest.approx(1.0)
        assert np.allclose(p.force_w, p.force_n * np.array(p.direction))
    assert punch_schedule(3, 29) == ps
    with pytest.raises(ConfigError, match="joints to punch"):
        punch_schedule(0, 0)


def test_punch_directions_cover_the_sphere():
    r = np.random.default_rng(0)
    d = np.array([unit_sphere(r) for _ in range(4000)])
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.all(np.abs(d.mean(axis=0)) < 0.05)  # no preferred direction
    assert abs(np.mean(d[:, 2] > 0.5) - 0.25) < 0.03  # z uniform: a cap of height 0.5 holds a quarter


def test_waypoints_in_the_world_follow_the_start_pose():
    xy, yaw = to_world(Waypoint(1.0, 0.0, 0.5), np.array([2.0, 3.0]), math.pi / 2)
    assert np.allclose(xy, [2.0, 4.0]) and yaw == pytest.approx(math.pi / 2 + 0.5)
    _, yaw = to_world(Waypoint(0.0, 0.0, 3.0), np.zeros(2), 3.0)
    assert yaw == pytest.approx(6.0 - 2 * math.pi)


def test_segment_of_walk_time():
    assert [segment_of(t) for t in (0.0, 4.99, 5.0, 59.9, 70.0, -1.0)] == [0, 0, 1, 11, 11, 0]


def test_segment_errors_in_cm_and_wrapped_degrees():
    cm, deg = segment_errors(np.array([0.0, 0.0]), math.radians(170), np.array([0.3, 0.4]), math.radians(-170))
    assert cm == pytest.approx(50.0) and deg == pytest.approx(20.0)
    assert wrap(math.pi) == pytest.approx(-math.pi)


def _seg(i, cm, deg):
    return SegmentScore(i, cm, deg, 5.0 * i + 4.98)


def test_a_run_is_scored_by_its_means_and_completes_only_without_a_fall():
    r = score_run(4, [_seg(0, 10, 2), _seg(1, 30, 6)], None)
    assert r.completed and (r.pos_err_cm, r.yaw_err_deg) == (20.0, 4.0) and r.ended_at_s is None
    f = score_run(5, [_seg(0, 100, 90)], 3.2)
    assert not f.completed and f.ended_at_s == 3.2
    lost = score_run(6, [], None, 7.5)
    assert not lost.completed and lost.pos_err_cm is None and lost.ended_at_s == 7.5


def test_summary_completion_errors_falls_and_survival():
    runs = [score_run(0, [_seg(0, 10, 2), _seg(1, 20, 4)], None), score_run(1, [_seg(0, 50, 30)], 2.0),
            score_run(2, [], None, 1.0), score_run(3, [_seg(0, 30, 10)], None)]
    s = summarize(runs, 60.0)
    assert (s.runs, s.completed, s.falls, s.lost_control) == (4, 2, 1, 1)
    assert s.completion_pct == 50.0
    # over every scored segment (the published table weighs each run's means by its segments), not per run
    assert s.pos_err_cm == pytest.approx(27.5) and s.yaw_err_deg == pytest.approx(11.5)
    assert s.mean_survival_s == pytest.approx((60 + 2 + 1 + 60) / 4)
    assert summarize([], 60.0).completion_pct == 0.0


def test_segment_path_is_straight_and_turns_the_short_way():
    p = segment_path(np.zeros(2), math.radians(170), np.array([1.0, 0.0]), math.radians(-170), 0.5)
    assert p.length == pytest.approx(1.0) and np.allclose(p.xy[:, 1], 0.0)
    assert p.heading(0.0) == pytest.approx(math.radians(170))
    assert p.heading(p.length) == pytest.approx(math.radians(190))  # +20 deg, not -340
    assert np.all(np.diff(p.s) > 0) and p.duration_s == pytest.approx(2.0)
    one = segment_path(np.zeros(2), 0.0, np.array([0.001, 0.0]), 1.0, 0.5)
    assert len(one.s) == 1 and one.heading(0.0) == pytest.approx(1.0)  # turn in place to the goal heading


def test_reference_speed_stays_in_the_walkers_range():
    assert reference_speed(1.5, 3.0, 0.8) == pytest.approx(0.5)
    assert reference_speed(0.01, 3.0, 0.8) == MIN_SPEED
    assert reference_speed(10.0, 3.0, 0.8) == 0.8


@pytest.mark.parametrize("kw, match", [({"walk_s": 0.0}, "walk time"), ({"waypoints": 0}, "waypoints"),
                                       ({"stance_s": -1.0}, "stance"), ({"force_scale_min": 2.0}, "fractions"),
                                       ({"radius_m": -1.0}, "radius")])
def test_bad_protocol_is_refused_in_one_line(kw, match):
    with pytest.raises(ConfigError, match=match) as e:
        TourProtocol(**kw)
    assert "\n" not in str(e.value)


class _Machine:
    def __init__(self, mode):
        self.mode = mode


def _drive(op, pose, machine, t_end, down_at=None):
    """Poll the operator at 500 Hz of sim time; the fake robot stays where pose says (z drops at down_at)."""
    t = 0.0
    while t < t_end:
        if down_at is not None and t >= down_at:
            pose.pos_w[2] = 0.1
        op.poll(t, machine)
        t = round(t + 0.002, 6)


def _operator(proto):
    from gvhc.controllers.path_follow import FollowConfig
    from gvhc.controllers.velocity_command import VelocityCommand
    from gvhc.robustness.tour_steer import TourOperator
    from gvhc.runtime.records import BasePose

    pose = BasePose()
    pose.pos_w[:] = [0.0, 0.0, 0.75]
    cmd = VelocityCommand((-0.8, -0.4, -1.0), (0.8, 0.4, 1.0), (10.0, 10.0, 10.0))
    tour = [Waypoint(0.3, 0.4, 0.0), Waypoint(-0.3, 0.0, math.pi / 2)]
    op = TourOperator(tour, proto, cmd, lambda: pose, FollowConfig(), 0.02, fall_tilt=1.0, fall_height=0.4)
    return op, pose, cmd


def test_the_tour_operator_scores_each_segment_at_its_end_and_steers_towards_the_waypoint():
    from gvhc.runtime.records import Mode

    proto = replace(GVHC, walk_s=10.0, waypoints=2)
    op, pose, cmd = _operator(proto)
    _drive(op, pose, _Machine(Mode.RUN), proto.total_s + 0.1)
    op.finish()
    assert [s.index for s in op.segments] == [0, 1] and op.fell_at_s is None and op.lost_control_at_s is None
    assert [s.t_s for s in op.segments] == pytest.approx([4.98, 9.98])
    assert op.segments[0].pos_err_cm == pytest.approx(50.0) and op.segments[1].yaw_err_deg == pytest.approx(90.0)
    assert op.goals_w[0][0] == pytest.approx([0.3, 0.4])  # the start pose is the origin, heading 0
    r = score_run(0, op.segments, op.fell_at_s, op.lost_control_at_s)
    assert r.completed and r.pos_err_cm == pytest.approx(40.0)  # (50 + 30) / 2


def test_the_tour_operator_stops_scoring_at_a_fall_and_ends_the_run_after_it():
    from gvhc.robustness.run_scenario import ScenarioDecided
    from gvhc.runtime.records import Mode

    proto = replace(GVHC, walk_s=10.0, waypoints=2)
    op, pose, _ = _operator(proto)
    with pytest.raises(ScenarioDecided):
        _drive(op, pose, _Machine(Mode.RUN), proto.total_s, down_at=proto.stance_s + 6.0)
    assert op.fell_at_s == pytest.approx(6.0, abs=0.02) and [s.index for s in op.segments] == [0, 1]
    assert op.segments[1].t_s < 6.0  # the fallen segment keeps its last upright update


def test_a_policy_that_never_drives_has_not_completed():
    from gvhc.runtime.records import Mode

    proto = replace(GVHC, walk_s=10.0, waypoints=2)
    op, pose, _ = _operator(proto)
    _drive(op, pose, _Machine(Mode.STAND), proto.total_s + 0.1)
    op.finish()
    assert op.lost_control_at_s == 0.0 and not op.segments
