"""The virtual G1 as careful firmware, across real processes: ``gvhc sim-server`` in its own process, and
this test process as a second DDS participant that commands it (correct CRC and mode_machine, so only the
virtual G1's own checks can refuse a command), or a ``gvhc run`` that ends.

Timing: the server runs under SCHED_FIFO, this process does not. Where a stall of this process let the
server's 0.1 s command timeout fire (measured in its status), the assertions that need the command to
stay in force become a warning with the figures; the counts and names are asserted either way.
"""

from __future__ import annotations

import math
import signal
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from gvhc.bridges.sim_messages import TOPIC_GROUND_TRUTH, GroundTruth_, ground_truth_from_cdr
from gvhc.bridges.transport import DdsTransport
from gvhc.bridges.unitree_hg import TOPIC_LOWCMD, TOPIC_LOWSTATE, LowCmd_, LowState_, LowStateCodec, lowcmd_crc, \
    make_lowcmd  # fmt: skip
from gvhc.runtime.records import JointCommand
from gvhc.robot.config import RobotConfig, load_robot_config
from tests.wire_helpers import domain_for, gvhc, read_status, start_server, stop

MM = 5  # the G1 29-DoF's mode_machine (robot config)
ARMS = slice(15, 29)
KNEE = 3  # left knee


@pytest.fixture(scope="module")
def robot() -> RobotConfig:
    return load_robot_config("g1_29dof")


def stand(robot: RobotConfig) -> JointCommand:
    kp, kd = robot.gain_arrays("stand")
    return JointCommand.from_packed(np.stack([robot.q_default, np.zeros(robot.n), np.zeros(robot.n), kp, kd]))


def damping(robot: RobotConfig) -> JointCommand:
    return JointCommand.damping(robot.q_default, np.asarray(robot.damping_kd))


class Feed:
    """A DDS participant of this process: publishes LowCmd_ messages, and samples the virtual G1's states
    and ground truth after each."""

    def __init__(self, domain: int, n: int) -> None:
        self.tr = DdsTransport(domain)
        self._pub = self.tr.publisher(TOPIC_LOWCMD, LowCmd_)
        self.identity = f"dds:{self._pub.__self__.guid}"  # what the virtual G1 must call this writer
        self._states = self.tr.subscribe_latest_bytes(TOPIC_LOWSTATE, LowState_)
        self._gt = self.tr.subscribe_latest_bytes(TOPIC_GROUND_TRUTH, GroundTruth_)
        self._codec = LowStateCodec(n)
        self._state = self._codec.new_state()
        self.q: list[np.ndarray] = []
        self.acc: list[np.ndarray] = []
        self.z: list[float] = []
        self.total = 0  # messages sent

    def send(self, msgs: list[LowCmd_], seconds: float, period_s: float = 0.004) -> int:
        """Cycle through msgs, one every period_s, for seconds; returns how many were sent."""
        sent, end = 0, time.monotonic() + seconds
        while time.monotonic() < end:
            self._pub(msgs[sent % len(msgs)])
            sent += 1
            self.total += 1
            time.sleep(period_s)
            self.sample()
        return sent

    def sample(self) -> None:
        data = self._states.take()
        if data is not None:
            self._codec.decode_into(data, self._state, 0.0)
            self.q.append(self._state.q.copy())
            self.acc.append(self._state.acc.copy())
        gt = self._gt.take()
        if gt is not None:
            self.z.append(float(ground_truth_from_cdr(gt)[1].pos_w[2]))

    def mark(self) -> tuple[int, int]:
        return len(self.q), len(self.z)

    def close(self) -> None:
        self.tr.close()


def burst(msg: LowCmd_, k: int = 10) -> list[LowCmd_]:
    return [msg] * k


