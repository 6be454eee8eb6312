"""Steering the velocity policy through the tour: one straight path per segment, followed by the project's
path follower (controllers/path_follow.py, as ``gvhc run --follow`` uses it), and the segment scores.

At each segment's start a path is laid from where the robot is to the segment's waypoint, its heading
turning evenly (by arc length) from the robot's to the waypoint's, at a reference speed that covers it in
``travel_frac`` of the segment; the follower pursues it and then holds the end point. The segment is
scored at its last update, as published; a fall (the robot config's own tilt and height limits) ends
the scoring, and the run ends AFTER_FALL_S later.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from gvhc.controllers.path_follow import FollowConfig, FollowOperator, RootPath
from gvhc.robustness.run_scenario import AFTER_FALL_S, ScenarioDecided
from gvhc.robustness.tour import TourProtocol, Waypoint, segment_of, to_world, wrap
from gvhc.robustness.tour_score import SegmentScore, segment_errors
from gvhc.runtime.records import BasePose, Mode
from gvhc.runtime.spatial import quat_yaw, tilt_angle

MIN_SPEED = 0.15  # [m/s] the follower's own floor (FollowConfig.min_speed_mps)
STEP_M = 0.01  # path sample spacing


def segment_path(p0: np.ndarray, yaw0: float, goal: np.ndarray, goal_yaw: float, speed: float) -> RootPath:
    """A straight path from p0 (2,) to goal (2,) [m], heading from yaw0 to goal_yaw the short way, linear in
    arc length, at ``speed`` [m/s]. Shorter than a sample: one point, at the goal heading (turn in place)."""
    p0, goal = np.asarray(p0, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    d = float(np.linalg.norm(goal - p0))
    yaw1 = yaw0 + wrap(goal_yaw - yaw0)
    if d < STEP_M:
        return RootPath(goal[None].copy(), np.zeros(1), np.array([yaw1]), np.array([speed]), np.zeros(1))
    n = max(2, int(math.ceil(d / STEP_M)) + 1)
    u = np.linspace(0.0, 1.0, n)
    return RootPath(p0 + u[:, None] * (goal - p0), u * d, yaw0 + u * (yaw1 - yaw0), np.full(n, speed),
                    u * d / max(speed, 1e-9))


def reference_speed(distance_m: float, travel_s: float, vx_max: float) -> float:
    """[m/s] the speed that covers distance_m in travel_s, kept within [MIN_SPEED, vx_max]."""
    return float(min(max(distance_m / travel_s, MIN_SPEED), max(vx_max, MIN_SPEED)))


class TourOperator:
    """Owns the velocity command in RUN: steers segment by segment (walk time starts at the protocol's
    stance_s), scores each segment, notices a fall. ``current`` (the command) and ``changes`` are what the
    check's recorder reads of an operator."""

    def __init__(self, tour: list[Waypoint], proto: TourProtocol, command, pose: Callable[[], BasePose | None],
                 cfg: FollowConfig, update_dt: float, *, fall_tilt: float, fall_height: float,
                 travel_frac: float = 0.6) -> None:
        self.tour, self.proto, self.command, self._pose = tour, proto, command, pose
        self.cfg, self.update_dt, self.travel_frac = cfg, update_dt, travel_frac
        self.fall_tilt, self.fall_height = fall_tilt, fall_height
        self.current = np.zeros(3)
        self.changes: list[float] = []
        self.segments: list[SegmentScore] = []
        self.fell_at_s: float | None = None  # walk time
        self.lost_control_at_s: float | None = None  # walk time the mode left RUN (standing)
        self.goals_w: list[tuple[list[float], float]] = []  # each segment's waypoint in the world
        self.trace: list[tuple[float, float, float]] = []  # (walk t, x, y) at each update
        self._anchor: tuple[np.ndarray, float] | None = None
        self._seg = -1
        self._follower: FollowOperator | None = None
        self._last: SegmentScore | None = None
        self._next = -math.inf
        self._ended = False

    def _read(self) -> tuple[np.ndarray, float, float, float] | None:
        """(xy, yaw, z, tilt) of the base now, copied (the simulator refills its pose)."""
        p = self._pose()
        if p is None:
            return None
        return (np.array(p.pos_w[:2], dtype=np.float64), float(quat_yaw(p.quat_wxyz)), float(p.pos_w[2]),
                float(tilt_angle(p.quat_wxyz)))

    def _begin(self, k: int, xy: np.ndarray, yaw: float, t: float) -> None:
        assert self._anchor is not None
        goal, goal_yaw = to_world(self.tour[k], *self._anchor)
        self.goals_w.append((goal.round(4).tolist(), round(goal_yaw, 4)))
        speed = reference_speed(float(np.linalg.norm(goal - xy)), self.travel_frac * self.proto.segment_s,
                                self.cfg.max_cmd[0])
        path = segment_path(xy, yaw, goal, goal_yaw, speed)
        self._follower = FollowOperator(path, self.command, self._pose, self.cfg, self.update_dt)
        self._seg, self._last = k, None
        self.changes.append(t)

    def _close(self) -> None:
        if self._last is not None:
            self.segments.append(self._last)
        self._last = None

    def poll(self, t: float, machine, state=None) -> None:
        t_walk = t - self.proto.stance_s
        if t_walk < 0 or self._ended:
            if not self._ended:
                self.command.set((0.0, 0.0, 0.0), "tour")
            return
        if t < self._next:
            return
        self._next = t + self.update_dt - 1e-9
        now = self._read()
        if now is None:
            self.command.set((0.0, 0.0, 0.0), "tour")
            return
        xy, yaw, z, tilt = now
        if self.fell_at_s is None and (tilt > self.fall_tilt or z < self.fall_height):
            self.fell_at_s = round(t_walk, 3)
            self._close()
        self._check_over(t_walk)
        if t_walk >= self.proto.walk_s:
            self._close()
            self._ended = True
            return
        if self.fell_at_s is not None or self.lost_control_at_s is not None:
            self.command.set((0.0, 0.0, 0.0), "tour")
            return
        if machine.mode != Mode.RUN:
            # the policy no longer drives (the safety layer's damping, say): the run is not completed
            if self._anchor is not None:
                self.lost_control_at_s = round(t_walk, 3)
                self._close()
            self.command.set((0.0, 0.0, 0.0), "tour")
            return
        if self._anchor is None:
            self._anchor = (xy.copy(), yaw)
        k = segment_of(t_walk, self.proto)
        if k != self._seg:
            self._close()
            self._begin(k, xy, yaw, t)
        assert self._follower is not None
        self._follower.poll(t, machine, state)
        self.current = np.array(self.command.target, dtype=np.float64)
        goal, goal_yaw = self.goals_w[-1]
        cm, deg = segment_errors(xy, yaw, np.array(goal), goal_yaw)
        self._last = SegmentScore(k, round(cm, 3), round(deg, 3), round(t_walk, 3))
        self.trace.append((round(t_walk, 3), round(float(xy[0]), 4), round(float(xy[1]), 4)))

    def _check_over(self, t_walk: float) -> None:
        if self.fell_at_s is not None and t_walk - self.fell_at_s >= AFTER_FALL_S:
            raise ScenarioDecided(f"down since walk time {self.fell_at_s:.3f} s")

    def finish(self) -> None:
        """At the end of the run: the segment under way is scored with its last update; a walk that never
        began, or did not reach its end, lost control."""
        self._close()
        if self.fell_at_s is None and self.lost_control_at_s is None and (self._anchor is None or not self._ended):
            self.lost_control_at_s = max(self.trace[-1][0], 0.0) if self.trace else 0.0
