"""One scenario: a seeded lockstep MuJoCo run through the real runtime, and what it measured.

The run is built by gvhc.deploy.wiring.build_run, as ``gvhc run --lockstep`` builds it (same loop,
controllers, mode machine, safety layer). The scenario then changes the compiled model, wraps the
bridge (sensor and actuation paths, bridges/faults.py for drops and pushes), adds an operator playing
the command sequence, and records each tick through the loop's TickLog interface.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from gvhc.runtime.errors import ConfigError
from gvhc.runtime.records import Mode
from gvhc.robustness.scenarios import PUSH_S, Scenario, plan
from gvhc.robustness.terrain import Heightfield

SETTLE_S = 0.5  # after RUN starts and after each command change, tracking is not scored for this long
SMOOTH_S = 0.4  # velocities are compared as centred moving averages over this window (half a gait cycle)
AFTER_FALL_S = 0.5  # a run ends this long after the fall: nothing later changes its result


class ScenarioDecided(Exception):
    """Raised by the recorder to end a run whose robot is down (the loop sends damping on its way out)."""


def moving_average(x: np.ndarray, k: int) -> np.ndarray:
    """Centred mean over k samples of a (n,) array; the window shrinks at the ends."""
    c = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(len(x))
    lo, hi = np.maximum(i - k // 2, 0), np.minimum(i + k - k // 2, len(x))
    return (c[hi] - c[lo]) / (hi - lo)


@dataclass(frozen=True, slots=True)
class CheckSpec:
    """What every scenario of one check shares. Self-contained (the policy travels as bytes), so it can
    be sent to worker processes or Ray workers on other machines as it is.

    robot: robot config name (or a YAML path present on the workers); run_at_s: when the schedule
    switches STAND -> RUN; trace_hz: rate of the per-scenario trace kept for the report's plots."""

    robot: str
    policy_name: str
    policy_onnx: bytes
    policy_yaml: str | None = None
    policy_yaml_name: str = "policy.yaml"
    terrain: Heightfield | None = None
    tick_dt: float = 0.002
    run_at_s: float = 2.0
    trace_hz: float = 10.0


@dataclass(slots=True)
class ScenarioResult:
    id: str
    group: str
    factor: str | None
    side: str | None
    seed: int
    values: dict
    survived: bool
    fell: bool
    time_to_fall_s: float | None  # sim time of the fall (tilt beyond the limit or pelvis below the height)
    final_mode: str
    outcome: str  # one line: "survived", "fell at 4.31 s after safety forced DAMP: tilt ..."
    vel_error_mps: float | None  # mean |v_cmd - v| (x, y, base frame) over scored RUN ticks
    yaw_rate_error_rad_s: float | None
    peak_torque_ratio: float  # max over joints and ticks of |tau| / effort limit (nominal)
    peak_torque_joint: str
    saturated_frac: float  # fraction of RUN ticks with some joint at its (strength-scaled) torque limit
    safety_events: int  # onsets of safety verdicts (clamps and interventions)
    safety_by_code: dict = field(default_factory=dict)  # code -> onsets
    damped_by: str | None = None  # reason of the first forced DAMP / ESTOP
    wall_s: float = 0.0
    cpu_s: float = 0.0  # this process's CPU time for the scenario (wall_s minus what other processes took)
    sim_s: float = 0.0
    trace: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def materialize(spec: CheckSpec) -> tuple[Path, Path | None]:
    """The policy (and its YAML) as files in this machine's temp dir, once per content."""
    h = hashlib.sha256(spec.policy_onnx + (spec.policy_yaml or "").encode()).hexdigest()[:16]
    d = Path(tempfile.gettempdir()) / f"gvhc-check-{h}"
    d.mkdir(exist_ok=True)
    out = []
    for name, data in ((spec.policy_name, spec.policy_onnx),
                       (spec.policy_yaml_name, spec.policy_yaml.encode() if spec.policy_yaml is not None else None)):
        if data is None:
            out.append(None)
            continue
        p = d / name
        if not p.is_file() or p.stat().st_size != len(data):
            tmp = d / f".{name}.{os.getpid()}"
            tmp.write_bytes(data)
            os.replace(tmp, p)  # atomic: workers of one check may write the same file at once
        out.append(p)
    return out[0], out[1]


