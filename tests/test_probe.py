"""gvhc probe's parts without a robot: the fits on synthetic signals, the wiring and IMU checks on synthetic
responses, the excitation's limits, the robot config's new keys (joint_overrides, friction, command delay,
sim_wiring) and where the simulators apply them. tests/test_probe_wire.py runs the probe end to end."""

from __future__ import annotations

import numpy as np
import pytest

from gvhc.bridges.command_path import CommandPath, DelayedCommands, wiring_arrays
from gvhc.probe.checks import imu_check, up_in_frame, wiring_from_responses
from gvhc.probe.controllers import Rewired
from gvhc.probe.excitation import SEGMENT_S, excite_plan, fit_groups, pulse_plan, select_joints, shape
from gvhc.probe.fit import fit_delay, fit_dynamics, fit_tracking, previous
from gvhc.robot.config import load_robot_config
from gvhc.robot.mujoco_model import SimOptions, build_model
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.records import JointCommand

RNG = np.random.default_rng(0)


def _motor(q_star: np.ndarray, kp: float, kd: float, delay: int | np.ndarray, n: int = 3000, dt: float = 0.002):
    """A unit-inertia joint under the motor law with the command ``delay`` ticks late; the state a tick reports
    carries the torque applied over the step that led to it. Returns cmd (N, 5), q, dq, tau."""
    cmd = np.zeros((n, 5))
    cmd[:, 0], cmd[:, 3], cmd[:, 4] = q_star[:n], kp, kd
    q, dq, tau = np.zeros(n), np.zeros(n), np.zeros(n)
    delays = np.broadcast_to(np.asarray(delay), (n,))
    for k in range(1, n):
        c = cmd[max(k - 1 - int(delays[k]), 0)]
        t = c[3] * (c[0] - q[k - 1]) + c[4] * (c[1] - dq[k - 1]) + c[2]
        dq[k] = dq[k - 1] + dt * (t - 0.3 * dq[k - 1])
        q[k] = q[k - 1] + dt * dq[k]
        tau[k] = t
    return cmd, q, dq, tau


def _chirp(n: int = 3000) -> np.ndarray:
    return np.array([0.1 * shape((k * 0.002) % SEGMENT_S) for k in range(n)])


def test_fit_delay_finds_the_shift_of_the_command_sequence():
    for delay in (0, 3, 7):
        cmd, q, dq, tau = _motor(_chirp(), 40.0, 1.0, delay)
        use = np.ones(q.shape[0], dtype=bool)
        d = fit_delay(cmd, q, dq, tau, use)
        assert abs(d.shift_ticks - (delay + 1)) < 0.05, (delay, d)  # +1: the tick the command is sent in
        assert d.rms < 1e-9
    # a command a tick late 30 % of the time (a wire's jitter): a mean delay 0.3 ticks longer
    late = (RNG.random(3000) < 0.3).astype(int)
    cmd, q, dq, tau = _motor(_chirp(), 40.0, 1.0, 3 + late)
    assert abs(fit_delay(cmd, q, dq, tau, use).shift_ticks - 4.3) < 0.15
    with pytest.raises(ValueError, match="samples"):
        fit_delay(cmd[:10], q[:10], dq[:10], tau[:10], use[:10])


def test_fit_tracking_recovers_applied_gain_fractions():
    cmd, q, dq, tau = _motor(_chirp(), 40.0, 1.0, 2)
    # the motor applies 80 % of kp and 120 % of kd: regenerate the torque with those
    c = cmd[: -3]
    tau2 = tau.copy()
    tau2[3:] = 0.8 * c[:, 3] * (c[:, 0] - previous(q)[3:]) + 1.2 * c[:, 4] * (c[:, 1] - previous(dq)[3:])
    fit = fit_tracking(cmd, q, dq, tau2, np.ones(q.shape[0], dtype=bool), 3)
    assert fit.kp_scale == pytest.approx(0.8, abs=1e-6) and fit.kd_scale == pytest.approx(1.2, abs=1e-6)


