"""`make train-gpu` (gvhc train-gpu): its CPU path end to end on a tiny run (mjlab trains 2 iterations on 4
envs, the ONNX is evaluated in gvhc run, judged "not accepted" with its figures, nothing published), skipped
with its reason only where the mjlab venv could not be built; the Makefile's wiring; the acceptance, the
sidecar and the demo's choice of policy as pure functions (no training, no demo run)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from gvhc.app.demo import POLICY, policy_args
from gvhc.offline.train.acceptance import judge
from gvhc.offline.train.easy_reference import stepping_in_place
from gvhc.offline.train.policy_sidecar import (KIND, SidecarError, find_tracking_policy, publish, read_sidecars,
                                               select_tracking_policy, sha256_file)
from tests.conftest import ROOT
from tests.test_train_mjlab import _mjlab_or_skip

GOOD = {"kept_up": True, "policy_steps_tracked": 300, "frames": 300, "min_pelvis_height_m": 0.74,
        "joint_error_deg_mean": 3.1, "pelvis_position_error_m_mean": 0.062, "safety_events_during_tracking": [],
        "scene": "out/demo/run/scene_reference.xml"}


def test_cpu_path_says_no_gpu_trains_evaluates_and_publishes_nothing(tmp_path):
    _mjlab_or_skip()
    run = tmp_path / "run"
    stepping_in_place(run, stand_s=0.3, step_s=0.5)
    shipped = sorted(p.name for p in (ROOT / "policies").iterdir())
    pol = tmp_path / "policies"
    proc = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "train-gpu", str(run), "--gpus", "", "--num-envs",
                           "4", "--iterations", "2", "--out", str(tmp_path / "mj"), "--policies", str(pol)],
                          capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    assert "train-gpu: NO GPU (GPUS is empty): this is the CPU path" in out and "iteration 2/2" in out
    assert "2 iterations x 4 envs on cpu:" in out and "env steps/s" in out and "training wall time" in out
    assert "the 10^8-10^9 steps a walking reference needs take" in out and " days" in out
    assert "train-gpu: not accepted: evaluated on flat ground, not in the run's scene_reference.xml" in out
    assert "pelvis error mean" in out and "joint error mean" in out and f"nothing copied to {pol}" in out
    assert not pol.exists() and sorted(p.name for p in (ROOT / "policies").iterdir()) == shipped
    rec = json.loads((tmp_path / "mj" / "train_gpu.json").read_text())
    assert rec["reference_sha256"] == sha256_file(run / "reference.npz") and rec["acceptance"]["accepted"] is False
    assert rec["training"]["device"] == "cpu" and rec["training"]["iterations"] == 2
    assert rec["training"]["steps_per_s"] > 0 and rec["evaluation"]["frames"] >= 40


def test_make_train_gpu_passes_its_variables_to_one_command():
    proc = subprocess.run(["make", "-n", "--no-print-directory", "train-gpu", "GPUS=", "ITERATIONS=2", "ENVS=4",
                           "RUN=/tmp/r", "MINUTES=3"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    line = next(ln for ln in re.sub(r"\s*\\\n\s*", " ", proc.stdout).splitlines() if "gvhc train-gpu" in ln)
    assert '/tmp/r --gpus "" --iterations 2' in line and "--num-envs 4 --max-minutes 3" in line
    assert '--command "make train-gpu RUN=/tmp/r GPUS= ENVS=4 ITERATIONS=2 MINUTES=3"' in line


def test_a_run_without_a_reference_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "train-gpu", str(tmp_path)], capture_output=True,
                          text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2 and "reference.npz is missing: `make demo` writes" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_acceptance_needs_all_three_figures_in_the_deployment_scene():
    assert judge(GOOD).accepted and judge(GOOD).line().startswith("ACCEPTED: kept the G1 up over 300/300 frames")
    cases = {"kept_up": (False, "did not keep the G1 up"), "pelvis_position_error_m_mean": (0.10, "pelvis error "
             "mean 10.0 cm >= 10 cm"), "joint_error_deg_mean": (5.2, "joint error mean 5.20 deg >= 5 deg"),
             "scene": (None, "evaluated on flat ground, not in the run's scene_reference.xml")}
    for key, (value, failure) in cases.items():
        v = judge({**GOOD, key: value})
        assert not v.accepted and len(v.failures) == 1 and v.failures[0].startswith(failure), (key, v.failures)
    fell = judge({**GOOD, "kept_up": False, "policy_steps_tracked": 120, "min_pelvis_height_m": 0.3})
    assert "tracked 120/300 frames; pelvis down to 0.30 m" in fell.line()
    with pytest.raises(Exception, match="lacks frames"):
        judge({k: v for k, v in GOOD.items() if k != "frames"})


def _published(tmp_path: Path, sha: str) -> Path:
    onnx = tmp_path / "policy.onnx"
    onnx.write_bytes(b"onnx bytes")
    _, side = publish(onnx, tmp_path / "policies", f"g1_tracking_{sha[:12]}",
                      {"reference_sha256": sha, "evaluation": {k: GOOD[k] for k in GOOD}})
    return side


def test_the_demo_picks_the_policy_whose_sidecar_has_its_references_sha256(tmp_path):
    ref = tmp_path / "reference.npz"
    ref.write_bytes(b"the recovered reference")
    sha = sha256_file(ref)
    side = _published(tmp_path, sha)
    rec = json.loads(side.read_text())
    assert rec["kind"] == KIND and rec["policy"] == f"g1_tracking_{sha[:12]}.onnx"
    assert rec["policy_sha256"] == sha256_file(tmp_path / "policies" / rec["policy"])
    (tmp_path / "policies" / "other.json").write_text('{"not": "a sidecar"}')  # ignored
    choice = find_tracking_policy(ref, tmp_path / "policies")
    assert choice.policy == tmp_path / "policies" / rec["policy"] and choice.sidecar == side
    assert choice.line.startswith(f"trained tracking policy {rec['policy']} for this reference (sha256 {sha[:12]}")
    assert "pelvis error mean 6.2 cm" in choice.line
    assert policy_args(choice, ref) == ["--policy", choice.policy]


def test_without_a_matching_sidecar_the_walking_policy_follows_the_path_and_says_why(tmp_path):
    sha, other = "ab" * 32, "cd" * 32
    ref = tmp_path / "reference.npz"
    none = select_tracking_policy(sha, [])
    assert none.policy is None and none.line == (f"no trained tracking policy for this reference (sha256 {sha[:12]}"
                                                 f"...): the walking policy follows the recovered path")
    assert policy_args(none, ref) == ["--policy", POLICY, "--follow", ref]
    _published(tmp_path, other)
    mismatch = select_tracking_policy(sha, read_sidecars(tmp_path / "policies"))
    assert mismatch.policy is None and mismatch.line == none.line
    (tmp_path / "policies" / f"g1_tracking_{other[:12]}.onnx").unlink()
    gone = select_tracking_policy(other, read_sidecars(tmp_path / "policies"))
    assert gone.policy is None and f"names g1_tracking_{other[:12]}.onnx, which is missing" in gone.line
    bad = tmp_path / "policies" / "bad.json"
    bad.write_text(json.dumps({"kind": KIND, "policy": "x.onnx", "reference_sha256": "abc"}))
    with pytest.raises(SidecarError, match="bad.json: a 'gvhc tracking policy' sidecar needs"):
        read_sidecars(tmp_path / "policies")
    read_sidecars(ROOT / "policies")  # the shipped folder's JSON files all read (a bad one would stop make demo)


def test_a_policy_that_never_ran_is_not_accepted_and_says_where_it_ended():
    v = judge({**GOOD, "kept_up": False, "policy_steps_tracked": 0, "joint_error_deg_mean": None,
               "pelvis_position_error_m_mean": None, "run_exit_reason": "fell after safety: tilt"})
    assert not v.accepted and v.line() == ("not accepted: the policy never ran: gvhc run ended in STAND, which holds "
                                           "the reference's first frame, before RUN (fell after safety: tilt) "
                                           "(0/300 frames tracked, no tracking figures)")