class Recorder:
    """The loop's TickLog: per-tick arrays (true state from the simulator) and the safety and mode events."""

    def __init__(self, sim, robot, n: int, script, strength: float, *, fall_tilt: float, fall_height: float) -> None:
        from gvhc.runtime.spatial import tilt_angle

        self._tilt_fn = tilt_angle
        self.sim = sim
        self.robot = robot
        self.script = script
        act = sim.idx.active
        self._vadr = sim.idx.dof_adr[act]
        self._names = [robot.joint_names[i] for i in np.flatnonzero(act)]
        self._effort = robot.effort_limit[act]
        self._limit = 0.99 * strength * self._effort
        self.n = n
        self.k = 0
        self.t = np.zeros(n)
        self.mode = np.zeros(n, dtype=np.int8)
        self.tilt = np.zeros(n)
        self.z = np.zeros(n)
        self.v_b = np.zeros((n, 3))
        self.wz = np.zeros(n)
        self.cmd = np.zeros((n, 3))
        self.saturated = np.zeros(n, dtype=bool)
        self.tau_peak = np.zeros(len(self._vadr))
        self.events: list[tuple[float, str, dict]] = []
        self._fall_tilt, self._fall_height = fall_tilt, fall_height
        self._down_at: float | None = None
        self.over = False  # the run was ended after the fall; what the stop path logs is not the scenario's

    def append(self, state, cmd, mode, *, base=None, **_) -> None:
        i = self.k
        if i >= self.n:
            return
        d = self.sim.data
        self.t[i] = self.sim.sim_time
        self.mode[i] = mode
        self.z[i] = d.qpos[2]
        self.tilt[i] = self._tilt_fn(d.qpos[3:7])
        if base is not None:
            self.v_b[i] = base.lin_vel_b
        self.wz[i] = d.qvel[5]  # free joint: angular velocity in the base frame
        self.cmd[i] = self.script.current
        tau = np.abs(d.qfrc_actuator[self._vadr])  # what the motors put on the joints
        np.maximum(self.tau_peak, tau, out=self.tau_peak)
        self.saturated[i] = bool((tau >= self._limit).any())
        self.k = i + 1
        if self._down_at is None:
            if self.tilt[i] > self._fall_tilt or self.z[i] < self._fall_height:
                self._down_at = self.t[i]
        elif self.t[i] - self._down_at >= AFTER_FALL_S:
            self.over = True
            raise ScenarioDecided(f"down since {self._down_at:.3f} s")

    def event(self, t: float, kind: str, data: dict) -> None:
        if not self.over:
            self.events.append((t, kind, data))

    def result(self, sc: Scenario, *, run_at_s: float, fall_tilt: float, fall_height: float, trace_hz: float,
               tick_dt: float, wall_s: float, cpu_s: float) -> ScenarioResult:
        n = self.k
        t, mode = self.t[:n], self.mode[:n]
        down = np.flatnonzero((self.tilt[:n] > fall_tilt) | (self.z[:n] < fall_height))
        fell = bool(down.size)
        end = int(down[0]) if fell else n
        t_fall = float(t[end]) if fell else None
        final = Mode(int(mode[n - 1])).name if n else "PASSIVE"
        run = mode == int(Mode.RUN)
        scored = run.copy()
        scored[end:] = False
        for c in self.script.changes:
            scored &= ~((t >= c - 1e-9) & (t < c + SETTLE_S))
        err_v = err_w = None
        if scored.any():
            # the pelvis vibrates tick to tick (stiffly held arms); a gait is judged on its average velocity
            k = max(1, int(round(SMOOTH_S / tick_dt)))
            v_xy = np.stack([moving_average(self.v_b[:n, 0], k), moving_average(self.v_b[:n, 1], k)], axis=1)
            wz = moving_average(self.wz[:n], k)
            err_v = float(np.mean(np.linalg.norm(self.cmd[:n][scored, :2] - v_xy[scored], axis=1)))
            err_w = float(np.mean(np.abs(self.cmd[:n][scored, 2] - wz[scored])))
        ratio = self.tau_peak / self._effort
        j = int(np.argmax(ratio))
        by_code: dict[str, int] = {}
        for _, kind, d in self.events:
            if kind == "safety":
                by_code[d["code"]] = by_code.get(d["code"], 0) + 1
        damped_by = next((d["reason"] for _, kind, d in self.events
                          if kind == "mode" and d["to"] in ("DAMP", "ESTOP") and d["from"] != "PASSIVE"), None)
        survived = not fell and final == "RUN"
        if survived:
            outcome = "survived"
        elif fell:
            outcome = f"fell at {t_fall:.2f} s" + (f" ({damped_by} before it)" if damped_by and
                                                   self._damp_time() < t_fall else "")
        else:
            outcome = f"stayed up but the policy lost control: {damped_by or 'final mode ' + final}"
        step = max(1, int(round(1.0 / (trace_hz * tick_dt))))
        sl = slice(0, n, step)
        # each trace sample is the mean over its own interval (a bare sample would alias the vibration)
        avg = lambda x: moving_average(x, step)[sl].round(3).tolist()  # noqa: E731
        trace = {"t": t[sl].round(3).tolist(), "z": avg(self.z[:n]), "tilt": avg(self.tilt[:n]),
                 "vx": avg(self.v_b[:n, 0]), "vx_cmd": self.cmd[:n, 0][sl].tolist(), "wz": avg(self.wz[:n]),
                 "wz_cmd": self.cmd[:n, 2][sl].tolist(), "mode": mode[sl].tolist()}
        return ScenarioResult(
            id=sc.id, group=sc.group, factor=sc.factor, side=sc.side, seed=sc.seed, values=dict(sc.values),
            survived=survived, fell=fell, time_to_fall_s=t_fall, final_mode=final, outcome=outcome,
            vel_error_mps=err_v, yaw_rate_error_rad_s=err_w, peak_torque_ratio=float(ratio[j]),
            peak_torque_joint=self._names[j],
            saturated_frac=float(self.saturated[:n][run].mean()) if run.any() else 0.0,
            safety_events=sum(by_code.values()), safety_by_code=by_code, damped_by=damped_by, wall_s=wall_s,
            cpu_s=cpu_s, sim_s=float(n * tick_dt), trace=trace)

    def _damp_time(self) -> float:
        return next((t for t, kind, d in self.events if kind == "mode" and d["to"] in ("DAMP", "ESTOP")
                     and d["from"] != "PASSIVE"), float("inf"))


