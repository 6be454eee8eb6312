"""The composition root: a run put together from its options (robot config, bridge, controllers, mode
machine, safety, log) and the seams a test or a tool adds through.

The CLI, the tests, the benchmarks and `gvhc check` all build runs here, so a run in a test is the run a
user gets; nothing patches the finished Runtime. The seams (ARCHITECTURE.md):
  wrap_bridge(parts) -> the bridge the loop talks to (the opened one stays ``Run.bridge`` and is closed);
  operators: operators, or factories of one from ``parts``, after the configured ones;
  log: a TickLog, or a factory of one from ``parts``, instead of the one ``--log`` / ``--live`` opens;
  wrap_policy(policy) -> what RUN's policy controller calls (``act``, ``reset``, ``n_recurrent``, ...);
  controllers: {Mode.STAND or Mode.RUN: factory(parts) -> Controller}: a tool's own controller for that mode
    (gvhc probe's excitation); PASSIVE, DAMP and ESTOP stay the run's own.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from gvhc.runtime.contracts import Bridge, Controller, Operator, SimBridge, TickLog
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.loop import Runtime
from gvhc.runtime.onnx_policy import OnnxPolicy
from gvhc.runtime.policy_config import PRIVILEGED_TERMS, VELOCITY_TERMS, PolicyConfig, load_policy_config
from gvhc.runtime.records import Mode
from gvhc.robot.config import RobotConfig, load_robot_config


@dataclass(slots=True)
class RunOptions:
    robot: str = "g1_29dof"
    bridge: str = "mujoco"
    policy: Path | None = None
    policy_config: Path | None = None
    command: tuple[float, float, float] = (0.0, 0.0, 0.0)
    duration_s: float = 10.0
    lockstep: bool = True
    tick_dt: float = 0.002
    physics_dt: float = 0.002
    # the simulator's motor model; None: the one the policy was trained with (trained_pd_model), else explicit
    pd_model: str | None = None
    scene: Path | None = None  # a scene file (robot/scene_file.py), e.g. RUN_DIR/scene.xml
    initial_pose: str = "default"
    sim_privileged: bool = False  # the simulator gives what a G1 cannot measure (base_lin_vel): sim only
    schedule: str | None = None  # None: stand@0, and run@2 when a policy is given
    log: Path | None = None
    status: bool | None = None  # the one-line status on stderr; None: when stderr is a terminal
    wire: WireOptions | None = None  # for --bridge dds / zenoh
    operator: str = "schedule"  # schedule | remote | keyboard | zenoh
    operator_zenoh: tuple[str, ...] = ()  # endpoints the zenoh operator session connects to
    # endpoints it listens on (default: 127.0.0.1 only, when it connects nowhere); credentials: a zenoh
    # user:password file - only peers that authenticate as one of its users reach the operator keys
    operator_listen: tuple[str, ...] = ()
    operator_credentials: Path | None = None
    watchdog_ticks: int | None = None  # override the robot config's safety.watchdog_ticks
    osqp_filter: bool = False  # the optional OSQP command filter (see safety/osqp_filter.py)
    live: str | None = None  # "[HOST:]PORT": stream the ticks to a Foxglove live view (replay/live_feed.py)
    follow: Path | None = None  # a reference.npz: steer the velocity policy along its root path
    # the scheduling this process obtained (gvhc_runtime/realtime.py, RealtimeReport.to_dict()): goes into
    # the log's metadata and the pre-flight; require_realtime makes the pre-flight refuse without it
    realtime: dict | None = None
    require_realtime: bool = False


LOST_STATE_S = 0.5  # the runtime's default (Runtime.lost_state_s)
OPERATOR_LISTEN = "tcp/127.0.0.1:7448"  # --operator zenoh with no endpoint: loopback only


@dataclass(slots=True)
class WireOptions:
    """How to reach a G1 (real or virtual) over its low-level protocol."""

    domain: int = 0
    interface: str = "lo"
    zenoh_mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    arm: bool = False  # explicit confirmation to publish commands
    observe: bool = False  # subscribe and log only; controllers idle
    shadow: bool = False  # run everything, publish nothing
    check_crc: bool = True
    # another process publishing rt/lowcmd while armed: "damp" (at once, the default) or "alert" (log only)
    foreign_publisher: str = "damp"
    sim_ground_truth: bool = False  # the virtual G1 publishes its ground truth for evaluation
    preflight_s: float = 1.0
    # the state rate the pre-flight expects (70 % must arrive); None: the peer's (the G1's 500 Hz); a dry run
    # against the virtual G1 on a shared VM whose host stalls both processes may ask less
    preflight_rate_hz: float | None = None
    # who is on the other end (bridges/peers.py): "g1" (a G1 or the virtual G1) or "unitree-mujoco"
    # (Unitree's Python simulator: CRC 0, mode_machine 0, tick 0 accepted; loopback only)
    peer: str = "g1"


def check_command_range(cmd: tuple[float, float, float], policy: PolicyConfig) -> None:
    """--command must lie inside the policy's own range: a value outside it is an error, not a clamp."""
    lo, hi = policy.command.lo, policy.command.max
    for name, v, a, b in zip(("vx", "vy", "wz"), cmd, lo, hi):
        if not a <= v <= b:
            raise ConfigError(f"--command {name}={v:g}: outside the policy's range {name} [{a:g}, {b:g}] "
                              f"({policy.source})")