def bad_variants(robot: RobotConfig) -> list[tuple[str, LowCmd_]]:
    """(the reason the virtual G1 must give, a command that fails only for that reason). Each targets the
    arms 0.4 rad away from the standing pose, so a refused command that was applied anyway would show in
    the joints (and a NaN one in everything)."""
    moved = stand(robot)
    moved.q[ARMS] += 0.4

    def with_value(field: str, value: float) -> LowCmd_:
        c = moved.copy()
        getattr(c, field)[KNEE] = value
        return make_lowcmd(c, mode_machine=MM)

    motor_mode = make_lowcmd(moved, mode_machine=MM)
    motor_mode.motor_cmd[KNEE].mode = 2  # not 0 (off) or 1 (on); the CRC made to match again
    motor_mode.crc = lowcmd_crc(motor_mode)
    nan, inf = float("nan"), float("inf")
    return [
        ("kp_range", with_value("kp", 1e6)), ("kp_range", with_value("kp", -100.0)),
        ("kp_nonfinite", with_value("kp", nan)), ("kp_nonfinite", with_value("kp", inf)),
        ("tau_range", with_value("tau", 1e4)), ("tau_nonfinite", with_value("tau", nan)),
        ("q_nonfinite", with_value("q", nan)), ("q_nonfinite", with_value("q", inf)),
        ("q_range", with_value("q", float(robot.q_upper[KNEE]) + 1.0)),
        ("dq_range", with_value("dq", 1e3)), ("dq_nonfinite", with_value("dq", nan)),
        ("kd_range", with_value("kd", -1.0)), ("kd_nonfinite", with_value("kd", nan)),
        ("mode_pr_ab", make_lowcmd(moved, mode_machine=MM, mode_pr=1)),
        ("motor_mode", motor_mode),
    ]


def wait_for(status: Path, pred: Callable[[dict], bool], feed: Feed, msgs: list[LowCmd_],
             timeout_s: float = 10.0) -> dict:
    """Keep sending msgs until the server's status satisfies pred."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        feed.send(msgs, 0.1)
        st = read_status(status)
        if pred(st):
            return st
    raise AssertionError(f"the virtual G1 never got there: {read_status(status)}")


def stalled_between(before: dict, after: dict) -> str | None:
    """A report when the server's command timeout fired between two statuses (this process stalled)."""
    if after["timeouts"] == before["timeouts"]:
        return None
    return (f"the virtual G1's command timeout fired {after['timeouts'] - before['timeouts']} time(s) "
            f"(this process stalled; server stalls {after['stalls']}): {after['events'][-4:]}")


def test_bad_fields_are_refused_whole_counted_and_named(tmp_path, robot):
    dom = domain_for("firmware-fields")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status, "--gantry", "hold")
    feed = Feed(dom, robot.n)
    good = burst(make_lowcmd(stand(robot), mode_machine=MM))
    variants = bad_variants(robot)
    try:
        wait_for(status, lambda s: s["commands_applied"] >= 150, feed, good)  # stiff in its standing pose
        before = read_status(status)
        q_from = feed.mark()[0]
        bad_sent = 0
        for _, msg in variants:  # 40 ms of a bad command between 40 ms of good ones
            feed.send(good, 0.04)
            bad_sent += feed.send(burst(msg), 0.04)
        feed.send(good, 0.1)
        time.sleep(0.05)
        after = read_status(status)
    finally:
        out, err = stop(server)
        feed.close()
    refused = after["refused"]
    for reason, _ in variants:
        assert refused.get(reason, 0) > before["refused"].get(reason, 0), (reason, refused)
    me = after["writers"][feed.identity]
    assert after["commander"] == feed.identity and me["refused"] == after["commands_refused"] >= len(variants)
    assert me["applied"] == after["commands_applied"] <= feed.total - bad_sent  # no bad one was applied
    assert after["last_refusal"]["writer"] == feed.identity
    assert after["last_refusal"]["reason"] == "motor_mode" and after["last_refusal"]["motor"] == "left_knee_joint"
    q = np.array(feed.q[q_from:])
    assert len(q) > 100 and np.isfinite(q).all()
    report = stalled_between(before, after)
    if report:
        warnings.warn(report)
    else:  # the arms never went towards the refused commands' targets (0.4 rad away)
        drift = np.abs(q - q[0]).max(axis=0)
        assert drift.max() < 0.03, {robot.joint_names[i]: round(float(drift[i]), 3) for i in np.argsort(drift)[-3:]}
    assert after["hanging"] and after["gantry"] == "hold"
    # stderr: the first of each reason named at once, then counts, not one line per packet
    lines = [ln for ln in err.splitlines() if "refused a command" in ln]
    assert {r for r, _ in variants} <= {ln.split(": ")[-1].split(" (")[0] for ln in lines}, lines
    assert len(lines) == len({r for r, _ in variants}) and len(err.splitlines()) < 40, err
    assert feed.identity in lines[0] and "left_knee_joint = 1000000.0" in lines[0]


