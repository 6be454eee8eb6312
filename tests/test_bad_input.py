"""Bad input: one line on stderr that names the culprit, exit status 2, no traceback."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import yaml

from tests.conftest import POLICY_YAML, ROOT
from tests.onnx_helpers import constant_policy


def _gvhc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gvhc_runtime.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


def _assert_one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    for n in needles:
        assert n in err, err


def test_wrong_length_robot_config(tmp_path):
    data = yaml.safe_load((ROOT / "configs" / "robots" / "g1_29dof.yaml").read_text())
    data["gains"]["stand"]["kp"] = data["gains"]["stand"]["kp"][:-1]
    bad = tmp_path / "short.yaml"
    bad.write_text(yaml.safe_dump(data))
    proc = _gvhc("run", "--robot", str(bad), "--duration", "0.1", "--lockstep")
    _assert_one_line_error(proc, str(bad), "gains.stand.kp", "expected 29")


def test_unknown_key_in_robot_config(tmp_path):
    data = yaml.safe_load((ROOT / "configs" / "robots" / "g1_29dof.yaml").read_text())
    data["damping_kdd"] = [1.0]
    bad = tmp_path / "typo.yaml"
    bad.write_text(yaml.safe_dump(data))
    _assert_one_line_error(_gvhc("run", "--robot", str(bad), "--duration", "0.1", "--lockstep"),
                           str(bad), "damping_kdd", "unknown key")


def test_onnx_input_size_disagrees_with_config(tmp_path):
    # a real ONNX whose input takes 40 values, where the config's terms make 47
    path, cfg_path = constant_policy(tmp_path, np.zeros(12), n_obs=40)
    proc = _gvhc("run", "--policy", str(path), "--policy-config", str(cfg_path), "--duration", "0.1", "--lockstep")
    _assert_one_line_error(proc, str(path), "'obs'", "40", "47")


def test_unknown_joint_name_in_policy_config(tmp_path, g1_onnx):
    cfg = yaml.safe_load(POLICY_YAML.read_text())
    cfg["joint_names"][3] = "left_knee"
    cfg_path = tmp_path / "c.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    proc = _gvhc("run", "--policy", str(g1_onnx), "--policy-config", str(cfg_path), "--duration", "0.1", "--lockstep")
    _assert_one_line_error(proc, "'left_knee'", str(cfg_path))


def test_bad_command_and_schedule():
    _assert_one_line_error(_gvhc("run", "--command", "vz=1", "--duration", "0.1"), "vz=1")
    _assert_one_line_error(_gvhc("run", "--schedule", "jump@1", "--duration", "0.1"), "jump")


def test_missing_policy_file():
    _assert_one_line_error(_gvhc("run", "--policy", "nope.onnx", "--duration", "0.1"), "nope.onnx")


def test_yaml_syntax_error_is_one_line_with_its_position(tmp_path):
    bad = tmp_path / "broken.yaml"
    bad.write_text("name: g1\njoints: [1, 2\ngains: {}\n")
    _assert_one_line_error(_gvhc("run", "--robot", str(bad), "--duration", "0.1"), str(bad), "not valid YAML", "line")
