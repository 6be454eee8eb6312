"""Observation terms of other frameworks (mjlab, Isaac Lab, unitree_rl_lab) by what they mean to the runtime,
and the ones a G1 cannot measure."""

from __future__ import annotations

from gvhc.runtime.errors import ConfigError

UNMEASURED = {
    "motion_anchor_pos_b": "the reference anchor's position relative to the robot's (needs the robot's "
                           "world position: state estimation)",
    "height_scan": "a terrain height scan (no such sensor on the G1)",
}
# mjlab's and Isaac Lab's term names -> the runtime's
SAME_MEANING = {
    "base_ang_vel": "base_ang_vel",
    "projected_gravity": "projected_gravity",
    "joint_pos": "joint_pos_rel",
    "joint_pos_rel": "joint_pos_rel",
    "joint_vel": "joint_vel",
    "joint_vel_rel": "joint_vel",
    "actions": "last_action",
    "last_action": "last_action",
    "motion_anchor_ori_b": "motion_anchor_ori_b",
    "velocity_commands": "velocity_command",
    "base_lin_vel": "base_lin_vel",  # privileged: a robot cannot measure it (gvhc run refuses it without
                                     # --sim-privileged, which only the simulator can honour)
}


def refuse_unmeasured(terms: list[str], where: str, advice: str) -> None:
    """A policy observing what the G1 cannot measure is refused, naming every such term and why."""
    refused = [f"{t}: {UNMEASURED[t]}" for t in terms if t in UNMEASURED]
    if refused:
        raise ConfigError(f"{where}: the policy observes what the G1 cannot measure: " + "; ".join(refused)
                          + f". {advice}")
