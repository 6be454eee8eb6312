"""A PolicyConfig from the metadata mjlab (1.6.0) writes into the ONNX it exports: no YAML needed.

mjlab's exporter (``mjlab/rl/exporter_utils.py``, ``get_base_metadata``) stores, as comma-separated text with
three decimals: ``joint_names``, ``joint_stiffness``, ``joint_damping``, ``default_joint_pos``,
``action_scale`` (per joint, or one number), ``command_names``, ``observation_names`` and per observation
term ``observation_terms_scale`` (a per-dimension scale joined by ';'), ``observation_terms_clip``
('lo;hi', '-inf;inf' for none), ``observation_terms_history_length`` (0: none) and
``observation_terms_flatten_history_dim``; the tracking runner adds ``anchor_body_name`` and
``body_names`` (the bodies of the motion outputs). Booleans and integers come out as numbers ('1.000').
BeyondMimic's exporter (whole_body_tracking, on Isaac Lab) writes the same keys without the
``observation_terms_*`` ones, with ``observation_history_lengths`` (1 for none) and no scales (1).

What the metadata does not say is taken from mjlab's G1 task configurations, named here: the policy
runs every 4 physics steps of 5 ms (50 Hz), and the action is an offset from the default pose.

Observation terms map onto the runtime's by meaning. The base's linear velocity, which a G1 cannot
measure, maps onto the privileged term ``base_lin_vel``: such a policy runs in simulation with
``--sim-privileged`` and is never armed on a robot. Terms with no such source (the anchor's position, a
height scan) are refused here with the reason: mjlab's ``-No-State-Estimation`` tasks train the
deployable tracking policy.
"""

from __future__ import annotations

import math
from pathlib import Path

from gvhc.runtime.errors import ConfigError
from gvhc.runtime.foreign_terms import SAME_MEANING, refuse_unmeasured

MJLAB_POLICY_DT = 0.02  # mjlab's G1 tasks: sim timestep 0.005 s, decimation 4 (not in the metadata)
# mjlab simulates its position actuators in MuJoCo's implicitfast integrator: the project's "implicit" PD
MJLAB_PD_MODEL = "implicit"
# where each contract value of an mjlab ONNX comes from (for `gvhc policy inspect`)
MJLAB_ORIGINS = {
    "name": "the file's name (mjlab writes 'run_path')",
    "joint_names": "mjlab metadata 'joint_names'",
    "default_joint_pos": "mjlab metadata 'default_joint_pos'",
    "kp": "mjlab metadata 'joint_stiffness'",
    "kd": "mjlab metadata 'joint_damping'",
    "policy_dt": "mjlab's G1 tasks (0.005 s x decimation 4; not in the metadata)",
    "observations": "mjlab metadata 'observation_names', 'observation_terms_*'",
    "action": "mjlab metadata 'action_scale' (offset: the default pose)",
    "motion": "mjlab metadata 'anchor_body_name', 'body_names'; n_frames read from the graph",
    "pd_model": "mjlab's implicitfast integrator (not in the metadata)",
}
REQUIRED = ("joint_names", "joint_stiffness", "joint_damping", "default_joint_pos", "action_scale",
            "observation_names")
def is_mjlab_metadata(meta: dict[str, str]) -> bool:
    """The metadata has the keys mjlab's exporter always writes."""
    return all(k in meta for k in REQUIRED)


def _floats(meta: dict[str, str], key: str, where: str) -> list[float]:
    try:
        return [float(x) for x in meta[key].split(",")]
    except (KeyError, ValueError):
        raise ConfigError(f"{where}: metadata {key!r} = {meta.get(key)!r}: expected comma-separated numbers") from None


def _names(meta: dict[str, str], key: str) -> list[str]:
    return [x.strip() for x in meta.get(key, "").split(",") if x.strip()]


def _per_term(meta: dict[str, str], key: str, n: int, where: str, default: str) -> list[str]:
    raw = meta.get(key)
    items = [default] * n if raw is None else raw.split(",")
    if len(items) != n:
        raise ConfigError(f"{where}: metadata {key!r} has {len(items)} entries for {n} observation terms")
    return items


def _scale(item: str, where: str) -> float | list[float]:
    try:
        vals = [float(v) for v in item.split(";")]
    except ValueError:
        raise ConfigError(f"{where}: observation scale {item!r} is not a number") from None
    return vals[0] if len(vals) == 1 else vals


