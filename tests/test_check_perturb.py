"""What the check's factors do to the simulated G1, one by one, on the real MuJoCo bridge (no policy runs)."""

from __future__ import annotations

import numpy as np
import pytest

from gvhc.bridges.mujoco_bridge import MujocoBridge
from gvhc.robot.mujoco_model import SimOptions
from gvhc.runtime.records import JointCommand
from gvhc.robustness.commands import CommandScript, sequence
from gvhc.robustness.perturb import PerturbedBridge, SensorNoise, apply_model_factors
from gvhc.runtime.spatial import quat_from_rotvec
from gvhc.robustness.scenarios import FACTORS, select_factors
from gvhc.controllers.velocity_command import VelocityCommand


@pytest.fixture()
def sim(g1_cfg):
    return MujocoBridge(g1_cfg, SimOptions())


def _hold(cfg, kp: float = 50.0) -> JointCommand:
    cmd = JointCommand.zero_torque(cfg.n)
    cmd.q[:] = cfg.q_default + 0.1  # off the current pose, so every motor pushes
    cmd.kp[:] = kp
    return cmd


def test_observation_latency_delivers_the_state_k_reads_late(sim):
    b = PerturbedBridge(sim, obs_delay_ticks=3)
    seen = []
    for _ in range(8):
        sim.step_until(sim.sim_time + 0.002)
        s = b.read()
        seen.append(None if s is None else s.t)
    truth = [0.002 * (i + 1) for i in range(8)]
    assert seen[:3] == [None] * 3  # until the first measurement has come through the pipe: nothing
    assert seen[3:] == pytest.approx(truth[:5], abs=1e-12)


def test_action_latency_reaches_the_motors_k_writes_late(sim, g1_cfg):
    got = []
    inner_write = sim.write
    sim.write = lambda c: (got.append(float(c.q[0])), inner_write(c))
    b = PerturbedBridge(sim, act_delay_ticks=2)
    for i in range(6):
        cmd = _hold(g1_cfg)
        cmd.q[0] = float(i)
        b.write(cmd)
    assert got == [0.0, 1.0, 2.0, 3.0]


@pytest.mark.parametrize("pd_model", ["explicit", "implicit"])
def test_motor_strength_scales_torque_and_limit(g1_cfg, pd_model):
    taus = {}
    for s in (1.0, 0.8):
        sim = MujocoBridge(g1_cfg, SimOptions(pd_model=pd_model))
        apply_model_factors(sim, {"motor_strength": s})
        sim.reset()
        b = PerturbedBridge(sim, strength=s if pd_model == "implicit" else 1.0)
        b.write(_hold(g1_cfg, kp=2000.0))  # saturates every motor
        sim.step()
        vadr = sim.idx.dof_adr
        taus[s] = np.abs(sim.data.qfrc_actuator[vadr])
    assert np.allclose(taus[1.0], g1_cfg.effort_limit, rtol=1e-6)
    assert np.allclose(taus[0.8], 0.8 * g1_cfg.effort_limit, rtol=1e-6)


