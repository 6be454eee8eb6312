"""``gvhc probe``'s parser (argparse only; the probe's imports wait for its command)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_probe_parser(sub) -> None:
    p = sub.add_parser("probe", help="measure a hanging robot's actuators and delays against the simulator "
                                     "(sign, order and IMU checks first) and write a robot-config delta")
    p.add_argument("--bridge", required=True, choices=["dds", "zenoh"], help="the robot's wire")
    p.add_argument("--arm", action="store_true", help="confirm that commands may be published (robot on a gantry)")
    p.add_argument("--robot", default="g1_29dof", help="robot config name or YAML path (the nominal one)")
    p.add_argument("--joints", default="all", help="joints to fit: all, groups (left_leg, right_leg, waist, "
                   "left_arm, right_arm) or joint names, comma-separated (the checks cover every joint)")
    p.add_argument("--out", type=Path, required=True, help="folder for probe.json and probe.html")
    p.add_argument("--config-out", type=Path, help="the robot-config delta (default configs/robots/<name>_probed.yaml)")
    p.add_argument("--gain-fraction", type=float, default=0.5, help="the excited joint's kp as a fraction of its "
                   "stand kp (default 0.5)")
    p.add_argument("--amplitude", type=float, default=0.15, help="largest excitation [rad] (default 0.15; also "
                   "within 10 %% of the joint's range and 25 %% of its effort limit)")
    p.add_argument("--stop-on-wiring-fault", action="store_true", help="end after the checks when they find a "
                   "swapped or flipped joint (default: name them, undo them in the probe's commands, fit)")
    p.add_argument("--base-model", choices=["held", "resting"], default="held", help="how the gantry holds the "
                   "pelvis for the rigid-body model: held (still: a gantry carrying the robot; default) or resting "
                   "(put back at rest every step, free within it: gvhc sim-server's gantry)")
    p.add_argument("--domain", type=int, default=0, help="DDS domain id (the robot uses 0)")
    p.add_argument("--interface", default="lo", help="DDS network interface")
    p.add_argument("--zenoh-mode", choices=["peer", "client"], default="peer")
    p.add_argument("--listen", action="append", help="Zenoh endpoint to listen on")
    p.add_argument("--connect", action="append", help="Zenoh endpoint to connect to")
    p.add_argument("--preflight-rate-hz", type=float, default=None, help="state rate the pre-flight expects")
    p.add_argument("--watchdog-ticks", type=int, help="ticks without fresh state before damping (default: robot "
                   "config; more only for dry runs against the virtual G1 on a loaded host)")
    p.add_argument("--no-realtime", action="store_true", help="normal scheduling (not for a robot)")
    p.set_defaults(func=cmd_probe)


def cmd_probe(a: argparse.Namespace) -> int:
    from gvhc.deploy.wiring import RunOptions, WireOptions
    from gvhc.probe.run import ProbeOptions, run_probe
    from gvhc.runtime.realtime import RealtimeOptions

    wire = WireOptions(domain=a.domain, interface=a.interface, zenoh_mode=a.zenoh_mode, listen=tuple(a.listen or ()),
                       connect=tuple(a.connect or ()), arm=a.arm, preflight_rate_hz=a.preflight_rate_hz)
    run = RunOptions(robot=a.robot, bridge=a.bridge, wire=wire, lockstep=False, watchdog_ticks=a.watchdog_ticks)
    rt = None if a.no_realtime else RealtimeOptions(enabled=True, require=False)
    return run_probe(ProbeOptions(run, a.out, a.joints, a.config_out, a.gain_fraction, a.amplitude,
                                  a.stop_on_wiring_fault, a.base_model, rt))
