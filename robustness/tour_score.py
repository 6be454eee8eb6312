"""The tour's figures: per-segment errors, a run's score and the summary over runs. Pure maths.

As published: a segment is scored by the position error (planar distance to its waypoint, cm) and the
heading error (|wrapped yaw difference|, deg) at its last sample, once the robot has begun it upright; a
run's errors are its means over the segments it scored; a run is completed when it did not fall. The
summary's errors are means over every scored segment of every run (the runs' means weighted by the segments
they scored: a run that fell early still counts, with the segments it walked), as the published table
computes them (its table.cpp), which is how it gives errors for policies that complete nothing.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from gvhc.robustness.tour import wrap


@dataclass(frozen=True, slots=True)
class SegmentScore:
    """index: the waypoint; pos_err_cm, yaw_err_deg at the segment's last sample; t_s its walk time."""

    index: int
    pos_err_cm: float
    yaw_err_deg: float
    t_s: float


@dataclass(frozen=True, slots=True)
class RunScore:
    """One run (one seed): completed (walked the whole tour without falling, the policy in control to the
    end); fell_at_s (walk time) when it fell; lost_control_at_s when the policy stopped driving without a
    fall (the safety layer's damping, say); its mean errors over ``segments`` (None: it scored none)."""

    seed: int
    completed: bool
    fell_at_s: float | None
    segments: tuple[SegmentScore, ...]
    pos_err_cm: float | None
    yaw_err_deg: float | None
    lost_control_at_s: float | None = None

    @property
    def ended_at_s(self) -> float | None:
        """Walk time the run stopped counting (None: it completed)."""
        ends = [t for t in (self.fell_at_s, self.lost_control_at_s) if t is not None]
        return min(ends) if ends else None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class TourSummary:
    """Over runs: completion [%], falls (runs that fell), lost_control (runs that stopped without a fall),
    mean errors [cm, deg] over every scored segment, mean survival [s of walk] over every run."""

    runs: int
    completed: int
    falls: int
    lost_control: int
    completion_pct: float
    pos_err_cm: float | None
    yaw_err_deg: float | None
    mean_survival_s: float

    def to_dict(self) -> dict:
        return asdict(self)


def segment_errors(xy: np.ndarray, yaw: float, goal_xy: np.ndarray, goal_yaw: float) -> tuple[float, float]:
    """(cm, deg): planar distance of xy (2,) to goal_xy (2,) [m], and |goal_yaw - yaw| wrapped [rad]."""
    d = float(np.linalg.norm(np.asarray(goal_xy, dtype=np.float64) - np.asarray(xy, dtype=np.float64)))
    return 100.0 * d, math.degrees(abs(wrap(goal_yaw - yaw)))


def score_run(seed: int, segments: list[SegmentScore], fell_at_s: float | None,
              lost_control_at_s: float | None = None) -> RunScore:
    """A run from the segments it scored and when it fell or lost control (None: it did not)."""
    pos = [s.pos_err_cm for s in segments]
    yaw = [s.yaw_err_deg for s in segments]
    return RunScore(seed, fell_at_s is None and lost_control_at_s is None, fell_at_s, tuple(segments),
                    float(np.mean(pos)) if pos else None, float(np.mean(yaw)) if yaw else None, lost_control_at_s)


def summarize(runs: list[RunScore], walk_s: float) -> TourSummary:
    """The summary of runs over a walk of walk_s seconds (survival: walk time up to the fall, or walk_s)."""
    n = len(runs)
    done = sum(r.completed for r in runs)
    pos = [g.pos_err_cm for r in runs for g in r.segments]  # every scored waypoint weighs the same
    yaw = [g.yaw_err_deg for r in runs for g in r.segments]
    surv = [walk_s if r.ended_at_s is None else min(max(r.ended_at_s, 0.0), walk_s) for r in runs]
    falls = sum(r.fell_at_s is not None for r in runs)
    return TourSummary(n, done, falls, n - done - falls, 100.0 * done / n if n else 0.0,
                       float(np.mean(pos)) if pos else None, float(np.mean(yaw)) if yaw else None,
                       float(np.mean(surv)) if surv else 0.0)
