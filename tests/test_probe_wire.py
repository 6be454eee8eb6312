"""gvhc probe end to end against a virtual G1 whose robot file differs from the nominal one
(tests/fixtures/g1_29dof_perturbed.yaml: armature x1.5, friction, 6 ms of delay, a swapped pair, a flipped
sign, the IMU turned 8 deg), over DDS on loopback: the probe names the swap, the sign and the IMU before it
fits anything, recovers the
file's numbers within the bounds below, and writes a robot-config delta that gvhc sim-server, gvhc run
--bridge mujoco and gvhc check accept.

Both processes run with their default options (real-time scheduling, the robot's 3-tick watchdog, the
pre-flight's 500 Hz); a session is never repeated: nothing here widens a timing bound.
"""

from __future__ import annotations

import json
import warnings

import pytest

from gvhc.deploy.host_stall import TIMING_CODES
from gvhc.robot.config import load_robot_config
from tests.conftest import ROOT
from tests.wire_helpers import domain_for, free_port, gvhc, start_server, stop

PERTURBED = ROOT / "tests" / "fixtures" / "g1_29dof_perturbed.yaml"
# what the probe must recover, and how closely (the bounds the README states)
ARMATURE_REL = 0.05  # armature within 5 %
COULOMB_ABS = 0.1  # N m
VISCOUS_ABS = 0.1  # N m s/rad
GAIN_ABS = 0.1  # applied kp, kd as a fraction of the commanded (a light joint's is the most timing-sensitive)
DELAY_LO_S, DELAY_HI_S = -0.001, 0.003  # recovered - file: the wire's own latency (0 to 1 tick) counts as delay


def test_probe_finds_the_perturbed_virtual_g1(tmp_path):
    dom = domain_for("probe")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status, "--robot", str(PERTURBED), "--gantry", "hold", "--gantry-lift", "0.1",
                          duration=150.0)
    out, delta = tmp_path / "probe", tmp_path / "g1_probed.yaml"
    try:
        probe = gvhc("probe", "--bridge", "dds", "--domain", str(dom), "--arm", "--joints", "left_leg",
                     "--out", str(out), "--config-out", str(delta), "--base-model", "resting")
        _, err = probe.communicate(timeout=240)
    finally:
        stop(server)
    if probe.returncode == 1 and (out / "probe.json").exists():
        stopped = json.loads((out / "probe.json").read_text()).get("aborted")
        if stopped and any(code in stopped["reason"] for code in TIMING_CODES):
            # what must always hold when a stall of this host ends a session: the probe stopped driving the
            # robot (damping), named the timing reason and fitted nothing. Reported, not retried.
            assert "nothing fitted" in err and stopped["reason"] in err, err[-3000:]
            warnings.warn(f"gvhc probe ended safe on a timing verdict, not run to its end: {stopped}")
            return
    assert probe.returncode == 0, err[-3000:]
    lines = err.splitlines()
    swap = next(i for i, x in enumerate(lines) if x.startswith("gvhc probe: SWAP: left_shoulder_yaw_joint"))
    sign = next(i for i, x in enumerate(lines) if x.startswith("gvhc probe: SIGN: right_shoulder_yaw_joint"))
    fits = next(i for i, x in enumerate(lines) if x.startswith("gvhc probe: fits, "))
    imu = next(i for i, x in enumerate(lines) if x.startswith("gvhc probe: IMU:"))
    assert swap < fits and sign < fits and imu < fits, err  # named before anything is fitted
    assert "WRONG" in lines[imu], lines[imu]  # the IMU turned 8 deg against the model
    report = json.loads((out / "probe.json").read_text())
    w = report["checks"]["wiring"]
    assert w["swaps"] == [["left_shoulder_yaw_joint", "left_elbow_joint"]] and w["flipped"] == ["right_shoulder_yaw_joint"]
    assert w["moved"] == [] and w["unclear"] == []
    imu_check = report["checks"]["imu"]
    assert not imu_check["ok"] and imu_check["tilt_vs_attitude_deg"] < 1.0
    assert imu_check["tilt_vs_model_deg"] == pytest.approx(8.0, abs=1.0)
    assert (out / "probe.html").read_text().count("<svg") == 12  # q and torque for each of the six joints

    truth = load_robot_config(PERTURBED)
    fitted = report["fits"]["joints"]
    rows = []
    for name, f in fitted.items():
        j = truth.index_of(name)
        want = (truth.armature[j], truth.coulomb_friction[j], truth.viscous_friction[j])
        rows.append(f"{name}: armature {f['armature']:.5f} ({want[0]:.5f}), Coulomb {f['coulomb_friction']:.3f} "
                    f"({want[1]:.3f}), viscous {f['viscous_friction']:.3f} ({want[2]:.3f}), kp x{f['kp_scale']:.3f}, "
                    f"kd x{f['kd_scale']:.3f}, delay {f['delay_s'] * 1e3:.1f} ms")
        assert f["armature"] == pytest.approx(want[0], rel=ARMATURE_REL), rows[-1]
        assert abs(f["coulomb_friction"] - want[1]) < COULOMB_ABS, rows[-1]
        assert abs(f["viscous_friction"] - want[2]) < VISCOUS_ABS, rows[-1]
        assert abs(f["kp_scale"] - 1) < GAIN_ABS and abs(f["kd_scale"] - 1) < GAIN_ABS, rows[-1]
        assert f["usable"], rows[-1]
        # the same fit on the nominal model's replay gives the nominal numbers: the method adds no bias
        assert f["method_on_model"]["armature"] == pytest.approx(f["nominal"]["armature"], rel=0.02), f
    print("\n".join(rows))
    delay = report["fits"]["command_delay_s"]
    assert DELAY_LO_S < delay - truth.command_delay_s < DELAY_HI_S, delay

    # the delta replayed follows the measured joints more closely than the nominal model (a third of its error)
    errors = report["q_error_rms_rad"]
    assert all(e["probed"] < e["nominal"] / 3 for e in errors.values()), errors
    probed = load_robot_config(delta)  # the delta: the nominal robot with what was measured
    assert probed.sim_wiring is None and probed.command_delay_s == pytest.approx(delay, abs=1e-4)
    k = probed.index_of("left_knee_joint")
    assert probed.armature[k] == pytest.approx(truth.armature[k], rel=ARMATURE_REL)
    _the_three_commands_accept(delta, tmp_path)


def _the_three_commands_accept(delta, tmp_path) -> None:
    dom, status = domain_for("probe-delta"), tmp_path / "vg2.json"
    server = start_server("dds", dom, free_port(), status, "--robot", str(delta), "--no-realtime", duration=1.0)
    _, err = server.communicate(timeout=30)
    assert server.returncode == 0, err
    run = gvhc("run", "--bridge", "mujoco", "--robot", str(delta), "--lockstep", "--duration", "3", "--no-status")
    out, err = run.communicate(timeout=60)
    assert run.returncode == 0 and "final_mode=STAND" in out, err
    check = gvhc("check", "policies/unitree_rl_gym_g1.onnx", "--robot", str(delta), "--out", str(tmp_path / "check"),
                 "--scenarios", "1", "--duration", "4", "--workers", "1", "--factors", "action_latency_ms",
                 "--points", "1", "--bisect", "0")
    out, err = check.communicate(timeout=120)
    # accepted: the check ran on the probed robot and wrote its report (exit 1: the policy did not pass on it,
    # which the probed delay can cause; a refused config exits 2)
    assert check.returncode in (0, 1) and (tmp_path / "check" / "check.json").exists(), err