def _clip(item: str, where: str) -> tuple[float, float] | None:
    try:
        lo, hi = (float(v) for v in item.split(";"))
    except ValueError:
        raise ConfigError(f"{where}: observation clip {item!r}: expected 'lo;hi'") from None
    if math.isinf(lo) and math.isinf(hi) and lo < 0 < hi:
        return None
    return lo, hi


def _history(item: str, flatten: str, where: str) -> int:
    h = int(round(float(item)))
    if h > 0 and not float(flatten):
        raise ConfigError(f"{where}: a history of {h} without flatten_history_dim has no flat layout")
    return max(h, 1)


def mjlab_policy_config(onnx_path: str | Path, meta: dict[str, str], *, n_frames: int | None = None) -> dict:
    """The PolicyConfig data (a dict for ``PolicyConfig.model_validate``) of an mjlab ONNX.

    n_frames: frames in the reference of a tracking policy (the caller reads them from the graph); None
    for a velocity policy."""
    where = f"{onnx_path}[mjlab metadata]"
    joints = _names(meta, "joint_names")
    n = len(joints)
    kp = _floats(meta, "joint_stiffness", where)
    kd = _floats(meta, "joint_damping", where)
    default = _floats(meta, "default_joint_pos", where)
    scale = _floats(meta, "action_scale", where)
    for key, vals in (("joint_stiffness", kp), ("joint_damping", kd), ("default_joint_pos", default)):
        if len(vals) != n:
            raise ConfigError(f"{where}: {key} has {len(vals)} values for {n} joint_names")
    if len(scale) not in (1, n):
        raise ConfigError(f"{where}: action_scale has {len(scale)} values for {n} joint_names")
    commands = _names(meta, "command_names")
    tracking = "motion" in commands
    terms = _names(meta, "observation_names")
    k = len(terms)
    scales = _per_term(meta, "observation_terms_scale", k, where, "1")
    clips = _per_term(meta, "observation_terms_clip", k, where, "-inf;inf")
    if "observation_terms_history_length" in meta or "observation_history_lengths" not in meta:
        hists = _per_term(meta, "observation_terms_history_length", k, where, "0")
    else:  # BeyondMimic's exporter (whole_body_tracking): one length per term, 1 for none
        hists = _per_term(meta, "observation_history_lengths", k, where, "1")
    flats = _per_term(meta, "observation_terms_flatten_history_dim", k, where, "1")
    refuse_unmeasured(terms, where, "Deploy the policy of mjlab's -No-State-Estimation task instead.")
    obs: list[dict] = []
    for name, sc, cl, h, fl in zip(terms, scales, clips, hists, flats):
        term_where = f"{where} term {name!r}"
        s, c, hist = _scale(sc, term_where), _clip(cl, term_where), _history(h, fl, term_where)
        extra = {k_: v for k_, v in (("clip", c), ("history", hist)) if v not in (None, 1)}
        if name == "command" and tracking:
            # mjlab's motion command is the reference's joint positions, then its joint velocities
            if isinstance(s, list) and len(s) != 2 * n:
                raise ConfigError(f"{term_where}: scale has {len(s)} values, the motion command has {2 * n}")
            s_pos, s_vel = (s[:n], s[n:]) if isinstance(s, list) else (s, s)
            obs += [{"name": "motion_joint_pos", "scale": s_pos, **extra},
                    {"name": "motion_joint_vel", "scale": s_vel, **extra}]
        elif name in ("command", "velocity_commands") and not tracking:
            obs.append({"name": "velocity_command", "scale": s, **extra})
        elif name in SAME_MEANING:
            obs.append({"name": SAME_MEANING[name], "scale": s, **extra})
        else:
            raise ConfigError(f"{term_where}: an observation term the runtime does not know "
                              f"(it knows {sorted(set(SAME_MEANING) | {'command'})})")
    data: dict = {
        "name": Path(onnx_path).stem,
        "joint_names": joints,
        "default_joint_pos": default,
        "kp": kp,
        "kd": kd,
        "policy_dt": MJLAB_POLICY_DT,
        "observations": obs,
        "action": {"scale": scale[0] if len(scale) == 1 else scale},
    }
    if tracking:
        bodies = _names(meta, "body_names")
        anchor = meta.get("anchor_body_name", "").strip()
        if anchor not in bodies:
            raise ConfigError(f"{where}: anchor_body_name {anchor!r} is not among body_names {bodies}")
        if n_frames is None:
            raise ConfigError(f"{where}: a tracking policy's reference length was not read from the graph")
        data["motion"] = {"anchor_body": anchor, "anchor_body_index": bodies.index(anchor), "n_frames": n_frames}
    return data