def test_fit_dynamics_separates_armature_viscous_and_coulomb():
    n = 4000
    dq = 2.0 * np.sin(np.linspace(0, 40, n))
    dq_next = np.roll(dq, -1)
    ddq = (dq_next - dq) / 0.002
    residual = 0.03 * ddq + 0.4 * dq_next + 0.6 * np.sign(dq) + RNG.normal(0, 0.01, n)
    f = fit_dynamics(residual, ddq, dq, dq_next)
    assert f.armature == pytest.approx(0.03, rel=0.02) and f.viscous == pytest.approx(0.4, abs=0.01)
    assert f.coulomb == pytest.approx(0.6, abs=0.01) and f.rms < 0.02
    # a term the data say is negative is no friction: clipped to 0, the others refitted without it
    f = fit_dynamics(0.03 * ddq - 0.2 * dq_next, ddq, dq, dq_next)
    assert f.viscous == 0.0 and f.armature > 0
    with pytest.raises(ValueError, match="faster than"):
        fit_dynamics(residual, ddq, dq * 0, dq_next)


def test_wiring_names_a_swap_and_a_flip_from_responses():
    n = 6
    sim = {s: np.eye(n)[s] + 0.2 * RNG.normal(size=n) for s in range(n)}
    meas = {s: sim[s].copy() for s in range(n)}
    meas[1], meas[4] = sim[4].copy(), sim[1].copy()  # slot 1 moves joint 4 and 4 moves 1
    meas[2] = -sim[2]  # slot 2 moves its joint the other way
    w = wiring_from_responses(meas, sim)
    assert w.swaps == ((1, 4),) and w.flipped == (2,) and not w.moved and not w.unclear and not w.ok
    src, sign = w.correction(n)
    assert list(src) == [0, 4, 2, 3, 1, 5] and list(sign) == [1, 1, -1, 1, 1, 1]
    meas[5] = np.zeros(n)  # a joint that does not move
    assert wiring_from_responses(meas, sim).unclear == (5,)
    assert wiring_from_responses(sim, sim).ok


def test_rewired_undoes_what_the_checks_found(g1_cfg):
    """The perturbed virtual G1's wiring (bridges/command_path.py) after the probe's correction is the
    identity: every joint gets its own command."""
    robot = load_robot_config("tests/fixtures/g1_29dof_perturbed.yaml")
    src_vg, sign_vg = wiring_arrays(robot)
    i17, i18, i24 = (robot.index_of(j) for j in ("left_shoulder_yaw_joint", "left_elbow_joint",
                                                  "right_shoulder_yaw_joint"))
    src, sign = np.arange(29), np.ones(29)
    src[i17], src[i18], sign[i24] = i18, i17, -1.0  # what wiring_from_responses finds (slot -> joint it moves)

    class Sink:
        clock = None
        got: JointCommand

        def write(self, cmd):
            self.got = JointCommand(cmd.q.copy(), cmd.dq.copy(), cmd.tau.copy(), cmd.kp.copy(), cmd.kd.copy())

    sink = Sink()
    cmd = JointCommand.from_packed(RNG.normal(size=(5, 29)))
    Rewired(sink, src, sign).write(cmd)  # type: ignore[arg-type]
    at_joint = sink.got.q[src_vg] * sign_vg  # what each joint's motor receives
    np.testing.assert_allclose(at_joint, cmd.q)
    np.testing.assert_allclose(sink.got.kp[src_vg], cmd.kp)


def test_imu_check_reads_gravity_where_the_model_says():
    up = np.array([0.0, 0.0, 1.0])
    q = np.tile([1.0, 0.0, 0.0, 0.0], (50, 1))
    assert imu_check(np.tile(9.81 * up, (50, 1)), q, up).ok
    bad = imu_check(np.tile([0.0, 0.0, -9.81], (50, 1)), q, up)  # an IMU mounted upside down
    assert not bad.ok and bad.tilt_vs_model_deg > 170 and "WRONG" in bad.line
    # a quaternion tilted 30 deg about x: world up in that frame
    c, s = np.cos(np.pi / 12), np.sin(np.pi / 12)
    np.testing.assert_allclose(up_in_frame(np.array([c, s, 0, 0])), [0, np.sin(np.pi / 6), np.cos(np.pi / 6)], atol=1e-12)


