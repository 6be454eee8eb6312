"""Fault injection in simulation: every fault ends in damping, fast, with the reason in the log."""

from __future__ import annotations


import numpy as np

from gvhc.bridges.faults import FaultyBridge, Push, StateDropout
from gvhc.runtime.log_reader import read_log
from gvhc.runtime.records import Mode
from gvhc.deploy.wiring import RunOptions, build_run
from gvhc.runtime.spatial import tilt_angle
from tests.conftest import ROOT
from tests.onnx_helpers import constant_policy

POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"


class Recorder:
    """A TickLog keeping what was sent each tick (in memory), plus events."""

    def __init__(self) -> None:
        self.t, self.mode, self.q_cmd, self.kp, self.tau_motor, self.tilt = [], [], [], [], [], []
        self.events: list[tuple[float, str, dict]] = []

    def append(self, state, cmd, mode, **kw) -> None:
        self.t.append(state.t)
        self.mode.append(mode)
        self.q_cmd.append(cmd.q.copy())
        self.kp.append(cmd.kp.copy())
        self.tau_motor.append(cmd.kp * (cmd.q - state.q) + cmd.kd * (cmd.dq - state.dq) + cmd.tau)
        self.tilt.append(tilt_angle(state.quat_wxyz))

    def event(self, t, kind, data) -> None:
        self.events.append((t, kind, data))

    def codes(self) -> list[str]:
        return [d.get("code") for _, k, d in self.events if k == "safety"]


class _RunClock:
    """The clock of a run that is not built yet (the policy is wrapped inside the build)."""

    def __init__(self) -> None:
        self.clock = None

    def now(self) -> float:
        return self.clock.now()


class _ActWrapped:
    """The real policy with its act replaced by wrap(real_act, clock); every other member is its own."""

    def __init__(self, policy, wrap, clock) -> None:
        self._policy = policy
        self.act = wrap(policy.act, clock)

    def __getattr__(self, name):
        return getattr(self._policy, name)


class _Sent:
    """The bridge contract around the simulator, keeping what each write sent: (sim time, kp, kd)."""

    def __init__(self, inner, sent: list) -> None:
        self.inner, self.sent = inner, sent

    @property
    def clock(self):
        return self.inner.clock

    def read(self):
        return self.inner.read()

    def write(self, cmd) -> None:
        self.sent.append((self.inner.sim_time, cmd.kp.copy(), cmd.kd.copy()))
        self.inner.write(cmd)

    def ground_truth(self):
        return self.inner.ground_truth()

    def close(self) -> None:
        self.inner.close()


def _run_with_act(log, duration: float, wrap):
    """The walking policy, RUN from 2 s, its act replaced by wrap(real_act, clock); the log read back."""
    clock = _RunClock()
    run = build_run(RunOptions(policy=POLICY, command=(0.5, 0, 0), schedule="stand@0,run@2", log=log),
                    wrap_policy=lambda policy: _ActWrapped(policy, wrap, clock))
    clock.clock = run.bridge.clock
    try:
        run.runtime.run(duration)
    finally:
        run.close(run.runtime.summary())
    return read_log(log)


def test_policy_nan_at_5s_damps_within_one_tick(tmp_path):
    def wrap(real_act, clock):
        def act(obs):
            a = real_act(obs)
            return a * np.nan if clock.now() >= 5.0 - 1e-6 else a
        return act

    data = _run_with_act(tmp_path / "nan.mcap", 6.0, wrap)
    t = data.mode["t"]
    mode = data.mode["mode"]
    first_nan_tick = int(np.argmax(t >= 5.0 - 1e-6))  # a policy tick: the NaN comes out here
    assert mode[first_nan_tick - 1] == Mode.RUN
    assert np.any(data.command["kp"][first_nan_tick - 1] > 0.0)
    # the command sent on the very tick the NaN appeared is damping; the mode machine is in DAMP from the next
    assert np.all(data.command["kp"][first_nan_tick:] == 0.0), "damping on the tick the NaN appeared"
    assert data.mode["safety_level"][first_nan_tick] >= 2
    assert np.all(mode[first_nan_tick + 1 :] == Mode.DAMP)
    assert np.isfinite(data.command["q"]).all()
    events = [e for e in data.events if e["kind"] == "safety"]
    assert any(e["data"]["code"] == "nan_command" for e in events)
    mode_events = [e for e in data.events if e["kind"] == "mode"]
    assert mode_events[-1]["data"]["to"] == "DAMP" and "nan_command" in mode_events[-1]["data"]["reason"]


