"""The published figures the tour compares with, and how this project's tour differs from the published one.

Figures: the 60 s, 12-waypoint, 600 N table of rhoyn/teleop-walking-benchmark (README of September 2026,
the one GR00T-WholeBodyControl issue #269 quotes: 8 rounds of 1024 run ids, MuJoCo and PhysX), a selection
of its rows: the top of the field, the two the issue discusses, and the rows of the policy families this
project runs (``rl_gym`` is unitree_rl_gym's G1 walker, the policy gvhc ships).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class PublishedRow:
    """completed [%] in MuJoCo and in PhysX; pos_err_cm, yaw_err_deg: the table's one error column."""

    policy: str
    completed_mujoco_pct: float
    completed_physx_pct: float
    pos_err_cm: float
    yaw_err_deg: float
    note: str = ""


SOURCE = ("rhoyn/teleop-walking-benchmark, 60 s / 12 waypoints / 600 N table (quoted in "
          "NVlabs/GR00T-WholeBodyControl issue #269)")

PUBLISHED_ROWS: tuple[PublishedRow, ...] = (
    PublishedRow("gr00t_wbc", 77, 78, 15, 5, "first in the issue"),
    PublishedRow("decoupled_wbc_h070_p000", 75, 80, 13, 6),
    PublishedRow("homie", 69, 73, 21, 39),
    PublishedRow("sonic", 47, 24, 42, 11, "second in the issue"),
    PublishedRow("rl_gym", 0, 4, 101, 25, "unitree_rl_gym's G1 walker: the policy gvhc ships"),
    PublishedRow("rl_lab", 0, 0, 78, 73, "unitree_rl_lab's own G1 policy (not the rl_gym walker in its format)"),
    PublishedRow("holosoma", 0, 0, 83, 49, "holosoma's G1 locomotion policy"),
)

# How this tour differs from the published one (the README and the report state these)
DIFFERENCES: tuple[str, ...] = (
    "runs: a handful of seeds on the CPU here (--runs), against 8 x 1024 run ids there",
    "engine: MuJoCo (CPU, this project's G1 model and PD law, the policy's own motor model) only; no PhysX",
    "start: the robot stands on the ground under the runtime's STAND controller for 2 s (gvhc run's and gvhc "
    "check's STAND), then the policy takes over from that pose; there a crane holds the pelvis at 0.793 m in a "
    "shared stance for 3 s and releases it into the policy",
    "arms: held by the runtime at the policy's default pose (joints the policy does not drive), not random-walked",
    "steering: the project's path follower (pure pursuit along a straight path per segment, heading turning "
    "evenly to the waypoint's, then station-keeping) within the policy's command range; there a P law "
    "(1.5 x error, with arrival hysteresis) clamped to per-policy limits",
    "fall: the robot config's safety limits (tilt or pelvis height), and a run whose policy stops driving "
    "(the safety layer's damping) is not completed; there a fall is the pelvis below 0.20 m",
    "runtime: the policy runs inside gvhc's runtime with its safety layer (clamps, and damping on a verdict such as "
    "the balance rule's); there the harness drives the policy with nothing between it and the motors",
    "random streams: same distributions, numpy's generator, so a seed is not the same task as a run id there",
)