def check_policy_rate(policy: PolicyConfig, tick_dt: float, *, state_rate_hz: float | None = None,
                      peer: str = "") -> None:
    """The policy's period against the run's, before anything is opened: a policy step is a whole number of
    ticks, and (on a wire) no faster than the states the robot sends. The refusal names both rates."""
    hz, tick_hz = 1.0 / policy.policy_dt, 1.0 / tick_dt
    ratio = policy.policy_dt / tick_dt
    if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-6:
        raise ConfigError(f"policy {policy.source}: runs at {hz:g} Hz (policy_dt {policy.policy_dt:g} s), the runtime "
                          f"ticks at {tick_hz:g} Hz (--rate): a policy step must be a whole number of ticks, not "
                          f"{ratio:.4g}; give a --rate that is a multiple of {hz:g}")
    if state_rate_hz is not None and hz > state_rate_hz * (1.0 + 1e-9):
        raise ConfigError(f"policy {policy.source}: runs at {hz:g} Hz, faster than the {state_rate_hz:g} Hz states "
                          f"{peer or 'the robot'} sends: it would act on states it has already seen")


@dataclass(frozen=True, slots=True)
class Parts:
    """What a seam's factory may use, built before the loop is assembled."""

    robot: RobotConfig
    bridge: Bridge  # the bridge the run opened (before wrap_bridge)
    policy_controller: object | None  # RUN's PolicyController, when a policy was given


OperatorSeam = Operator | Callable[[Parts], Operator]
LogSeam = TickLog | Callable[[Parts], TickLog]


@dataclass(slots=True)
class Run:
    """Everything one run holds; close() releases the bridge and the log."""

    robot: RobotConfig
    runtime: Runtime
    bridge: Bridge  # the bridge the run opened (the loop's may wrap it: wrap_bridge)
    policy_cfg: PolicyConfig | None
    log: object | None
    closers: list = field(default_factory=list)  # other things the run opened (an operator's session)
    follower: object | None = None  # the path follower of --follow (its summary() goes into the run's)
    policy_controller: object | None = None  # RUN's PolicyController, when a policy was given

    @property
    def sim(self) -> SimBridge:
        """The opened bridge as the simulator it is (model, data, reset, ...); an error for a wire bridge."""
        if not isinstance(self.bridge, SimBridge):
            raise ConfigError(f"this run's bridge ({type(self.bridge).__name__}) is not a simulator")
        return self.bridge

    def close(self, summary: dict | None = None) -> None:
        try:
            if self.log is not None:
                self.log.close(summary)
        finally:
            for close in self.closers:
                close()
            self.bridge.close()


