"""`make demo`: the end-to-end dry run, video in, a G1 moving through the recovered scene out.

  1. render the synthetic benchmark video (the stand-in for a generated one; cached, keyed by its parameters)
  2. reconstruct the scene with automatic alignment (registration, mesh, scene file, stage videos)
  3. recover the G1 motion (per-frame pose fit, 50 Hz reference) and render it beside the video
  4. evaluate both against the benchmark's ground truth
  5. start the virtual G1 in the recovered scene, its own process, over DDS on loopback, and run the runtime
     against it: the remote presses Start, A, Select (PASSIVE -> STAND -> RUN -> DAMP); in RUN the walking
     policy is steered along the recovered root path, through the safety layer (or, when OUT's reference has
     a tracking policy trained on it under policies/, by its sidecar's sha256, that policy tracks the motion);
     MCAP log
  6. the HTML report of the log (and a Foxglove layout)
Every step runs a `gvhc` command (what a user would type); its output is shown and kept in OUT/logs/.
The headline numbers go to OUT/summary.json and the terminal.

    python -m gvhc.app.demo [--out out/demo] [--frames 72 --width 640 --height 360] ...
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from gvhc.deploy.host_stall import host_stall_ending
from gvhc.offline.train.policy_sidecar import Selection, find_tracking_policy
from gvhc.runtime import spatial
from gvhc.runtime.errors import GvhcError

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"
POLICIES = ROOT / "policies"  # a tracking policy trained on the recovered reference, with its sidecar (make train-gpu)


class DemoError(GvhcError):
    """A step of the demo failed; the message names the step and its log."""


@dataclass(frozen=True)
class DemoOptions:
    out: Path = Path("out/demo")
    scene: str = "blocks"  # the synthetic benchmark's scene
    frames: int = 72
    fps: float = 24.0
    width: int = 640
    height: int = 360
    seed: int = 0
    gaps: str = "1,2,4,8,16,32"  # registration edges (reconstruct --gaps)
    videos: bool = True  # stage videos, summary page, the reference render
    start_at_s: float = 6.0  # the remote's Start, seconds after the virtual G1 came up
    stand_s: float = 4.0  # Start -> A (the stand move, then the virtual G1 is lowered from its gantry)
    run_margin_s: float = 2.0  # RUN lasts the reference's duration x run_factor plus this
    run_factor: float = 1.3
    after_s: float = 1.5  # logged after Select (DAMP)
    domain: int | None = None  # DDS domain (default: one per process)
    live: str | None = None  # "[HOST:]PORT": also stream the deployment to Foxglove (gvhc run --live)
    policies: Path = POLICIES  # where a tracking policy for the recovered reference is looked for


@dataclass
class StepLog:
    name: str
    seconds: float = 0.0
    note: str = ""


@dataclass
class Demo:
    opts: DemoOptions
    steps: list[StepLog] = field(default_factory=list)
    n_steps: int = 6
    host_stall: str | None = None  # the dry run ended safe on a measured host stall: this report

    @property
    def out(self) -> Path:
        return self.opts.out

    @property
    def run_dir(self) -> Path:
        return self.out / "run"

    def say(self, msg: str) -> None:
        print(msg, flush=True)

    def step(self, name: str, what: str) -> StepLog:
        s = StepLog(name)
        self.steps.append(s)
        self.say(f"\n[{len(self.steps)}/{self.n_steps}] {what}")
        s.seconds = -time.perf_counter()
        return s

    def done(self, s: StepLog, note: str = "") -> None:
        s.seconds += time.perf_counter()
        s.note = note
        self.say(f"    -> {s.name}: {s.seconds:.1f} s{'  (' + note + ')' if note else ''}")

    def gvhc(self, name: str, *args: str | Path) -> str:
        """Run `gvhc ARGS`, its output shown (indented) and written to OUT/logs/NAME.log; its output."""
        child = Child(args, self.out / "logs" / f"{name}.log")
        rc = child.wait()
        if rc != 0:
            raise DemoError(f"demo: step {name} failed (exit {rc}); see {child.log}:\n{_tail(child.text)}")
        return child.text


def _env() -> dict:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env.pop("CYCLONEDDS_URI", None)  # the transport configures loopback discovery itself
    return env


def _popen(args, stdout) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "gvhc.app.cli", *map(str, args)], cwd=ROOT, env=_env(),
                            stdout=stdout, stderr=subprocess.STDOUT)


def _stop(p: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    if p.poll() is None:
        p.send_signal(sig)
    try:
        p.wait(timeout=20)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


class Child:
    """A `gvhc` child process; a thread copies its merged output to its log and, indented, the terminal."""

    def __init__(self, args, log: Path) -> None:
        self.log = log
        self.proc = _popen(args, subprocess.PIPE)
        self._chunks: list[bytes] = []
        self._thread = threading.Thread(target=self._copy, daemon=True)
        self._thread.start()

    def _copy(self) -> None:
        assert self.proc.stdout is not None
        at_line_start = True
        with self.log.open("wb") as sink:
            while b := self.proc.stdout.read1(65536):  # type: ignore[attr-defined]
                self._chunks.append(b)
                sink.write(b)
                sink.flush()
                text = b.decode(errors="replace").replace("\n", "\n    ")
                sys.stdout.write(("    " if at_line_start else "") + (text[:-4] if text.endswith("\n    ") else text))
                sys.stdout.flush()
                at_line_start = b.endswith(b"\n")

    def poll(self) -> int | None:
        return self.proc.poll()

    def wait(self, timeout: float | None = None) -> int:
        rc = self.proc.wait(timeout)
        self._thread.join(10)
        return rc

    def stop(self, sig: int = signal.SIGTERM) -> None:
        _stop(self.proc, sig)
        self._thread.join(10)

    @property
    def text(self) -> str:
        return b"".join(self._chunks).decode(errors="replace")


def _tail(text: str, n: int = 15) -> str:
    return "\n".join(text.strip().splitlines()[-n:])


# ---------------------------------------------------------------------------------------------- steps


def synth_key(o: DemoOptions) -> str:
    """The cache folder's name: every parameter the rendered benchmark depends on."""
    return f"{o.scene}_{o.frames}f_{o.width}x{o.height}_{o.fps:g}fps_seed{o.seed}"


