"""Who is on the other end of ``rt/lowstate``: the G1 (or the virtual G1, which behaves as one) or Unitree's
Python simulator, unitree_mujoco. A profile says what that peer sends and what the runtime may expect of it;
choosing one other than the G1 is explicit (``gvhc run --peer``), logged, and confined to loopback.

Measured of unitree_mujoco (simulate_python at c598f10, G1 29-DoF scene): every ``LowState_`` has ``crc`` 0,
``tick`` 0 and ``mode_machine`` 0; it publishes every ``SIMULATE_DT`` (0.005 s as shipped: 186-200 Hz here,
from Python threads that share one interpreter with its physics and its command handler); it computes its PD
only when a ``LowCmd_`` arrives, from joint sensors one physics step old, so it needs commands at the
runtime's full rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gvhc.runtime.errors import ConfigError


@dataclass(frozen=True, slots=True)
class PeerProfile:
    """What a peer sends (and so what the checks accept) and how fast.

    zero_crc: states whose crc word is 0 (never set) are accepted; any other wrong CRC is still dropped.
    mode_machine: what it reports (None: the robot config's, as a G1). tick_counts: its ``tick`` moves on
    with every state (False: the frozen-tick and tick-backwards checks do not apply). state_rate_hz: its
    nominal state rate, for the pre-flight. state_timeout_s: no fresh state for this long -> damping (None:
    the robot config's ``watchdog_ticks``). hold_state: it is slower than the tick by design, so a tick with
    no new state runs on the newest one (the policy keeps its rate; the writer keeps sending, as its PD needs)
    instead of repeating the last command. loopback_only: refused on any other interface. robot: the robot
    config ``gvhc run`` takes for this peer when none is given (its gains fit the peer's motor model)."""

    name: str
    what: str
    zero_crc: bool = False
    mode_machine: int | None = None
    tick_counts: bool = True
    state_rate_hz: float = 500.0
    state_timeout_s: float | None = None
    hold_state: bool = False
    loopback_only: bool = False
    robot: str = "g1_29dof"

    def watchdog_ticks(self, tick_dt: float) -> int | None:
        """The stale-state timeout in ticks of tick_dt (None: the robot config's)."""
        if self.state_timeout_s is None:
            return None
        return max(1, math.ceil(self.state_timeout_s / tick_dt - 1e-9))

    def accepts(self) -> str:
        """One line of what this profile accepts that a G1 would not send (for the console and the log)."""
        parts = []
        if self.zero_crc:
            parts.append("CRC 0")
        if self.mode_machine is not None:
            parts.append(f"mode_machine {self.mode_machine}")
        if not self.tick_counts:
            parts.append("tick 0")
        if self.state_timeout_s is not None:
            parts.append(f"states at {self.state_rate_hz:g} Hz (stale after {self.state_timeout_s:g} s)")
        return ", ".join(parts) or "nothing a G1 would not send"


G1 = PeerProfile("g1", "a G1 (or gvhc sim-server): valid CRCs, its mode_machine, a moving tick, 500 Hz")
UNITREE_MUJOCO = PeerProfile(
    "unitree-mujoco", "Unitree's Python simulator unitree_mujoco (simulate_python)",
    zero_crc=True, mode_machine=0, tick_counts=False, state_rate_hz=200.0,
    # ten of its state periods: its threads take turns on one interpreter (commands reached it with gaps of
    # up to 25 ms, measured), and a real stall still damps within 0.05 s
    state_timeout_s=0.05, hold_state=True, loopback_only=True, robot="g1_29dof_unitree_mujoco")
PEERS: dict[str, PeerProfile] = {p.name: p for p in (G1, UNITREE_MUJOCO)}


def peer_profile(name: str, *, interface: str, transport: str) -> PeerProfile:
    """The profile called ``name``, refused where it cannot be right (a simulator's profile off loopback:
    a real robot on that wire must never be met with its checks relaxed)."""
    p = PEERS.get(name)
    if p is None:
        raise ConfigError(f"--peer {name!r}: expected one of {', '.join(PEERS)}")
    if p.loopback_only and interface != "lo":
        raise ConfigError(f"--peer {name} accepts what a simulator sends ({p.accepts()}): only on --interface lo, "
                          f"not {interface!r} (a robot on that network must be met with every check)")
    if p.loopback_only and transport != "dds":
        raise ConfigError(f"--peer {name}: {p.what} speaks DDS only; use --bridge dds")
    return p