def resolved(opts: RunOptions) -> RunOptions:
    """``opts`` with every default that depends on the rest filled in: what the run, its log metadata and
    a replay of it see (the same for gvhc run, a test and gvhc check)."""
    pd_model = opts.pd_model
    if pd_model is None:
        pd_model = (trained_pd_model(opts.policy, opts.policy_config) if opts.policy is not None and opts.bridge == "mujoco"
                    else "explicit")
    schedule = opts.schedule if opts.schedule is not None else ("stand@0,run@2" if opts.policy else "stand@0")
    status = opts.status if opts.status is not None else sys.stderr.isatty()
    return dataclasses.replace(opts, pd_model=pd_model, schedule=schedule, status=status)


def trained_pd_model(policy: Path, config: Path | None = None) -> str:
    """The simulator PD a policy (ONNX or export directory, with its --policy-config) was trained with: its
    metadata's 'pd_model', else its format's (mjlab's and unitree_rl_lab's deploy.yaml: Isaac Lab's implicit),
    else explicit (also for a path that is not there: loading it names that error)."""
    from gvhc.runtime.config_files import load_mapping
    from gvhc.runtime.onnx_policy import read_metadata
    from gvhc.runtime.policy_contract import pd_model_of
    from gvhc.runtime.unitree_rl_lab_deploy import is_deploy_yaml

    onnx, config = policy_files(policy, config)
    if not onnx.is_file():
        return "explicit"
    deploy = config is not None and config.is_file() and is_deploy_yaml(load_mapping(config))
    return pd_model_of(read_metadata(onnx), deploy_yaml=deploy)


def policy_files(path: Path, config: Path | None) -> tuple[Path, Path | None]:
    """(ONNX, config or None) of ``--policy X [--policy-config C]``. X may be a directory as unitree_rl_lab
    exports one: its policy.onnx (or exported/policy.onnx) and deploy.yaml (or params/deploy.yaml)."""
    path = Path(path)
    if not path.is_dir():
        return path, config
    onnx = next((p for p in (path / "policy.onnx", path / "exported" / "policy.onnx") if p.is_file()), None)
    if onnx is None:
        raise ConfigError(f"{path}: a policy directory needs policy.onnx or exported/policy.onnx")
    if config is None:
        config = next((p for p in (path / "deploy.yaml", path / "params" / "deploy.yaml") if p.is_file()), None)
    return onnx, config


def load_policy(robot: RobotConfig, path: Path, config: Path | None) -> OnnxPolicy:
    path, config = policy_files(path, config)
    cfg = load_policy_config(config, robot.joint_names, onnx_path=path) if config is not None else None
    policy = OnnxPolicy(path, cfg)
    for name in policy.cfg.joint_names + (policy.cfg.hold.joint_names if policy.cfg.hold else []):
        robot.index_of(name, where=f"policy config {policy.cfg.source}")
    locked = [j for j in policy.cfg.joint_names if j in robot.locked_joints]
    if locked:  # the DoF variant: a 29-DoF policy on a 23-DoF G1 would command joints that do not move
        raise ConfigError(f"policy {policy.cfg.source} drives {locked}, which robot {robot.name} locks "
                          f"({robot.n - len(robot.locked_joints)} DoF): a policy for another DoF variant of the G1")
    return policy


def _peer(opts: RunOptions):
    """The wire peer's profile (None for the in-process simulator), refused where it cannot be right."""
    if opts.bridge not in ("dds", "zenoh"):
        if opts.wire is not None and opts.wire.peer != "g1":
            raise ConfigError(f"--peer {opts.wire.peer}: a peer is on a wire; use --bridge dds")
        return None
    from gvhc.bridges.peers import peer_profile

    w = opts.wire or WireOptions()
    return peer_profile(w.peer, interface=w.interface, transport=opts.bridge)


