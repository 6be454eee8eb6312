"""One tour in the simulator: a seeded lockstep MuJoCo run through the real runtime (gvhc.deploy.wiring.
build_run, as ``gvhc run --lockstep`` builds it), the punches applied by a bridge wrapper, the velocity
command owned by the tour's operator (robustness/tour_steer.py). Returns the run's score and a trace."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from gvhc.robustness.run_scenario import CheckSpec, ScenarioDecided, materialize
from gvhc.robustness.tour import Punch, TourProtocol, make_tour, punch_schedule
from gvhc.robustness.tour_score import RunScore, score_run
from gvhc.runtime.errors import ConfigError

END_MARGIN_S = 0.1  # the run lasts this much past the walk, so the last segment's end is seen


class PunchBridge:
    """The bridge contract around the simulator's, with the tour's punches applied: during each punch the
    force (world frame) acts at its joint's anchor, i.e. on the joint's child body at its centre of mass
    plus the moment (anchor - CoM) x F, refreshed at every read (every physics step in lockstep)."""

    def __init__(self, sim, joint_names: list[str], punches: list[Punch], walk_t0: float, punch_s: float) -> None:
        self.inner = sim
        self._m, self._d = sim.model, sim.data
        self._jid = []
        for name in joint_names:
            j = mujoco.mj_name2id(self._m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j < 0:
                raise ConfigError(f"tour: the robot's joint {name!r} is not in the simulator's model")
            self._jid.append(j)
        self._punches = [(walk_t0 + p.t_s, walk_t0 + p.t_s + punch_s, p) for p in punches]
        self._body: int | None = None
        self.landed: list[float] = []  # sim times at which each punch began

    @property
    def clock(self):
        return self.inner.clock

    def _apply(self) -> None:
        t = self.inner.clock.now()
        on = next((p for t0, t1, p in self._punches if t0 <= t < t1), None)
        if self._body is not None:
            self._d.xfrc_applied[self._body] = 0.0
            self._body = None
        if on is None:
            return
        j = self._jid[on.joint]
        b = int(self._m.jnt_bodyid[j])
        f = on.force_w
        r = self._d.xanchor[j] - self._d.xipos[b]
        self._d.xfrc_applied[b, :3] = f
        self._d.xfrc_applied[b, 3:] = np.cross(r, f)
        self._body = b
        if len(self.landed) < len(self._punches) and on is self._punches[len(self.landed)][2]:
            self.landed.append(float(t))

    def read(self):
        self._apply()
        return self.inner.read()

    def write(self, cmd) -> None:
        self.inner.write(cmd)

    def ground_truth(self):
        return self.inner.ground_truth()

    def close(self) -> None:
        self.inner.close()


@dataclass(slots=True)
class TourRun:
    """One run's score, and what the report draws: the world waypoints, the path walked (walk t, x, y),
    the punches (walk t, joint name, force N, direction) and the walls of the run."""

    score: RunScore
    goals_w: list = field(default_factory=list)
    trace: list = field(default_factory=list)
    punches: list = field(default_factory=list)
    wall_s: float = 0.0

    def to_dict(self) -> dict:
        return {"score": self.score.to_dict(), "goals_w": self.goals_w, "trace": self.trace,
                "punches": self.punches, "wall_s": self.wall_s}


def run_tour(spec: CheckSpec, proto: TourProtocol, seed: int) -> TourRun:
    """Run the tour of ``seed``; never raises for a fall."""
    from gvhc.controllers.path_follow import FollowConfig
    from gvhc.deploy.wiring import RunOptions, build_run
    from gvhc.robustness.tour_steer import TourOperator

    wall0 = time.perf_counter()
    policy, policy_cfg = materialize(spec)
    opts = RunOptions(robot=spec.robot, bridge="mujoco", policy=policy, policy_config=policy_cfg,
                      duration_s=proto.total_s + END_MARGIN_S, lockstep=True, tick_dt=spec.tick_dt, physics_dt=0.002,
                      schedule=f"stand@0,run@{proto.stance_s:g}", sim_privileged=True)
    tour = make_tour(seed, proto)
    held: dict = {}

    def bridge(parts):
        names = list(parts.robot.joint_names)
        punches = punch_schedule(seed, len(names), proto)
        held["punches"] = [[p.t_s, names[p.joint], round(p.force_n, 2), [round(x, 4) for x in p.direction]]
                           for p in punches]
        held["bridge"] = PunchBridge(parts.bridge, names, punches, proto.stance_s, proto.punch_s)
        return held["bridge"]

    def operator(parts):
        if parts.policy_controller is None:
            raise ConfigError("tour: the check needs a policy")
        velocity = parts.policy_controller.velocity
        limits = tuple(max(min(a, float(b)), 1e-3) for a, b in zip(FollowConfig().max_cmd, velocity.hi))
        s = parts.robot.safety
        held["op"] = TourOperator(tour, proto, velocity, parts.bridge.ground_truth, FollowConfig(max_cmd=limits),
                                  parts.policy_controller.cfg.policy_dt, fall_tilt=s.max_tilt_rad,
                                  fall_height=s.fall_height_m)
        return held["op"]

    run = build_run(opts, wrap_bridge=bridge, operators=(operator,))
    try:
        try:
            run.runtime.run(opts.duration_s)
        except ScenarioDecided:
            pass
    finally:
        run.close()
    op = held["op"]
    op.finish()
    score = score_run(seed, op.segments, op.fell_at_s, op.lost_control_at_s)
    return TourRun(score, op.goals_w, op.trace[::5], held["punches"], round(time.perf_counter() - wall0, 2))
