"""``gvhc replay --mode policy``: the logged observations through the logged policy again.

A determinism and version-drift check: with the same ONNX file and onnxruntime, every action must come
back identical (to ``tol``); otherwise the first policy step that differs is reported with its joint and
by how much. When the log holds the recurrent state each call was given, every step is fed that state
(so one difference does not smear over the rest); older logs replay the steps in order, the state reset
wherever the policy was engaged anew (a gap in the policy ticks or a tick outside RUN in between).
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gvhc.runtime.errors import PolicyError
from gvhc.runtime.log_reader import LogData
from gvhc.runtime.onnx_policy import OnnxPolicy
from gvhc.runtime.records import Mode
from gvhc.replay.run_meta import RunMeta

DEFAULT_TOL = 1e-6


@dataclass(frozen=True)
class FirstDifference:
    step: int  # index among the policy steps
    tick: int
    t: float  # [s]
    action_index: int
    joint: str
    logged: float
    replayed: float
    abs_diff: float


@dataclass(frozen=True)
class PolicyCheck:
    policy_path: str
    sha256_logged: str | None
    sha256_now: str
    steps: int
    recurrent_from_log: bool
    segments: int  # engagements of the policy (state resets) when the state is not logged
    tol: float
    max_abs_diff: float
    steps_over_tol: int
    first: FirstDifference | None
    recurrent_max_abs_diff: float | None  # state out of step k vs logged state in of step k + 1
    replay_s: float

    @property
    def identical(self) -> bool:
        return self.first is None

    def to_dict(self) -> dict:
        return {**asdict(self), "identical": self.identical}

    def format(self) -> str:
        if self.sha256_logged is None:
            file_note = "no checksum in the log"
        elif self.sha256_logged == self.sha256_now:
            file_note = "the same file as in the run"
        else:
            file_note = "NOT the file of the run (its SHA-256 differs)"
        how = "each step fed its logged recurrent state" if self.recurrent_from_log else (
            f"steps in order, state reset at each of {self.segments} engagements")
        head = (f"policy replay: {self.steps} steps of {self.policy_path} ({file_note}); {how}; "
                f"{self.steps / max(self.replay_s, 1e-9):.0f} steps/s")
        if self.steps == 0:
            return head + "\n  the log has no policy steps: nothing to compare"
        if self.first is None:
            return head + f"\n  IDENTICAL: max |action difference| {self.max_abs_diff:.3g} <= {self.tol:g}"
        f = self.first
        return (head + f"\n  DIFFERS: first at step {f.step} (tick {f.tick}, t = {f.t:.3f} s): "
                f"action[{f.action_index}] "
                f"({f.joint}) logged {f.logged:.9g}, replayed {f.replayed:.9g}, |difference| {f.abs_diff:.3g} > "
                f"{self.tol:g}\n  {self.steps_over_tol} of {self.steps} steps differ; max |difference| "
                f"{self.max_abs_diff:.3g}")


def resolve_policy_path(meta: RunMeta, override: str | Path | None) -> Path:
    """The ONNX file to replay: ``override``, else the path the log recorded (absolute, then as given)."""
    if override is not None:
        path = Path(override)
        if not path.is_file():
            raise PolicyError(f"--policy {path}: file not found")
        return path
    candidates = [meta.policy_file.get("path"), meta.options.get("policy")]
    for c in candidates:
        if c and Path(c).is_file():
            return Path(c)
    named = [c for c in candidates if c]
    if not named:
        raise PolicyError(f"{meta.log_path}: the log names no policy file (did the run have a policy?); "
                          "pass --policy FILE.onnx")
    raise PolicyError(f"{meta.log_path}: the policy file the log names ({named[0]}) is not on this machine; "
                      "pass --policy FILE.onnx")


def _segment_starts(log: LogData, decimation: int) -> np.ndarray:
    """(P,) bool: policy steps that start an engagement (a gap in the policy ticks, or a non-RUN tick
    between two steps)."""
    ticks = log.policy["tick"]
    starts = np.ones(len(ticks), dtype=bool)
    if len(ticks) < 2:
        return starts
    mode_ticks, modes = log.mode["tick"], log.mode["mode"]
    order = np.argsort(mode_ticks, kind="stable")
    mode_ticks, modes = mode_ticks[order], modes[order]
    not_run = np.cumsum(modes != int(Mode.RUN))  # non-RUN ticks up to and including each mode row
    lo = np.searchsorted(mode_ticks, ticks[:-1], side="right")  # first row after the previous step
    hi = np.searchsorted(mode_ticks, ticks[1:], side="right")  # rows up to and including this step
    def upto(rows: np.ndarray) -> np.ndarray:  # non-RUN rows among the first ``rows`` rows
        return np.where(rows > 0, not_run[np.maximum(rows - 1, 0)], 0)

    between = upto(hi) - upto(lo)
    starts[1:] = (np.diff(ticks) != decimation) | (between > 0)
    return starts


def check_policy(log: LogData, meta: RunMeta, policy_path: str | Path | None = None, *,
                 tol: float = DEFAULT_TOL) -> PolicyCheck:
    """Replay every logged policy step; see the module doc."""
    import time

    path = resolve_policy_path(meta, policy_path)
    sha_now = hashlib.sha256(path.read_bytes()).hexdigest()
    obs, logged = log.policy["obs"], log.policy["action"]
    n_steps = len(obs)
    policy = OnnxPolicy(path, meta.policy_cfg, n_obs=obs.shape[1] if obs.ndim == 2 and obs.shape[1] else None)
    cfg = policy.cfg
    if n_steps and logged.shape[1] != cfg.n_action:
        raise PolicyError(f"{path}: gives {cfg.n_action} actions, the log's policy steps hold {logged.shape[1]}")
    rec = log.policy.get("recurrent")
    use_rec = rec is not None and policy.n_recurrent > 0 and rec.shape[1] == policy.n_recurrent \
        and bool(np.isfinite(rec).all())
    decimation = max(1, round(cfg.policy_dt / meta.tick_dt))
    starts = _segment_starts(log, decimation)
    replayed = np.empty_like(logged)
    rec_diff = 0.0 if use_rec else None
    t0 = time.perf_counter()
    for i in range(n_steps):
        if use_rec:
            policy.set_recurrent_flat(rec[i])
        elif starts[i]:
            policy.reset()
        replayed[i] = policy.act(obs[i])
        if use_rec and i + 1 < n_steps and not starts[i + 1]:
            nxt = policy.recurrent_flat()
            rec_diff = max(rec_diff, float(np.max(np.abs(nxt - rec[i + 1]))))  # type: ignore[arg-type]
    replay_s = time.perf_counter() - t0
    diff = np.abs(replayed - logged)
    diff[np.isnan(replayed) & np.isnan(logged)] = 0.0
    diff = np.where(np.isnan(diff), np.inf, diff)
    per_step = diff.max(axis=1) if n_steps else np.zeros(0)
    over = np.flatnonzero(per_step > tol)
    first = None
    if len(over):
        i = int(over[0])
        j = int(np.argmax(diff[i]))
        first = FirstDifference(i, int(log.policy["tick"][i]), float(log.policy["t"][i]), j, cfg.joint_names[j],
                                float(logged[i, j]), float(replayed[i, j]), float(diff[i, j]))
    return PolicyCheck(
        policy_path=str(path), sha256_logged=meta.policy_file.get("sha256"), sha256_now=sha_now, steps=n_steps,
        recurrent_from_log=use_rec, segments=int(starts.sum()) if n_steps else 0, tol=tol,
        max_abs_diff=float(per_step.max()) if n_steps else 0.0, steps_over_tol=len(over), first=first,
        recurrent_max_abs_diff=rec_diff, replay_s=replay_s,
    )
