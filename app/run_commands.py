"""`gvhc run` and `gvhc sim-server`: the runtime and the virtual G1 from the command line."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from gvhc.runtime.errors import GvhcError

_T0 = time.time()  # for the start-up figure: first tick minus this (the interpreter start precedes it)


def _process_start() -> float:
    try:
        import psutil

        return psutil.Process().create_time()
    except Exception:  # psutil missing or /proc unreadable: fall back to our own import time
        return _T0


def cmd_run(a: argparse.Namespace) -> int:
    import math
    import resource

    for flag, v in (("--rate", a.rate), ("--duration", a.duration), ("--physics-dt", a.physics_dt)):
        if not (math.isfinite(v) and v > 0):
            raise GvhcError(f"{flag} {v}: expected a finite number > 0")

    from gvhc.controllers.velocity_command import parse_command
    from gvhc.deploy.wiring import RunOptions, WireOptions, build_run

    wire = WireOptions(domain=a.domain, interface=a.interface, zenoh_mode=a.zenoh_mode, listen=tuple(a.listen or ()),
                       connect=tuple(a.connect or ()), arm=a.arm, observe=a.observe, shadow=a.shadow,
                       check_crc=not a.no_crc_check, sim_ground_truth=a.sim_ground_truth,
                       foreign_publisher=a.foreign_publisher,
                       preflight_rate_hz=a.preflight_rate_hz, peer=a.peer)
    if a.bridge in ("dds", "zenoh") and a.lockstep:
        raise GvhcError(f"--lockstep needs the in-process simulator; --bridge {a.bridge} runs on the wall clock")
    from gvhc.bridges.peers import PEERS

    opts = RunOptions(
        robot=a.robot or PEERS[a.peer].robot, bridge=a.bridge, policy=a.policy, policy_config=a.policy_config,
        command=parse_command(a.command), duration_s=a.duration, lockstep=a.lockstep, tick_dt=1.0 / a.rate,
        physics_dt=a.physics_dt, pd_model=a.pd_model, scene=a.scene, initial_pose=a.initial_pose,
        sim_privileged=a.sim_privileged, schedule=a.schedule,
        log=a.log, status=a.status, wire=wire,
        operator=a.operator, watchdog_ticks=a.watchdog_ticks, osqp_filter=a.osqp_filter,
        operator_zenoh=tuple(a.operator_connect or ()), operator_listen=tuple(a.operator_listen or ()),
        operator_credentials=a.operator_credentials, live=a.live, follow=a.follow,
    )
    if a.log is not None and not a.log.parent.is_dir():
        raise GvhcError(f"--log {a.log}: directory {a.log.parent} does not exist")
    rt_opts = _realtime_options(a, default_require=a.arm and a.bridge in ("dds", "zenoh"))
    rt_report = None
    if not (a.lockstep and a.bridge == "mujoco"):  # every wall-clock run asks for real-time scheduling
        rt_report = _prepare_realtime(rt_opts, "runtime")
        opts.realtime, opts.require_realtime = rt_report.to_dict(), rt_opts.require
    run = build_run(opts)
    summary: dict = {}
    adopter = None
    if rt_report is not None:
        from gvhc.runtime.realtime import ThreadAdopter, enter_tick

        opts.realtime = enter_tick(rt_opts, rt_report).to_dict()
        adopter = ThreadAdopter(rt_report)  # the threads a transport starts later (a Zenoh link's) join too
    try:
        run.runtime.run(opts.duration_s)
    except KeyboardInterrupt:  # the loop sent damping on its way out and recorded why it ended
        pass
    finally:
        if adopter is not None:
            adopter.stop()
            opts.realtime = rt_report.to_dict()  # with the threads raised during the run
        st = run.runtime.stats
        startup = (st.first_tick_wall - _process_start()) if st.first_tick_wall else None
        summary = run.runtime.summary(startup_s=startup)
        summary["rss_peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        summary["heavy_modules_loaded"] = [m for m in ("torch", "open3d") if m in sys.modules]
        summary["realtime"] = opts.realtime or {"realtime": False, "line": "lockstep (simulated time)"}
        if run.follower is not None:
            summary["follow"] = run.follower.summary()
        run.close(summary)
    if a.summary_json:
        Path(a.summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    keys = ("duration_s", "ticks", "overruns", "skipped_ticks", "fell", "min_base_height_m",
            "mean_forward_speed_mps", "safety_events", "tick_compute_us_p50", "tick_compute_us_p99",
            "policy_tick_compute_us_p99", "lateness_us_p99", "startup_s", "rss_peak_mb", "final_mode")
    print(" ".join(f"{k}={_fmt(summary.get(k))}" for k in keys))
    if "follow" in summary:
        print("follow: " + " ".join(f"{k}={_fmt(v)}" for k, v in summary["follow"].items()))
    if not summary.get("ok", True):
        # the exit status tells the truth: the robot was lost, fell or was forced to damping by safety
        print(f"gvhc: run failed: {summary['exit_reason']}", file=sys.stderr)
        return 1
    return 0


def _realtime_options(a: argparse.Namespace, *, default_require: bool):
    from gvhc.runtime.realtime import RealtimeOptions

    require = default_require if a.require_realtime is None else a.require_realtime
    opts = RealtimeOptions(enabled=not a.no_realtime, priority=a.rt_priority, cpu=a.cpu,
                           lock_memory=not a.no_mlock, require=require and not a.no_realtime)
    opts.validate()
    return opts


def _prepare_realtime(opts, role: str):
    """Real-time scheduling before the run is built (enter_tick raises the threads the build starts); one line on
    stderr for each refusal, with the fix."""
    from gvhc.runtime.realtime import prepare, problem_line

    rep = prepare(opts, role)
    line = problem_line(rep)
    if line is not None:
        print(f"gvhc: {line}", file=sys.stderr, flush=True)
    return rep


def _realtime_args(p: argparse.ArgumentParser, what: str) -> None:
    from gvhc.runtime.realtime import DEFAULT_PRIORITY

    g = p.add_argument_group("real-time scheduling (wall-clock runs)")
    g.add_argument("--rt-priority", type=int, default=DEFAULT_PRIORITY,
                   help=f"SCHED_FIFO priority of the {what} thread (receive threads +1; default {DEFAULT_PRIORITY}, "
                        "below a PREEMPT_RT kernel's interrupt threads)")
    g.add_argument("--cpu", type=int, default=None, help="pin the tick thread to this CPU (default: the last CPU "
                   "for gvhc run, the one before it for gvhc sim-server; -1: no pinning)")
    g.add_argument("--no-realtime", action="store_true", help="normal scheduling (not for a robot)")
    g.add_argument("--no-mlock", action="store_true", help="do not lock the process's memory")
    g.add_argument("--require-realtime", dest="require_realtime", action="store_true", default=None,
                   help="refuse to run without SCHED_FIFO and locked memory (default for --arm)")
    g.add_argument("--allow-normal-priority", dest="require_realtime", action="store_false",
                   help="run armed even when the OS refuses real-time scheduling")


def _fmt(v: object) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _wire_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--domain", type=int, default=0, help="DDS domain id (the robot uses 0)")
    p.add_argument("--interface", default="lo", help="DDS network interface; its sockets are bound to it (default lo: multicast discovery on loopback)")
    p.add_argument("--zenoh-mode", choices=["peer", "client"], default="peer")
    p.add_argument("--listen", action="append", help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--connect", action="append", help="Zenoh endpoint to connect to")


def cmd_sim_server(a: argparse.Namespace) -> int:
    from gvhc.bridges.transport import open_transport
    from gvhc.robot.mujoco_model import SimOptions
    from gvhc.bridges.virtual_g1 import ScriptedRemote, parse_gantry, parse_remote_script, serve
    from gvhc.robot.config import load_robot_config

    robot = load_robot_config(a.robot)
    remote = ScriptedRemote(parse_remote_script(a.remote))
    gantry, release_after_s = parse_gantry(a.gantry)
    rt_opts = _realtime_options(a, default_require=False)
    rt_report = _prepare_realtime(rt_opts, "virtual_g1")
    tr = open_transport(a.transport, domain=a.domain, interface=a.interface, zenoh_mode=a.zenoh_mode,
                        listen=tuple(a.listen or ()), connect=tuple(a.connect or ()), discovery=a.dds_discovery)
    from gvhc.runtime.realtime import ThreadAdopter, enter_tick

    enter_tick(rt_opts, rt_report)
    adopter = ThreadAdopter(rt_report)  # the subscriber and link threads started from here on join too
    pd_model = _sim_pd_model(a)
    print(f"virtual G1 ({robot.name}, {pd_model} PD) serving rt/lowstate over {a.transport} ({rt_report.line()})",
          file=sys.stderr, flush=True)
    try:
        st = serve(robot, tr, duration_s=a.duration, mode_machine=a.mode_machine, cmd_timeout_s=a.cmd_timeout,
                   remote=remote, initial_pose=a.initial_pose, status_path=a.status_json,
                   sim=SimOptions(scene=a.scene, pd_model=pd_model), gantry=gantry,
                   release_after_s=release_after_s, gantry_lift_m=a.gantry_lift)
    finally:
        adopter.stop()
    refused = ", ".join(f"{k} {v}" for k, v in sorted(st.refused.items())) or "none"
    print(f"virtual G1: {st.ticks} ticks, {st.commands_applied} commands applied, {st.dropped_bad_crc} bad CRC, "
          f"{st.dropped_mode_machine} wrong mode_machine, {st.commands_refused} refused ({refused}), "
          f"{st.other_writer_samples} samples of other writers ignored, {len(st.writers)} writer(s), "
          f"{st.timeouts} timeouts", file=sys.stderr)
    return 0


def _sim_pd_model(a: argparse.Namespace) -> str:
    """The virtual G1's motor PD: --pd-model, else the policy's own (what it was trained with), else explicit."""
    if a.pd_model is not None:
        return a.pd_model
    if a.policy is None:
        return "explicit"
    from gvhc.deploy.wiring import trained_pd_model

    return trained_pd_model(a.policy)


def add_run_parsers(sub) -> None:
    """The runtime commands' parsers on the ``gvhc`` subparsers."""
    r = sub.add_parser("run", help="run the fixed-rate runtime against a bridge")
    r.add_argument("--robot", default=None, help="robot config name or YAML path (default g1_29dof; with "
                   "--peer unitree-mujoco: g1_29dof_unitree_mujoco, its gains for that simulator's 5 ms PD)")
    r.add_argument("--bridge", default="mujoco", choices=["mujoco", "dds", "zenoh"],
                   help="mujoco (in-process simulation), dds (the G1's own protocol), zenoh (same bytes)")
    r.add_argument("--policy", type=Path, help="ONNX policy")
    r.add_argument("--policy-config", type=Path, help="policy YAML, unitree_rl_lab deploy.yaml or holosoma_inference "
                                                       "config (its InferenceConfig as JSON/YAML; default: the ONNX "
                                                       "file's own metadata: the project's, mjlab's or holosoma's)")
    r.add_argument("--command", action="append", help="velocity command, e.g. vx=0.5 (repeatable: vy=, wz=)")
    r.add_argument("--duration", type=float, default=10.0, help="seconds of run time")
    r.add_argument("--lockstep", action="store_true", help="simulation time, as fast as possible")
    r.add_argument("--rate", type=float, default=500.0, help="tick rate [Hz]")
    r.add_argument("--physics-dt", type=float, default=0.002, help="simulation step [s]")
    r.add_argument("--pd-model", choices=["explicit", "implicit"], default=None,
                   help="simulated motor PD (default: the policy's own: its metadata pd_model, mjlab's and a "
                        "unitree_rl_lab deploy.yaml's implicit, else explicit)")
    r.add_argument("--scene", type=Path, help="terrain and start pose for the simulator (e.g. RUN_DIR/scene.xml)")
    r.add_argument("--initial-pose", choices=["default", "zero"], default="default")
    r.add_argument("--sim-privileged", action="store_true",
                   help="--bridge mujoco: give the policy what a G1 cannot measure (base_lin_vel) from the "
                        "simulator's ground truth; such a policy cannot be armed on a robot")
    r.add_argument("--schedule", default=None, help="scripted modes, e.g. stand@0,run@2 (default: stand@0, "
                   "and run@2 when a policy is given)")
    r.add_argument("--operator", choices=["schedule", "remote", "keyboard", "zenoh"], default="schedule",
                   help="who drives the modes and the velocity command: --schedule, the G1 remote (Start, A, "
                        "Select; sticks), the keyboard (s r d/space, w x a z q e), or Zenoh keys gvhc/operator/*")
    r.add_argument("--operator-connect", action="append", help="Zenoh endpoint for --operator zenoh to connect to")
    r.add_argument("--operator-listen", action="append", help="Zenoh endpoint --operator zenoh listens on "
                   "(default tcp/127.0.0.1:7448 when it connects nowhere: loopback only)")
    r.add_argument("--operator-credentials", type=Path, help="zenoh user:password file: only peers that "
                   "authenticate as one of its users reach the operator keys (the first line is the runtime's own)")
    _wire_args(r)
    r.add_argument("--arm", action="store_true", help="dds/zenoh: confirm that commands may be published")
    r.add_argument("--observe", action="store_true", help="dds/zenoh: subscribe and log, never publish")
    r.add_argument("--shadow", action="store_true", help="dds/zenoh: compute and log commands, publish nothing")
    r.add_argument("--no-crc-check", action="store_true", help="accept states with a bad CRC")
    r.add_argument("--foreign-publisher", choices=["damp", "alert"], default="damp",
                   help="another process publishing rt/lowcmd while armed: damp at once (default) or only alert")
    r.add_argument("--preflight-rate-hz", type=float, default=None, help="state rate the pre-flight expects "
                   "before arming (default: the peer's: the G1's 500 Hz, unitree_mujoco's 200 Hz; lower only for "
                   "dry runs against the virtual G1 on a loaded host)")
    r.add_argument("--peer", choices=["g1", "unitree-mujoco"], default="g1",
                   help="who publishes rt/lowstate: g1 (default: a G1 or gvhc sim-server) or unitree-mujoco "
                        "(Unitree's Python simulator: accepts its CRC 0, mode_machine 0 and tick 0, expects 200 Hz "
                        "states and damps after 0.05 s without one; --bridge dds on --interface lo only)")
    r.add_argument("--sim-ground-truth", action="store_true", help="read the virtual G1's ground truth")
    r.add_argument("--watchdog-ticks", type=int, help="ticks without fresh state before damping (default: robot config)")
    r.add_argument("--osqp-filter", action="store_true", help="project commands onto the linearized constraints (OSQP)")
    r.add_argument("--log", type=Path, help="MCAP log file to write")
    r.add_argument("--live", metavar="[HOST:]PORT", help="stream the ticks to Foxglove (WebSocket, e.g. 8765: "
                   "127.0.0.1 unless a host is given)")
    r.add_argument("--summary-json", type=Path, help="write the run summary here")
    r.add_argument("--follow", type=Path, metavar="REFERENCE_NPZ", help="steer the velocity policy along the "
                   "reference's root path (e.g. RUN_DIR/reference.npz) from the simulator's base pose; the "
                   "operator (--schedule, --operator remote) still drives the modes")
    r.add_argument("--status", dest="status", action="store_true", default=None, help="live status line")
    r.add_argument("--no-status", dest="status", action="store_false")
    _realtime_args(r, "tick")
    r.set_defaults(func=cmd_run)

    sv = sub.add_parser("sim-server", help="the virtual G1: MuJoCo behind the real wire protocol")
    sv.add_argument("--robot", default="g1_29dof")
    sv.add_argument("--transport", choices=["dds", "zenoh"], default="dds")
    sv.add_argument("--scene", type=Path, help="terrain and start pose (e.g. RUN_DIR/scene.xml)")
    sv.add_argument("--pd-model", choices=["explicit", "implicit"], default=None,
                    help="simulated motor PD (default: --policy's own: its metadata pd_model, mjlab's and a "
                         "unitree_rl_lab export directory's implicit, else explicit)")
    sv.add_argument("--policy", type=Path, help="the policy that will be deployed: its PD model becomes the "
                                               "simulated one (its ONNX metadata; mjlab's and a unitree_rl_lab "
                                               "export directory's: implicit)")
    _wire_args(sv)
    sv.add_argument("--mode-machine", type=int, default=None, help="report and require this (default: config)")
    sv.add_argument("--cmd-timeout", type=float, default=0.1, help="zero torque after this long without commands [s]")
    sv.add_argument("--remote", default="", help="scripted remote, e.g. start@1,a@4,ly=0.6@5,select@20")
    sv.add_argument("--initial-pose", choices=["default", "zero"], default="default")
    sv.add_argument("--duration", type=float, default=None, help="seconds to serve (default: until SIGTERM)")
    sv.add_argument("--status-json", type=Path, help="write counters here (updated every 50 ms)")
    sv.add_argument("--gantry", nargs="+", default=["release-after", "2.5"], metavar="MODE",
                    help="hold (hangs the whole run), release-after S (default 2.5: lowered S seconds after the "
                         "first standing command, into a standing command only), none (starts on the floor)")
    sv.add_argument("--gantry-lift", type=float, default=0.0, metavar="M",
                    help="hang the base M metres above its standing height, feet off the floor (default 0: the "
                         "gantry holds it with its feet on the floor); e.g. 0.1 for gvhc probe")
    sv.add_argument("--dds-discovery", choices=["multicast", "unicast"], default="multicast",
                    help="DDS discovery on the interface: multicast (default; meets Unitree's SDK on lo) or "
                         "unicast (fixed peers, for a kernel whose lo drops multicast; the runtime must match)")
    _realtime_args(sv, "simulation")
    sv.set_defaults(func=cmd_sim_server)