def test_excitation_stays_small_and_bad_joint_specs_are_named(g1_cfg):
    slots = select_joints(g1_cfg, "left_leg,waist_yaw_joint")
    assert slots == (0, 1, 2, 3, 4, 5, 12)
    plan = excite_plan(g1_cfg, slots)
    kp = plan.kp
    for j in slots:
        assert plan.amp[j] <= 0.15 + 1e-12 and kp[j] * plan.amp[j] <= 0.25 * g1_cfg.effort_limit[j] + 1e-9
        assert g1_cfg.q_soft_lower[j] < plan.q0[j] - plan.amp[j] and plan.q0[j] + plan.amp[j] < g1_cfg.q_soft_upper[j]
    q, kpo, kdo = np.zeros(29), np.zeros(29), np.zeros(29)
    for t in np.arange(0.0, plan.duration_s, 0.002):
        plan.command(float(t), q, kpo, kdo)
        assert np.all(np.abs(q - plan.q0) <= plan.amp + 1e-12)
    p = pulse_plan(g1_cfg)
    assert np.all(p.tau <= 0.06 * g1_cfg.effort_limit + 1e-12) and p.duration_s < 8.0
    with pytest.raises(ConfigError, match="unknown joint name 'left_knee'"):
        select_joints(g1_cfg, "left_knee")
    with pytest.raises(ConfigError, match="--amplitude 0.5"):
        excite_plan(g1_cfg, slots, amp_rad=0.5)
    with pytest.raises(ConfigError, match="locked"):
        select_joints(load_robot_config("g1_23dof"), "waist_roll_joint")


def test_robot_config_delta_keys_and_their_errors(tmp_path):
    robot = load_robot_config("tests/fixtures/g1_29dof_perturbed.yaml")
    k = robot.index_of("left_knee_joint")
    assert robot.armature[k] == pytest.approx(0.03765) and robot.coulomb_friction[k] == 0.6
    assert robot.command_delay_s == 0.006 and robot.joints[k].effort_limit == 139  # the rest inherited
    model, _ = build_model(robot, SimOptions())
    dof = model.jnt_dofadr[model.joint("left_ankle_pitch_joint").id]
    assert model.dof_frictionloss[dof] == pytest.approx(0.3) and model.dof_damping[dof] == pytest.approx(0.2)

    def bad(text: str, match: str) -> None:
        p = tmp_path / "bad.yaml"
        p.write_text("extends: g1_29dof\nname: bad\n" + text)
        with pytest.raises(ConfigError, match=match):
            load_robot_config(p)

    bad("joint_overrides: {left_knee: {armature: 0.1}}\n", "joint_overrides: unknown joint 'left_knee'")
    bad("joint_overrides: {left_knee_joint: {inertia: 0.1}}\n", "joints.3.inertia: unknown key")
    bad("joint_overrides: {left_knee_joint: {coulomb_friction: -1}}\n", "coulomb_friction")
    bad("command_delay_s: 0.5\n", "command_delay_s")
    bad("sim_wiring: {swap: [[left_knee_joint, left_knee_joint]]}\n", "swapped with itself")
    bad("sim_wiring: {swap: [[left_knee_joint, left_hip_yaw_joint], [left_knee_joint, left_hip_roll_joint]]}\n",
        "more than one pair")
    bad("sim_wiring: {flip: [left_knees]}\n", "unknown joint names")