def test_knee_driven_to_3_rad_is_clamped_inside_limits_and_effort(tmp_path):
    action = np.zeros(12)
    action[3] = (3.0 - 0.3) / 0.25  # left knee target +3 rad (limit 2.88)
    path, cfg = constant_policy(tmp_path, action)
    rec = Recorder()
    run = build_run(RunOptions(policy=path, policy_config=cfg, schedule="stand@0,run@1"), log=rec)
    try:
        run.runtime.run(3.0)
    finally:
        run.close()
    robot = run.robot
    q_cmd = np.array(rec.q_cmd)
    tau = np.array(rec.tau_motor)
    assert np.all(q_cmd <= robot.q_upper + 1e-12) and np.all(q_cmd >= robot.q_lower - 1e-12)
    assert np.all(np.abs(tau) <= robot.effort_limit + 1e-9), "torque inside the effort limit every tick"
    # the 3 rad target is ramped (step limit) and held back by the motor's effort limit; it never gets
    # past the soft joint limit
    assert {"target_step", "torque_limit"} <= set(rec.codes())
    assert q_cmd[:, 3].max() <= robot.q_upper[3] - robot.safety.soft_limit_margin_rad + 1e-12
    # it never got beyond limits; it either stayed up or was damped
    st = run.runtime.stats
    z = st.base_z[: st.ticks]
    assert np.nanmin(z) > 0.5 or Mode.DAMP in rec.mode


def test_push_topples_robot_fall_detected_and_damped_within_20ms():
    rec = Recorder()
    push = Push(at_s=2.0, force_w=(900.0, 0.0, 0.0), duration_s=0.2)
    run = build_run(RunOptions(policy=POLICY, schedule="stand@0,run@1"), log=rec,
                    wrap_bridge=lambda parts: FaultyBridge(parts.bridge, pushes=[push]))
    try:
        run.runtime.run(4.0)
    finally:
        run.close()
    limit = run.robot.safety.max_tilt_rad
    tilt = np.array(rec.tilt)
    crossed = int(np.argmax(tilt > limit))
    assert tilt[crossed] > limit, "the push must topple the robot"
    damped = next(i for i in range(crossed, len(rec.mode)) if rec.mode[i] == Mode.DAMP)
    assert rec.t[damped] - rec.t[crossed] <= 0.020
    assert "tilt" in rec.codes()


def test_state_stops_damping_within_watchdog_and_clean_exit(tmp_path):
    log = tmp_path / "lost.mcap"
    wire = []

    def wrap(parts):
        return FaultyBridge(_Sent(parts.bridge, wire), dropouts=[StateDropout(start_s=2.0)])

    run = build_run(RunOptions(policy=POLICY, schedule="stand@0,run@1", log=log), wrap_bridge=wrap)
    sent = wire
    try:
        run.runtime.run(5.0)
        summary = run.runtime.summary()
    finally:
        run.close(run.runtime.summary())
    dt = run.runtime.tick_dt
    fired = 2.0 + (run.robot.safety.watchdog_ticks - 1) * dt  # the n-th tick without state damps
    after = [(t, kp, kd) for t, kp, kd in sent if t >= fired - 1e-9]
    assert after, "damping is sent after the watchdog fired"
    assert all(np.all(kp == 0.0) and np.any(kd > 0.0) for _, kp, kd in after)
    before = [(t, kp) for t, kp, _ in sent if 2.0 - 1e-9 <= t < fired - 1e-9]
    assert len(before) == run.robot.safety.watchdog_ticks - 1
    assert all(np.any(kp > 0) for _, kp in before), "within the timeout the last command is held"
    assert summary["exit_reason"].startswith("lost the robot: no state") and summary["ok"] is False
    data = read_log(log)
    assert not data.truncated and data.summary is not None
    assert any(e["data"].get("code") == "stale_state" for e in data.events if e["kind"] == "safety")


