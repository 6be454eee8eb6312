"""A velocity source for a walking policy: steer along a recovered root path (pure pursuit).

The offline side recovers where the G1's pelvis went (RUN_DIR/reference.npz). A velocity-command policy
(the unitree_rl_gym walker) cannot track joint trajectories, but it can be driven along that path:
each update projects the measured base position onto the path, aims at a carrot ``lookahead`` further
along, moves towards it at the reference's own speed there and turns towards the reference's heading.
Commands are in the base's heading frame (what the policy reads) and clamped to its trained range.

Frames: every position is in one world, the reference's (the sim or scene world it is deployed in);
yaw is about world z. The path is the pelvis path smoothed over one gait period, so the walker is not
asked to reproduce the recovered gait's side-to-side sway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from gvhc.controllers.velocity_command import VelocityCommand
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.records import BasePose, Mode, RobotState
from gvhc.runtime.spatial import quat_yaw


@dataclass(frozen=True, slots=True)
class RootPath:
    """A root path, sampled: xy (N, 2) [m] world; s (N,) arc length from xy[0] [m], strictly increasing
    (N == 1: a path that does not move); yaw (N,) heading [rad], unwrapped; speed (N,) the reference's
    ground speed [m/s]; t (N,) the reference's time at each sample [s]."""

    xy: np.ndarray
    s: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    t: np.ndarray

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    def point(self, s: float) -> np.ndarray:
        """(2,) the path point at arc length s (clamped to the ends)."""
        if len(self.s) == 1:
            return self.xy[0].copy()
        return np.array([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])])

    def heading(self, s: float) -> float:
        return float(self.yaw[0]) if len(self.s) == 1 else float(np.interp(s, self.s, self.yaw))

    def speed_at(self, s: float) -> float:
        return float(self.speed[0]) if len(self.s) == 1 else float(np.interp(s, self.s, self.speed))


@dataclass(frozen=True, slots=True)
class FollowConfig:
    """Gains and limits. max_cmd: (vx, vy, wz) limits [m/s, m/s, rad/s], the walker's trained range."""

    lookahead_m: float = 0.25  # carrot distance at standstill ...
    lookahead_time_s: float = 0.5  # ... plus this many seconds at the reference speed
    min_speed_mps: float = 0.15  # where the reference pauses, keep moving along the path
    k_yaw: float = 1.5  # [1/s] heading error -> yaw rate
    k_arrive: float = 1.2  # [1/s] distance to the end -> speed, so the walker slows into the end point
    arrive_lead_s: float = 0.8  # the walker answers a new command ~1 s late: arrive from where it will be
    end_tol_m: float = 0.1  # this close to the end point (and projected onto the end): done (the pelvis sways +-4 cm)
    hold_deadband_m: float = 0.02  # at the end: closer than this, no velocity command
    k_hold_i: float = 0.8  # [1/s^2] integral of the end-point error (the walker's drift at zero command)
    hold_i_radius_m: float = 0.3  # the integral runs only this close to the end (no wind-up on arrival)
    hold_i_max_mps: float = 0.3
    search_back_m: float = 0.05  # the projection looks this far back ...
    search_ahead_m: float = 0.6  # ... and this far ahead of the last one (a path may cross itself)
    smooth_s: float = 0.8  # pelvis path and heading smoothing window (the walker's gait period)
    max_cmd: tuple[float, float, float] = (0.8, 0.4, 1.0)

    def __post_init__(self) -> None:
        if len(self.max_cmd) != 3 or min(self.max_cmd) <= 0:
            raise ConfigError(f"path follower: max_cmd {self.max_cmd}: expected three limits > 0 (vx, vy, wz)")


@dataclass(frozen=True, slots=True)
class FollowStep:
    """One update: cmd (3,) (vx, vy, wz) heading frame; s progress along the path [m]; cross_track_m the
    distance to the path; done: at the end point (the command then holds it there)."""

    cmd: np.ndarray
    s: float
    cross_track_m: float
    done: bool
    hold_i: np.ndarray  # (2,) heading-frame velocity the end-point integral adds [m/s]; feed to the next update