def test_a_second_writer_is_named_and_ignored_until_the_first_times_out(tmp_path, robot):
    dom = domain_for("firmware-writers")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status, "--gantry", "hold")
    first, second = Feed(dom, robot.n), Feed(dom, robot.n)  # two participants: two writers
    moved = stand(robot)
    moved.q[ARMS] += 0.4
    standing, elsewhere = make_lowcmd(stand(robot), mode_machine=MM), make_lowcmd(moved, mode_machine=MM)
    try:
        wait_for(status, lambda s: s["commands_applied"] >= 150, first, [standing])
        before = read_status(status)
        q_from = first.mark()[0]
        end = time.monotonic() + 1.0
        while time.monotonic() < end:  # both stream, interleaved
            first.send([standing], 0.02)
            second.send([elsewhere], 0.02)
        during = read_status(status)
        q_during = np.array(first.q[q_from:])
        # the first writer stops: after the command timeout the robot is limp, then the second takes over
        after = wait_for(status, lambda s: s["commander"] == second.identity and s["commands_applied"] > 100
                         + during["commands_applied"], second, [elsewhere])
        second.send([elsewhere], 0.6)
        q_after = np.array(second.q[-20:])
    finally:
        out, err = stop(server)
        first.close()
        second.close()
    assert first.identity != second.identity
    assert {first.identity, second.identity} <= set(after["writers"]) and first.identity in err
    events = [(e["event"], e.get("writer")) for e in after["events"]]
    assert ("commander", first.identity) in events and ("commander", second.identity) in events
    assert ("commander timed out", first.identity) in events
    report = stalled_between(before, during)
    if report:  # the first writer timed out while both streamed: the second may have commanded meanwhile
        warnings.warn(report)
        return
    assert during["commander"] == first.identity
    other = during["writers"][second.identity]
    assert other["applied"] == 0 and other["ignored"] == other["samples"] > 50
    assert during["other_writer_samples"] >= other["ignored"]
    assert f"another writer on rt/lowcmd: {second.identity}" in err
    drift = np.abs(q_during - q_during[0]).max()
    assert drift < 0.03, drift  # the second writer's arm targets, 0.4 rad away, were never applied
    np.testing.assert_allclose(q_after[:, ARMS].mean(axis=0), moved.q[ARMS], atol=0.1)  # now they are


