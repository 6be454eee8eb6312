"""A PolicyConfig from holosoma_inference's configuration of a locomotion policy plus the ONNX's own metadata:
what ``gvhc run --policy M.onnx --policy-config C`` reads for the models holosoma_inference ships (their
metadata has ``dof_names``, ``kp``, ``kd`` but no ``experiment_config``; holosoma_metadata.py reads those that do).

Read from holosoma's own source (github.com/amazon-far/holosoma, commit fc600e7 of 2026-01-27):
- the configuration is no file: ``src/holosoma_inference/holosoma_inference/config/`` is a tyro config of
  pydantic dataclasses, ``config_types/inference.py`` ``InferenceConfig(robot, observation, task)``, its
  presets Python objects (``config_values/{robot,observation,task}.py``, combined in
  ``config_values/inference.py`` ``DEFAULTS``; ``run_policy.py inference:g1-29dof-loco --task.model-path M``
  picks one, tyro flags override fields). So the file read here is that dataclass written out with its own
  field names, e.g. ``json.dumps(dataclasses.asdict(DEFAULTS["g1-29dof-loco"]))`` (with any tyro overrides
  applied), or a YAML of the same keys; keys this reader does not take (sdk, interface, ...) are ignored.
- ``policies/base.py`` and ``policies/locomotion.py`` (``LocomotionPolicy``): the ``actor_obs`` group of
  ``observation.obs_dict`` is its only input; its terms in **sorted name order**, each scaled by
  ``observation.obs_scales[term]`` (no clip), each with its own history of
  ``observation.history_length_dict[actor_obs]`` steps (oldest first, zeros before the first value);
  ``dof_pos`` is q - ``robot.default_dof_angles`` over ``robot.dof_names``; the action is clipped to +-100
  (``rl_inference``), scaled by ``task.policy_action_scale`` and added to ``robot.default_dof_angles``;
  the policy runs at ``task.rl_rate`` Hz; ``sin_phase``/``cos_phase``: the two feet's clocks of
  ``task.gait_period`` when ``task.use_phase`` (both at pi while the command is still, restarted at (0, pi)
  when it moves); ``kp``/``kd``: ``robot.motor_kp``/``motor_kd`` when set, else the ONNX metadata's.
- ``observation.obs_dims`` only sizes holosoma_inference's first (zero) buffer; the loco-g1-29dof preset
  gives the phase terms 1 while it feeds both feet (2), so the phase terms' entries are not checked (the
  ONNX's input width is); the others must be what holosoma_inference computes.
A whole-body-tracking config (``motion_command`` in actor_obs) is refused. One difference stays: holosoma_inference
observes the action after its +-100 clip, the runtime the raw one (the same for any action inside +-100).
The simulator's PD: explicit (holosoma's MuJoCo sim-to-sim computes the torque itself each step).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from gvhc.runtime.errors import ConfigError
from gvhc.runtime.foreign_terms import refuse_unmeasured
from gvhc.runtime.holosoma_metadata import ONNX_IO, PHASE_FUNCS, TERMS, command_limits

SOURCE_SUFFIX = " (holosoma_inference config)"  # ends a config's ``source``
GROUP = "actor_obs"
ACTION_CLIP = 100.0  # policies/base.py rl_inference: np.clip(policy_action, -100, 100)
META = "holosoma metadata"
# the keys read (named once, for errors and origins)
K_NAMES, K_DEFAULT, K_KP, K_KD = "robot.dof_names", "robot.default_dof_angles", "robot.motor_kp", "robot.motor_kd"
K_MAPS = ("robot.joint2motor", "robot.motor2joint")
K_OBS, K_SCALES = f"observation.obs_dict.{GROUP}", "observation.obs_scales"
K_HISTORY, K_DIMS = f"observation.history_length_dict.{GROUP}", "observation.obs_dims"
K_RATE, K_SCALE, K_PHASE, K_PERIOD = "task.rl_rate", "task.policy_action_scale", "task.use_phase", "task.gait_period"


def onnx_metadata(onnx_path: str | Path) -> dict[str, str]:
    """The ONNX file's metadata_props (its graph is not run here)."""
    import onnx

    path = Path(onnx_path)
    if not path.is_file():
        raise ConfigError(f"{path}: policy file not found")
    try:
        model = onnx.load(str(path), load_external_data=False)
    except Exception as e:  # onnx's own decode errors
        raise ConfigError(f"{path}: not an ONNX model: {str(e).splitlines()[0][:200]}") from None
    return {p.key: p.value for p in model.metadata_props}


