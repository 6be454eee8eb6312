"""A policy nobody here trained walks the G1 in MuJoCo through the project's runtime, by configuration."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from gvhc.deploy.wiring import RunOptions, build_run
from tests.conftest import POLICY_YAML, ROOT


def test_foreign_policy_walks_20s_through_gvhc_run(g1_onnx, tmp_path):
    summary = tmp_path / "s.json"
    # STAND first (2 s), then 20 s of RUN at vx = 0.5; upper body held at 0 by the policy config.
    proc = subprocess.run(
        [sys.executable, "-m", "gvhc.app.cli", "run", "--robot", "g1_29dof", "--bridge", "mujoco",
         "--policy", str(g1_onnx), "--command", "vx=0.5", "--duration", "22", "--lockstep",
         "--schedule", "stand@0,run@2", "--summary-json", str(summary)],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    s = json.loads(summary.read_text())
    assert s["ticks"] == 11000
    assert s["run_time_s"] >= 19.99
    assert not s["fell"]
    assert s["min_base_height_m"] > 0.5
    assert 0.3 < s["mean_forward_speed_mps"] < 0.65
    assert s["final_mode"] == "RUN"
    assert s["heavy_modules_loaded"] == []  # the deployment process imports neither torch nor open3d
    for key in ("duration_s", "overruns", "tick_compute_us_p50", "tick_compute_us_p99", "policy_tick_compute_us_p99"):
        assert key in s


def test_policy_config_yaml_equals_embedded_metadata(g1_onnx):
    from gvhc.runtime.onnx_policy import OnnxPolicy
    from gvhc.runtime.policy_config import load_policy_config

    assert OnnxPolicy(g1_onnx).cfg.model_dump() == load_policy_config(POLICY_YAML).model_dump()


def test_real_time_mode_keeps_the_schedule(g1_onnx):
    run = build_run(RunOptions(policy=g1_onnx, duration_s=1.0, lockstep=False, schedule="stand@0"))
    try:
        st = run.runtime.run(1.0)
    finally:
        run.close()
    # every deadline was met or skipped and counted: ticks run + ticks skipped = 500, never more
    assert st.ticks + st.skipped == 500
    assert np.isfinite(st.base_z[: st.ticks]).all()
    # physics followed the wall clock: simulated time is within two ticks of the wall time between the first
    # and the last read (each tick's scheduled time plus its lateness: a host stall delays a tick, and
    # physics catches up with the clock)
    last = st.ticks - 1
    expected = st.t_sched[last] + st.lateness_s[last] - st.lateness_s[0]
    assert abs(run.sim.sim_time - expected) < 0.0045, (run.sim.sim_time, expected)
    assert run.sim.sim_time > 0.998 - 0.0045
