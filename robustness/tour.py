"""The disturbance tour's protocol: where the waypoints are and when, where and how hard each punch lands.

The numbers are those of the public G1 walking benchmark discussed in GR00T-WholeBodyControl issue #269
(rhoyn/teleop-walking-benchmark, its 60 s version): a stance held for 3 s, then 60 s of walking to 12
waypoints, 5 s each, drawn uniformly in area over a 1 m disc centred 0.3 m ahead of the start pose, each
with a uniform target heading; one punch per waypoint 0.1 s after the segment starts, for 0.08 s, on a
uniformly drawn joint in a direction uniform on the sphere, with a force of [0.5, 1] x a ceiling that rises
linearly from 1/3 of 600 N at the first punch to 600 N 60 s later. Waypoints are in the frame of the pose
the robot has when the walk begins. Everything random is drawn from the run's seed, each kind from its own
stream, so one seed reproduces one whole task. Pure functions, no simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from gvhc.runtime.errors import ConfigError


@dataclass(frozen=True, slots=True)
class TourProtocol:
    """walk_s: walking time, split evenly over ``waypoints``; stance_s: standing before the walk starts;
    centre_m, radius_m: the disc the waypoints are drawn from (start-pose frame); punch_*: the punches."""

    walk_s: float = 60.0
    waypoints: int = 12
    stance_s: float = 3.0
    centre_m: tuple[float, float] = (0.3, 0.0)
    radius_m: float = 1.0
    punch_delay_s: float = 0.1  # after each segment starts
    punch_s: float = 0.08
    force_max_n: float = 600.0
    ramp_floor: float = 1.0 / 3.0  # the ceiling starts at this fraction of force_max_n ...
    ramp_s: float = 60.0  # ... and reaches force_max_n this long after the first punch
    force_scale_min: float = 0.5  # each punch draws [this, 1] x the ceiling

    def __post_init__(self) -> None:
        if not (self.walk_s > 0 and math.isfinite(self.walk_s)):
            raise ConfigError(f"tour: walk time {self.walk_s} s: expected a finite time > 0")
        if self.waypoints < 1:
            raise ConfigError(f"tour: {self.waypoints} waypoints: expected at least 1")
        if not self.stance_s >= 0:
            raise ConfigError(f"tour: stance {self.stance_s} s: expected >= 0")
        if not (self.radius_m >= 0 and self.force_max_n >= 0 and self.punch_s >= 0 and self.ramp_s > 0):
            raise ConfigError("tour: radius, force, punch length must be >= 0 and the ramp time > 0")
        if not 0.0 <= self.force_scale_min <= 1.0 or not 0.0 <= self.ramp_floor <= 1.0:
            raise ConfigError("tour: force_scale_min and ramp_floor must be fractions between 0 and 1")

    @property
    def segment_s(self) -> float:
        return self.walk_s / self.waypoints

    @property
    def total_s(self) -> float:
        return self.stance_s + self.walk_s


PUBLISHED = TourProtocol()
# gvhc's tour: the published one after the runtime's own STAND of 2 s (gvhc run's and gvhc check's STAND -> RUN
# time) instead of the published crane's 3 s: on the ground, not pinned, a policy whose STAND pose cannot be
# held for 3 s would fall before its walk (the unitree_rl_lab-format walker of the tests does, at 2.2 s)
GVHC_STANCE_S = 2.0
GVHC = replace(PUBLISHED, stance_s=GVHC_STANCE_S)


@dataclass(frozen=True, slots=True)
class Waypoint:
    """A target pose in the start-pose frame: x, y [m], yaw [rad] in [-pi, pi)."""

    x: float
    y: float
    yaw: float


@dataclass(frozen=True, slots=True)
class Punch:
    """A push: from t_s [s of walk time] for the protocol's punch_s, force_n [N] along direction (3,) (a
    unit vector, world frame) at the anchor of joint index ``joint`` (robot config order)."""

    t_s: float
    joint: int
    direction: tuple[float, float, float]
    force_n: float

    @property
    def force_w(self) -> np.ndarray:
        return self.force_n * np.asarray(self.direction)


_TOUR, _PUNCH = 1, 2  # stream ids


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream])


def wrap(a: float) -> float:
    """Angle into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def make_tour(seed: int, p: TourProtocol = PUBLISHED) -> list[Waypoint]:
    """The run's waypoints: uniform in area over the disc (radius x sqrt(u)), uniform bearing and heading."""
    r = _rng(seed, _TOUR)
    out = []
    for _ in range(p.waypoints):
        rad = p.radius_m * math.sqrt(r.random())
        bearing, yaw = r.uniform(0.0, 2 * math.pi), r.uniform(0.0, 2 * math.pi)
        cx, cy = p.centre_m
        out.append(Waypoint(cx + rad * math.cos(bearing), cy + rad * math.sin(bearing), wrap(yaw)))
    return out


def force_ceiling(t_s: float, p: TourProtocol = PUBLISHED) -> float:
    """[N] the largest punch at walk time t_s: linear from ramp_floor x force_max_n at the first punch to
    force_max_n ramp_s later, flat after."""
    climbed = min(max((t_s - p.punch_delay_s) / p.ramp_s, 0.0), 1.0)
    return p.force_max_n * (p.ramp_floor + (1.0 - p.ramp_floor) * climbed)


def unit_sphere(r: np.random.Generator) -> tuple[float, float, float]:
    """A direction uniform on the sphere (z uniform in [-1, 1], azimuth uniform)."""
    z, phi = r.uniform(-1.0, 1.0), r.uniform(0.0, 2 * math.pi)
    s = math.sqrt(max(0.0, 1.0 - z * z))
    return (s * math.cos(phi), s * math.sin(phi), z)


def punch_schedule(seed: int, n_joints: int, p: TourProtocol = PUBLISHED) -> list[Punch]:
    """One punch per segment, punch_delay_s into it, on one of n_joints joints."""
    if n_joints < 1:
        raise ConfigError(f"tour: {n_joints} joints to punch: expected at least 1")
    r = _rng(seed, _PUNCH)
    out = []
    for i in range(p.waypoints):
        t = p.punch_delay_s + i * p.segment_s
        joint = int(r.integers(n_joints))
        d = unit_sphere(r)
        out.append(Punch(t, joint, d, force_ceiling(t, p) * float(r.uniform(p.force_scale_min, 1.0))))
    return out


def to_world(w: Waypoint, anchor_xy: np.ndarray, anchor_yaw: float) -> tuple[np.ndarray, float]:
    """(xy (2,), yaw): a start-frame waypoint in the world, given the start pose (anchor)."""
    c, s = math.cos(anchor_yaw), math.sin(anchor_yaw)
    xy = np.asarray(anchor_xy, dtype=np.float64) + np.array([c * w.x - s * w.y, s * w.x + c * w.y])
    return xy, wrap(anchor_yaw + w.yaw)


def segment_of(t_walk: float, p: TourProtocol = PUBLISHED) -> int:
    """Index of the waypoint being walked to at walk time t_walk (clamped to the last)."""
    return min(max(int(t_walk // p.segment_s), 0), p.waypoints - 1)
