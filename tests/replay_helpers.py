"""Logs for the replay, report and live-view tests: short lockstep MuJoCo runs through the real ``gvhc run``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from gvhc.runtime.log_reader import LogData, read_log
from gvhc.runtime.log_writer import McapLogWriter
from gvhc.runtime.records import JointCommand, RobotState
from tests.conftest import ROOT

POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"


def gvhc(*args: str, timeout: float = 240.0, **kw) -> subprocess.CompletedProcess:
    """The real command line, from the repository root."""
    return subprocess.run([sys.executable, "-m", "gvhc.app.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout, **kw)


def run_log(path: Path, *, duration: float, schedule: str, policy: bool = True, extra: tuple[str, ...] = ()) -> Path:
    """A lockstep MuJoCo run of the walking policy (vx = 0.5) logged to path."""
    args = ["run", "--lockstep", "--duration", duration, "--schedule", schedule, "--log", path, "--no-status", *extra]
    if policy:
        args += ["--policy", POLICY, "--command", "vx=0.5"]
    proc = gvhc(*args)
    assert proc.returncode == 0, proc.stderr
    return path


def killed_run_log(path: Path, *, min_bytes: int = 400_000, min_s: float = 2.0) -> Path:
    """A long lockstep run SIGKILLed with its process group (so the log writer child dies too) once the
    log has grown: the file ends without a footer, possibly inside a chunk."""
    args = [sys.executable, "-m", "gvhc.app.cli", "run", "--lockstep", "--duration", "120", "--schedule",
            "stand@0,run@0.5", "--policy", str(POLICY), "--command", "vx=0.5", "--log", str(path), "--no-status"]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    started = time.monotonic()
    try:
        while time.monotonic() - started < 120:
            if proc.poll() is not None:
                raise AssertionError(f"the run ended before it was killed: {proc.stderr.read().decode()[-2000:]}")
            if path.exists() and path.stat().st_size >= min_bytes and time.monotonic() - started >= min_s:
                break
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    return path


def as_robot_log(src: LogData, out: Path) -> Path:
    """Rewrite a simulator log as a robot writes one: run options of a DDS bridge, no ground truth."""
    meta = dict(src.metadata)
    opts = json.loads(meta["run_options"])
    opts.update(bridge="dds", lockstep=False, wire={**opts["wire"], "arm": True})
    meta["run_options"] = json.dumps(opts)
    s, c, p = src.state, src.command, src.policy
    n_obs, n_act = p["obs"].shape[1], p["action"].shape[1]
    n_rec = p["recurrent"].shape[1] if "recurrent" in p else 0
    policy_row = {int(k): i for i, k in enumerate(p["tick"])}
    events = sorted(src.events, key=lambda e: e["t"])
    with McapLogWriter(out, n_motor=s["q"].shape[1], n_obs=n_obs, n_action=n_act, n_recurrent=n_rec,
                       metadata=meta) as w:
        e = 0
        for i in range(len(s["tick"])):
            st = RobotState(t=float(s["t"][i]), tick=int(s["tick"][i]), q=s["q"][i], dq=s["dq"][i],
                            tau_est=s["tau_est"][i], quat_wxyz=s["quat_wxyz"][i], gyro=s["gyro"][i], acc=s["acc"][i],
                            remote=bytes(s["remote"][i]))
            cmd = JointCommand(c["q"][i], c["dq"][i], c["tau"][i], c["kp"][i], c["kd"][i])
            j = policy_row.get(int(s["tick"][i]))
            kw = {}
            if j is not None:
                kw = {"obs": p["obs"][j], "action": p["action"][j]}
                if n_rec:
                    kw["recurrent"] = p["recurrent"][j]
            w.append(st, cmd, int(src.mode["mode"][i]), lateness_s=float(src.timing["lateness_s"][i]),
                     compute_s=float(src.timing["compute_s"][i]), overrun=bool(src.timing["overrun"][i]),
                     safety_level=int(src.mode["safety_level"][i]), **kw)
            while e < len(events) and events[e]["t"] <= st.t:
                w.event(events[e]["t"], events[e]["kind"], events[e]["data"])
                e += 1
        w.close(src.summary)
    return out


def read(path: Path) -> LogData:
    log = read_log(path)
    assert len(log.state["tick"]) > 0
    assert np.all(np.diff(log.state["tick"]) == 1)
    return log
