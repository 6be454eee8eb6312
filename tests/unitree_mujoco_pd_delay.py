"""Why the walking policy cannot walk on unitree_mujoco as shipped: its PD loop, replayed in lockstep.

    .venv/bin/python tests/unitree_mujoco_pd_delay.py [--model PATH] [--seconds 12]

A measurement, not a test and not a benchmark of the project (it is kept with the tests because it reads
../shared, which only the tests may).

Unitree's Python simulator computes ctrl = tau + kp (q* - q) + kd (dq* - dq) when a command arrives, from
``sensordata``, which ``mj_step`` fills before it integrates: joint values one physics step old. This replays
that on Unitree's own G1 model (``../shared/third_party/unitree_mujoco``, read here, never copied), with no
transport and no runtime loop: the project's PolicyController runs the unitree_rl_gym policy every 10th 2 ms
tick, the PD is applied at each tick, and the physics steps whenever simulated time falls behind the tick
clock times the real-time factor. Variants: the PD on one-step-old sensors (as the simulator does) or on the
current state, a 5 ms step (as shipped) or 2 ms (the model's own), and the simulator slower than real time (a
Python simulator that cannot keep up: the policy's 50 Hz then meets slowed physics).

Prints, for each variant, how far the robot walked and when it fell.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import mujoco
import numpy as np

from gvhc.controllers.policy import PolicyController, stand_pose
from gvhc.robot.config import load_robot_config
from gvhc.runtime.onnx_policy import OnnxPolicy
from gvhc.runtime.records import JointCommand, RobotState

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT.parent / "shared" / "third_party" / "unitree_mujoco" / "unitree_robots" / "g1" / "scene_29dof.xml"
POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"
TICK_S = 0.002
STAND_S = 1.0  # PD to the policy's default pose first, then the policy


def walk(model_path: Path, *, step_s: float, late_pd: bool, real_time_factor: float, seconds: float) -> dict:
    """One run; the robot's forward distance and the simulated time it fell at (None: it stayed up)."""
    robot = load_robot_config("g1_29dof")
    m = mujoco.MjModel.from_xml_path(str(model_path))
    m.opt.timestep = step_s
    d = mujoco.MjData(m)
    policy = OnnxPolicy(POLICY)
    ctl = PolicyController(robot, policy, TICK_S, np.array([0.5, 0.0, 0.0]))
    q0 = stand_pose(robot, policy.cfg, None)
    d.qpos[7:] = q0
    d.qpos[2] = 0.78
    mujoco.mj_forward(m, d)
    n = robot.n
    kp, kd = robot.gain_arrays("stand")
    cmd, st = JointCommand.zero_torque(n), RobotState.zeros(n)
    tick, engaged = 0, False
    while d.time < seconds:
        # what the policy sees: the simulator's published sensors (it tolerates their age, measured)
        s = d.sensordata
        st.q[:], st.dq[:] = s[:n], s[n:2 * n]
        st.quat_wxyz[:], st.gyro[:], st.acc[:] = s[3 * n:3 * n + 4], s[3 * n + 4:3 * n + 7], s[3 * n + 7:3 * n + 10]
        st.t = tick * TICK_S
        if st.t < STAND_S:
            cmd.q[:], cmd.kp[:], cmd.kd[:], cmd.dq[:], cmd.tau[:] = q0, kp, kd, 0.0, 0.0
        else:
            if not engaged:  # as the mode machine enters RUN
                ctl.reset(st)
                engaged = True
            ctl.step(st, cmd)
        q, dq = (s[:n], s[n:2 * n]) if late_pd else (d.qpos[7:], d.qvel[6:])
        d.ctrl[:] = cmd.tau + cmd.kp * (cmd.q - q) + cmd.kd * (cmd.dq - dq)
        tick += 1
        while d.time < tick * TICK_S * real_time_factor - 1e-9:
            mujoco.mj_step(m, d)
        if d.qpos[2] < 0.4:
            return {"fell_at_s": round(d.time, 2), "walked_m": round(float(d.qpos[0]), 2)}
    return {"fell_at_s": None, "walked_m": round(float(d.qpos[0]), 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=MODEL, help="unitree_mujoco's G1 scene")
    ap.add_argument("--seconds", type=float, default=12.0, help="simulated seconds per variant")
    a = ap.parse_args()
    if not a.model.is_file():
        print(f"unitree_mujoco_pd_delay: {a.model} not found (../shared/third_party/unitree_mujoco beside the checkout)")
        return 1
    variants = [("5 ms step, PD on 1-step-old sensors (as shipped)", 0.005, True, 1.0),
                ("5 ms step, PD on the current state", 0.005, False, 1.0),
                ("2 ms step, PD on 1-step-old sensors", 0.002, True, 1.0),
                ("2 ms step, 1-step-old sensors, 0.76x real time", 0.002, True, 0.76),
                ("2 ms step, 1-step-old sensors, 0.6x real time", 0.002, True, 0.6)]
    print(f"unitree_rl_gym policy at vx 0.5 m/s on unitree_mujoco's G1 model, lockstep, {a.seconds:g} s each:")
    for label, step_s, late, rtf in variants:
        r = walk(a.model, step_s=step_s, late_pd=late, real_time_factor=rtf, seconds=a.seconds)
        fate = f"fell at {r['fell_at_s']} s" if r["fell_at_s"] is not None else "stayed up"
        print(f"  {label:50s} {fate:16s} walked {r['walked_m']:+.2f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
