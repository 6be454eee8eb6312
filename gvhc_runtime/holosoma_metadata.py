"""A PolicyConfig from the metadata holosoma writes into the locomotion ONNX it exports: no YAML needed.

Read from holosoma's own source (github.com/amazon-far/holosoma, commit fc600e7 of 2026-01-27; the
``holosoma`` package is version 0.0.1):
- ``src/holosoma/holosoma/utils/inference_helpers.py``: ``attach_onnx_metadata`` stores every value as
  JSON text in ``metadata_props``; ``export_policy_as_onnx`` names the graph's input ``actor_obs`` and its
  output ``action``; ``get_control_gains_from_config`` orders ``kp``/``kd`` as ``dof_names``.
- ``src/holosoma/holosoma/agents/ppo/ppo.py`` (``PPO.export``) and ``agents/fast_sac/fast_sac_agent.py``
  write ``dof_names``, ``kp``, ``kd``, ``command_ranges`` (``lin_vel_x``, ``lin_vel_y``, ``ang_vel_yaw``:
  [lo, hi]), ``robot_urdf``, ``robot_urdf_path`` and, from ``agents/base_algo/base_algo.py``,
  ``experiment_config`` (the whole training configuration, ``ExperimentConfig.to_serializable_dict``).
- What ``experiment_config`` gives, and how holosoma uses it (``config_types/``, ``managers/``):
  ``robot.init_state.default_joint_angles`` (name -> rad); ``robot.control`` (``control_type`` "P": target
  = default + ``action_scale`` * clip(action, +-``action_clip_value``) when ``clip_actions``, the scale
  per joint ``action_scale`` * effort / kp when ``action_scales_by_effort_limit_over_p_gain``);
  ``simulator.config.sim`` (policy period = ``control_decimation`` / ``fps``); ``observation.groups.
  actor_obs`` (``managers/observation/manager.py``: each term scaled, then clipped, then kept in a history
  of the group's ``history_length``, oldest first and zeros before the first value; terms concatenated in
  **sorted name order**; the whole group clipped to +-``clip_observations``); the gait clock of
  ``command.setup_terms.locomotion_gait`` (``managers/command/terms/locomotion.py``: two feet half a
  period apart, both at ``stand_phase_value`` while the command is still).
- ``src/holosoma_inference/holosoma_inference/policies/base.py`` reads ``kp``/``kd`` back with
  ``json.loads`` (its observation layout and default pose come from its own configuration).

The models holosoma_inference ships predate ``experiment_config`` (they carry ``dof_names``, ``kp``, ``kd``,
``command_ranges`` only): their default pose, action scale and observations are holosoma_inference's own
configuration, so alone they are refused with the missing key named; ``--policy-config`` with that
configuration reads them (``holosoma_inference_config.py``). Whole-body-tracking exports (a
``motion_command``; outputs ``ref_pos_xyz``, ``ref_quat_xyzw``) are refused: their reference is not read.
Holosoma computes the PD torque itself each physics step: the simulator's explicit PD.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from gvhc.runtime.errors import ConfigError
from gvhc.runtime.foreign_terms import refuse_unmeasured

REQUIRED = ("dof_names", "kp", "kd")
EXPERIMENT = "experiment_config"
OBS_GROUP = "actor_obs"
ONNX_IO = {"obs_input": "actor_obs", "action_output": "action"}
ACTION_TERM = "JointPositionActionTerm"
GAIT_TERM = "locomotion_gait"
# the paths into experiment_config this reader takes a value from (named once, for errors and origins)
P_DEFAULT = "robot.init_state.default_joint_angles"
P_CONTROL = "robot.control"
P_EFFORT = "robot.dof_effort_limit_list"
P_SIM = "simulator.config.sim"
P_OBS = f"observation.groups.{OBS_GROUP}"
P_OBS_CLIP = "observation.clip_observations"
P_GAIT = f"command.setup_terms.{GAIT_TERM}.params"
P_ACTION = "action.terms"
META = "holosoma metadata"
EC = f"holosoma {EXPERIMENT}"
HOLOSOMA_ORIGINS = {  # "source: field" (policy_contract joins the fields of one source)
    "name": "the file's name",
    "joint_names": f"{META}: 'dof_names'",
    "default_joint_pos": f"{EC}: {P_DEFAULT}",
    "kp": f"{META}: 'kp'",
    "kd": f"{META}: 'kd'",
    "policy_dt": f"{EC}: {P_SIM} (control_decimation / fps)",
    "observations": f"{EC}: {P_OBS} (sorted by name), {P_OBS_CLIP}, {P_GAIT}",
    "action": f"{EC}: {P_CONTROL} (offset = the default pose)",
    "command": f"{META}: 'command_ranges'",
    "onnx": "holosoma's exporter (input 'actor_obs', output 'action')",
    "pd_model": "holosoma computes the PD torque each physics step (explicit)",
}
# holosoma's observation functions (managers/observation/terms/locomotion.py) -> the runtime's terms
TERMS = {
    "base_ang_vel": "base_ang_vel",
    "projected_gravity": "projected_gravity",
    "command_lin_vel": "velocity_command_lin",
    "command_ang_vel": "velocity_command_yaw",
    "dof_pos": "joint_pos_rel",
    "dof_vel": "joint_vel",
    "actions": "last_action",
    "sin_phase": "foot_phase_sin",
    "cos_phase": "foot_phase_cos",
    "base_lin_vel": "base_lin_vel",  # privileged: simulation with --sim-privileged only
}
PHASE_FUNCS = ("sin_phase", "cos_phase")


def is_holosoma_metadata(meta: dict[str, str]) -> bool:
    """The metadata has the keys holosoma's exporter always writes, as JSON (mjlab's are comma-separated)."""
    return all(k in meta for k in REQUIRED) and meta["dof_names"].lstrip().startswith("[")


def _json(meta: dict[str, str], key: str, where: str) -> object:
    try:
        return json.loads(meta[key])
    except json.JSONDecodeError as e:
        raise ConfigError(f"{where}: metadata {key!r} is not JSON ({e.msg}); holosoma stores every value as JSON") from None


def _at(root: dict, path: str, where: str) -> object:
    """root[a][b]... for path 'a.b...', or an error naming the first key that is missing."""
    node: object = root
    for i, k in enumerate(path.split(".")):
        if not isinstance(node, dict) or k not in node:
            raise ConfigError(f"{where}: metadata {EXPERIMENT!r} has no {'.'.join(path.split('.')[: i + 1])}")
        node = node[k]
    return node


def _numbers(v: object, key: str, n: int, where: str) -> list[float]:
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, (int, float)) for x in v):
        raise ConfigError(f"{where}: {key}: expected {n} numbers (one per dof_names entry), got {json.dumps(v)[:80]}")
    return [float(x) for x in v]


def _number(v: object, key: str, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{where}: {key}: expected a number, got {json.dumps(v)[:80]}")
    return float(v)


def _action(control: dict, kp: list[float], effort: object, where: str) -> dict:
    """The action entry: target = default + scale * clip(a)."""
    key = f"{EXPERIMENT} {P_CONTROL}"
    if control.get("control_type") != "P":
        raise ConfigError(f"{where}: {key}.control_type {control.get('control_type')!r}: only position control "
                          f"('P') maps onto the robot's PD")
    scale = _number(control.get("action_scale"), f"{key}.action_scale", where)
    action: dict = {"scale": scale}
    if control.get("action_scales_by_effort_limit_over_p_gain"):
        lims = _numbers(effort, f"{EXPERIMENT} {P_EFFORT}", len(kp), where)
        action["scale"] = [scale * e / k if k else 0.0 for e, k in zip(lims, kp)]
    if control.get("clip_actions"):
        action["clip"] = _number(control.get("action_clip_value"), f"{key}.action_clip_value", where)
    return action


def _raw_bounds(lo: float, hi: float, scale: float) -> tuple[float, float] | None:
    """holosoma clips after scaling; the runtime before: [lo, hi] of scale * x as bounds on x."""
    if scale == 0.0:
        return None
    a, b = lo / scale, hi / scale
    return (a, b) if scale > 0 else (b, a)


def _term(name: str, cfg: object, history: int, group_clip: float, period: float | None, where: str) -> dict:
    """One runtime observation term of holosoma term ``name`` (its ObsTermCfg as a dict)."""
    tw = f"{where}: {P_OBS}.terms.{name}"
    if not isinstance(cfg, dict) or not isinstance(cfg.get("func"), str):
        raise ConfigError(f"{tw}: expected an ObsTermCfg with a 'func'")
    func = cfg["func"].rpartition(":")[2]
    if func not in TERMS:
        raise ConfigError(f"{tw}: func {cfg['func']!r} is not a term the runtime knows (it knows {sorted(TERMS)})")
    if cfg.get("params"):
        raise ConfigError(f"{tw}: params {json.dumps(cfg['params'])[:80]}: the runtime computes {func} without any")
    raw_scale = cfg.get("scale", 1.0)
    scales = raw_scale if isinstance(raw_scale, list) else [raw_scale]
    if not scales or any(isinstance(s, bool) or not isinstance(s, (int, float)) for s in scales):
        raise ConfigError(f"{tw}: scale {json.dumps(raw_scale)[:80]}: expected a number or a list of numbers")
    if len(set(scales)) > 1:  # one [lo, hi] per term in the runtime: clipping after a per-dimension scale is not one
        raise ConfigError(f"{tw}: a per-dimension scale {scales} with holosoma's clip after scaling has no "
                          f"clip-then-scale form")
    scale = float(scales[0])
    lo, hi = -group_clip, group_clip
    clip = cfg.get("clip")
    if clip is not None:
        if not (isinstance(clip, list) and len(clip) == 2 and clip[0] < clip[1]):
            raise ConfigError(f"{tw}: clip {json.dumps(clip)}: expected [lo, hi] with lo < hi")
        lo, hi = max(lo, float(clip[0])), min(hi, float(clip[1]))
    term: dict = {"name": TERMS[func], "scale": scale, "history": history, "history_start": "zeros"}
    bounds = _raw_bounds(lo, hi, scale) if math.isfinite(lo) or math.isfinite(hi) else None
    if bounds is not None:
        term["clip"] = bounds
    if func in PHASE_FUNCS:
        term["period"] = period
    return term


def _observations(ec: dict, where: str) -> list[dict]:
    group = _at(ec, P_OBS, where)
    if not isinstance(group, dict) or not isinstance(group.get("terms"), dict) or not group["terms"]:
        raise ConfigError(f"{where}: {EXPERIMENT} {P_OBS}.terms: expected term name -> ObsTermCfg")
    if group.get("concatenate") is False:
        raise ConfigError(f"{where}: {EXPERIMENT} {P_OBS}.concatenate is false: the ONNX takes one flat vector")
    history = group.get("history_length", 1)
    if isinstance(history, bool) or not isinstance(history, int) or history < 1:
        raise ConfigError(f"{where}: {EXPERIMENT} {P_OBS}.history_length {history!r}: expected an integer >= 1")
    group_clip = _number(_at(ec, P_OBS_CLIP, where), f"{EXPERIMENT} {P_OBS_CLIP}", where)
    terms = group["terms"]
    funcs = [str(t.get("func", "")).rpartition(":")[2] for t in terms.values() if isinstance(t, dict)]
    refuse_unmeasured(funcs, where, "Train the policy without it.")
    period = None
    if any(f in PHASE_FUNCS for f in funcs):
        gait = ((ec.get("command") or {}).get("setup_terms") or {}).get(GAIT_TERM)
        if gait is None:
            raise ConfigError(f"{where}: {EXPERIMENT}: a gait phase is observed but command.setup_terms has no "
                              f"{GAIT_TERM!r}")
        params = gait.get("params") or {}
        period = _number(params.get("gait_period", 1.0), f"{EXPERIMENT} {P_GAIT}.gait_period", where)
        still = _number(params.get("stand_phase_value", math.pi), f"{EXPERIMENT} {P_GAIT}.stand_phase_value", where)
        if abs(still - math.pi) > 1e-6:
            raise ConfigError(f"{where}: {EXPERIMENT} {P_GAIT}.stand_phase_value {still:g}: the runtime holds a "
                              f"still gait at pi")
        if period <= 0:
            raise ConfigError(f"{where}: {EXPERIMENT} {P_GAIT}.gait_period {period:g}: expected > 0")
    # holosoma concatenates its terms in sorted name order, whatever order the config lists them in
    return [_term(name, terms[name], history, group_clip, period, where) for name in sorted(terms)]


def _command(meta: dict[str, str], where: str) -> dict | None:
    if "command_ranges" not in meta:
        return None
    ranges = _json(meta, "command_ranges", where)
    return None if ranges is None else command_limits(ranges, where)


def command_limits(ranges: object, where: str) -> dict:
    """The policy config's command ``{"min", "max"}`` (vx, vy, wz) from holosoma's parsed 'command_ranges'
    metadata, or an error naming what is wrong with it."""
    axes = ("lin_vel_x", "lin_vel_y", "ang_vel_yaw")
    ok = isinstance(ranges, dict) and all(
        isinstance(ranges.get(a), list) and len(ranges[a]) == 2 and ranges[a][0] <= ranges[a][1] for a in axes)
    if not ok:
        raise ConfigError(f"{where}: metadata 'command_ranges' {json.dumps(ranges)[:120]}: expected "
                          f"{', '.join(axes)} as [lo, hi] each")
    return {"min": [float(ranges[a][0]) for a in axes], "max": [float(ranges[a][1]) for a in axes]}


def holosoma_policy_config(onnx_path: str | Path, meta: dict[str, str]) -> dict:
    """The PolicyConfig data (a dict for ``PolicyConfig.model_validate``) of a holosoma locomotion ONNX."""
    where = f"{onnx_path}[holosoma metadata]"
    joints = _json(meta, "dof_names", where)
    if not isinstance(joints, list) or not joints or not all(isinstance(j, str) for j in joints):
        raise ConfigError(f"{where}: metadata 'dof_names': expected a list of joint names")
    n = len(joints)
    kp = _numbers(_json(meta, "kp", where), "metadata 'kp'", n, where)
    kd = _numbers(_json(meta, "kd", where), "metadata 'kd'", n, where)
    if EXPERIMENT not in meta:
        raise ConfigError(f"{where}: no {EXPERIMENT!r} key (an export made before holosoma's exporter wrote it, like "
                          f"the models holosoma_inference ships, has only dof_names, kp, kd, command_ranges): the "
                          f"default pose, action scale and observations are not in the file; pass --policy-config "
                          f"with holosoma_inference's config (its InferenceConfig as JSON or YAML)")
    ec = _json(meta, EXPERIMENT, where)
    if not isinstance(ec, dict):
        raise ConfigError(f"{where}: metadata {EXPERIMENT!r}: expected a JSON object")
    if "motion_command" in ((ec.get("command") or {}).get("setup_terms") or {}):
        raise ConfigError(f"{where}: a holosoma whole-body-tracking export (command.setup_terms.motion_command): "
                          f"its reference outputs (ref_pos_xyz, ref_quat_xyzw) are not read; only locomotion is")
    trained = _at(ec, "robot.dof_names", where)
    if trained != joints:
        raise ConfigError(f"{where}: metadata 'dof_names' and {EXPERIMENT} robot.dof_names differ")
    angles = _at(ec, P_DEFAULT, where)
    missing = [j for j in joints if not isinstance(angles, dict) or j not in angles]
    if missing:
        raise ConfigError(f"{where}: {EXPERIMENT} {P_DEFAULT} has no angle for {missing}")
    default = [_number(angles[j], f"{EXPERIMENT} {P_DEFAULT}.{j}", where) for j in joints]  # type: ignore[index]
    control = _at(ec, P_CONTROL, where)
    if not isinstance(control, dict):
        raise ConfigError(f"{where}: {EXPERIMENT} {P_CONTROL}: expected an object")
    effort = ec["robot"].get("dof_effort_limit_list")
    action = _action(control, kp, effort, where)
    sim = _at(ec, P_SIM, where)
    fps = _number(sim.get("fps") if isinstance(sim, dict) else None, f"{EXPERIMENT} {P_SIM}.fps", where)
    dec = _number(sim.get("control_decimation"), f"{EXPERIMENT} {P_SIM}.control_decimation", where)
    if fps <= 0 or dec < 1:
        raise ConfigError(f"{where}: {EXPERIMENT} {P_SIM}: fps {fps:g}, control_decimation {dec:g}: expected > 0, >= 1")
    acts = (ec.get("action") or {}).get("terms")
    if not isinstance(acts, dict) or len(acts) != 1 or \
            not str(next(iter(acts.values()), {}).get("func", "")).endswith(f":{ACTION_TERM}"):
        raise ConfigError(f"{where}: {EXPERIMENT} {P_ACTION}: expected one {ACTION_TERM} "
                          f"(got {sorted(acts) if isinstance(acts, dict) else acts!r})")
    data: dict = {
        "name": Path(onnx_path).stem,
        "joint_names": joints,
        "default_joint_pos": default,
        "kp": kp,
        "kd": kd,
        "policy_dt": dec / fps,
        "observations": _observations(ec, where),
        "action": action,
        "onnx": dict(ONNX_IO),
    }
    command = _command(meta, where)
    if command is not None:
        data["command"] = command
    return data