def wrap(a: float) -> float:
    """Angle into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def smooth(x: np.ndarray, n: int) -> np.ndarray:
    """Moving average of (T, ...) over n samples, the ends extended by point reflection (x0 - (x_k - x0)),
    which keeps the end points and a constant velocity through them. n <= 1 or T < 3: unchanged."""
    T = len(x)
    n = min(int(n), T if T % 2 else T - 1)
    if n <= 1 or T < 3:
        return x.copy()
    h = n // 2
    pre = 2.0 * x[:1] - x[h:0:-1]
    post = 2.0 * x[-1:] - x[-2:-h - 2:-1]
    ext = np.concatenate([pre, x, post])
    c = np.cumsum(np.concatenate([np.zeros((1, *x.shape[1:])), ext]), axis=0)
    n = 2 * h + 1
    return (c[n:] - c[:-n]) / n


def path_from_samples(pos_xy: np.ndarray, yaw: np.ndarray, fps: float, smooth_s: float = 0.8,
                      min_step_m: float = 1e-4) -> RootPath:
    """The path of a root trajectory: pos_xy (T, 2) [m] world, yaw (T,) [rad], sampled at fps [Hz].

    Position and (unwrapped) heading are smoothed over smooth_s; samples closer than min_step_m to the
    last kept one are dropped, so arc length increases strictly."""
    if pos_xy.ndim != 2 or pos_xy.shape[1] != 2 or len(pos_xy) != len(yaw) or len(pos_xy) < 1:
        raise ConfigError(f"root path: expected pos_xy (T, 2) and yaw (T,), got {pos_xy.shape} and {yaw.shape}")
    if not (np.isfinite(pos_xy).all() and np.isfinite(yaw).all()) or not fps > 0:
        raise ConfigError("root path: positions and headings must be finite and fps > 0")
    n = int(round(smooth_s * fps)) | 1
    xy = smooth(pos_xy.astype(np.float64), n)
    psi = smooth(np.unwrap(yaw.astype(np.float64)), n)
    t = np.arange(len(xy)) / fps
    speed = np.linalg.norm(np.gradient(xy, 1.0 / fps, axis=0), axis=1) if len(xy) > 1 else np.zeros(1)
    keep = [0]
    for i in range(1, len(xy)):
        if np.linalg.norm(xy[i] - xy[keep[-1]]) > min_step_m:
            keep.append(i)
    k = np.array(keep)
    seg = np.linalg.norm(np.diff(xy[k], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return RootPath(xy[k], s, psi[k], speed[k], t[k])


def load_root_path(path: Path, body: str = "pelvis", smooth_s: float = 0.8) -> RootPath:
    """The root path of a reference file (RUN_DIR/reference.npz: fps, body_names, body_pos_w (T, B, 3),
    body_quat_w (T, B, 4) wxyz)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"--follow {path}: no such file (run gvhc estimate-motion to write reference.npz)")
    try:
        z = np.load(path)
        names = [str(b) for b in z["body_names"]]
        fps, pos, quat = float(z["fps"]), z["body_pos_w"], z["body_quat_w"]
    except (KeyError, ValueError, OSError) as e:
        raise ConfigError(f"--follow {path}: not a reference file (fps, body_names, body_pos_w, body_quat_w): "
                          f"{e}") from None
    if body not in names:
        raise ConfigError(f"--follow {path}: no body {body!r} in body_names")
    b = names.index(body)
    if pos.ndim != 3 or quat.ndim != 3 or pos.shape[:2] != quat.shape[:2] or len(pos) < 1:
        raise ConfigError(f"--follow {path}: body_pos_w {pos.shape} and body_quat_w {quat.shape} do not match")
    return path_from_samples(pos[:, b, :2], quat_yaw(quat[:, b]), fps, smooth_s)


def project(path: RootPath, p_xy: np.ndarray, s_lo: float, s_hi: float) -> tuple[float, float]:
    """(s, distance [m]): the point of the path nearest to p_xy (2,) among arc lengths [s_lo, s_hi]."""
    if len(path.s) == 1:
        return 0.0, float(np.linalg.norm(p_xy - path.xy[0]))
    s_lo, s_hi = max(0.0, s_lo), min(path.length, s_hi)
    i0 = max(int(np.searchsorted(path.s, s_lo, side="right")) - 1, 0)
    i1 = min(int(np.searchsorted(path.s, s_hi, side="left")), len(path.s) - 1)
    i1 = max(i1, i0 + 1)
    a, b = path.xy[i0:i1], path.xy[i0 + 1:i1 + 1]
    ab = b - a
    seg = path.s[i0 + 1:i1 + 1] - path.s[i0:i1]
    u = np.clip(np.einsum("ij,ij->i", p_xy - a, ab) / (seg * seg), 0.0, 1.0)
    s = np.clip(path.s[i0:i1] + u * seg, s_lo, s_hi)
    pts = np.stack([np.interp(s, path.s, path.xy[:, 0]), np.interp(s, path.s, path.xy[:, 1])], axis=1)
    d = np.linalg.norm(pts - p_xy, axis=1)
    k = int(np.argmin(d))
    return float(s[k]), float(d[k])