def run_scenario(spec: CheckSpec, sc: Scenario) -> ScenarioResult:
    """Build the run, apply the scenario, run it for its duration; never raises for a fall."""
    from gvhc.deploy.wiring import RunOptions, build_run

    wall0, cpu0 = time.perf_counter(), time.process_time()
    v = sc.values
    policy, policy_cfg = materialize(spec)
    opts = RunOptions(robot=spec.robot, bridge="mujoco", policy=policy, policy_config=policy_cfg,
                      duration_s=sc.duration_s, lockstep=True, tick_dt=spec.tick_dt,
                      physics_dt=float(v.get("physics_dt_ms", 2.0)) * 1e-3, pd_model=str(v.get("pd_model", "explicit")),
                      schedule=f"stand@0,run@{spec.run_at_s:g}",
                      sim_privileged=True)  # a check is simulation only: a simulation-only policy can be checked
    n = int(round(sc.duration_s / spec.tick_dt))
    strength = float(v.get("motor_strength", 1.0))
    seams = _ScenarioSeams(spec, sc, n, strength)
    run = build_run(opts, wrap_bridge=seams.bridge, operators=(seams.script_for,), log=seams.recorder)
    rt = run.runtime
    try:
        try:
            rt.run(sc.duration_s)
        except ScenarioDecided:
            pass
    finally:
        run.close()
    return seams.rec.result(sc, run_at_s=spec.run_at_s, fall_tilt=rt.fall_tilt_rad, fall_height=rt.fall_height_m,
                            trace_hz=spec.trace_hz, tick_dt=spec.tick_dt, wall_s=time.perf_counter() - wall0,
                            cpu_s=time.process_time() - cpu0)