def _make_bridge(robot: RobotConfig, opts: RunOptions, peer):
    if opts.bridge == "mujoco":
        from gvhc.bridges.mujoco_bridge import MujocoBridge
        from gvhc.robot.mujoco_model import SimOptions

        return MujocoBridge(robot, SimOptions(dt=opts.physics_dt, pd_model=opts.pd_model, scene=opts.scene),  # type: ignore[arg-type]
                            lockstep=opts.lockstep, initial_pose=opts.initial_pose,  # type: ignore[arg-type]
                            privileged=opts.sim_privileged)
    if opts.bridge in ("dds", "zenoh"):
        from gvhc.bridges.g1_bridge import G1Bridge
        from gvhc.bridges.transport import open_transport

        w = opts.wire or WireOptions()
        if not (w.arm or w.observe or w.shadow):
            raise ConfigError(f"--bridge {opts.bridge}: commanding a robot needs an explicit --arm "
                              f"(or --observe / --shadow, which publish nothing)")
        tr = open_transport(opts.bridge, domain=w.domain, interface=w.interface, zenoh_mode=w.zenoh_mode,  # type: ignore[arg-type]
                            listen=w.listen, connect=w.connect)
        return G1Bridge(robot, tr, publish=w.arm and not (w.observe or w.shadow), check_crc=w.check_crc,
                        sim_ground_truth=w.sim_ground_truth, peer=peer)
    raise ConfigError(f"--bridge {opts.bridge!r}: valid bridges: mujoco, dds, zenoh")


def _policy_file_meta(path: Path) -> str:
    """JSON {path, sha256} of the policy file, so a replay finds it and can tell if it changed since."""
    import hashlib

    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return json.dumps({"path": str(Path(path).resolve()), "sha256": digest})


def _foreign_publisher_monitor(bridge):
    def check(t: float) -> dict | None:
        n = bridge.foreign_publishers_seen()
        return {"code": "foreign_lowcmd", "message": f"{n} rt/lowcmd samples from another publisher"} if n else None

    return check


def _foreign_publisher_check(bridge, damp: bool):
    """Per tick: another writer on rt/lowcmd is the most dangerous thing on this wire -> DAMP (or an alert
    only, when so configured), naming the writer."""
    from gvhc.safety.verdict import Level, Verdict

    level = Level.DAMP if damp else Level.CLAMPED

    def check(t: float):
        who = bridge.foreign_publisher()
        if who is None:
            return None
        return Verdict(level, "foreign_lowcmd", f"another process publishes rt/lowcmd: {', '.join(who['writers'])} "
                       f"({who['samples']} samples)", (), {"samples": float(who["samples"])})

    return check


def _make_follower(opts: RunOptions, robot: RobotConfig, bridge, policy: OnnxPolicy | None, policy_ctl):
    """The --follow operator: the velocity command steered along the reference's root path from the
    bridge's base pose (the simulator's ground truth: nothing on a real G1 measures its position)."""
    from gvhc.controllers.path_follow import FollowConfig, FollowOperator, load_root_path

    if policy is None or policy_ctl is None:
        raise ConfigError("--follow steers a velocity-command policy: give --policy")
    if any(opts.command):
        raise ConfigError("--follow and --command both set the velocity command: give one of them")
    if not any(term.name in VELOCITY_TERMS for term in policy.cfg.observations):
        raise ConfigError(f"--follow: policy {policy.path} reads no velocity_command (it cannot be steered)")
    if opts.bridge in ("dds", "zenoh") and not (opts.wire and opts.wire.sim_ground_truth):
        raise ConfigError(f"--follow needs the base position: with --bridge {opts.bridge} add --sim-ground-truth "
                          f"(the virtual G1's; a real G1 reports no position)")
    limits = tuple(min(a, b) for a, b in zip(FollowConfig().max_cmd, policy.cfg.command.max))
    return FollowOperator(load_root_path(opts.follow, body=robot.base_body), policy_ctl.velocity, bridge.ground_truth,
                          FollowConfig(max_cmd=limits), update_dt=policy.cfg.policy_dt)  # type: ignore[arg-type]