def test_estop_latches_until_reset_and_reset_lands_in_damp():
    run = build_run(RunOptions(policy=POLICY, schedule="stand@0"))
    rt = run.runtime
    try:
        rt.run(0.5)
        rt.safety.estop("operator pressed e-stop")
        state = run.bridge.read()
        rt.tick(state)
        assert rt.machine.mode == Mode.ESTOP
        for _ in range(5):
            assert not rt.machine.request(Mode.STAND, "operator") or rt.machine.mode == Mode.ESTOP
            cmd, level = rt.tick(run.bridge.read())
            assert rt.machine.mode == Mode.ESTOP and np.all(cmd.kp == 0.0) and level == 3
        assert rt.reset_estop()
        rt.tick(run.bridge.read())
        assert rt.machine.mode == Mode.DAMP
        assert rt.machine.request(Mode.STAND, "operator")
        rt.tick(run.bridge.read())
        assert rt.machine.mode == Mode.STAND
    finally:
        run.close()


def test_a_policy_that_raises_mid_run_damps_and_leaves_a_readable_log(tmp_path):
    def wrap(real_act, clock):
        def act(obs):
            if clock.now() >= 3.0 - 1e-6:
                raise RuntimeError("inference failed")
            return real_act(obs)
        return act

    data = _run_with_act(tmp_path / "raise.mcap", 4.0, wrap)  # every tick, the failing ones without a policy row
    assert not data.truncated and data.summary is not None
    assert data.mode["mode_name"][-1] == "DAMP"
    assert np.all(data.policy["t"] < 3.0 - 1e-6)
    assert any("inference failed" in e["data"].get("reason", "") for e in data.events if e["kind"] == "mode")


def test_a_safety_rule_that_raises_damps_and_the_loop_goes_on(tmp_path):
    """A model rule's library failing mid-run (here: from 1 s on) passes no command: the tick sends damping,
    the machine is forced to DAMP with the reason, and the loop keeps ticking to its end instead of dying."""
    from gvhc.bridges.mujoco_bridge import MujocoBridge
    from gvhc.robot.mujoco_model import SimOptions
    from gvhc.controllers.damping import DampingController, PassiveController
    from gvhc.controllers.modes import ModeMachine, ScheduledOperator, parse_schedule
    from gvhc.controllers.stand import StandController
    from gvhc.runtime.loop import Runtime
    from gvhc.robot.config import load_robot_config
    from gvhc.safety.layer import SafetyLayer

    class FailingRule:
        def check(self, state, cmd, mode):
            if state.t >= 1.0 - 1e-9:
                raise RuntimeError("distance query failed")
            return None

    robot = load_robot_config("g1_29dof")
    sim = MujocoBridge(robot, SimOptions())
    m = robot.safety.soft_limit_margin_rad
    damp = DampingController(np.array(robot.damping_kd), robot.q_lower + m, robot.q_upper - m)
    kp, kd = robot.gain_arrays("stand")
    machine = ModeMachine({Mode.PASSIVE: PassiveController(robot.n), Mode.DAMP: damp, Mode.ESTOP: damp,
                           Mode.STAND: StandController(robot.q_default, kp, kd, robot.stand, 0.002)})
    rec = Recorder()
    rt = Runtime(sim, machine, SafetyLayer(robot, [FailingRule()]), operators=[ScheduledOperator(parse_schedule("stand@0"))],
                 log=rec, fall_height_m=robot.safety.fall_height_m, fall_tilt_rad=robot.safety.max_tilt_rad)
    rt.run(2.0)
    t, kp_sent = np.array(rec.t), np.array(rec.kp)
    assert rt.stats.ticks == 1000, "the loop ran to its end"
    assert np.all(kp_sent[t < 1.0 - 1e-9].max(axis=1) > 0.0) and np.all(kp_sent[t >= 1.0 - 1e-9] == 0.0)
    assert rt.machine.mode == Mode.DAMP and "safety_exception" in rec.codes()
    assert rt.safety_forced is not None and "distance query failed" in rt.safety_forced
    assert rt.summary()["ok"] is False
