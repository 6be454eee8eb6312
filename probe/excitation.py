"""What the probe sends: torque pulses at damping for the wiring checks, then per joint steps and a chirp at
low gain around the stand pose. Pure functions of time; the controllers (controllers.py) only sample them."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gvhc.robot.config import RobotConfig
from gvhc.runtime.errors import ConfigError

GROUP_WORDS: dict[str, tuple[str, tuple[str, ...]]] = {
    "left_leg": ("left_", ("hip", "knee", "ankle")),
    "right_leg": ("right_", ("hip", "knee", "ankle")),
    "waist": ("", ("waist",)),
    "left_arm": ("left_", ("shoulder", "elbow", "wrist")),
    "right_arm": ("right_", ("shoulder", "elbow", "wrist")),
}


def joint_groups(robot: RobotConfig) -> dict[str, tuple[int, ...]]:
    """Group name -> motor slots (unlocked joints only), in motor order."""
    out: dict[str, tuple[int, ...]] = {}
    for group, (side, words) in GROUP_WORDS.items():
        out[group] = tuple(i for i, name in enumerate(robot.joint_names)
                           if name.startswith(side) and any(w in name for w in words) and not robot.locked_mask[i])
    return out


def fit_groups(robot: RobotConfig, slots: tuple[int, ...]) -> list[tuple[str, tuple[int, ...]]]:
    """The selected slots by joint group, one fit session each (a short session is one a stall of this
    computer spoils less often, and is repeated alone)."""
    out = []
    for name, group in joint_groups(robot).items():
        mine = tuple(i for i in group if i in slots)
        if mine:
            out.append((name, mine))
    return out


def select_joints(robot: RobotConfig, spec: str) -> tuple[int, ...]:
    """``all``, or comma-separated group names and joint names -> motor slots (motor order, no repeats)."""
    groups = joint_groups(robot)
    slots: set[int] = set()
    for item in filter(None, (x.strip() for x in spec.split(","))):
        if item == "all":
            slots |= {i for g in groups.values() for i in g}
        elif item in groups:
            slots |= set(groups[item])
        else:
            i = robot.index_of(item, where="--joints")
            if robot.locked_mask[i]:
                raise ConfigError(f"--joints: {item} is locked on robot {robot.name}")
            slots.add(i)
    if not slots:
        raise ConfigError(f"--joints {spec!r}: no joint; give all, groups ({', '.join(groups)}) or joint names")
    return tuple(sorted(slots))


@dataclass(frozen=True, slots=True)
class PulsePlan:
    """Wiring checks: every motor at damping (kd), one slot at a time gets +tau for pulse_s, then -tau for
    pulse_s, then rest_s of nothing; settle_s of damping first. Safe whatever the wiring: kp is 0 and the
    damping dissipates on any motor it reaches."""

    slots: tuple[int, ...]
    tau: np.ndarray  # (n,) pulse torque per slot [N m]
    kd: np.ndarray  # (n,) damping [N m s/rad]
    pulse_s: float = 0.06
    rest_s: float = 0.12
    settle_s: float = 0.3

    @property
    def period_s(self) -> float:
        return 2 * self.pulse_s + self.rest_s

    @property
    def duration_s(self) -> float:
        return self.settle_s + len(self.slots) * self.period_s

    def windows(self) -> list[tuple[int, float, float, float]]:
        """(slot, start, middle, end) [s from the plan's start] of each slot's pulse pair."""
        out = []
        for k, slot in enumerate(self.slots):
            t0 = self.settle_s + k * self.period_s
            out.append((slot, t0, t0 + self.pulse_s, t0 + 2 * self.pulse_s))
        return out

    def torque(self, t: float, out: np.ndarray) -> None:
        """The feed-forward torques at t [s from the plan's start] into out (n,)."""
        out.fill(0.0)
        k, tau_in = divmod(t - self.settle_s, self.period_s)
        if t < self.settle_s or k >= len(self.slots):
            return
        slot = self.slots[int(k)]
        if tau_in < self.pulse_s:
            out[slot] = self.tau[slot]
        elif tau_in < 2 * self.pulse_s:
            out[slot] = -self.tau[slot]


def pulse_plan(robot: RobotConfig, effort_fraction: float = 0.06) -> PulsePlan:
    slots = tuple(i for i in range(robot.n) if not robot.locked_mask[i])
    return PulsePlan(slots, effort_fraction * robot.effort_limit, 2.0 * np.asarray(robot.damping_kd, dtype=float))


# the excitation's shape, in units of the joint's amplitude, over seconds from the joint's segment start
STEPS = ((0.1, 1.0), (0.6, -1.0), (1.1, 0.0))  # (from t, level)
CHIRP_START_S, CHIRP_S, CHIRP_F0_HZ, CHIRP_F1_HZ = 1.4, 1.8, 0.5, 5.0
SEGMENT_S = CHIRP_START_S + CHIRP_S + 0.4  # back at the stand pose for the last 0.4 s


def shape(tau: float) -> float:
    """Steps +1, -1, 0, then a linear chirp CHIRP_F0_HZ -> CHIRP_F1_HZ, then 0."""
    if CHIRP_START_S <= tau < CHIRP_START_S + CHIRP_S:
        s = tau - CHIRP_START_S
        return math.sin(2 * math.pi * (CHIRP_F0_HZ * s + (CHIRP_F1_HZ - CHIRP_F0_HZ) * s * s / (2 * CHIRP_S)))
    level = 0.0
    for t0, v in STEPS:
        if tau >= t0:
            level = v
    return level if tau < CHIRP_START_S else 0.0


@dataclass(frozen=True, slots=True)
class ExcitePlan:
    """Per joint in ``slots``, one SEGMENT_S segment: that joint at kp, kd (low gain) follows q0 + amp * shape;
    every other joint holds q0 at the stand gains. amp is within range_fraction of the joint's range, clear
    of its soft limits, and asks at most effort_fraction of its effort limit (kp * amp)."""

    slots: tuple[int, ...]
    q0: np.ndarray  # (n,) the stand pose
    amp: np.ndarray  # (n,) [rad]
    kp: np.ndarray  # (n,) the probe's gains for the excited joint
    kd: np.ndarray
    stand_kp: np.ndarray
    stand_kd: np.ndarray

    @property
    def duration_s(self) -> float:
        return len(self.slots) * SEGMENT_S

    def segment(self, slot: int) -> tuple[float, float]:
        k = self.slots.index(slot)
        return k * SEGMENT_S, (k + 1) * SEGMENT_S

    def command(self, t: float, q: np.ndarray, kp: np.ndarray, kd: np.ndarray) -> None:
        """Targets and gains at t [s from the plan's start] into q, kp, kd (n,)."""
        np.copyto(q, self.q0)
        np.copyto(kp, self.stand_kp)
        np.copyto(kd, self.stand_kd)
        k, tau = divmod(t, SEGMENT_S)
        if 0 <= k < len(self.slots):
            j = self.slots[int(k)]
            q[j] = self.q0[j] + self.amp[j] * shape(tau)
            kp[j], kd[j] = self.kp[j], self.kd[j]


def excite_plan(robot: RobotConfig, slots: tuple[int, ...], *, gain_fraction: float = 0.5,
                amp_rad: float = 0.15, range_fraction: float = 0.1, effort_fraction: float = 0.25) -> ExcitePlan:
    for name, v, hi in (("--gain-fraction", gain_fraction, 1.0), ("--amplitude", amp_rad, 0.3),
                        ("--effort-fraction", effort_fraction, 0.5)):
        if not 0 < v <= hi:
            raise ConfigError(f"probe {name} {v}: expected 0 < value <= {hi} (small, safe excitations)")
    stand_kp, stand_kd = robot.gain_arrays("stand")
    kp, kd = gain_fraction * stand_kp, np.maximum(gain_fraction, 0.5) * stand_kd
    q0 = robot.q_default.copy()
    room = np.minimum(q0 - robot.q_soft_lower, robot.q_soft_upper - q0) - 0.05
    amp = np.minimum.reduce([np.full(robot.n, amp_rad), range_fraction * (robot.q_upper - robot.q_lower),
                             effort_fraction * robot.effort_limit / np.maximum(kp, 1e-9), room])
    tight = [robot.joint_names[i] for i in slots if amp[i] < 0.02]
    if tight:
        raise ConfigError(f"probe: {', '.join(tight)}: less than 0.02 rad of room for an excitation around the "
                          f"stand pose (within the soft limits and effort fraction); leave them out of --joints")
    return ExcitePlan(tuple(slots), q0, amp, kp, kd, stand_kp, stand_kd)