def build_run(opts: RunOptions, *, wrap_bridge: Callable[[Parts], Bridge] | None = None,
              operators: Sequence[OperatorSeam] = (), log: LogSeam | None = None,
              wrap_policy: Callable[[OnnxPolicy], OnnxPolicy] | None = None,
              controllers: dict[Mode, Callable[[Parts], Controller]] | None = None) -> Run:
    """The run of ``opts`` (its defaults filled in by :func:`resolved`), with the seams of the module
    docstring."""
    from gvhc.controllers.damping import DampingController, PassiveController
    from gvhc.controllers.modes import ModeMachine, ScheduledOperator, check_schedule, parse_schedule
    from gvhc.controllers.policy import PolicyController, stand_pose
    from gvhc.controllers.stand import StandController
    from gvhc.safety.layer import SafetyLayer
    from gvhc.safety.model_rules import BalanceRule, SelfCollisionRule
    from gvhc.robot.pin_model import PinModel

    opts = resolved(opts)
    robot = load_robot_config(opts.robot)
    peer = _peer(opts)
    # a peer slow by design states its stale-state timeout in seconds; --watchdog-ticks still wins
    watchdog = opts.watchdog_ticks if opts.watchdog_ticks is not None or peer is None else \
        peer.watchdog_ticks(opts.tick_dt)
    if watchdog is not None:
        if not 1 <= watchdog < round(LOST_STATE_S / opts.tick_dt):
            raise ConfigError(f"--watchdog-ticks {watchdog}: expected 1 .. "
                              f"{round(LOST_STATE_S / opts.tick_dt) - 1} (it must fire before the robot counts as "
                              f"lost after {LOST_STATE_S:g} s without state)")
        safety_cfg = robot.safety.model_copy(update={"watchdog_ticks": watchdog})
        robot = robot.model_copy(update={"safety": safety_cfg})
    schedule = parse_schedule(opts.schedule)
    if opts.operator == "schedule":
        check_schedule(schedule)
    policy = load_policy(robot, opts.policy, opts.policy_config) if opts.policy else None
    if policy is not None:
        check_policy_rate(policy.cfg, opts.tick_dt, state_rate_hz=peer.state_rate_hz if peer else None,
                          peer=f"peer {peer.name}" if peer else "")
    if opts.sim_privileged and opts.bridge != "mujoco":
        raise ConfigError(f"--sim-privileged: only the in-process simulator has ground truth (--bridge {opts.bridge} "
                          f"is a robot, real or virtual, behind the wire)")
    privileged = sorted({t.name for t in policy.cfg.observations} & set(PRIVILEGED_TERMS)) if policy else []
    if privileged and not opts.sim_privileged:
        raise ConfigError(f"policy {policy.cfg.source}: observes {privileged}, which a G1 cannot measure: it cannot "  # type: ignore[union-attr]
                          f"be armed on a robot; in simulation, pass --sim-privileged (the simulator's ground truth)")
    if log is not None and (opts.log is not None or opts.live is not None):
        raise ConfigError("build_run: a log seam and --log/--live together; the seam replaces the run's log")
    if opts.operator not in ("schedule", "remote", "keyboard", "zenoh"):
        raise ConfigError(f"--operator {opts.operator!r}: expected schedule, remote, keyboard or zenoh")
    own = dict(controllers or {})
    if set(own) - {Mode.STAND, Mode.RUN}:
        raise ConfigError(f"build_run: controllers may replace STAND and RUN only, not "
                          f"{sorted(m.name for m in set(own) - {Mode.STAND, Mode.RUN})}")
    if opts.operator == "schedule" and any(m == Mode.RUN for _, m in schedule) and policy is None \
            and Mode.RUN not in own:
        raise ConfigError("--schedule asks for run but no --policy was given")
    if robot.sim_wiring is not None and opts.bridge == "mujoco":
        raise ConfigError(f"robot {robot.name}: sim_wiring (swapped or flipped motors) is the virtual G1's "
                          f"(gvhc sim-server --robot), not the in-process simulator's")
    bridge = _make_bridge(robot, opts, peer)
    if peer is not None and peer.name != "g1":
        print(f"peer {peer.name}: {peer.what}; accepting {peer.accepts()} (never a robot: loopback only)",
              file=sys.stderr, flush=True)
    closers: list = []
    try:
        kp, kd = robot.gain_arrays("stand")
        q_stand = robot.q_default
        damp = DampingController(np.array(robot.damping_kd), robot.q_soft_lower, robot.q_soft_upper)
        controllers: dict = {Mode.PASSIVE: PassiveController(robot.n), Mode.DAMP: damp, Mode.ESTOP: damp}
        policy_ctl = None
        if policy is not None:
            check_command_range(opts.command, policy.cfg)
            acting = wrap_policy(policy) if wrap_policy is not None else policy
            policy_ctl = PolicyController(robot, acting, opts.tick_dt, np.array(opts.command, dtype=np.float64))
            first = policy.motion_table.joint_pos[0] if policy.motion_table is not None else None
            q_stand = stand_pose(robot, policy.cfg, first)
            controllers[Mode.RUN] = policy_ctl
        stand = StandController(q_stand, kp, kd, robot.stand, opts.tick_dt)
        controllers[Mode.STAND] = stand
        parts = Parts(robot, bridge, policy_ctl)
        for mode, factory in own.items():
            controllers[mode] = factory(parts)
        machine = ModeMachine(controllers)
        observe = opts.wire is not None and opts.wire.observe
        ops: list = []
        follower = _make_follower(opts, robot, bridge, policy, policy_ctl) if opts.follow is not None else None
        if not observe and opts.operator == "schedule":
            ops.append(ScheduledOperator(schedule))
        elif not observe:
            # with --follow the follower owns the velocity command; the operator only drives the modes
            command = policy_ctl.velocity if policy_ctl and follower is None else None
            max_cmd = policy.cfg.command.max if policy else [0.0, 0.0, 0.0]
            if opts.operator == "remote":
                from gvhc.bridges.remote_operator import RemoteOperator

                ops.append(RemoteOperator(command, max_cmd))
            elif opts.operator == "keyboard":
                from gvhc.bridges.operator_inputs import KeyboardOperator

                ops.append(KeyboardOperator(command, max_cmd))
            else:
                from gvhc.bridges.operator_inputs import ZenohOperator
                from gvhc.bridges.transport import ZenohEndpoints, ZenohTransport

                listen = opts.operator_listen or (() if opts.operator_zenoh else (OPERATOR_LISTEN,))
                operator_session = ZenohTransport(ZenohEndpoints("peer", listen, opts.operator_zenoh,
                                                                 opts.operator_credentials))
                closers.append(operator_session.close)
                ops.append(ZenohOperator(operator_session, command, max_cmd))
        if follower is not None and not observe:
            ops.append(follower)  # after the mode operators: it sees this tick's mode requests applied next tick
        pin_model = PinModel(robot)
        sc = robot.safety
        rules = [SelfCollisionRule(pin_model, sc.self_collision_clearance_m, hard_m=sc.self_collision_hard_m,
                                   persist=sc.self_collision_persist),
                 # standing: STAND's controller says it stands (a tool's own STAND controller, gvhc probe's pulses
                 # on a hanging robot, has no support polygon unless it says so)
                 BalanceRule(pin_model, robot.safety.support_margin_m,
                             standing=lambda: bool(getattr(controllers[Mode.STAND], "done", False)))]
        if opts.osqp_filter:
            from gvhc.safety.osqp_filter import OsqpFilter

            # first, so the rules after it check the corrected command as a backstop
            rules.insert(0, OsqpFilter(robot, pin_model))
        # the pre-flight before any output file exists: a refused run leaves no log behind
        monitors, checks = [], []
        if opts.bridge in ("dds", "zenoh"):
            w = opts.wire or WireOptions()
            if w.foreign_publisher not in ("damp", "alert"):
                raise ConfigError(f"--foreign-publisher {w.foreign_publisher!r}: expected damp or alert")
            monitors.append(_foreign_publisher_monitor(bridge))
            if bridge.publish:
                checks.append(_foreign_publisher_check(bridge, damp=w.foreign_publisher == "damp"))
            if bridge.publish:
                from gvhc.deploy.preflight import require_preflight

                require_preflight(bridge, robot, need_remote=opts.operator == "remote",
                                  window_s=(opts.wire or WireOptions()).preflight_s,
                                  rate_hz=w.preflight_rate_hz,
                                  realtime=opts.realtime, require_realtime=opts.require_realtime,
                                  print_fn=lambda m: print(m, file=sys.stderr))
        loop_bridge = wrap_bridge(parts) if wrap_bridge is not None else bridge
        if opts.bridge == "mujoco" and robot.command_delay_s > 0:
            from gvhc.bridges.command_path import DelayedCommands

            # the robot's command delay in front of the simulator (a wire peer applies its own)
            loop_bridge = DelayedCommands(loop_bridge, robot, opts.tick_dt)
        ops += [op(parts) if callable(op) and not hasattr(op, "poll") else op for op in operators]
        tick_log = None
        if log is not None:
            tick_log = log(parts) if callable(log) and not hasattr(log, "append") else log
        if opts.log is not None:
            from gvhc.runtime.log_writer import McapLogWriter

            n_obs = policy_ctl.obs_builder.dim if policy_ctl else 0
            n_act = policy.cfg.n_action if policy else 0
            meta = {"robot_config": json.dumps(robot.model_dump(mode="json")),
                    "run_options": json.dumps(asdict(opts), default=str),
                    "realtime": json.dumps(opts.realtime or {"realtime": False, "line": "lockstep (simulated time)"
                                                             if opts.lockstep and opts.bridge == "mujoco" else
                                                             "not recorded"})}
            if peer is not None:
                meta["peer"] = json.dumps(asdict(peer))
            if policy is not None:
                meta["policy_config"] = policy.cfg.to_json()
                meta["policy_obs_layout"] = json.dumps(policy_ctl.obs_builder.layout)
                meta["policy_onnx"] = _policy_file_meta(policy.path)
            tick_log = McapLogWriter(opts.log, n_motor=robot.n, n_obs=n_obs, n_action=n_act, metadata=meta,
                                n_recurrent=policy.n_recurrent if policy else 0)
        if opts.live is not None:
            from gvhc.runtime.log_schema import Layout
            from gvhc.replay.live_feed import LiveFeed
            from gvhc.replay.live_view import parse_endpoint

            host, port = parse_endpoint(opts.live)
            layout = Layout(robot.n, policy_ctl.obs_builder.dim if policy_ctl else 0,
                            policy.cfg.n_action if policy else 0)
            tick_log = LiveFeed(opts.robot, layout, host, port, tick_dt=opts.tick_dt, inner=tick_log,
                           print_fn=lambda m: print(m, file=sys.stderr, flush=True))
        safety = SafetyLayer(robot, rules, state_tick_counts=peer is None or peer.tick_counts)
        runtime = Runtime(loop_bridge, machine, safety, tick_dt=opts.tick_dt, operators=ops,
                          log=tick_log, fall_tilt_rad=robot.safety.max_tilt_rad,
                          fall_height_m=robot.safety.fall_height_m, status=opts.status,
                          monitors=monitors, checks=checks, hold_state=peer is not None and peer.hold_state)
    except BaseException:
        for close in closers:
            close()
        bridge.close()
        raise
    # the run closes the log it opened; a log given through the seam belongs to the caller
    owned = tick_log if log is None else None
    return Run(robot, runtime, bridge, policy.cfg if policy else None, owned, closers, follower, policy_ctl)