class _ScenarioSeams:
    """build_run's seams for one scenario: the simulator perturbed, the command script, the recorder."""

    def __init__(self, spec: CheckSpec, sc: Scenario, n: int, strength: float) -> None:
        self.spec, self.sc, self.n, self.strength = spec, sc, n, strength
        self.script = None
        self.rec: Recorder | None = None

    def bridge(self, parts):
        from gvhc.bridges.faults import FaultyBridge, StateDropout
        from gvhc.robustness import terrain
        from gvhc.robustness.perturb import PerturbedBridge, SensorNoise, apply_model_factors
        from gvhc.runtime.spatial import quat_from_rotvec

        spec, sc, v = self.spec, self.sc, self.sc.values
        sim = parts.bridge
        on_scene = v.get("terrain") == "scene"
        if on_scene:
            if spec.terrain is None:
                raise ConfigError(f"scenario {sc.id} asks for the scene terrain but the check was given no --scene")
            terrain.install(sim, spec.terrain)
        apply_model_factors(sim, v)
        sim.reset("default")
        if on_scene:
            terrain.stand_on(sim, spec.terrain)
        p = plan(sc, parts.robot.n, spec.run_at_s)
        imu, enc = float(v.get("imu_noise", 0.0)), float(v.get("encoder_noise_rad", 0.0))
        bias = np.radians(float(v.get("imu_bias_deg", 0.0)))
        noise = SensorNoise(gyro_std=imu, quat_std=0.1 * imu, q_std=enc, dq_std=10.0 * enc,
                            quat_bias_wxyz=quat_from_rotvec(bias * p.imu_bias_axis) if bias else None,
                            q_bias=p.encoder_bias if np.any(p.encoder_bias) else None)
        ticks = lambda ms: int(round(float(ms) * 1e-3 / spec.tick_dt))  # noqa: E731
        wrapped = PerturbedBridge(sim, noise=noise, rng=np.random.default_rng(p.noise_seed),
                                  obs_delay_ticks=ticks(v.get("obs_latency_ms", 0.0)),
                                  act_delay_ticks=ticks(v.get("action_latency_ms", 0.0)),
                                  # the explicit law's strength is a gear (apply_model_factors)
                                  strength=self.strength if parts.bridge.opts.pd_model == "implicit" else 1.0,
                                  pushes=[(t, t + PUSH_S, np.array([fx, fy, 0.0])) for t, fx, fy in p.pushes],
                                  push_body=parts.robot.base_body)
        return FaultyBridge(wrapped, dropouts=[StateDropout(a, b) for a, b in p.drops]) if p.drops else wrapped

    def script_for(self, parts):
        from gvhc.robustness.commands import CommandScript, sequence

        velocity = parts.policy_controller.velocity
        self.script = CommandScript(sequence(str(self.sc.values.get("commands", "tour")),
                                             self.sc.duration_s - self.spec.run_at_s, velocity.lo, velocity.hi),
                                    velocity, self.spec.run_at_s)
        return self.script

    def recorder(self, parts):
        s = parts.robot.safety
        self.rec = Recorder(parts.bridge, parts.robot, self.n, self.script, self.strength,
                            fall_tilt=s.max_tilt_rad, fall_height=s.fall_height_m)
        return self.rec


def load_spec(robot: str, policy: Path, policy_config: Path | None, hf: Heightfield | None, **kw) -> CheckSpec:
    from gvhc.runtime.errors import PolicyError

    from gvhc.deploy.wiring import policy_files

    policy, policy_config = policy_files(policy, policy_config)
    if not policy.is_file():
        raise PolicyError(f"{policy}: policy file not found")
    yaml_text = None
    if policy_config is not None:
        if not policy_config.is_file():
            raise PolicyError(f"--policy-config {policy_config}: file not found")
        yaml_text = policy_config.read_text()
    return CheckSpec(robot=robot, policy_name=policy.name, policy_onnx=policy.read_bytes(), policy_yaml=yaml_text,
                     policy_yaml_name=policy_config.name if policy_config else "policy.yaml", terrain=hf, **kw)