def render_video(d: Demo) -> tuple[Path, bool]:
    """OUT/synth/KEY: the benchmark, rendered once per parameter set (a '.complete' stamp marks a whole one)."""
    o = d.opts
    gt = d.out / "synth" / synth_key(o)
    stamp = gt / ".complete"
    s = d.step("synth", f"render the synthetic video ({o.frames} frames, {o.width}x{o.height}, {o.fps:g} fps, "
                        f"scene {o.scene}): the stand-in for a generated video")
    if stamp.is_file():
        d.say(f"    cached: {gt}")
        d.done(s, "cached")
        return gt, True
    if gt.exists():
        shutil.rmtree(gt)  # a render that was interrupted
    d.gvhc("synth", "synth", "--scene", o.scene, "--out", gt, "--frames", str(o.frames), "--fps", str(o.fps),
           "--width", str(o.width), "--height", str(o.height), "--seed", str(o.seed))
    stamp.write_text(json.dumps(asdict(o), default=str) + "\n")
    d.done(s)
    return gt, False


def reconstruct(d: Demo, gt: Path) -> None:
    s = d.step("reconstruct", "reconstruct the scene: registration, automatic alignment, mesh, scene file"
                              + (", stage videos" if d.opts.videos else ""))
    args = ["reconstruct", d.run_dir, "--inputs", gt, "--gaps", d.opts.gaps]
    d.gvhc("reconstruct", *args, *([] if d.opts.videos else ["--no-videos"]))
    d.done(s)


