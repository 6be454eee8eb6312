"""A PolicyConfig from unitree_rl_lab's ``deploy.yaml`` (the file its Isaac Lab export writes beside the ONNX).

The format, as unitree_rl_lab's exporter writes it (``utils/export_deploy_cfg.py``):
- ``joint_ids_map``: for policy joint i (Isaac Lab's order), the SDK motor slot it drives;
- ``step_dt``: the policy period [s];
- ``stiffness``, ``damping``: one per SDK motor, in **SDK order** (the exporter scatters them through
  joint_ids_map), read back here through the same map;
- ``default_joint_pos``: in the policy's order;
- ``commands.base_velocity.ranges``: ``lin_vel_x``, ``lin_vel_y``, ``ang_vel_z`` as [lo, hi];
- ``actions.JointPositionAction``: ``scale``, ``offset`` (the policy's order), ``clip`` (null or one [lo, hi] per
  joint);
- ``observations``: term name -> ``scale`` (one per dimension), ``clip`` (null or [lo, hi]), ``history_length``
  (>= 1; Isaac Lab's per-term history, oldest first), in the order they are concatenated; ``params`` as the
  term takes them (``gait_phase``: ``period`` [s], sin and cos of its clock).
deploy.yaml has no PD model: a simulator takes implicit PD for it (unitree_rl_lab's ``UNITREE_G1_29DOF_CFG``,
``assets/robots/unitree.py``, drives every G1 joint with Isaac Lab's ``ImplicitActuatorCfg``), unless the ONNX
metadata's ``pd_model`` or ``--pd-model`` says otherwise (``policy_contract.pd_model_of``).
unitree_rl_lab carries no licence: nothing of it is in the project, only this reading of the format.
"""

from __future__ import annotations

from pathlib import Path

from gvhc.runtime.errors import ConfigError
from gvhc.runtime.foreign_terms import SAME_MEANING, refuse_unmeasured

SOURCE_SUFFIX = " (unitree_rl_lab deploy.yaml)"  # ends a config's ``source``: where its values came from
KEYS = ("joint_ids_map", "step_dt", "stiffness", "damping", "default_joint_pos", "actions", "observations")
# its term names -> the runtime's; unitree_rl_lab's gait_phase (a clock of params.period) is the runtime's
TERMS = {**SAME_MEANING, "gait_phase": "gait_phase"}
DEPLOY_ORIGINS = {
    "name": "the deploy.yaml's folder",
    "joint_names": "deploy.yaml joint_ids_map (policy joint -> SDK slot, named by the robot config)",
    "default_joint_pos": "deploy.yaml default_joint_pos (policy order)",
    "kp": "deploy.yaml stiffness (SDK order, read through joint_ids_map)",
    "kd": "deploy.yaml damping (SDK order, read through joint_ids_map)",
    "policy_dt": "deploy.yaml step_dt",
    "observations": "deploy.yaml observations",
    "action": "deploy.yaml actions.JointPositionAction",
    "command": "deploy.yaml commands.base_velocity.ranges",
}


def is_deploy_yaml(data: object) -> bool:
    return isinstance(data, dict) and all(k in data for k in KEYS)


def _list(data: dict, key: str, where: str, n: int | None = None) -> list:
    v = data.get(key)
    if not isinstance(v, list) or (n is not None and len(v) != n):
        want = f"a list of {n}" if n is not None else "a list"
        raise ConfigError(f"{where}: {key}: expected {want}, got {v!r:.80}")
    return v


def _period(term: dict, where: str) -> float:
    """unitree_rl_lab's gait_phase clock period [s] (``params.period``; its deploy advances the clock by
    step_dt / period before each step: the runtime's gait_phase, first step at policy_dt)."""
    v = (term.get("params") or {}).get("period")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
        raise ConfigError(f"{where}: expected a period > 0 [s], got {v!r}")
    return float(v)


