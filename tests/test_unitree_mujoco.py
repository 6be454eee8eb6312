"""The runtime against Unitree's own Python simulator, unitree_mujoco, over DDS on loopback.

Its files (../shared/third_party/unitree_mujoco, BSD-3) run from a temporary copy, headless
(tests/unitree_mujoco_headless.py says what that changes: its config's robot and domain, no window, no
joystick), on the SDK it imports (unitree-sdk2py from the package registry). Its physics, rates and fields
are as shipped: a 5 ms step, its PD computed only when a command arrives, crc, tick and mode_machine 0; its
elastic band is the gantry."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from gvhc.robot.config import load_robot_config
from gvhc.runtime.log_reader import read_log
from gvhc.runtime.records import Mode
from tests.conftest import SHARED
from tests.wire_helpers import POLICY, ROOT, domain_for, gvhc, sdk_env

SIM = SHARED / "third_party" / "unitree_mujoco"
HEADLESS = ROOT / "tests" / "unitree_mujoco_headless.py"
READY = "<<------------- Sensor"  # its bridge prints the scene once its publishers run


class _Sim:
    """unitree_mujoco in a process of its own; ``result()`` is its closing JSON line."""

    def __init__(self, sdk_path: Path, tmp: Path, domain: int, seconds: float) -> None:
        copy = tmp / "unitree_mujoco"
        (copy / "simulate_python").mkdir(parents=True)
        for f in (SIM / "simulate_python").glob("*.py"):  # the files only: the shipped tree is read-only
            shutil.copyfile(f, copy / "simulate_python" / f.name)
        (copy / "unitree_robots").symlink_to(SIM / "unitree_robots")
        self.p = subprocess.Popen([sys.executable, str(HEADLESS), str(copy / "simulate_python"), str(domain),
                                   str(seconds), "band"], cwd=tmp, env=sdk_env(sdk_path), text=True,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.lines: list[str] = []
        self.ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()
        self._err: list[str] = []
        threading.Thread(target=lambda: self._err.extend(self.p.stderr), daemon=True).start()  # type: ignore[arg-type]

    def _read(self) -> None:
        for line in self.p.stdout:  # type: ignore[union-attr]
            self.lines.append(line)
            if READY in line:
                self.ready.set()

    def wait_ready(self, timeout: float = 60.0) -> None:
        if not self.ready.wait(timeout):
            self.p.kill()
            raise AssertionError(f"unitree_mujoco did not start: {''.join(self._err)[-3000:]}")

    def result(self, timeout: float) -> dict:
        self.p.wait(timeout=timeout)
        assert self.p.returncode == 0, "".join(self._err)[-3000:]
        return json.loads(self.lines[-1])

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait()


def test_the_runtime_drives_unitree_mujoco_as_shipped(tmp_path, sdk_path):
    """Refused without --peer (naming what it saw); with --peer unitree-mujoco: the pre-flight takes its CRC 0
    and mode_machine 0, STAND holds the robot on its band (feet off the floor) through the simulator's own PD,
    then RUN; at its 186-200 Hz states the watchdog never fires, the policy keeps 50 Hz and the writer 500 Hz,
    and whatever the policy does, the run ends as asked or safe, with the reason logged.

    The band stays up: on the floor neither a PD-only stand nor the walking policy holds under that simulator's
    one-step-late PD (README, "Using it with Unitree's tools"; tests/unitree_mujoco_pd_delay.py)."""
    dom = domain_for("unitree-mujoco")
    sim = _Sim(sdk_path, tmp_path, dom, seconds=18.0)
    try:
        sim.wait_ready()
        refused = gvhc("run", "--bridge", "dds", "--domain", str(dom), "--arm", "--duration", "2", "--no-status")
        _, err = refused.communicate(timeout=60)
        assert refused.returncode == 2 and "crc 0" in err and "--peer unitree-mujoco" in err, err[-2000:]
        summary_path, log_path = tmp_path / "summary.json", tmp_path / "run.mcap"
        run = gvhc("run", "--bridge", "dds", "--domain", str(dom), "--arm", "--peer", "unitree-mujoco",
                   "--policy", str(POLICY), "--command", "vx=0.5", "--schedule", "stand@0,run@4",
                   "--duration", "8", "--no-status", "--summary-json", str(summary_path), "--log", str(log_path))
        _, err = run.communicate(timeout=120)
        res = sim.result(timeout=60)
    finally:
        sim.kill()
    assert "peer unitree-mujoco" in err and "with crc 0 taken" in err, err[-3000:]
    assert "[ok] mode_machine: robot reports 0, peer unitree-mujoco expects 0" in err, err[-3000:]
    s = json.loads(summary_path.read_text())
    log = read_log(log_path)
    codes = [e["data"].get("code") for e in log.events if e["kind"] == "safety"]
    modes = [(e["data"]["to"], e["t"]) for e in log.events if e["kind"] == "mode"]
    print(f"unitree_mujoco: states {s['state_rate_hz']:.0f} Hz at the runtime, commands {res['command_rate_hz']:.0f} Hz "
          f"at the simulator (gap p99 {1e3 * res['command_gap_s']['p99']:.1f} ms, max "
          f"{1e3 * res['command_gap_s']['max']:.1f} ms), simulated {res['sim_time_s']:.1f} s; policy "
          f"{s['policy_rate_hz_in_run']} Hz over {s['run_time_s']:.1f} s of RUN; modes {modes}; "
          f"end: {s['exit_reason']}; base at {np.round(res['base_pos'], 2).tolist()}")
    assert "stale_state" not in codes and s["state_stream"]["frozen_tick_states"] == 0, codes
    assert s["state_rate_hz"] > 0.7 * 200, s["state_rate_hz"]
    assert res["command_rate_hz"] > 0.8 * 500, res
    assert [m for m, _ in modes[:2]] == ["STAND", "RUN"], modes
    # STAND held the robot through the simulator's PD: the legs at their targets when RUN began
    robot = load_robot_config("g1_29dof_unitree_mujoco")
    t_run = modes[1][1]
    i = int(np.searchsorted(log.state["t"], t_run)) - 1
    j = int(np.searchsorted(log.command["t"], t_run)) - 1
    legs = slice(0, 12)
    err_legs = np.abs(log.state["q"][i, legs] - log.command["q"][j, legs])
    assert err_legs.max() < 0.15, dict(zip(robot.joint_names[:12], np.round(err_legs, 3)))
    # the policy every 10th tick of RUN, however long RUN lasted (the states come every 2.5 ticks)
    assert s["run_time_s"] > 0 and abs(s["policy_rate_hz_in_run"] * s["run_time_s"] - 50 * s["run_time_s"]) <= 1.5, s
    if s["ok"]:
        assert s["final_mode"] == "RUN" and not s["fell"], s
    else:  # ended safe: damping, and why, in the summary and in the log
        assert s["final_mode"] in (Mode.DAMP.name, Mode.ESTOP.name) and s["safety_forced"], s
        assert codes and s["safety_forced"].split(":")[1].split("(")[0].strip() in codes, (s["safety_forced"], codes)