def test_gantry_lowers_only_into_a_standing_command_and_the_imu_reads_gravity(tmp_path, robot):
    dom = domain_for("firmware-gantry")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status, "--gantry", "release-after", "0.5")
    feed = Feed(dom, robot.n)
    limp, standing = [make_lowcmd(damping(robot), mode_machine=MM)], [make_lowcmd(stand(robot), mode_machine=MM)]
    try:
        wait_for(status, lambda s: s["commands_applied"] >= 50, feed, limp)
        feed.send(limp, 0.8)
        damped = read_status(status)
        feed.send(standing, 0.2)  # the release is now due 0.5 s later ...
        feed.send(limp, 1.0)  # ... but the command in force is limp when it comes
        waited = read_status(status)
        hanging_samples = feed.mark()
        released = wait_for(status, lambda s: not s["hanging"], feed, standing)
        feed.send(standing, 1.5)
        free_from = len(feed.acc) - 150
        end = read_status(status)
    finally:
        stop(server)
        feed.close()
    assert damped["hanging"] and damped["gantry_release_at_t"] is None  # damping is no standing command
    assert waited["hanging"] and waited["gantry_release_at_t"] is not None
    if waited["t"] < waited["gantry_release_at_t"] or stalled_between(damped, waited):
        warnings.warn(f"the server's clock had not reached the release time while limp: {waited['t']} s, "
                      f"due {waited['gantry_release_at_t']} s ({stalled_between(damped, waited)})")
    else:  # due, yet not lowered into a limp robot: it waited for the standing command
        assert released["gantry_released_t"] > waited["t"]
    assert released["gantry_released_t"] >= released["gantry_release_at_t"]
    assert ("lowered from the gantry" in [e["event"] for e in end["events"]])
    # held: the specific force of a robot at rest, +g up in the IMU's frame (MuJoCo alone read 0 here)
    held = np.array(feed.acc[20:hanging_samples[0]])
    assert len(held) > 100
    np.testing.assert_allclose(np.linalg.norm(held, axis=1), 9.81, atol=0.01)
    assert (held[:, 2] > 9.7).all()
    z_held = np.array(feed.z[10:hanging_samples[1]])
    assert len(z_held) > 100 and np.ptp(z_held) < 1e-9  # held still
    report = stalled_between(released, end)
    if report:  # limp for a moment on the floor: it may have sagged or fallen
        warnings.warn(report)
        return
    # lowered, standing on the floor: MuJoCo's accelerometer, gravity's reaction on average; not fallen
    free = np.array(feed.acc[free_from:])
    assert abs(float(np.linalg.norm(free.mean(axis=0))) - 9.81) < 0.3, free.mean(axis=0)
    assert min(feed.z[-100:]) > 0.7


def test_gantry_hold_keeps_it_hanging(tmp_path, robot):
    dom = domain_for("firmware-hold")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status, "--gantry", "hold")
    feed = Feed(dom, robot.n)
    try:
        wait_for(status, lambda s: s["commands_applied"] >= 50, feed, [make_lowcmd(stand(robot), mode_machine=MM)])
        feed.send([make_lowcmd(stand(robot), mode_machine=MM)], 3.0)  # past the default 2.5 s
        st = read_status(status)
    finally:
        stop(server)
        feed.close()
    assert st["hanging"] and st["gantry"] == "hold" and st["gantry_release_at_t"] is None
    assert st["t"] > 3.0 and not any(e["event"] == "lowered from the gantry" for e in st["events"])


def test_a_runtime_ended_with_sigint_leaves_the_server_serving_limp(tmp_path):
    dom = domain_for("firmware-sigint")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status)  # the robot's 0.1 s command timeout
    try:
        run = gvhc("run", "--bridge", "dds", "--domain", str(dom), "--arm", "--duration", "30", "--schedule", "stand@0")
        deadline = time.time() + 30
        while read_status(status)["commands_applied"] < 300 and time.time() < deadline and run.poll() is None:
            time.sleep(0.05)
        armed = read_status(status)
        ended_early = run.poll() is not None  # its watchdog damped and it exited on its own: reported below
        if not ended_early:
            run.send_signal(signal.SIGINT)  # Ctrl-C: the runtime damps, closes, and its writer is deleted
        _, run_err = run.communicate(timeout=30)
        deadline = time.time() + 5  # the sample without data comes at once, the timeout 0.1 s after the last command
        while not (read_status(status)["invalid_samples"] >= 1 and read_status(status)["zero_torque"]) \
                and time.time() < deadline:  # fmt: skip
            time.sleep(0.05)
        a = read_status(status)
        time.sleep(0.3)
        b = read_status(status)
        alive = server.poll() is None
    finally:
        stop(server)
    if ended_early:
        warnings.warn(f"the runtime ended before the SIGINT (exit {run.returncode}): {run_err[-600:]}")
    else:
        assert armed["commands_applied"] >= 300 and run.returncode == 0, (armed, run_err[-2000:])
    assert alive and b["ticks"] > a["ticks"] + 50  # still serving states
    assert a["invalid_samples"] >= 1  # the deleted writer's sample without data, skipped and counted
    assert a["zero_torque"] and a["commander"] is None
    assert a["zero_torque_since_t"] - a["last_command_t"] <= 0.1 + 0.0041  # limp on its timeout, to two ticks
    assert math.isfinite(a["t"]) and a["dropped_bad_crc"] == 0 and not a["refused"]
