"""Bad input: one line on stderr that names the culprit, exit status 2, no traceback."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import yaml

from tests.conftest import POLICY_YAML, ROOT
from tests.onnx_helpers import constant_policy


def _gvhc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gvhc.app.cli", *args], capture_output=True, text=True,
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


def _one_line_error(p, *needles: str) -> None:
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = p.stderr.strip().splitlines()
    errors = [ln for ln in lines if ln.startswith("gvhc: error:")]
    # one error line (a progress line may precede it), no traceback, no dependency's own report
    assert "Traceback" not in p.stderr and len(errors) == 1 and len(lines) <= 2, p.stderr
    for n in needles:
        assert n in errors[0], errors[0]


def test_truncated_garbage_npz_and_an_unreadable_video_are_one_line_errors(tmp_path):
    inputs = tmp_path / "in"
    inputs.mkdir()
    T, H, W = 2, 8, 8
    np.savez(inputs / "geometry.npz", points=np.zeros((T, H, W, 3), np.float32), valid=np.ones((T, H, W), bool))
    np.savez(inputs / "masks.npz", masks=np.zeros((T, H, W), bool))
    np.savez(inputs / "intrinsics.npz", K=np.eye(3))
    (inputs / "video.mp4").write_bytes(b"\x00not a video\x01" * 100)
    full = (inputs / "geometry.npz").read_bytes()
    (inputs / "geometry.npz").write_bytes(full[: len(full) // 2])  # a copy cut off half way
    _one_line_error(_gvhc("reconstruct", str(tmp_path / "run"), "--inputs", str(inputs), "--no-videos"),
                    "geometry.npz", "not a readable .npz")
    (inputs / "geometry.npz").write_bytes(b"garbage" * 50)
    _one_line_error(_gvhc("reconstruct", str(tmp_path / "run"), "--inputs", str(inputs), "--no-videos"),
                    "geometry.npz", "not a readable .npz")
    (inputs / "geometry.npz").write_bytes(full)
    _one_line_error(_gvhc("reconstruct", str(tmp_path / "run"), "--inputs", str(inputs), "--no-videos"),
                    "video.mp4", "cannot decode the video")


def test_logs_that_are_empty_or_hold_no_tick_say_so(tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    _one_line_error(_gvhc("log", "info", str(empty)), "empty (0 bytes)")
    from gvhc.runtime.log_writer import McapLogWriter

    log = tmp_path / "none.mcap"
    w = McapLogWriter(log, n_motor=29, n_obs=0, n_action=0, metadata={})
    w.close({"ticks": 0})
    p = _gvhc("log", "info", str(log))
    assert p.returncode == 0 and "no ticks: the run ended before its first tick" in p.stdout, p.stdout


def test_a_schedule_item_the_machine_would_ignore_is_an_error():
    _one_line_error(_gvhc("run", "--lockstep", "--policy", str(ROOT / "policies" / "unitree_rl_gym_g1.onnx"),
                          "--schedule", "run@0,stand@2", "--duration", "3"),
                    "--schedule run@0", "not reachable from PASSIVE")
    _one_line_error(_gvhc("run", "--lockstep", "--schedule", "estop@1", "--duration", "2"), "estop@1")


def test_eval_names_a_missing_ground_truth_file_before_any_work(tmp_path):
    """A ground-truth folder without synth.json used to cost minutes of evaluation, then a raw FileNotFoundError."""
    from gvhc.offline.eval_reconstruction import GT_FILES, RUN_FILES

    gt, run = tmp_path / "gt", tmp_path / "run"
    gt.mkdir()
    run.mkdir()
    for name in GT_FILES:
        if name != "synth.json":
            (gt / name).write_bytes(b"")
    for name in RUN_FILES:
        (run / name).write_bytes(b"")
    proc = _gvhc("eval", "reconstruction", str(run), "--gt", str(gt), "--json", str(tmp_path / "e.json"))
    _assert_one_line_error(proc, str(gt / "synth.json"), "missing", "gvhc synth folder")


def test_synth_refuses_a_size_its_video_cannot_keep(tmp_path):
    _assert_one_line_error(_gvhc("synth", "--out", str(tmp_path / "b"), "--width", "161", "--height", "90"),
                           "--width 161", "even")