def recover_motion(d: Demo) -> None:
    s = d.step("estimate_motion", "recover the G1 motion: pose fit per frame, then the 50 Hz reference")
    d.gvhc("estimate_motion", "estimate-motion", d.run_dir)
    if d.opts.videos:
        d.gvhc("reference_render", "reference", "render", d.run_dir, "--out", d.out / "reference.mp4",
               "--height", str(min(d.opts.height, 480)))
    d.done(s)


def evaluate(d: Demo, gt: Path) -> tuple[dict, dict]:
    s = d.step("evaluate", "evaluate the reconstruction and the motion against the benchmark's ground truth")
    d.gvhc("eval_reconstruction", "eval", "reconstruction", d.run_dir, "--gt", gt,
           "--json", d.out / "eval_reconstruction.json")
    d.gvhc("eval_motion", "eval", "motion", d.run_dir, "--gt", gt, "--json", d.out / "eval_motion.json")
    d.done(s)
    return (json.loads((d.out / "eval_reconstruction.json").read_text()),
            json.loads((d.out / "eval_motion.json").read_text()))


@dataclass(frozen=True)
class Plan:
    """When the scripted remote presses what, in the virtual G1's seconds, and how long each side runs."""

    start: float
    a: float
    select: float
    end: float

    @property
    def remote(self) -> str:
        return f"start@{self.start:g},a@{self.a:g},select@{self.select:g}"


def plan(o: DemoOptions, reference_s: float, start: float) -> Plan:
    a = start + o.stand_s
    select = a + round(o.run_factor * reference_s + o.run_margin_s, 1)
    return Plan(start, a, select, select + o.after_s)