def deploy_policy_config(path: str | Path, data: dict, sdk_joint_names: list[str]) -> dict:
    """The PolicyConfig data (for ``PolicyConfig.model_validate``) of a unitree_rl_lab deploy.yaml;
    sdk_joint_names: the robot's motor order (the slots joint_ids_map points at)."""
    where = str(path)
    ids = _list(data, "joint_ids_map", where)
    n_sdk = len(sdk_joint_names)
    bad = [i for i in ids if not isinstance(i, int) or not 0 <= i < n_sdk]
    if bad or len(set(ids)) != len(ids):
        raise ConfigError(f"{where}: joint_ids_map: slots {bad or 'repeated'}; the robot has {n_sdk} motors")
    n = len(ids)
    kp_sdk = _list(data, "stiffness", where, n_sdk)
    kd_sdk = _list(data, "damping", where, n_sdk)
    default = _list(data, "default_joint_pos", where, n)
    acts = data["actions"]
    if not isinstance(acts, dict) or "JointPositionAction" not in acts or len(acts) != 1:
        raise ConfigError(f"{where}: actions: expected one JointPositionAction, got {list(acts) if isinstance(acts, dict) else acts!r}")
    act = acts["JointPositionAction"]
    if act.get("joint_ids") not in (None, list(range(n))):
        raise ConfigError(f"{where}: actions.JointPositionAction.joint_ids {act['joint_ids']}: the action must drive "
                          f"every policy joint in order")
    action: dict = {"scale": _list(act, "scale", f"{where}: actions.JointPositionAction", n)}
    if act.get("offset") is not None:
        action["offset"] = _list(act, "offset", f"{where}: actions.JointPositionAction", n)
    if act.get("clip") is not None:
        action["clip"] = [tuple(c) for c in _list(act, "clip", f"{where}: actions.JointPositionAction", n)]
    obs_cfg = data["observations"]
    if not isinstance(obs_cfg, dict) or not obs_cfg:
        raise ConfigError(f"{where}: observations: expected term name -> settings")
    refuse_unmeasured(list(obs_cfg), where, "Train the policy without it (unitree_rl_lab's velocity tasks can).")
    obs = []
    for name, t in obs_cfg.items():
        if name not in TERMS:
            raise ConfigError(f"{where}: observation {name!r}: a term the runtime does not know "
                              f"(it knows {sorted(TERMS)})")
        t = t or {}
        term: dict = {"name": TERMS[name]}
        if name == "gait_phase":
            term["period"] = _period(t, f"{where}: observations.gait_phase.params.period")
        scale = t.get("scale")
        if scale is not None:
            term["scale"] = scale[0] if isinstance(scale, list) and len(set(scale)) == 1 else scale
        if t.get("clip") is not None:
            term["clip"] = tuple(t["clip"])
        if int(t.get("history_length") or 1) > 1:
            term["history"] = int(t["history_length"])
        obs.append(term)
    out: dict = {
        "name": Path(path).resolve().parent.name if Path(path).parent.name != "params" else
        Path(path).resolve().parent.parent.name,
        "joint_names": [sdk_joint_names[i] for i in ids],
        "default_joint_pos": default,
        "kp": [kp_sdk[i] for i in ids],
        "kd": [kd_sdk[i] for i in ids],
        "policy_dt": data["step_dt"],
        "observations": obs,
        "action": action,
    }
    ranges = ((data.get("commands") or {}).get("base_velocity") or {}).get("ranges")
    if ranges:
        try:
            lo, hi = zip(*(ranges[k] for k in ("lin_vel_x", "lin_vel_y", "ang_vel_z")))
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"{where}: commands.base_velocity.ranges: expected lin_vel_x, lin_vel_y, ang_vel_z "
                              f"as [lo, hi]") from None
        out["command"] = {"min": list(lo), "max": list(hi),
                          "default": [min(max(0.0, a), b) for a, b in zip(lo, hi)]}
    return out
