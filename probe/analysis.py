"""From the two sessions' recordings and their replays to the probe's findings: the checks, then per joint the
delay, the effective gains and the dynamics, and the robot-wide command delay beyond the simulator's own."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gvhc.probe.checks import ImuCheck, WiringCheck, imu_check, pulse_responses, wiring_from_responses
from gvhc.probe.controllers import Recording
from gvhc.probe.excitation import ExcitePlan, PulsePlan
from gvhc.probe.fit import DelayFit, DynamicsFit, TrackingFit, fit_delay, fit_dynamics, fit_tracking
from gvhc.probe.inverse import BaseModel, RigidModel, dynamics_samples
from gvhc.robot.config import RobotConfig


def model_up_in_imu(robot: RobotConfig) -> np.ndarray:
    """World up in the IMU frame with the base upright, from the model's IMU mounting."""
    import mujoco

    from gvhc.robot.mujoco_model import SimOptions, build_model

    model, _ = build_model(robot, SimOptions(floor=False))
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, robot.imu_site)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, model.site_quat[site])
    return R.reshape(3, 3).T @ np.array([0.0, 0.0, 1.0])


def run_checks(robot: RobotConfig, plan: PulsePlan, rec: Recording, sim: Recording, t0: float
               ) -> tuple[ImuCheck, WiringCheck]:
    """t0: when the pulse controller started (the recording's clock); the IMU over the settle time before
    the first pulse."""
    a, b = rec.index_at(t0), rec.index_at(t0 + plan.settle_s)
    imu = imu_check(rec.acc[a:max(b, a + 1)], rec.quat[a:max(b, a + 1)], model_up_in_imu(robot))
    w = plan.windows()
    return imu, wiring_from_responses(pulse_responses(rec, w, t0), pulse_responses(sim, w, t0))


@dataclass(frozen=True, slots=True)
class JointFit:
    slot: int
    name: str
    delay: DelayFit
    sim_delay: DelayFit
    tracking: TrackingFit
    dynamics: DynamicsFit
    sim_dynamics: DynamicsFit  # the same fit on the replay: what the method gives for the model itself
    segment: tuple[int, int]  # recording indices [a, b)


@dataclass(frozen=True, slots=True)
class Fits:
    joints: tuple[JointFit, ...]
    delay_ticks: float  # median over joints of measured - simulated shift
    tick_dt: float

    @property
    def command_delay_s(self) -> float:
        return max(0.0, self.delay_ticks * self.tick_dt)


def run_fits(robot: RobotConfig, plan: ExcitePlan, rec: Recording, sim: Recording, t0: float,
             tick_dt: float, base: BaseModel = "held") -> Fits:
    """base: how the gantry holds the robot (probe.inverse), the replay's too."""
    rigid = RigidModel(robot, base)
    out = []
    for slot in plan.slots:
        s0, s1 = plan.segment(slot)
        a, b = rec.index_at(t0 + s0), rec.index_at(t0 + s1)
        use = np.zeros(rec.t.shape[0], dtype=bool)
        use[a:b] = True
        cols = rec.cmd[:, :, slot]
        ok, ok_sim = use & rec.after_previous, use & sim.after_previous
        d = fit_delay(cols, rec.q[:, slot], rec.dq[:, slot], rec.tau[:, slot], ok, tick=rec.tick)
        ds = fit_delay(cols, sim.q[:, slot], sim.dq[:, slot], sim.tau[:, slot], ok_sim, tick=sim.tick)
        tr = fit_tracking(cols, rec.q[:, slot], rec.dq[:, slot], rec.tau[:, slot], ok, int(round(d.shift_ticks)),
                          tick=rec.tick)
        dyn = fit_dynamics(*dynamics_samples(rigid, rec, slot, use, tick_dt))
        dyn_sim = fit_dynamics(*dynamics_samples(rigid, sim, slot, use, tick_dt))
        out.append(JointFit(slot, robot.joint_names[slot], d, ds, tr, dyn, dyn_sim, (a, b)))
    extra = [j.delay.shift_ticks - j.sim_delay.shift_ticks for j in out]
    return Fits(tuple(out), float(np.median(extra)) if extra else 0.0, tick_dt)


@dataclass(frozen=True, slots=True)
class GroupRun:
    """One joint group's fit session: its fits, its recording, the nominal model's replay and (once the delta
    is written) the probed model's."""

    name: str
    fits: Fits
    rec: Recording
    sim: Recording
    probed: Recording | None = None


def merged(groups: list[GroupRun], tick_dt: float) -> Fits:
    """Every group's joints as one Fits; the robot's delay: the median over all joints of measured - model."""
    joints = tuple(j for g in groups for j in g.fits.joints)
    extra = [j.delay.shift_ticks - j.sim_delay.shift_ticks for j in joints]
    return Fits(joints, float(np.median(extra)) if extra else 0.0, tick_dt)
