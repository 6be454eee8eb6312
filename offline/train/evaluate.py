"""How well an exported tracking policy tracks in `gvhc run`: the real runtime, MuJoCo, lockstep.

STAND for ``stand_s``, then RUN for the reference's length (+0.2 s); from the log, per policy step k (the
step that observed frame k): joint error |q - q_ref[k]|, and the pelvis position error after carrying the
reference onto where the robot stood at engage (xy offset and heading, as the runtime aligns it).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from gvhc.runtime.errors import GvhcError
from gvhc.runtime.log_reader import read_log
from gvhc.runtime.spatial import quat_yaw
from gvhc.runtime.onnx_policy import OnnxPolicy

ROOT = Path(__file__).resolve().parents[2]
UPRIGHT_MIN_HEIGHT_M = 0.5  # pelvis; the G1 stands at about 0.78 m


class PolicyNeverRan(GvhcError):
    """gvhc run ended before RUN (the G1 fell or was damped in STAND): there is nothing to score."""

    def __init__(self, log: Path, frames: int, exit_reason: str | None) -> None:
        super().__init__(f"{log}: the policy never ran: gvhc run ended before RUN ({exit_reason or 'no exit reason'})")
        self.frames, self.exit_reason = frames, exit_reason


def evaluate_policy(policy: Path, out_dir: Path, stand_s: float = 2.0, pd_model: str = "implicit",
                    scene: Path | None = None) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pol = OnnxPolicy(policy)
    if pol.motion_table is None:
        raise GvhcError(f"{policy}: not a motion-tracking policy")
    table = pol.motion_table
    T = table.n_frames
    dt = pol.cfg.policy_dt
    log = out_dir / "eval_run.mcap"
    summary = out_dir / "eval_run.json"
    cmd = [sys.executable, "-m", "gvhc.app.cli", "run", "--policy", str(policy), "--lockstep", "--duration",
           f"{stand_s + T * dt + 0.2:.3f}", "--schedule", f"stand@0,run@{stand_s}", "--pd-model", pd_model,
           "--log", str(log), "--no-status", "--summary-json", str(summary)]
    if scene is not None:
        cmd += ["--scene", str(scene)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    # a run that fell or was damped exits non-zero and still has its log and summary: that is a result
    if not summary.is_file() or not log.is_file():
        raise GvhcError(f"gvhc run failed: {proc.stderr[-2000:]}")
    exit_reason = json.loads(summary.read_text()).get("exit_reason")
    data = read_log(log)
    rows = {int(t): i for i, t in enumerate(data.state["tick"])}
    gt_rows = {int(t): i for i, t in enumerate(data.ground_truth["tick"])}
    ticks = data.policy["tick"][:T]
    k = len(ticks)
    if k == 0:
        raise PolicyNeverRan(log, T, exit_reason)
    s = np.array([rows[int(t)] for t in ticks])
    g = np.array([gt_rows[int(t)] for t in ticks])
    q = data.state["q"][s]
    q_err = np.abs(q - table.joint_pos[:k])
    pos = data.ground_truth["pos_w"][g]
    quat = data.ground_truth["quat_wxyz"][g]
    ref = np.load(_reference_body_pos(policy, T))  # (T, 3) pelvis positions in the reference's world
    dyaw = quat_yaw(quat[0]) - quat_yaw(table.anchor_quat_wxyz[0])
    c, sn = np.cos(dyaw), np.sin(dyaw)
    Rz = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    ref_on_robot = (ref[:k] - ref[0]) @ Rz.T + np.array([pos[0, 0], pos[0, 1], ref[0, 2]])
    p_err = np.linalg.norm(pos - ref_on_robot, axis=1)
    height = pos[:, 2]
    safety = [e for e in data.events if e["kind"] == "safety" and e["t"] <= float(data.state["t"][s[-1]])]
    result = {
        "policy": str(policy), "frames": T, "policy_steps_tracked": k,
        "kept_up": bool(k == T and height.min() > UPRIGHT_MIN_HEIGHT_M and not safety),
        "min_pelvis_height_m": float(height.min()),
        "joint_error_deg_mean": float(np.degrees(q_err.mean())),
        "joint_error_deg_legs_mean": float(np.degrees(q_err[:, :12].mean())),
        "joint_error_deg_p95": float(np.degrees(np.percentile(q_err, 95))),
        "pelvis_position_error_m_mean": float(p_err.mean()), "pelvis_position_error_m_max": float(p_err.max()),
        "pelvis_height_error_m_mean": float(np.abs(height - ref[:k, 2]).mean()),
        "safety_events_during_tracking": [e["data"].get("code") for e in safety],
        "run_exit_reason": exit_reason, "log": str(log),
    }
    (out_dir / "eval.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def _reference_body_pos(policy: Path, T: int) -> Path:
    """The pelvis trajectory from the ONNX's own reference outputs (T frames), saved beside it (npy (T, 3)).
    The pelvis is a body of mjlab's and of the project's exports (the anchor itself in the project's)."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(policy), providers=["CPUExecutionProvider"])
    n_obs = sess.get_inputs()[0].shape[1]
    meta = sess.get_modelmeta().custom_metadata_map
    bodies = meta["body_names"].split(",")
    anchor = bodies.index("pelvis") if "pelvis" in bodies else bodies.index(meta.get("anchor_body_name", "pelvis"))
    pos = np.stack([sess.run(["body_pos_w"], {"obs": np.zeros((1, n_obs), np.float32),
                                              "time_step": np.array([[float(t)]], np.float32)})[0][0, anchor]
                    for t in range(T)])
    out = Path(policy).with_suffix(".pelvis.npy")
    np.save(out, pos.astype(np.float64))
    return out