def _status(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def policy_args(choice: Selection, reference: Path) -> list:
    """gvhc run's policy options: the trained tracking policy alone (it plays the reference it holds), else the
    walking policy steered along the recovered path."""
    return ["--policy", choice.policy] if choice.policy else ["--policy", POLICY, "--follow", reference]


def deploy_once(d: Demo, scene: Path, reference: Path, pl: Plan, domain: int, policy: list) -> None:
    """The dry run: the virtual G1 and the runtime, each in its own process under real-time scheduling,
    the robot's own watchdog and command timeout. Raises DemoError with what happened when the runtime
    did not run the whole remote sequence (a host stall is reported with both processes' figures, never
    retried)."""
    out = d.out
    vg_status = out / "virtual_g1.json"
    for stale in (vg_status, out / "run.mcap", out / "run_summary.json"):
        stale.unlink(missing_ok=True)
    vg_log = out / "logs" / "virtual_g1.log"
    server = _popen(["sim-server", "--domain", str(domain), "--scene", scene, "--remote", pl.remote,
                     "--status-json", vg_status, "--duration", f"{pl.end + 60:g}"], vg_log.open("wb"))
    runtime: Child | None = None
    try:
        t0 = time.time()
        while _status(vg_status) is None:
            if server.poll() is not None or time.time() - t0 > 60:
                raise DemoError(f"demo: the virtual G1 did not start; see {vg_log}")
            time.sleep(0.05)
        time.sleep(1.0)  # its first second (imports settling, discovery) is its least regular
        t_launch = (_status(vg_status) or {}).get("t", 0.0)
        d.say(f"    virtual G1 up (domain {domain}, remote {pl.remote}); the runtime starts at its t = "
              f"{t_launch:.1f} s")
        args = ["run", "--bridge", "dds", "--domain", str(domain), "--arm", "--operator", "remote",
                "--sim-ground-truth", *policy,
                # the runtime's clock starts after its start-up and pre-flight, so it outlives the remote's
                # Select; the 3 s after it log the damping
                "--duration", f"{pl.end - t_launch + 3.0:.1f}", "--log", out / "run.mcap",
                "--summary-json", out / "run_summary.json", "--status" if sys.stdout.isatty() else "--no-status",
                *(["--live", d.opts.live] if d.opts.live else [])]
        runtime = Child(args, out / "logs" / "runtime.log")
        while runtime.poll() is None:
            st = _status(vg_status) or {}
            if st.get("commands_applied", 0) > 0:
                break
            if st.get("t", 0.0) > pl.start - 0.3:
                runtime.stop(signal.SIGINT)
                raise DemoError(f"demo: the runtime was not armed by the remote's Start at {pl.start:g} s "
                                f"(start-up too slow); see {runtime.log}:\n{_tail(runtime.text)}")
            time.sleep(0.05)
        rc = runtime.wait(timeout=pl.end + 120)
        summary = _status(out / "run_summary.json") or {}
        vg = _status(vg_status) or {}
        timing = (f"runtime: {summary.get('overruns')} overruns, {summary.get('skipped_ticks')} ticks skipped, "
                  f"lateness max {_g(summary.get('lateness_us_max'))} us; virtual G1: {vg.get('stalls')} stalls, "
                  f"{_g(vg.get('stalled_s'))} s stalled, the host took {_g(vg.get('host_steal_s'))} s of its CPU "
                  f"(hypervisor steal) meanwhile")
        stall = host_stall_ending(rc, summary, vg)
        if stall is not None:  # the robot's watchdog damped, as it must: reported, not retried, not an error
            d.host_stall = stall
            d.say(f"    WARNING: {stall}")
            return
        if rc != 0:
            raise DemoError(f"demo: the runtime failed (exit {rc}: {summary.get('exit_reason', 'see its log')}; "
                            f"{timing}); see {runtime.log}:\n{_tail(runtime.text)}")
        from gvhc.runtime.log_reader import read_log

        modes = [(e["data"]["from"], e["data"]["to"]) for e in read_log(out / "run.mcap").events if e["kind"] == "mode"]
        if ("RUN", "DAMP") not in modes:
            raise DemoError(f"demo: the remote's Select did not reach the runtime in its time ({timing}); "
                            f"modes {modes}")
    finally:
        if runtime is not None and runtime.poll() is None:
            runtime.stop(signal.SIGINT)
        _stop(server)


def deploy(d: Demo) -> dict:
    from gvhc.controllers.path_follow import load_root_path
    from gvhc.offline.deploy_scene import write_deploy_scene

    o = d.opts
    reference = d.run_dir / "reference.npz"
    choice = find_tracking_policy(reference, o.policies)
    s = d.step("deploy", "the virtual G1 in the recovered scene (its own process, DDS on loopback); the runtime "
                         "against it: remote Start, A, Select; in RUN " + ("the trained policy tracks the recovered "
                         "motion" if choice.policy else "the walking policy follows the recovered path"))
    d.say(f"    policy: {choice.line}")
    scene = write_deploy_scene(d.run_dir)
    path = load_root_path(reference)
    d.say(f"    scene {scene}; recovered root path {path.length:.2f} m in {path.duration_s:.1f} s")
    domain = o.domain if o.domain is not None else 100 + os.getpid() % 100
    pl = plan(o, path.duration_s, o.start_at_s)
    deploy_once(d, scene, reference, pl, domain, policy_args(choice, reference))
    result = {**deployment_result(d, pl, scene), "policy": {
        "tracking_policy": str(choice.policy) if choice.policy else None,
        "sidecar": str(choice.sidecar) if choice.sidecar else None,
        "reference_sha256": choice.reference_sha256, "line": choice.line}}
    d.say(f"    while driven (STAND, RUN): fell {result['fell']}, lowest pelvis {_g(result['min_base_height_m'])} m, "
          f"largest tilt {_g(result['max_tilt_rad'])} rad (the runtime's own min_base_height above also "
          f"counts the DAMP after Select, where the G1 sinks as the real one does)")
    d.done(s, "")
    return result


def deployment_result(d: Demo, pl: Plan, scene: Path) -> dict:
    """The runtime's summary, the virtual G1's counters, and what the log says about modes and falls."""
    from gvhc.robot.scene_file import load_scene
    from gvhc.runtime.log_reader import read_log
    from gvhc.robot.config import load_robot_config

    summary = json.loads((d.out / "run_summary.json").read_text())
    vg = _status(d.out / "virtual_g1.json") or {}
    log = read_log(d.out / "run.mcap")
    modes = [(e["data"]["from"], e["data"]["to"], e["data"]["reason"]) for e in log.events if e["kind"] == "mode"]
    robot = load_robot_config("g1_29dof")
    standing = upright_while_driven(log, float(load_scene(scene).start_pos[2]), robot.safety)
    return {"plan": asdict(pl), "modes": [f"{a}->{b} ({r})" for a, b, r in modes],
            "remote_sequence_ok": [(a, b) for a, b, _ in modes[:3]] == [("PASSIVE", "STAND"), ("STAND", "RUN"),
                                                                          ("RUN", "DAMP")],
            "runtime": {k: summary.get(k) for k in ("duration_s", "ticks", "overruns", "skipped_ticks",
                                                    "safety_events", "safety_ticks_by_code", "run_time_s",
                                                    "final_mode", "exit_reason", "lateness_us_p99",
                                                    "tick_compute_us_p50", "tick_compute_us_p99")},
            "follow": summary.get("follow", {}), **standing,
            "virtual_g1": {k: vg.get(k) for k in ("ticks", "commands_applied", "dropped_bad_crc",
                                                  "dropped_mode_machine", "timeouts", "stalls", "stalled_s",
                                                  "host_steal_s")},
            "host_stall": d.host_stall}


def upright_while_driven(log, ground_z: float, limits) -> dict:
    """Base height above the start's ground and tilt, from the simulator's ground truth, over the ticks in
    STAND or RUN (after Select the robot is in DAMP and sinks, as a G1 does): fell = pelvis lower than the
    robot config's fall height or tilted past its limit (``limits``: its SafetyConfig)."""
    from gvhc.runtime.records import Mode

    gt, md = log.ground_truth, log.mode
    none = {"fell": None, "min_base_height_m": None, "max_tilt_rad": None}
    if not len(gt.get("tick", [])) or not len(md.get("tick", [])):
        return none
    driven = md["tick"][np.isin(md["mode"], [int(Mode.STAND), int(Mode.RUN)])]
    sel = np.isin(gt["tick"], driven)
    if not sel.any():
        return none
    height = gt["pos_w"][sel, 2] - ground_z
    q = gt["quat_wxyz"][sel]
    tilt = spatial.tilt(q)
    fell = height.min() < limits.fall_height_m or tilt.max() > limits.max_tilt_rad
    return {"fell": bool(fell), "min_base_height_m": float(height.min()),
            "max_tilt_rad": float(tilt.max())}


def report(d: Demo) -> None:
    s = d.step("report", "the HTML report of the log (plots, mode timeline, safety events, timing)")
    d.gvhc("report", "report", d.out / "run.mcap", "--out", d.out / "report.html",
           "--foxglove-layout", d.out / "report.foxglove.json")
    d.done(s)


# ------------------------------------------------------------------------------------------- summary

RECON_KEYS = ("ate_m", "rpe_trans_m", "rpe_rot_deg", "gravity_err_deg", "scale_err_rel", "chamfer_m", "fscore_5cm",
              "frames_registered", "frames")
MOTION_KEYS = ("joint_mae_deg", "root_pos_err_m", "root_rot_err_deg", "contact_f1", "foot_penetration_max_m",
               "frames_trusted", "frames", "world_scale")


def artifacts(d: Demo, gt: Path) -> dict:
    out, run = d.out, d.run_dir
    paths = {"synthetic_video": gt / "video.mp4", "ground_truth": gt, "run_dir": run, "scene_mesh": run / "scene.stl",
             "scene_file": run / "scene.xml", "deploy_scene": run / "scene_reference.xml",
             "motion": run / "motion.npz", "reference": run / "reference.npz",
             "eval_reconstruction": out / "eval_reconstruction.json", "eval_motion": out / "eval_motion.json",
             "log": out / "run.mcap", "run_summary": out / "run_summary.json", "report": out / "report.html",
             "foxglove_layout": out / "report.foxglove.json", "virtual_g1_status": out / "virtual_g1.json",
             "logs": out / "logs"}
    if d.opts.videos:
        paths.update(stage_videos=run / "videos", stage_summary=run / "summary.html",
                     reference_video=out / "reference.mp4")
    return {k: str(v) for k, v in paths.items()}


def write_summary(d: Demo, gt: Path, cached: bool, recon: dict, motion: dict, dep: dict, total_s: float) -> dict:
    rt, f = dep["runtime"], dep["follow"]
    summary = {
        "options": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(d.opts).items()},
        "synthetic_video_cached": cached,
        "reconstruction": {k: recon.get(k) for k in RECON_KEYS},
        "motion": {k: motion.get(k) for k in MOTION_KEYS},
        "policy": dep["policy"],
        "path_following": f,
        "deployment": dep,
        "headline": {
            "reconstruction_ate_m": recon.get("ate_m"), "reconstruction_chamfer_m": recon.get("chamfer_m"),
            "reconstruction_scale_err_rel": recon.get("scale_err_rel"),
            "motion_joint_mae_deg": motion.get("joint_mae_deg"), "motion_root_pos_err_m": motion.get("root_pos_err_m"),
            "path_cross_track_m_mean": f.get("cross_track_m_mean"),
            "path_cross_track_m_max": f.get("cross_track_m_max"),
            "path_progress": f.get("progress"), "path_final_distance_to_end_m": f.get("final_distance_to_end_m"),
            "ticks": rt.get("ticks"), "overruns": rt.get("overruns"), "safety_events": rt.get("safety_events"),
            "fell": dep.get("fell"), "remote_sequence_ok": dep.get("remote_sequence_ok")},
        "steps_s": {s.name: round(s.seconds, 2) for s in d.steps},
        "total_s": round(total_s, 2),
        "artifacts": artifacts(d, gt),
    }
    (d.out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def _g(v, fmt: str = ".3g") -> str:
    return "n/a" if v is None else (format(v, fmt) if isinstance(v, float) else str(v))


def print_summary(d: Demo, s: dict) -> None:
    h, a = s["headline"], s["artifacts"]
    say = d.say
    say("\n== GVHC demo: done in " + f"{s['total_s']:.0f} s  (" +
        ", ".join(f"{k} {v:.0f} s" for k, v in s["steps_s"].items()) + ")")
    say(f"  reconstruction  camera ATE {_g(h['reconstruction_ate_m'])} m, scene Chamfer "
        f"{_g(h['reconstruction_chamfer_m'])} m, scale error {_g(h['reconstruction_scale_err_rel'])}")
    say(f"  motion          joint MAE {_g(h['motion_joint_mae_deg'])} deg, root position error "
        f"{_g(h['motion_root_pos_err_m'])} m")
    say(f"  policy          {s['policy']['line']}")
    say(f"  path following  cross-track mean {_g(h['path_cross_track_m_mean'])} m, max "
        f"{_g(h['path_cross_track_m_max'])} m, progress {_g(h['path_progress'])}, final distance to the end "
        f"{_g(h['path_final_distance_to_end_m'])} m")
    say(f"  deployment      ticks {h['ticks']}, overruns {h['overruns']}, safety events {h['safety_events']}, "
        f"fell {h['fell']} (in STAND/RUN), remote PASSIVE->STAND->RUN->DAMP "
        f"{'ok' if h['remote_sequence_ok'] else 'NOT SEEN'}")
    if s["deployment"].get("host_stall"):
        say(f"  NOT RUN TO ITS END: {s['deployment']['host_stall']}")
    say("  where:")
    for key in ("synthetic_video", "run_dir", "stage_summary", "stage_videos", "reference_video", "deploy_scene",
                "log", "report", "logs"):
        if key in a:
            say(f"    {key:<16} {a[key]}")
    say(f"    {'summary':<16} {d.out / 'summary.json'}")


def verdict(s: dict) -> str:
    """'' when the deployment did what the demo shows, else what went wrong. A dry run a host stall ended
    (the watchdog damped; see deploy/host_stall.py) is judged by ``main`` apart: it is not the runtime's
    failure, and it is not a pass."""
    h = s["headline"]
    if s["deployment"].get("host_stall"):
        return ""
    bad = []
    if not h["remote_sequence_ok"]:
        bad.append("the modes did not go PASSIVE -> STAND -> RUN -> DAMP: " + ", ".join(s["deployment"]["modes"]))
    if h["fell"] is not False:
        bad.append("the robot fell (or no ground truth was logged)")
    return "; ".join(bad)


def run_demo(o: DemoOptions) -> dict:
    t0 = time.perf_counter()
    o.out.mkdir(parents=True, exist_ok=True)
    (o.out / "logs").mkdir(exist_ok=True)
    (o.out / "summary.json").unlink(missing_ok=True)  # a run that fails part-way leaves no old summary behind
    d = Demo(o)
    d.say(f"== GVHC demo: video -> scene + motion -> a G1 following it, over DDS, in {o.out}")
    gt, cached = render_video(d)
    reconstruct(d, gt)
    recover_motion(d)
    recon, motion = evaluate(d, gt)
    dep = deploy(d)
    report(d)
    s = write_summary(d, gt, cached, recon, motion, dep, time.perf_counter() - t0)
    print_summary(d, s)
    return s


def parse_args(argv: list[str] | None = None) -> DemoOptions:
    p = argparse.ArgumentParser(prog="python -m gvhc.app.demo", description=__doc__.split("\n")[0])
    dflt = DemoOptions()
    p.add_argument("--out", type=Path, default=dflt.out)
    p.add_argument("--scene", default=dflt.scene)
    p.add_argument("--frames", type=int, default=dflt.frames)
    p.add_argument("--fps", type=float, default=dflt.fps)
    p.add_argument("--width", type=int, default=dflt.width)
    p.add_argument("--height", type=int, default=dflt.height)
    p.add_argument("--seed", type=int, default=dflt.seed)
    p.add_argument("--gaps", default=dflt.gaps)
    p.add_argument("--no-videos", action="store_true", help="skip the stage videos and the reference render")
    p.add_argument("--start-at", type=float, default=dflt.start_at_s, help="the remote's Start [s after the "
                   "virtual G1 is up]")
    p.add_argument("--domain", type=int, default=None, help="DDS domain id (default: 100 + pid %% 100)")
    p.add_argument("--live", metavar="[HOST:]PORT", help="stream the deployment to Foxglove (WebSocket, loopback)")
    p.add_argument("--policies", type=Path, default=dflt.policies, help="where a trained tracking policy for the "
                   "recovered reference is looked for (a sidecar JSON with its sha256; make train-gpu)")
    a = p.parse_args(argv)
    return DemoOptions(out=a.out, scene=a.scene, frames=a.frames, fps=a.fps, width=a.width, height=a.height,
                       seed=a.seed, gaps=a.gaps, videos=not a.no_videos, start_at_s=a.start_at, domain=a.domain,
                       live=a.live, policies=a.policies)


HOST_STALL_EXIT = 3  # every step ran; the dry run was ended safe by a measured host stall (reported)


def main(argv: list[str] | None = None) -> int:
    try:
        s = run_demo(parse_args(argv))
    except GvhcError as e:
        print(f"\ngvhc demo: error: {e}", file=sys.stderr)
        return 2
    bad = verdict(s)
    if bad:
        print(f"\ngvhc demo: FAILED: {bad} (see the report)", file=sys.stderr)
        return 1
    if s["deployment"].get("host_stall"):
        print(f"\ngvhc demo: the dry run ended safe on a host stall, not run to its end: "
              f"{s['deployment']['host_stall']}", file=sys.stderr)
        return HOST_STALL_EXIT
    return 0


if __name__ == "__main__":
    sys.exit(main())
