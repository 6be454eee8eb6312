"""A policy's contract, line by line, with where each value came from: what `gvhc policy inspect` prints
and `gvhc policy diff` compares.

Origins: a YAML file or the project's own metadata entry name the field they set (fields they leave out
are "default"); an mjlab ONNX names the exporter's metadata key, or the mjlab task setting it assumes; a
holosoma ONNX names its metadata key and the path inside its experiment_config; a holosoma_inference config
names its file and the InferenceConfig field; a deploy.yaml names its key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gvhc.runtime.config_files import load_mapping
from gvhc.runtime.holosoma_inference_config import SOURCE_SUFFIX as INFERENCE_SOURCE_SUFFIX
from gvhc.runtime.holosoma_inference_config import inference_origins
from gvhc.runtime.holosoma_metadata import HOLOSOMA_ORIGINS, is_holosoma_metadata
from gvhc.runtime.mjlab_metadata import MJLAB_ORIGINS, MJLAB_PD_MODEL, is_mjlab_metadata
from gvhc.runtime.observations import term_dims
from gvhc.runtime.policy_config import METADATA_KEY, PolicyConfig
from gvhc.runtime.unitree_rl_lab_deploy import DEPLOY_ORIGINS
from gvhc.runtime.unitree_rl_lab_deploy import SOURCE_SUFFIX as DEPLOY_SOURCE_SUFFIX


@dataclass(frozen=True)
class ContractLine:
    key: str  # e.g. "kp[left_knee_joint]", "obs[2] base_ang_vel"
    value: str
    origin: str


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _joined(origins: list[str]) -> str:
    """'F: a', 'F: b', 'default' -> 'F: a, b; default' (one source named once)."""
    groups: dict[str, list[str]] = {}
    for x in origins:
        src, sep, field = x.rpartition(": ")
        groups.setdefault(src if sep else x, []).append(field if sep else "")
    return "; ".join(f"{src}: {', '.join(dict.fromkeys(f))}" if any(f) else src for src, f in groups.items())


def origins_of(cfg: PolicyConfig, config_path: Path | None, metadata: dict[str, str]) -> dict[str, str]:
    """Top-level field -> where its value came from."""
    if config_path is not None and (cfg.source or "").endswith(DEPLOY_SOURCE_SUFFIX):
        out = {**{f: "default" for f in PolicyConfig.model_fields}, **DEPLOY_ORIGINS}
        out["pd_model"] = DEPLOY_PD_ORIGIN if "pd_model" not in metadata else "ONNX metadata 'pd_model'"
        return out
    if config_path is not None and (cfg.source or "").endswith(INFERENCE_SOURCE_SUFFIX):
        out = {**{f: "default" for f in PolicyConfig.model_fields},
               **inference_origins(config_path, load_mapping(config_path), metadata)}
        if "pd_model" in metadata:
            out["pd_model"] = "ONNX metadata 'pd_model'"
        return out
    if config_path is not None:
        src = f"{config_path}"
    elif METADATA_KEY in metadata:
        src = f"ONNX metadata {METADATA_KEY!r}"
    elif is_holosoma_metadata(metadata):
        return dict(HOLOSOMA_ORIGINS)
    elif is_mjlab_metadata(metadata):
        return dict(MJLAB_ORIGINS)
    else:
        src = "?"
    out = {f: (f"{src}: {f}" if f in cfg.model_fields_set else "default") for f in PolicyConfig.model_fields}
    out["pd_model"] = ("ONNX metadata 'pd_model'" if "pd_model" in metadata else
                       "default (explicit; set by the ONNX metadata 'pd_model' or gvhc run --pd-model)")
    return out


DEPLOY_PD_MODEL = "implicit"
DEPLOY_PD_ORIGIN = ("default for a unitree_rl_lab deploy.yaml (implicit: unitree_rl_lab trains in Isaac Lab, whose "
                    "G1 actuators are implicit PD; deploy.yaml does not say; gvhc run --pd-model explicit overrides)")


def pd_model_of(metadata: dict[str, str], *, deploy_yaml: bool = False) -> str:
    """The simulator PD model a policy was trained with, as `gvhc run --bridge mujoco` takes it: the ONNX
    metadata's 'pd_model', else its format's (mjlab's, a unitree_rl_lab deploy.yaml's: implicit), else explicit."""
    trained = metadata.get("pd_model")
    if trained in ("explicit", "implicit"):
        return trained
    if deploy_yaml:
        return DEPLOY_PD_MODEL
    return MJLAB_PD_MODEL if is_mjlab_metadata(metadata) else "explicit"


def contract(cfg: PolicyConfig, n_obs: int | None, metadata: dict[str, str], origins: dict[str, str]
             ) -> list[ContractLine]:
    """Every value the runtime takes from the policy, in the order a reviewer checks them."""
    o = origins.get
    lines = [ContractLine("name", cfg.name, o("name", "default")),
             ContractLine("rate", f"{1.0 / cfg.policy_dt:g} Hz (policy_dt {cfg.policy_dt:g} s)", o("policy_dt", "default")),
             ContractLine("pd_model", pd_model_of(metadata, deploy_yaml=(cfg.source or "").endswith(DEPLOY_SOURCE_SUFFIX)),
                          o("pd_model", "default"))]
    scale = np.broadcast_to(np.asarray(cfg.action.scale, dtype=float), (cfg.n_action,))
    joint_origin = _joined([o(k, "default") for k in ("joint_names", "default_joint_pos", "kp", "kd", "action")])
    lines.append(ContractLine("joints", f"{cfg.n_action}, in the policy's order (mapped to motors by name)",
                              joint_origin))
    for i, j in enumerate(cfg.joint_names):
        lines.append(ContractLine(f"joint[{i}] {j}",
                                  f"default {cfg.default_joint_pos[i]:+.4f} rad  kp {cfg.kp[i]:.4g}  kd {cfg.kd[i]:.4g}"
                                  f"  action scale {scale[i]:.4g}", "  \""))
    act = cfg.action
    clip = ("clip(a, +-" + _fmt(act.clip) + ")" if isinstance(act.clip, (int, float)) else
            "clip(a, per-joint [lo, hi])" if act.clip else "a")
    offset = "default" if act.offset is None else ("offset " + _fmt(act.offset))
    lines.append(ContractLine("action", f"q* = {offset} + scale * {clip}", o("action", "default")))
    dims = term_dims(cfg, cfg.n_action)
    at = 0
    for k, t in enumerate(cfg.observations):
        width = dims[t.name] * t.history
        b = t.bounds
        start = ", zeros before the first" if t.history_start == "zeros" else ""
        extra = "".join([f"  clip [{b[0]:g}, {b[1]:g}]" if b else "", f"  history {t.history} (oldest first{start})"
                         if t.history > 1 else "", f"  period {t.period:g} s" if t.period else ""])
        sc = t.scale if not isinstance(t.scale, list) else f"{len(t.scale)} values"
        lines.append(ContractLine(f"obs[{k}] {t.name}", f"[{at}:{at + width}] dim {dims[t.name]}  scale {_fmt(sc)}{extra}",
                                  o("observations", "default")))
        at += width
    lines.append(ContractLine("obs width", f"{at}" + ("" if n_obs in (None, at) else f"  (the ONNX takes {n_obs}!)"),
                              "sum of the terms"))
    c = cfg.command
    lines.append(ContractLine("command range", f"vx [{c.lo[0]:g}, {c.max[0]:g}]  vy [{c.lo[1]:g}, {c.max[1]:g}]  "
                              f"wz [{c.lo[2]:g}, {c.max[2]:g}]", o("command", "default")))
    if cfg.hold:
        for j, q, kp, kd in zip(cfg.hold.joint_names, cfg.hold.q, cfg.hold.kp, cfg.hold.kd):
            lines.append(ContractLine(f"hold {j}", f"q {q:+.4f}  kp {kp:.4g}  kd {kd:.4g}", o("hold", "default")))
    if cfg.motion:
        m = cfg.motion
        lines.append(ContractLine("motion", f"{m.n_frames} frames ({m.n_frames * cfg.policy_dt:.2f} s); anchor "
                                  f"{m.anchor_body} (body {m.anchor_body_index} of {m.body_quat_output!r})",
                                  o("motion", "default")))
    if cfg.onnx.recurrent:
        lines.append(ContractLine("recurrent", ", ".join(f"{r.input}<-{r.output} {r.shape}" for r in cfg.onnx.recurrent),
                                  o("onnx", "default")))
    return lines


def diff(a: list[ContractLine], b: list[ContractLine]) -> list[tuple[str, str, str]]:
    """(key, value in a, value in b) for every key whose value differs or that only one side has."""
    va, vb = {x.key: x.value for x in a}, {x.key: x.value for x in b}
    keys = [x.key for x in a] + [x.key for x in b if x.key not in va]
    return [(k, va.get(k, "-"), vb.get(k, "-")) for k in keys if va.get(k) != vb.get(k)]