def distance_to_path(path: RootPath, p_xy: np.ndarray) -> np.ndarray:
    """(M,) distance [m] of points p_xy (M, 2) to the whole path (the path-following error measure)."""
    p = np.atleast_2d(p_xy)
    if len(path.s) == 1:
        return np.linalg.norm(p - path.xy[0], axis=1)
    a, ab = path.xy[:-1], np.diff(path.xy, axis=0)
    u = np.clip(np.einsum("mij,ij->mi", p[:, None] - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    return np.linalg.norm(a + u[..., None] * ab - p[:, None], axis=2).min(axis=1)


def clamp_command(v_b: np.ndarray, wz: float, max_cmd: tuple[float, float, float]) -> np.ndarray:
    """(3,): the planar velocity v_b (2,) scaled down as a whole until both components fit (the direction
    is what keeps the walker on the path), wz clamped."""
    vx_max, vy_max, wz_max = max_cmd
    v = v_b / max(abs(v_b[0]) / vx_max, abs(v_b[1]) / vy_max, 1.0)
    return np.array([v[0], v[1], min(max(wz, -wz_max), wz_max)])


def follow_command(path: RootPath, cfg: FollowConfig, p_xy: np.ndarray, yaw: float, s_prev: float,
                   hold_i: np.ndarray | None = None, dt: float = 0.02, v_xy: np.ndarray | None = None) -> FollowStep:
    """One pure-pursuit update from the measured base position p_xy (2,) [m] and heading yaw [rad].

    s_prev: progress of the previous update (0 at the start); progress never goes back. hold_i: the
    previous step's end-point integral (None: zero); dt: time since the previous update [s]; v_xy: (2,)
    the base's measured world velocity [m/s] (None: unknown), for arriving at the end point."""
    hold_i = np.zeros(2) if hold_i is None else np.asarray(hold_i, dtype=np.float64)
    s, cross = project(path, p_xy, s_prev - cfg.search_back_m, s_prev + cfg.search_ahead_m)
    s = max(s, s_prev)
    v_ref = max(path.speed_at(s), cfg.min_speed_mps)
    s_c = min(s + cfg.lookahead_m + cfg.lookahead_time_s * v_ref, path.length)
    to_end = float(np.linalg.norm(path.xy[-1] - p_xy))
    done = s >= path.length - cfg.end_tol_m and to_end <= cfg.end_tol_m
    d = path.point(s_c) - p_xy
    speed = v_ref
    if s_c >= path.length:
        # the carrot sits on the end point: arrive without overshooting, then hold it (this walker does
        # not stand still at a zero command: it drifts at ~0.15 m/s, so the end needs station-keeping).
        # Steered from where the walker will be once it answers, or it overshoots by its speed x its lag.
        p_lead = p_xy if v_xy is None else p_xy + cfg.arrive_lead_s * np.asarray(v_xy, dtype=np.float64)
        d = path.xy[-1] - p_lead
        lead_to_end = float(np.linalg.norm(d))
        speed = min(speed, cfg.k_arrive * lead_to_end) if lead_to_end > cfg.hold_deadband_m else 0.0
    dist = float(np.linalg.norm(d))
    v_w = d / dist * speed if dist > 1e-9 else np.zeros(2)
    c, si = math.cos(yaw), math.sin(yaw)
    to_b = lambda w: np.array([c * w[0] + si * w[1], -si * w[0] + c * w[1]])  # noqa: E731
    v_b = to_b(v_w)
    if s_c >= path.length and to_end < cfg.hold_i_radius_m:
        hold_i = hold_i + cfg.k_hold_i * dt * to_b(path.xy[-1] - p_xy)
        n = float(np.linalg.norm(hold_i))
        if n > cfg.hold_i_max_mps:
            hold_i = hold_i * (cfg.hold_i_max_mps / n)
        v_b = v_b + hold_i
    # heading: the reference's, with its turn rate along the path as feed-forward
    ds = 0.05
    dpsi_ds = (path.heading(s + ds) - path.heading(s - ds)) / (2 * ds) if path.length > 2 * ds else 0.0
    wz = dpsi_ds * speed + cfg.k_yaw * wrap(path.heading(s) - yaw)
    return FollowStep(clamp_command(v_b, wz, cfg.max_cmd), s, cross, done, hold_i)


@dataclass(slots=True)
class FollowRecord:
    """What the follower saw while it steered (one row per update in RUN)."""

    t: list[float] = field(default_factory=list)
    cross_track_m: list[float] = field(default_factory=list)
    s: list[float] = field(default_factory=list)
    t_run_start: float | None = None
    t_done: float | None = None
    last_xy: np.ndarray | None = None
    no_pose: int = 0  # updates without a pose (command set to zero)
    hold_dist_max: float = 0.0  # largest distance to the end point after reaching it [m]


_STOP = (0.0, 0.0, 0.0)


class FollowOperator:
    """An operator input that owns the velocity command (3,) while the mode machine is in RUN, steering it
    along ``path`` from ``pose()`` (the base pose in the path's world, None when there is none). Modes
    stay with the other operators (the remote, a schedule). Outside RUN the command is zero."""

    def __init__(self, path: RootPath, command: VelocityCommand, pose: Callable[[], BasePose | None],
                 cfg: FollowConfig = FollowConfig(), update_dt: float = 0.02) -> None:
        self.path = path
        self.command = command
        self.cfg = cfg
        self.update_dt = update_dt
        self._pose = pose
        self._next = -math.inf
        self.s = 0.0
        self._hold_i = np.zeros(2)
        self.done = False
        self.record = FollowRecord()

    def poll(self, t: float, machine, state: RobotState | None = None) -> None:
        if machine.mode != Mode.RUN:
            self.command.set(_STOP, "path follower")
            self._next = -math.inf
            return
        if t < self._next:
            return
        self._next = t + self.update_dt - 1e-9
        rec = self.record
        if rec.t_run_start is None:
            rec.t_run_start = t
        pose = self._pose()
        if pose is None:
            rec.no_pose += 1
            self.command.set(_STOP, "path follower")
            return
        p = np.asarray(pose.pos_w[:2], dtype=np.float64)
        yaw = float(quat_yaw(pose.quat_wxyz))
        c, si = math.cos(yaw), math.sin(yaw)
        v = pose.lin_vel_b  # the heading frame's x, y are the body frame's for a pelvis near upright
        v_xy = np.array([c * v[0] - si * v[1], si * v[0] + c * v[1]])
        step = follow_command(self.path, self.cfg, p, yaw, self.s, self._hold_i, self.update_dt, v_xy)
        self.s, self._hold_i = step.s, step.hold_i
        if step.done and not self.done:
            self.done = True
            rec.t_done = t
        self.command.set(step.cmd, "path follower")
        if self.done:
            rec.hold_dist_max = max(rec.hold_dist_max, float(np.linalg.norm(self.path.xy[-1] - p)))
        rec.t.append(t)
        rec.cross_track_m.append(step.cross_track_m)
        rec.s.append(step.s)
        rec.last_xy = p

    def summary(self) -> dict:
        """Path-following figures. Walking (RUN until the end point is reached): cross-track error, the
        distance to the path; holding (after it): distance to the end point. Progress along the path,
        time to the end against the reference's own duration, final distance to the end point."""
        rec, path = self.record, self.path
        e, t = np.array(rec.cross_track_m), np.array(rec.t)
        out: dict = {"path_length_m": path.length, "reference_duration_s": path.duration_s, "updates": len(e),
                     "no_pose_updates": rec.no_pose, "reached_end": self.done,
                     "progress": self.s / path.length if path.length > 0 else 1.0}
        walking = t < rec.t_done if rec.t_done is not None else np.ones(len(t), dtype=bool)
        if walking.any():
            w = e[walking]
            out.update(cross_track_m_mean=float(w.mean()), cross_track_m_p95=float(np.percentile(w, 95)),
                       cross_track_m_max=float(w.max()))
        if rec.last_xy is not None:
            out["final_distance_to_end_m"] = float(np.linalg.norm(path.xy[-1] - rec.last_xy))
        if rec.t_done is not None and rec.t_run_start is not None:
            out["time_to_end_s"] = rec.t_done - rec.t_run_start
            out["hold_s"] = float(t[-1] - rec.t_done) if len(t) else 0.0
            out["hold_distance_to_end_m_max"] = max(rec.hold_dist_max, 0.0)
        return out
