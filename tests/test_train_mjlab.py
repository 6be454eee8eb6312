"""The whole mjlab path on the CPU: a run's reference -> `gvhc train --engine mjlab` (mjlab 1.6.0 itself, 2
iterations on 4 environments) -> mjlab's ONNX -> `gvhc run` with no YAML. Needs the mjlab venv, which
`make test` builds (make setup-mjlab); skipped, with the reason, only where it could not be built."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from gvhc.offline.train.easy_reference import stepping_in_place
from gvhc.offline.train.mjlab_engine import VENV_PYTHON
from tests.conftest import ROOT

FAILED = ROOT / ".venv-mjlab.failed"  # written by the Makefile when scripts/setup-mjlab.sh failed


def _mjlab_or_skip() -> None:
    # the Makefile's stamp, not the interpreter: a venv whose install failed half-way has a python too
    if not (VENV_PYTHON.parents[1] / ".setup-done").is_file():
        why = FAILED.read_text().strip() if FAILED.is_file() else "not built (run make setup-mjlab)"
        pytest.skip(f"the mjlab venv could not be built: {why}")


def test_train_on_mjlab_then_run_its_onnx(tmp_path):
    _mjlab_or_skip()
    run = tmp_path / "run"
    stepping_in_place(run, stand_s=0.3, step_s=0.5)
    out = tmp_path / "mj"
    proc = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "train", str(run), "--engine", "mjlab",
                           "--iterations", "2", "--num-envs", "4", "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "no GPU: training on the CPU" in proc.stderr
    assert "iteration 2/2" in proc.stderr and "steps/s" in proc.stderr
    onnx = out / "policy.onnx"
    assert onnx.is_file() and (out / "mjlab_train.log").is_file() and any((out / "logs").rglob("model_*.pt"))
    # one command from the run directory to a deployable file, evaluated by the project's own evaluation
    ev = json.loads((out / "eval" / "eval.json").read_text())
    assert "evaluated on flat ground" in proc.stdout and ev["frames"] >= 40 and ev["policy_steps_tracked"] >= 1
    summary = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--policy", str(onnx), "--lockstep",
                        "--duration", "4", "--schedule", "stand@0,run@2", "--no-status", "--summary-json", str(summary)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    s = json.loads(summary.read_text())
    assert s["policy_rate_hz_in_run"] == pytest.approx(50.0, rel=0.02), r.stderr
    assert s["final_mode"] == "RUN" or (r.returncode != 0 and s["exit_reason"]), r.stderr


def test_without_the_mjlab_venv_the_message_says_how_to_build_it(tmp_path, monkeypatch):
    monkeypatch.setenv("GVHC_MJLAB_PYTHON", str(tmp_path / "none" / "python"))
    run = tmp_path / "run"
    run.mkdir()
    proc = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "train", str(run), "--engine", "mjlab"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode != 0 and "make setup-mjlab" in proc.stderr and "Traceback" not in proc.stderr