def test_command_path_delays_and_rewires(g1_cfg):
    robot = load_robot_config("tests/fixtures/g1_29dof_perturbed.yaml")
    path = CommandPath(robot, 0.002)
    assert path.delay_ticks == 3 and path.rewired and not path.passthrough()
    outs = []
    for k in range(6):
        cmd = JointCommand.from_packed(np.full((5, 29), float(k)))
        path.push(cmd)
        outs.append(path.due())
    assert outs[:3] == [None, None, None] and outs[3].q[0] == 0.0 and outs[5].q[0] == 2.0
    i24 = robot.index_of("right_shoulder_yaw_joint")
    assert outs[5].q[i24] == -2.0 and outs[5].kp[i24] == 2.0  # targets flipped, gains not
    assert CommandPath(g1_cfg, 0.002).passthrough()


def test_the_in_process_simulator_applies_the_delay_and_refuses_sim_wiring(tmp_path):
    from gvhc.deploy.wiring import RunOptions, build_run

    delta = tmp_path / "g1_probed.yaml"
    delta.write_text("extends: g1_29dof\nname: g1_probed\ncommand_delay_s: 0.006\n")
    run = build_run(RunOptions(robot=str(delta), duration_s=0.1, status=False))
    try:
        assert isinstance(run.runtime.bridge, DelayedCommands) and run.runtime.bridge._path.delay_ticks == 3
    finally:
        run.close()
    with pytest.raises(ConfigError, match="sim_wiring"):
        build_run(RunOptions(robot="tests/fixtures/g1_29dof_perturbed.yaml", duration_s=0.1, status=False))


def test_probe_bad_input_is_one_line_naming_it(tmp_path, capsys):
    from gvhc.app.cli import main

    def err(*args: str) -> str:
        assert main(["probe", *args]) == 2
        return capsys.readouterr().err.strip()

    out = str(tmp_path / "p")
    assert "explicit --arm" in err("--bridge", "dds", "--out", out)
    assert "unknown joint name 'knee'" in err("--bridge", "dds", "--arm", "--out", out, "--joints", "knee")
    assert "--out" in err("--bridge", "dds", "--arm", "--out", str(tmp_path / "no" / "p"))
    assert "--gain-fraction 2.0" in err("--bridge", "dds", "--arm", "--out", out, "--gain-fraction", "2")
    line = err("--bridge", "dds", "--arm", "--out", out, "--config-out", str(tmp_path / "no" / "x.yaml"))
    assert "--config-out" in line and "\n" not in line


def test_every_joint_has_room_for_an_excitation_one_session_per_group(g1_cfg):
    slots = select_joints(g1_cfg, "all")
    plan = excite_plan(g1_cfg, slots)
    assert len(plan.slots) == 29 and plan.duration_s < 29 * 4
    groups = fit_groups(g1_cfg, slots)
    assert [g for g, _ in groups] == ["left_leg", "right_leg", "waist", "left_arm", "right_arm"]
    assert sorted(i for _, g in groups for i in g) == list(range(29))
    assert fit_groups(g1_cfg, (3, 18)) == [("left_leg", (3,)), ("left_arm", (18,))]