def test_model_factors_change_the_compiled_model(sim, g1_cfg):
    import mujoco

    m = sim.model
    vadr = sim.idx.dof_adr
    arm0 = m.dof_armature[vadr].copy()
    mass0 = m.body_mass[sim.idx.base_body]
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso_link")
    ipos0 = m.body_ipos[torso].copy()
    apply_model_factors(sim, {"armature_scale": 2.0, "joint_damping": 0.5, "joint_friction": 0.3,
                              "foot_friction": 0.4, "added_mass_kg": 5.0, "com_offset_m": 0.03})
    assert np.allclose(m.dof_armature[vadr], 2.0 * arm0)
    assert np.allclose(m.dof_damping[vadr], 0.5) and np.allclose(m.dof_frictionloss[vadr], 0.3)
    assert m.geom_friction[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor"), 0] == 0.4
    assert m.body_mass[sim.idx.base_body] == pytest.approx(mass0 + 5.0)
    assert m.body_ipos[torso, 0] == pytest.approx(ipos0[0] + 0.03)
    assert m.body_subtreemass[0] == pytest.approx(m.body_mass.sum())  # derived constants recomputed


def test_sensor_noise_and_bias_are_seeded(sim, g1_cfg):
    noise = SensorNoise(gyro_std=0.1, quat_std=0.01, q_std=0.01, dq_std=0.1,
                        quat_bias_wxyz=quat_from_rotvec(np.array([0.05, 0.0, 0.0])), q_bias=np.full(g1_cfg.n, 0.02))
    # the simulator refills one state at each read: keep copies
    a = PerturbedBridge(sim, noise=noise, rng=np.random.default_rng(7)).read().copy()
    b = PerturbedBridge(sim, noise=noise, rng=np.random.default_rng(7)).read().copy()
    clean = sim.read()
    for f in ("q", "dq", "gyro", "quat_wxyz"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
        assert not np.allclose(getattr(a, f), getattr(clean, f))
    assert abs(np.mean(a.q - clean.q) - 0.02) < 0.01
    assert abs(np.linalg.norm(a.quat_wxyz) - 1.0) < 1e-12


def test_overlapping_pushes_add_up(sim):
    import mujoco

    b = PerturbedBridge(sim, pushes=[(0.0, 0.1, np.array([50.0, 0, 0])), (0.05, 0.2, np.array([0, 30.0, 0]))])
    base = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
    forces = {}
    for t in (0.02, 0.06, 0.15, 0.25):
        sim.step_until(t)
        b.read()
        forces[t] = sim.data.xfrc_applied[base, :3].copy()
    assert np.allclose(forces[0.02], [50, 0, 0]) and np.allclose(forces[0.06], [50, 30, 0])
    assert np.allclose(forces[0.15], [0, 30, 0]) and np.allclose(forces[0.25], 0.0)
    assert len(b.pushed_at) == 2


def test_command_sequences_and_factor_table():
    tour = sequence("tour", 8.0)
    assert [v for _, v in tour] == [(0.0, 0.0, 1.0), (0.5, 0.0, 0.0), (0.0, 0.0, 0.0), (-0.3, 0.0, 0.0)]
    gate = VelocityCommand([-1.0, -0.5, -1.0], [1.0, 0.5, 1.0], [4.0, 4.0, 8.0])
    cmd = gate.target  # what the script commanded (the policy sees it rate-limited)
    script = CommandScript(tour, gate, run_at_s=2.0)
    script.poll(1.0, None)
    assert np.all(cmd == 0.0)
    script.poll(2.0, None)
    assert np.allclose(cmd, [0, 0, 1.0])
    script.poll(4.5, None)
    assert np.allclose(cmd, [0.5, 0, 0]) and script.changes == [2.0, 4.0]
    names = {f.name for f in FACTORS}
    assert {"pd_model", "physics_dt_ms", "armature_scale", "joint_damping", "joint_friction", "foot_friction",
            "added_mass_kg", "com_offset_m", "motor_strength", "imu_noise", "imu_bias_deg", "encoder_noise_rad",
            "encoder_bias_rad", "obs_latency_ms", "action_latency_ms", "state_drop_ms", "push_n", "commands",
            "terrain"} == names
    assert "terrain" not in {f.name for f in select_factors(None, with_scene=False)}
    lat = next(f for f in FACTORS if f.name == "obs_latency_ms")
    assert lat.grid("high", 4) == [24.0, 50.0, 76.0, 100.0]  # whole ticks


def test_the_motor_law_is_the_g1_pd_clipped_to_the_effort_limit(g1_cfg):
    """The explicit law tau = kp (q* - q) + kd (dq* - dq) + tau_ff, clipped, from the state at the start of
    each physics step; a later write changes it, a reset keeps it."""
    rng = np.random.default_rng(3)
    sim = MujocoBridge(g1_cfg, SimOptions())
    vadr, qadr = sim.idx.dof_adr, sim.idx.qpos_adr
    for step in range(3):
        cmd = JointCommand.zero_torque(g1_cfg.n)
        cmd.q[:] = g1_cfg.q_default + rng.normal(0.0, 0.2, g1_cfg.n)
        cmd.dq[:] = rng.normal(0.0, 1.0, g1_cfg.n)
        cmd.tau[:] = rng.normal(0.0, 3.0, g1_cfg.n)
        cmd.kp[:] = rng.uniform(0.0, 400.0 if step == 1 else 80.0, g1_cfg.n)  # step 1 saturates some motors
        cmd.kd[:] = rng.uniform(0.0, 5.0, g1_cfg.n)
        sim.write(cmd)
        for _ in range(2):
            q, dq = sim.data.qpos[qadr].copy(), sim.data.qvel[vadr].copy()
            sim.step()
            law = cmd.kp * (cmd.q - q) + cmd.kd * (cmd.dq - dq) + cmd.tau
            want = np.clip(law, -g1_cfg.effort_limit, g1_cfg.effort_limit)
            assert np.allclose(sim.data.qfrc_actuator[vadr], want, rtol=1e-9, atol=1e-9)
    sim.reset()
    q, dq = sim.data.qpos[qadr].copy(), sim.data.qvel[vadr].copy()
    sim.step()
    law = np.clip(cmd.kp * (cmd.q - q) + cmd.kd * (cmd.dq - dq) + cmd.tau, -g1_cfg.effort_limit, g1_cfg.effort_limit)
    assert np.allclose(sim.data.qfrc_actuator[vadr], law, rtol=1e-9, atol=1e-9)
