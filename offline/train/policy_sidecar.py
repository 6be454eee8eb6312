"""A shipped tracking policy's sidecar: POLICIES/<name>.json beside POLICIES/<name>.onnx, saying which
reference it tracks (the sha256 of the reference file it was trained on), its evaluation figures and how it
was made. `make train-gpu` writes one for a policy it accepted (offline/train/gpu_run.py); `make demo` picks
the policy whose reference sha256 equals the one it recovered, else keeps the path follower (app/demo.py).

    {"kind": "gvhc tracking policy", "policy": "<name>.onnx", "policy_sha256": ..., "reference_sha256": ...,
     "reference": {...}, "evaluation": {...}, "acceptance": {...}, "training": {...}}
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from gvhc.runtime.errors import GvhcError

KIND = "gvhc tracking policy"


class SidecarError(GvhcError, ValueError):
    """A sidecar file is malformed, or names a policy that is not there."""


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class Sidecar:
    path: Path  # the .json
    policy: Path  # the .onnx it names, beside it
    reference_sha256: str
    record: dict


@dataclass(frozen=True)
class Selection:
    """The demo's policy: a tracking policy (``sidecar`` set) or None for the path follower; ``line`` says which
    and why, in one line."""

    policy: Path | None
    sidecar: Path | None
    reference_sha256: str
    line: str


def read_sidecar(path: Path) -> Sidecar | None:
    """The sidecar in ``path``; None for a JSON file that is not one (no "kind" of ours)."""
    try:
        rec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SidecarError(f"{path}: not readable JSON ({e})") from None
    if not isinstance(rec, dict) or rec.get("kind") != KIND:
        return None
    policy, sha = rec.get("policy"), rec.get("reference_sha256")
    if not isinstance(policy, str) or not isinstance(sha, str) or len(sha) != 64:
        raise SidecarError(f"{path}: a {KIND!r} sidecar needs 'policy' (a file name) and 'reference_sha256' "
                           f"(64 hex digits)")
    return Sidecar(path, path.parent / policy, sha.lower(), rec)


def read_sidecars(policies: Path) -> list[Sidecar]:
    """Every tracking-policy sidecar in the folder, by file name."""
    found = (read_sidecar(p) for p in sorted(Path(policies).glob("*.json")))
    return [s for s in found if s is not None]


def select_tracking_policy(reference_sha256: str, sidecars: Iterable[Sidecar]) -> Selection:
    """Pure: the first sidecar whose reference sha256 equals ``reference_sha256`` and whose policy file is there;
    else the path follower, with the reason."""
    sha = reference_sha256.lower()
    matching = [s for s in sidecars if s.reference_sha256 == sha]
    present = [s for s in matching if s.policy.is_file()]
    if present:
        s = present[0]
        ev = s.record.get("evaluation", {})
        figures = ""
        if "pelvis_position_error_m_mean" in ev and "joint_error_deg_mean" in ev:
            figures = (f" (pelvis error mean {100 * ev['pelvis_position_error_m_mean']:.1f} cm, joint error mean "
                       f"{ev['joint_error_deg_mean']:.2f} deg in its evaluation)")
        return Selection(s.policy, s.path, sha, f"trained tracking policy {s.policy.name} for this reference "
                                                f"(sha256 {sha[:12]}...){figures}: it tracks the recovered motion")
    why = (f"{matching[0].path.name} names {matching[0].policy.name}, which is missing" if matching
           else "no trained tracking policy for this reference")
    return Selection(None, None, sha, f"{why} (sha256 {sha[:12]}...): the walking policy follows the recovered path")


def find_tracking_policy(reference: Path, policies: Path) -> Selection:
    """select_tracking_policy over the sidecars in ``policies`` for the reference file ``reference``."""
    return select_tracking_policy(sha256_file(reference), read_sidecars(policies))


def publish(onnx: Path, policies: Path, stem: str, record: dict) -> tuple[Path, Path]:
    """Copy ``onnx`` to POLICIES/STEM.onnx and write POLICIES/STEM.json (``record`` plus kind, policy and its
    sha256); returns both paths. ``record`` must hold reference_sha256."""
    if len(str(record.get("reference_sha256", ""))) != 64:
        raise SidecarError("publish: the record needs reference_sha256 (64 hex digits)")
    policies.mkdir(parents=True, exist_ok=True)
    dst, side = policies / f"{stem}.onnx", policies / f"{stem}.json"
    shutil.copyfile(onnx, dst)
    full = {"kind": KIND, "policy": dst.name, "policy_sha256": sha256_file(dst), **record}
    side.write_text(json.dumps(full, indent=2, default=str) + "\n")
    return dst, side
