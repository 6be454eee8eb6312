"""Pre-flight before arming on a G1 (real or virtual): refuse unless the robot looks exactly as expected.

Checks, for ``window_s`` of listening: state arrives fresh at the expected rate with good CRCs;
``mode_machine`` matches the robot config; IMU and joint readings are sane and inside limits; nobody else
publishes ``rt/lowcmd``; the remote is alive (when it is the operator). Prints what it checked.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from gvhc.runtime.errors import BridgeError
from gvhc.robot.config import RobotConfig


@dataclass(slots=True)
class PreflightReport:
    checks: list[tuple[str, bool, str]] = field(default_factory=list)  # (name, passed, detail)

    @property
    def ok(self) -> bool:
        return all(p for _, p, _ in self.checks)

    def lines(self) -> list[str]:
        return [f"  [{'ok' if p else 'FAIL'}] {name}: {detail}" for name, p, detail in self.checks]

    def failure(self) -> str:
        return "; ".join(f"{name}: {detail}" for name, p, detail in self.checks if not p)


def preflight(bridge, robot: RobotConfig, *, rate_hz: float | None = None, window_s: float = 0.5,
              need_remote: bool = False, discovery_s: float = 3.0, realtime: dict | None = None,
              require_realtime: bool = False) -> PreflightReport:
    """bridge: a G1Bridge (read(), peer, mode_machine, bad_crc, zero_crc, zero_crc_accepted,
    rejected_mode_machine, foreign_publishers_seen()).

    Waits up to discovery_s for a first state (DDS discovery takes a few hundred ms), then listens for
    window_s and judges what it heard. rate_hz: the state rate to expect (None: the peer profile's, 500 Hz
    for a G1). The expected mode_machine is the peer's (a simulator's 0), else the robot config's.
    realtime: the scheduling this process obtained (``RealtimeReport.to_dict()``), recorded as a check that
    fails only when it was required."""
    from gvhc.bridges.remote import is_zero
    from gvhc.safety.state_rules import FallDetector, StateSanity

    rep = PreflightReport()
    if realtime is not None:
        obtained = bool(realtime.get("realtime"))
        detail = realtime.get("line", "")
        if not obtained:
            detail += "; " + "; ".join(realtime.get("problems", [])) if realtime.get("problems") else " (not asked)"
        rep.checks.append(("scheduling", obtained or not require_realtime, detail))
    t0 = time.perf_counter()
    while bridge.read() is None and time.perf_counter() - t0 < discovery_s:
        time.sleep(0.001)
    t0 = time.perf_counter()
    states, last, remote_alive = 0, None, False
    foreign = bridge.foreign_publishers_seen()
    while time.perf_counter() - t0 < window_s:
        s = bridge.read()
        if s is None:
            time.sleep(0.0005)
            continue
        states += 1
        last = s
        remote_alive = remote_alive or not is_zero(s.remote)
    foreign += bridge.foreign_publishers_seen()
    peer = bridge.peer
    rate_hz = peer.state_rate_hz if rate_hz is None else rate_hz
    expected = rate_hz * window_s
    # 70 %: a healthy stream on a loaded host loses some samples; a dead or throttled one loses most
    zero = bridge.zero_crc
    crc_note = f"{bridge.bad_crc} bad CRC" + (f" ({zero} with crc 0: a simulator? use --peer unitree-mujoco)"
                                              if zero else "")
    if bridge.zero_crc_accepted:
        crc_note += f", {bridge.zero_crc_accepted} with crc 0 taken (--peer {peer.name})"
    rep.checks.append(("state rate", states >= 0.7 * expected,
                       f"{states / window_s:.0f} Hz fresh states (expected {rate_hz:.0f} Hz from {peer.name}), "
                       f"{crc_note}"))
    want = robot.mode_machine if peer.mode_machine is None else peer.mode_machine
    rep.checks.append(("mode_machine", bridge.mode_machine == want, _mode_machine_detail(bridge, robot, zero, want)))
    if last is not None:
        v = StateSanity(robot).check(last) or FallDetector(robot).check(last)
        rep.checks.append(("state sanity", v is None, "IMU and joints sane, inside limits" if v is None else v.message))
    else:
        rep.checks.append(("state sanity", False, "no state with a valid CRC" if bridge.bad_crc else "no state received"))
    rep.checks.append(("rt/lowcmd", foreign == 0, "no other publisher" if foreign == 0 else
                       f"{foreign} command(s) from another publisher: something else is commanding the robot"))
    if need_remote:
        rep.checks.append(("remote", remote_alive, "remote alive" if remote_alive else "remote bytes all zero"))
    return rep


SIMULATOR_HINT = ("as Unitree's Python simulator unitree_mujoco sends: CRC 0, tick 0, mode_machine 0; a G1 reports "
                  "5, or 4 for 23 DoF, with a valid CRC; for that simulator on this machine: --peer unitree-mujoco")


def _mode_machine_detail(bridge, robot: RobotConfig, zero_crc: int, want: int) -> str:
    """What the pre-flight says of mode_machine: what the robot reports, or why nothing was read."""
    mm = bridge.mode_machine
    if mm is None:
        if zero_crc:
            return (f"no state with a valid CRC: {zero_crc} had crc 0 and reported mode_machine "
                    f"{bridge.rejected_mode_machine} ({SIMULATOR_HINT}); not a G1")
        if bridge.bad_crc:
            return f"no state with a valid CRC ({bridge.bad_crc} dropped for a wrong crc)"
        return "no state received"
    whose = (f"config {robot.name}" if bridge.peer.mode_machine is None else f"peer {bridge.peer.name}")
    detail = f"robot reports {mm}, {whose} expects {want}"
    return detail + (f" (0 is what a simulator that does not set it sends, {SIMULATOR_HINT})"
                     if mm == 0 and want != 0 else "")


def require_preflight(bridge, robot: RobotConfig, *, print_fn=print, **kw) -> PreflightReport:
    rep = preflight(bridge, robot, **kw)
    print_fn("pre-flight:")
    for line in rep.lines():
        print_fn(line)
    if not rep.ok:
        raise BridgeError(f"pre-flight refused to arm: {rep.failure()}")
    return rep
