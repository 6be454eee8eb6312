"""A simulated MIT-mode actuator on a python-can bus, for tests and bench work without hardware.

``SimMotor`` owns one bus (python-can ``virtual`` by default, so it shares a channel with a
``CanBridge`` in the same process) and a background thread that

* integrates a 1-DoF rotor, ``J ddq = tau - b dq``, in fixed steps of ``dt`` (semi-implicit Euler) so that
  simulated time follows wall time (lazily: up to the instant of each received frame or observation);
  in motor mode ``tau = clamp(kp (q* - q) + kd (dq* - dq) + tau_ff, +-torque_limit)`` from the latest
  decoded command, recomputed every step (as the driver's current loop does); outside motor mode
  ``tau = 0``;
* answers every frame addressed to its CAN id (commands and the special frames) with one reply frame on
  ``host_id`` carrying the state at that instant (MIT-mode drivers answer frames, they do not stream);
* enters / exits motor mode and zeroes its position on the special frames.

For tests it records what it decoded (``commands``), the true state behind each reply (``replies``), and
can be made to stop answering (``respond = False``) or report a temperature / error code.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import can

from gvhc.bridges import can_mit as mit


@dataclass(slots=True)
class RotorState:
    q: float = 0.0
    dq: float = 0.0
    tau: float = 0.0  # torque applied at the last step


@dataclass(slots=True)
class ReplyRecord:
    t: float  # perf_counter when the reply was sent
    q: float  # true values behind the reply (before quantisation)
    dq: float
    tau: float


class SimMotor:
    def __init__(
        self,
        can_id: int,
        ranges: mit.MitRanges,
        *,
        channel: str | None = None,
        interface: str = "virtual",
        bus: can.BusABC | None = None,
        host_id: int = 0,
        inertia: float = 0.005,  # kg m^2
        damping: float = 0.01,  # N m s/rad
        torque_limit: float | None = None,  # N m; default: the ranges' torque bound
        dt: float = 0.0005,  # s
        q0: float = 0.0,
        extended_reply: bool = True,  # 8-byte replies with temperature and error code
        temperature_c: int = 30,
        record: bool = True,
    ) -> None:
        if bus is None and channel is None:
            raise ValueError("SimMotor needs a channel or a bus")
        if inertia <= 0 or dt <= 0 or damping < 0:
            raise ValueError("SimMotor: inertia and dt must be > 0, damping >= 0")
        self.can_id = can_id
        self.ranges = ranges
        self.host_id = host_id
        self.inertia = inertia
        self.damping = damping
        self.torque_limit = torque_limit if torque_limit is not None else max(abs(ranges.t_min), abs(ranges.t_max))
        self.dt = dt
        self.extended_reply = extended_reply
        self.temperature_c = temperature_c
        self.error_code = 0
        self.respond = True
        self.record = record
        self._own_bus = bus is None
        self._bus = bus if bus is not None else can.Bus(interface=interface, channel=channel)
        self._state = RotorState(q=q0)
        self._cmd = mit.MitCommand(0.0, 0.0, 0.0, 0.0, 0.0)
        self.motor_mode = False
        self.commands: list[tuple[float, mit.MitCommand]] = []  # (perf_counter, decoded command)
        self.replies: list[ReplyRecord] = []
        self.specials: list[mit.Special] = []
        self.frames_seen = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t_sim = time.perf_counter()  # the instant the physics has reached

    # -- life cycle --------------------------------------------------------------------------------------
    def start(self) -> SimMotor:
        if self._thread is not None:
            raise RuntimeError("SimMotor already started")
        self._t_sim = time.perf_counter()
        self._thread = threading.Thread(target=self._run, name=f"sim-motor-{self.can_id}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._own_bus:
            self._bus.shutdown()

    def __enter__(self) -> SimMotor:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- observation (thread-safe) -------------------------------------------------------------------------
    def true_state(self) -> RotorState:
        """The rotor now (integrated up to this instant)."""
        self._advance(time.perf_counter())
        with self._lock:
            s = self._state
            return RotorState(s.q, s.dq, s.tau)

    @property
    def last_command(self) -> mit.MitCommand:
        return self._cmd

    def wait_replies(self, n: int, timeout: float = 1.0) -> bool:
        """Block until at least n replies were sent (for tests)."""
        end = time.perf_counter() + timeout
        while len(self.replies) < n:
            if time.perf_counter() > end:
                return False
            time.sleep(0.0002)
        return True

    # -- the thread ----------------------------------------------------------------------------------------
    def _advance(self, now: float) -> None:
        """Integrate the rotor from where it is up to ``now`` in whole steps of dt (at most 0.1 s worth).

        Called lazily, on every received frame and on every observation: the fixed-step trajectory is the
        same as that of a thread stepping at 1/dt, for a fraction of the CPU."""
        with self._lock:
            steps = int((now - self._t_sim) / self.dt)
            if steps <= 0:
                return
            max_steps = int(0.1 / self.dt) + 1
            if steps > max_steps:  # nothing observed the motor for a while: its state is settled anyway
                self._t_sim = now - max_steps * self.dt
                steps = max_steps
            dt = self.dt
            j = self.inertia
            b = self.damping
            lim = self.torque_limit
            c = self._cmd
            active = self.motor_mode
            s = self._state
            q, dq, tau = s.q, s.dq, s.tau
            for _ in range(steps):
                if active:
                    tau = c.kp * (c.q - q) + c.kd * (c.dq - dq) + c.tau
                    tau = lim if tau > lim else (-lim if tau < -lim else tau)
                else:
                    tau = 0.0
                dq += (tau - b * dq) / j * dt
                q += dq * dt
            s.q, s.dq, s.tau = q, dq, tau
            self._t_sim += steps * dt

    def _reply(self, now: float) -> None:
        with self._lock:
            s = self._state
            q, dq, tau = s.q, s.dq, s.tau
        if self.extended_reply:
            data = mit.encode_reply(self.ranges, self.can_id, q, dq, tau, self.temperature_c, self.error_code)
        else:
            data = mit.encode_reply(self.ranges, self.can_id, q, dq, tau)
        try:
            self._bus.send(can.Message(arbitration_id=self.host_id, data=data, is_extended_id=False))
        except can.CanError:
            return  # a real motor would not know either
        if self.record:  # after the send: a test that saw the record finds the frame on the bus
            self.replies.append(ReplyRecord(now, q, dq, tau))

    def _handle(self, msg: can.Message, now: float) -> None:
        if msg.arbitration_id != self.can_id or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return
        data = bytes(msg.data)
        self.frames_seen += 1
        sp = mit.special_frame(data)
        if sp is not None:
            self.specials.append(sp)
            with self._lock:
                if sp is mit.Special.ENTER_MOTOR_MODE:
                    self.motor_mode = True
                elif sp is mit.Special.EXIT_MOTOR_MODE:
                    self.motor_mode = False
                    self._cmd = mit.MitCommand(0.0, 0.0, 0.0, 0.0, 0.0)
                else:  # SET_ZERO: the current position becomes 0 (a rotor has no preferred angle)
                    self._state.q = 0.0
        elif len(data) == mit.COMMAND_LEN:
            cmd = mit.decode_command(self.ranges, data)
            with self._lock:
                if self.motor_mode:  # outside motor mode a driver ignores commands (but still answers)
                    self._cmd = cmd
            if self.record:
                self.commands.append((now, cmd))
        else:
            return
        if self.respond:
            self._reply(now)

    def _run(self) -> None:
        bus = self._bus
        perf = time.perf_counter
        while not self._stop.is_set():
            try:
                msg = bus.recv(timeout=0.05)
            except (can.CanError, ValueError):  # the bus was shut down under us
                return
            if msg is not None:
                now = perf()
                self._advance(now)
                self._handle(msg, now)