def is_inference_config(data: object) -> bool:
    """holosoma_inference's InferenceConfig written out: robot, observation (with obs_dict), task."""
    return (isinstance(data, dict) and all(isinstance(data.get(k), dict) for k in ("robot", "observation", "task"))
            and "obs_dict" in data["observation"])


def _get(data: dict, key: str, where: str, default: object = ...) -> object:
    node: object = data
    for k in key.split("."):
        if not isinstance(node, dict) or k not in node or node[k] is None:
            if default is not ...:
                return default
            raise ConfigError(f"{where}: {key}: missing (holosoma_inference's InferenceConfig field)")
        node = node[k]
    return node


def _number(v: object, key: str, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{where}: {key}: expected a number, got {json.dumps(v)[:80]}")
    return float(v)


def _numbers(v: object, key: str, n: int, where: str) -> list[float]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise ConfigError(f"{where}: {key}: expected {n} numbers (one per {K_NAMES} entry), got {json.dumps(v)[:80]}")
    return [_number(x, f"{key}[{i}]", where) for i, x in enumerate(v)]


def _metadata_list(meta: dict[str, str], key: str, onnx: Path) -> object:
    if key not in meta:
        return None
    try:
        return json.loads(meta[key])
    except json.JSONDecodeError as e:
        raise ConfigError(f"{onnx}: metadata {key!r} is not JSON ({e.msg}); holosoma stores every value as JSON") from None


def _gains(data: dict, meta: dict[str, str], n: int, where: str, onnx: Path) -> tuple[list[float], list[float]]:
    """robot.motor_kp/kd when the config sets both (holosoma_inference's override), else the metadata's."""
    if _get(data, K_KP, where, None) is not None and _get(data, K_KD, where, None) is not None:
        return _numbers(_get(data, K_KP, where), K_KP, n, where), _numbers(_get(data, K_KD, where), K_KD, n, where)
    out = []
    for key in ("kp", "kd"):
        v = _metadata_list(meta, key, onnx)
        if v is None:
            raise ConfigError(f"{where}: no gains: {K_KP}/{K_KD} are not set and {onnx} has no metadata {key!r}")
        out.append(_numbers(v, f"{onnx} metadata {key!r}", n, where))
    return out[0], out[1]


def _joints(data: dict, meta: dict[str, str], where: str, onnx: Path) -> list[str]:
    names = _get(data, K_NAMES, where)
    if not isinstance(names, (list, tuple)) or not names or not all(isinstance(j, str) for j in names):
        raise ConfigError(f"{where}: {K_NAMES}: expected a list of joint names")
    names = list(names)
    for key in K_MAPS:  # holosoma_inference maps joints to motors through these; the runtime maps by name
        m = _get(data, key, where, None)
        if m is not None and list(m) != list(range(len(names))):
            raise ConfigError(f"{where}: {key} {list(m)[:8]}...: only the identity is read (the runtime maps joints "
                              f"to motors by name)")
    trained = _metadata_list(meta, "dof_names", onnx)
    if trained is not None and trained != names:
        raise ConfigError(f"{where}: {K_NAMES} differs from {onnx}'s metadata 'dof_names' (the gains and actions "
                          f"follow the latter's order)")
    return names


def _observations(data: dict, n: int, where: str) -> list[dict]:
    terms = _get(data, K_OBS, where)
    if not isinstance(terms, (list, tuple)) or not terms or not all(isinstance(t, str) for t in terms):
        raise ConfigError(f"{where}: {K_OBS}: expected a list of term names")
    if "motion_command" in terms:
        raise ConfigError(f"{where}: {K_OBS} has motion_command: a whole-body-tracking config "
                          f"(holosoma_inference's WholeBodyTrackingPolicy); only locomotion is read")
    refuse_unmeasured(list(terms), where, "Train the policy without it.")
    unknown = [t for t in terms if t not in TERMS]
    if unknown:
        raise ConfigError(f"{where}: {K_OBS}: {unknown}: not a term the runtime knows (it knows {sorted(TERMS)})")
    history = _get(data, K_HISTORY, where, 1)
    if isinstance(history, bool) or not isinstance(history, int) or history < 1:
        raise ConfigError(f"{where}: {K_HISTORY}: expected an integer >= 1, got {history!r}")
    fixed = {"base_ang_vel": 3, "projected_gravity": 3, "base_lin_vel": 3, "command_lin_vel": 2,
             "command_ang_vel": 1, "dof_pos": n, "dof_vel": n, "actions": n}
    dims = _get(data, K_DIMS, where, {})
    for t in terms:
        d = dims.get(t) if isinstance(dims, dict) else None
        if t in fixed and d is not None and d != fixed[t]:
            raise ConfigError(f"{where}: {K_DIMS}.{t} {d!r}: holosoma_inference computes {fixed[t]} values")
    period = None
    if any(t in PHASE_FUNCS for t in terms):
        if _get(data, K_PHASE, where) is not True:
            raise ConfigError(f"{where}: {K_OBS} has sin_phase/cos_phase but {K_PHASE} is not true "
                              f"(holosoma_inference keeps no gait clock then)")
        period = _number(_get(data, K_PERIOD, where), K_PERIOD, where)
        if period <= 0:
            raise ConfigError(f"{where}: {K_PERIOD} {period:g}: expected > 0 [s]")
    out = []
    for t in sorted(terms):  # holosoma_inference concatenates them in sorted name order
        scale = _number(_get(data, f"{K_SCALES}.{t}", where), f"{K_SCALES}.{t}", where)
        term: dict = {"name": TERMS[t], "scale": scale, "history": history, "history_start": "zeros"}
        if t in PHASE_FUNCS:
            term["period"] = period
        out.append(term)
    return out


def _command(meta: dict[str, str], onnx: Path) -> dict | None:
    ranges = _metadata_list(meta, "command_ranges", onnx)
    return None if ranges is None else command_limits(ranges, str(onnx))


def inference_policy_config(path: str | Path, data: dict, onnx_path: str | Path, meta: dict[str, str]) -> dict:
    """The PolicyConfig data (for ``PolicyConfig.model_validate``) of holosoma_inference config ``data`` (read
    from ``path``) for the ONNX at ``onnx_path`` whose metadata is ``meta``."""
    where, onnx = str(path), Path(onnx_path)
    joints = _joints(data, meta, where, onnx)
    n = len(joints)
    kp, kd = _gains(data, meta, n, where, onnx)
    rate = _number(_get(data, K_RATE, where), K_RATE, where)
    if rate <= 0:
        raise ConfigError(f"{where}: {K_RATE} {rate:g}: expected > 0 [Hz]")
    out: dict = {
        "name": onnx.stem,
        "joint_names": joints,
        "default_joint_pos": _numbers(_get(data, K_DEFAULT, where), K_DEFAULT, n, where),
        "kp": kp,
        "kd": kd,
        "policy_dt": 1.0 / rate,
        "observations": _observations(data, n, where),
        "action": {"scale": _number(_get(data, K_SCALE, where), K_SCALE, where), "clip": ACTION_CLIP},
        "onnx": dict(ONNX_IO),
    }
    command = _command(meta, onnx)
    if command is not None:
        out["command"] = command
    return out


def inference_origins(path: Path, data: dict, meta: dict[str, str]) -> dict[str, str]:
    """Top-level PolicyConfig field -> where its value came from ("source: field", joined per source)."""
    p = str(path)
    own_gains = _get(data, K_KP, p, None) is not None and _get(data, K_KD, p, None) is not None
    obs = f"{p}: {K_OBS} (sorted by name), {K_SCALES}, {K_HISTORY}"
    if any(t in PHASE_FUNCS for t in (_get(data, K_OBS, p, []) or [])):
        obs += f", {K_PERIOD}"
    return {
        "name": "the ONNX file's name",
        "joint_names": f"{p}: {K_NAMES}",
        "default_joint_pos": f"{p}: {K_DEFAULT}",
        "kp": f"{p}: {K_KP}" if own_gains else f"{META}: 'kp'",
        "kd": f"{p}: {K_KD}" if own_gains else f"{META}: 'kd'",
        "policy_dt": f"{p}: {K_RATE} (1 / rl_rate)",
        "observations": obs,
        "action": f"{p}: {K_SCALE} (offset = {K_DEFAULT}; clip +-100 as holosoma_inference's rl_inference)",
        "command": f"{META}: 'command_ranges'" if "command_ranges" in meta else "default (no 'command_ranges' metadata)",
        "onnx": "holosoma's exporter (input 'actor_obs', output 'action')",
        "pd_model": "holosoma's simulator and the G1 compute the PD torque each step (explicit)",
    }