def test_held_base_model_recovers_a_rigidly_held_robots_dynamics(g1_cfg):
    """A real gantry holds the pelvis: the rigid model "held" (gravity on the limbs, base fixed) recovers the
    knee's armature and friction from a MuJoCo G1 whose pelvis is welded to the world (its free joint removed)."""
    import mujoco

    from gvhc.probe.controllers import Recording
    from gvhc.probe.inverse import RigidModel, dynamics_samples
    from gvhc.robot.mujoco_model import build_spec

    spec = build_spec(g1_cfg, SimOptions(floor=False))
    spec.delete(spec.joint("floating_base_joint"))
    knee = spec.joint("left_knee_joint")
    knee.frictionloss, knee.damping = 0.4, [0.3, 0.0, 0.0]
    m = spec.compile()
    d = mujoco.MjData(m)
    qadr = np.array([m.joint(j).qposadr[0] for j in g1_cfg.joint_names])
    vadr = np.array([m.joint(j).dofadr[0] for j in g1_cfg.joint_names])
    aid = np.array([m.actuator(f"motor_{j}").id for j in g1_cfg.joint_names])
    d.qpos[qadr] = g1_cfg.q_default
    kp, kd = g1_cfg.gain_arrays("stand")
    N, slot = 2000, 3
    rec = Recording(np.arange(N) * 0.002, np.arange(N), np.zeros((N, 29)), np.zeros((N, 29)), np.zeros((N, 29)),
                    np.zeros((N, 3)), np.zeros((N, 4)), np.zeros((N, 5, 29)), np.zeros(N, np.int8), np.zeros(N, np.int8))
    for k in range(N):
        target = g1_cfg.q_default.copy()
        target[slot] += 0.15 * shape(k * 0.002)
        d.ctrl[aid] = np.clip(kp * (target - d.qpos[qadr]) - kd * d.qvel[vadr], -g1_cfg.effort_limit, g1_cfg.effort_limit)
        mujoco.mj_step(m, d)
        rec.q[k], rec.dq[k], rec.tau[k] = d.qpos[qadr], d.qvel[vadr], d.actuator_force[aid]
    use = np.ones(N, dtype=bool)
    fit = fit_dynamics(*dynamics_samples(RigidModel(g1_cfg, "held"), rec, slot, use, 0.002))
    assert fit.armature == pytest.approx(g1_cfg.armature[slot], rel=0.05)
    assert fit.coulomb == pytest.approx(0.4, abs=0.1) and fit.viscous == pytest.approx(0.3, abs=0.1), fit
    # the virtual G1's gantry model on this robot would miss the limbs' weight: a much worse fit
    other = fit_dynamics(*dynamics_samples(RigidModel(g1_cfg, "resting"), rec, slot, use, 0.002))
    assert other.rms > 5 * fit.rms, (fit, other)


def test_any_safety_verdict_aborts_the_session_to_damping(g1_cfg):
    """A session whose excitation asks too much (a 1 rad step: more than safety's per-tick target step) is
    clamped by the safety layer; the probe takes that verdict as an abort: DAMP at once, and why (in-process
    simulator, lockstep: the same build_run as on the wire)."""
    import dataclasses

    from gvhc.deploy.wiring import RunOptions
    from gvhc.probe.controllers import ExciteController
    from gvhc.probe.session import run_session
    from gvhc.runtime.records import Mode

    plan = excite_plan(g1_cfg, (3,))
    wild = dataclasses.replace(plan, amp=np.where(np.arange(29) == 3, 1.0, plan.amp))
    s = run_session(RunOptions(bridge="mujoco", lockstep=True), Mode.RUN, lambda p: ExciteController(wild),
                    "stand@0,run@2.2", 3.0)
    assert s.aborted is not None and "target" in s.aborted, s.aborted
    rec = s.recording
    first = int(np.argmax(rec.level > 0))
    assert rec.mode[first + 2] == int(Mode.DAMP) and np.all(rec.mode[first + 2:] == int(Mode.DAMP))
    assert any(e["kind"] == "mode" and "probe: abort" in e.get("reason", "") for e in rec.events)


def test_imu_mount_turns_the_readings_into_the_mounted_frame():
    from gvhc.bridges.imu_mount import ImuMount
    from gvhc.probe.checks import up_in_frame
    from gvhc.runtime.records import RobotState

    robot = load_robot_config("tests/fixtures/g1_29dof_perturbed.yaml")
    st = RobotState.packed_zeros(29)
    st.quat_wxyz[:] = [1.0, 0.0, 0.0, 0.0]
    st.acc[:] = [0.0, 0.0, 9.81]
    st.gyro[:] = [0.0, 0.0, 1.0]
    ImuMount(robot).apply(st)
    c, s = np.cos(np.radians(8)), np.sin(np.radians(8))
    np.testing.assert_allclose(st.acc, [0.0, 9.81 * s, 9.81 * c], atol=1e-9)  # gravity seen 8 deg off its z
    np.testing.assert_allclose(up_in_frame(st.quat_wxyz), st.acc / 9.81, atol=1e-9)  # attitude and acc agree
    assert not ImuMount(load_robot_config("g1_29dof")).active
