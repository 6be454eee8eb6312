"""gvhc replay: the logged policy gives the logged actions again, MuJoCo driven open-loop by the logged
commands retraces the logged joints, states play out at scaled speed; a robot's log replays with no DDS
at all, and a run killed with SIGKILL replays up to its last complete chunk."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest

from gvhc.runtime.log_reader import read_log
from gvhc.replay.frames import Frame
from gvhc.replay.policy_check import check_policy
from gvhc.replay.run_meta import run_meta
from gvhc.replay.sim_check import check_sim
from gvhc.replay.state_play import play_states
from tests.conftest import ROOT
from tests.replay_helpers import POLICY, as_robot_log, gvhc, killed_run_log, read, run_log

# STAND, RUN, back to STAND, RUN again: the policy is engaged twice (its recurrent state reset twice)
SCHEDULE = "stand@0,run@0.8,stand@1.6,run@2.1"


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run_log(tmp_path_factory.mktemp("replay") / "sim.mcap", duration=3.0, schedule=SCHEDULE)


def test_policy_replay_gives_the_logged_actions(sim_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "policy.json"
    proc = gvhc("replay", sim_log, "--mode", "policy", "--json", out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "IDENTICAL" in proc.stdout and "the same file as in the run" in proc.stdout
    res = json.loads(out.read_text())
    log = read_log(sim_log)
    assert res["identical"] and res["max_abs_diff"] == 0.0
    assert res["steps"] == len(log.policy["tick"]) >= 60
    assert res["recurrent_from_log"] and res["recurrent_max_abs_diff"] == 0.0
    assert log.policy["recurrent"].shape == (res["steps"], 128)  # h and c of the LSTM, 64 each
    assert res["sha256_logged"] == res["sha256_now"]


def test_policy_replay_without_logged_state_resets_at_each_engagement(sim_log: Path) -> None:
    """A log without the recurrent state (older runs): steps in order, state reset where RUN began."""
    log = read_log(sim_log)
    del log.policy["recurrent"]
    res = check_policy(log, run_meta(log, sim_log))
    assert not res.recurrent_from_log
    assert res.segments == 2
    assert res.identical and res.max_abs_diff == 0.0


def test_policy_replay_reports_the_first_difference(sim_log: Path) -> None:
    log = read_log(sim_log)
    meta = run_meta(log, sim_log)
    log.policy["action"][17, 3] += 2.5e-4
    log.policy["action"][40, 0] += 1.0
    log.policy["action"][5, 7] += 1e-8  # below the tolerance: equal
    res = check_policy(log, meta)
    assert not res.identical and res.steps_over_tol == 2
    f = res.first
    assert f is not None and (f.step, f.action_index, f.joint) == (17, 3, "left_knee_joint")
    assert f.tick == int(log.policy["tick"][17]) and f.abs_diff == pytest.approx(2.5e-4, rel=1e-3)
    assert res.max_abs_diff == pytest.approx(1.0, rel=1e-6)
    assert "DIFFERS: first at step 17" in res.format()


def test_policy_replay_catches_a_changed_policy_file(sim_log: Path, tmp_path: Path) -> None:
    """The version-drift check: the same log through a policy whose output bias moved by 1e-3."""
    model = onnx.load(str(POLICY))
    biases = [i for i in model.graph.initializer if len(i.dims) == 1 and i.dims[0] == 12]
    assert biases, "the walking policy's output layer bias (12 values) was not found"
    arr = onnx.numpy_helper.to_array(biases[-1]).copy() + np.float32(1e-3)
    biases[-1].CopyFrom(onnx.numpy_helper.from_array(arr, biases[-1].name))
    drifted = tmp_path / "drifted.onnx"
    onnx.save(model, str(drifted))
    proc = gvhc("replay", sim_log, "--mode", "policy", "--policy", drifted)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "NOT the file of the run" in proc.stdout
    assert "DIFFERS: first at step 0" in proc.stdout


def test_sim_replay_of_a_simulator_log_retraces_it(sim_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "sim.json"
    proc = gvhc("replay", sim_log, "--mode", "sim", "--json", out)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(out.read_text())
    assert res["ticks"] == 1500 and res["start_from"] == "ground truth"
    assert res["max_rad"] < 1e-9 and res["base_pos_max_m"] < 1e-9  # same model, same commands: same physics
    assert res["diverged_at_s"] is None
    assert len(res["joints"]) == 29 and {j["joint"] for j in res["joints"]} >= {"left_knee_joint", "waist_yaw_joint"}
    assert "sim replay: 1500 ticks" in proc.stdout


def test_sim_replay_shows_where_a_different_plant_departs(sim_log: Path) -> None:
    """The same commands into a different plant (implicit PD instead of the run's explicit PD) part from
    the log: the error is reported per joint and over time (what a robot's log shows as the gap)."""
    log = read_log(sim_log)
    meta = run_meta(log, sim_log)
    other = dataclasses.replace(meta, options={**meta.options, "pd_model": "implicit"})
    res = check_sim(log, other)
    assert res.pd_model == "implicit" and res.max_rad > 1e-3
    worst = max(res.joints, key=lambda j: j.max_rad)
    assert worst.max_rad == pytest.approx(res.max_rad) and 0 <= worst.t_max_s <= res.duration_s
    assert res.abs_err_rad.shape == (res.ticks, 29)
    assert res.abs_err_rad[0].max() == 0.0  # the same start state
    d = res.to_dict()
    assert len(d["error_over_time"]["t_s"]) == len(d["error_over_time"]["abs_err_rad"]) >= 25


def test_a_robot_log_replays_without_dds(sim_log: Path, tmp_path: Path) -> None:
    """A log as a G1 over DDS writes it (no ground truth) replays in every mode in a process where the
    robot transports cannot even be imported."""
    robot_log = as_robot_log(read_log(sim_log), tmp_path / "robot.mcap")
    blocked = ["cyclonedds", "zenoh", "can", "gvhc.bridges.transport", "gvhc.bridges.g1_bridge", "gvhc.bridges.unitree_hg"]
    script = (
        "import sys\n"
        f"for m in {blocked!r}: sys.modules[m] = None  # importing any of them now fails\n"
        "from gvhc.app.cli import main\n"
        f"log = {str(robot_log)!r}\n"
        "codes = [main(['replay', log, '--mode', m, '--speed', '50']) for m in ('policy', 'sim', 'state')]\n"
        "print('codes', codes)\n"
    )
    import subprocess

    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert proc.returncode == 0, proc.stderr
    assert "codes [0, 0, 0]" in proc.stdout, proc.stdout + proc.stderr
    assert "IDENTICAL" in proc.stdout
    assert "IMU + feet on the floor" in proc.stdout  # no ground truth: the start pose from the IMU
    log = read_log(robot_log)
    assert len(log.ground_truth["tick"]) == 0
    res = check_sim(log, run_meta(log, robot_log))
    assert res.base_pos_max_m is None and res.max_rad < 1e-6


def test_sigkilled_run_replays_up_to_its_last_complete_chunk(tmp_path: Path) -> None:
    path = killed_run_log(tmp_path / "killed.mcap")
    log = read(path)
    assert log.truncated and log.summary is None
    n = len(log.state["tick"])
    assert n >= 250 and len(log.policy["tick"]) > 10
    for mode in ("policy", "sim"):
        proc = gvhc("replay", path, "--mode", mode, "--json", tmp_path / f"{mode}.json")
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert "ends before its footer" in proc.stderr and f"{n} ticks" in proc.stderr
    assert json.loads((tmp_path / "policy.json").read_text())["identical"]
    sim = json.loads((tmp_path / "sim.json").read_text())
    assert sim["ticks"] == n and sim["max_rad"] < 1e-9


class _Recorder:
    def __init__(self, clock: list[float]) -> None:
        self.clock = clock
        self.frames: list[tuple[float, Frame]] = []
        self.events: list[tuple[float, dict, int]] = []

    def on_frame(self, f: Frame) -> None:
        self.frames.append((self.clock[0], f))

    def on_event(self, ev: dict) -> None:
        self.events.append((self.clock[0], ev, len(self.frames)))


def test_state_replay_plays_at_scaled_speed_into_a_consumer(sim_log: Path) -> None:
    """On a simulated clock: at x4 and 50 frames/s, 3 s of log take 0.75 s, each frame is the tick due
    at that moment, every event arrives once, in order, before the first frame past its time."""
    log = read_log(sim_log)
    now = [100.0]

    def sleep(s: float) -> None:
        now[0] += s

    rec = _Recorder(now)
    stats = play_states(log, rec, speed=4.0, rate_hz=50.0, clock=lambda: now[0], sleep=sleep)
    assert stats.wall_s == pytest.approx(log.state["t"][-1] / 4.0, abs=0.03)
    assert 36 <= stats.frames <= 40  # 0.75 s at 50 frames/s, plus the first
    ticks = [f.tick for _, f in rec.frames]
    assert ticks == sorted(ticks) and ticks[0] == log.state["tick"][0] and ticks[-1] == log.state["tick"][-1]
    for wall, f in rec.frames:
        assert abs((f.t - log.state["t"][0]) - (wall - 100.0) * 4.0) <= 4.0 * 0.02 + 0.002
    assert [e for _, e, _ in rec.events] == sorted(log.events, key=lambda e: e["t"])
    for _, ev, frames_before in rec.events:
        assert all(f.t >= ev["t"] for _, f in rec.frames[frames_before:])
    policy_frames = [f for _, f in rec.frames if f.obs is not None]
    assert all(f.action is not None and f.mode == 3 for f in policy_frames)


def test_state_replay_cli_at_speed(sim_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "state.json"
    proc = gvhc("replay", sim_log, "--mode", "state", "--speed", "20", "--json", out)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(out.read_text())
    assert res["log_s"] == pytest.approx(2.998, abs=0.003) and res["frames"] > 3
    assert 'mode {"from": "PASSIVE", "to": "STAND"' in proc.stderr  # events on the status line
    bad = gvhc("replay", sim_log, "--mode", "state", "--speed", "0")
    assert bad.returncode == 2 and "--speed 0.0: expected a number > 0" in bad.stderr


def test_bad_inputs_are_one_line_errors(sim_log: Path, tmp_path: Path) -> None:
    notes = tmp_path / "notes.mcap"
    notes.write_text("not a log")
    proc = gvhc("replay", notes, "--mode", "policy")
    assert proc.returncode == 2 and "notes.mcap is not an MCAP file" in proc.stderr
    proc = gvhc("replay", sim_log, "--mode", "policy", "--policy", tmp_path / "none.onnx")
    assert proc.returncode == 2 and "none.onnx: file not found" in proc.stderr
    no_policy = run_log(tmp_path / "stand.mcap", duration=0.2, schedule="stand@0", policy=False)
    proc = gvhc("replay", no_policy, "--mode", "policy")
    assert proc.returncode == 2 and "names no policy file" in proc.stderr


def test_the_log_keeps_the_recurrent_state_exactly(tmp_path: Path) -> None:
    """The /policy field the policy replay feeds from: written bit for bit, only on policy ticks."""
    from gvhc.runtime.errors import LogFormatError
    from gvhc.runtime.log_writer import McapLogWriter
    from gvhc.runtime.records import JointCommand, RobotState

    rng = np.random.default_rng(1)
    sent = []
    with McapLogWriter(tmp_path / "rec.mcap", n_motor=3, n_obs=4, n_action=2, n_recurrent=5) as w:
        kw = dict(lateness_s=0.0, compute_s=0.0, overrun=False, safety_level=0)
        for k in range(40):
            st, cmd = RobotState.zeros(3), JointCommand.zero_torque(3)
            st.t, st.tick = k * 0.002, k
            if k % 4 == 0:
                rec = rng.standard_normal(5) * 10.0 ** rng.integers(-30, 30, 5)
                sent.append(rec)
                w.append(st, cmd, 3, obs=rng.standard_normal(4), action=rng.standard_normal(2), recurrent=rec, **kw)
            else:
                w.append(st, cmd, 3, **kw)
        with pytest.raises(LogFormatError, match="recurrent is logged with obs and action"):
            w.append(st, cmd, 3, recurrent=np.zeros(5), **kw)
        with pytest.raises(LogFormatError, match=r"recurrent has shape \(4,\)"):
            w.append(st, cmd, 3, obs=np.zeros(4), action=np.zeros(2), recurrent=np.zeros(4), **kw)
    log = read_log(tmp_path / "rec.mcap")
    assert np.array_equal(log.policy["tick"], np.arange(0, 40, 4))
    assert np.array_equal(log.policy["recurrent"].view(np.uint64), np.array(sent).view(np.uint64))
