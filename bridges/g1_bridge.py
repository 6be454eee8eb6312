"""The runtime's side of the G1 wire: a Bridge over DDS or Zenoh, to the real robot or the virtual G1.

Echoes ``mode_machine`` from the robot's state, puts a CRC on every command, checks the CRC of every
state (configurable), and watches ``rt/lowcmd`` for any other publisher, by writer (``foreign_publisher``:
who, cheap enough for every tick; ``foreign_publishers_seen``: how many samples). In observe and shadow
modes it publishes nothing at all. On the hot path no IDL object is built: states and commands go between the
transport's bytes and numpy through the codecs of ``bridges.unitree_hg``.
"""

from __future__ import annotations

import numpy as np

from gvhc.bridges.peers import G1, PeerProfile
from gvhc.bridges.sim_messages import TOPIC_GROUND_TRUTH, GroundTruth_, ground_truth_from_cdr
from gvhc.bridges.transport import Transport
from gvhc.bridges.unitree_hg import TOPIC_LOWCMD, TOPIC_LOWSTATE, LowCmd_, LowCmdCodec, LowState_, LowStateCodec
from gvhc.runtime.clock import WallClock
from gvhc.runtime.contracts import Clock
from gvhc.runtime.errors import BridgeError
from gvhc.runtime.records import BasePose, JointCommand, RobotState
from gvhc.robot.config import RobotConfig


class G1Bridge:
    """The G1 as a Bridge.

    read() decodes the newest LowState_ sample straight into one preallocated RobotState and returns that
    same object every time, refilled in place: the returned state is valid until the next read(); copy
    it (``RobotState.copy()``) to keep it. A read() that returns None leaves it as it was.
    write(cmd) encodes and publishes at once and keeps no reference to cmd (the caller reuses it).

    peer: what the other end sends (bridges/peers.py): a simulator's profile accepts crc 0.
    Counters: states (accepted), bad_crc (dropped: wrong crc, or no LowState_ at all), zero_crc_accepted
    (taken with crc 0, as the peer's profile allows), invalid_samples
    (DDS samples without data, e.g. the robot's writer went away: skipped), sent (commands published).
    """

    def __init__(self, robot: RobotConfig, transport: Transport, *, publish: bool = True, check_crc: bool = True,
                 sim_ground_truth: bool = False, peer: PeerProfile = G1) -> None:
        self.robot = robot
        self.publish = publish
        self.check_crc = check_crc
        self.peer = peer
        self._tr = transport
        self._clock = WallClock()
        self._state_codec = LowStateCodec(robot.n)
        # every motor on but the locked ones (a config's fixed mask: the codec writes it once)
        self._cmd_codec = LowCmdCodec(robot.n, enabled=~np.asarray(robot.locked_mask, dtype=bool))
        self._state = self._state_codec.new_state()
        self._state_sub = transport.subscribe_latest_bytes(TOPIC_LOWSTATE, LowState_)
        # another process commanding the robot is the most dangerous thing on this wire: listen for it
        # (counted by writer, never decoded)
        self._foreign = transport.subscribe_writers_bytes(TOPIC_LOWCMD, LowCmd_, foreign_only=True)
        self._foreign_total = 0  # foreign samples taken so far
        self._foreign_seen_mark = 0  # _foreign_total at the last foreign_publishers_seen()
        self._foreign_pending: dict = {}  # writer -> samples since the last foreign_publisher()
        self._pub = transport.publisher_bytes(TOPIC_LOWCMD, LowCmd_) if publish else None
        self._gt_sub = transport.subscribe_latest_bytes(TOPIC_GROUND_TRUTH, GroundTruth_) if sim_ground_truth else None
        self._gt: BasePose | None = None
        self.mode_machine: int | None = None  # from the robot's state; no command goes out before it is known
        self.bad_crc = 0
        self.zero_crc = 0  # of bad_crc: states whose crc word is 0 (a simulator that leaves it unset)
        self.zero_crc_accepted = 0  # states with crc 0 taken because the peer's profile says it sends them
        self.rejected_mode_machine: int | None = None  # what the last dropped state reported
        self.states = 0
        self.sent = 0
        self._last: bytes | None = None  # the last accepted LowState_ sample

    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def invalid_samples(self) -> int:
        return self._state_sub.invalid

    @property
    def last_msg(self) -> LowState_ | None:
        """The last accepted state as a LowState_ object (deserialized on each call: for tools, not a tick)."""
        return None if self._last is None else LowState_.deserialize(self._last)

    def read(self) -> RobotState | None:
        data = self._state_sub.take()
        if data is None:
            return None
        try:
            info = self._state_codec.decode_into(data, self._state, self._clock.now(), check_crc=self.check_crc,
                                                 zero_crc_ok=self.peer.zero_crc)
        except BridgeError:  # not a LowState_ at all: it cannot carry a valid crc either
            self.bad_crc += 1
            return None
        if info.crc_ok is False:
            self.bad_crc += 1
            self.zero_crc += info.crc == 0
            self.rejected_mode_machine = info.mode_machine
            return None
        if info.crc_ok is None and self.check_crc:
            self.zero_crc_accepted += 1
        self.states += 1
        self._last = data
        self.mode_machine = info.mode_machine
        st = self._state
        st.mode_machine = info.mode_machine  # the stream checks watch both
        st.bad_crc = self.bad_crc
        return st

    def write(self, cmd: JointCommand) -> None:
        if self._pub is None or self.mode_machine is None:
            return
        self._pub(self._cmd_codec.encode(cmd, mode_machine=self.mode_machine))
        self.sent += 1

    def _poll_foreign(self) -> None:
        for writer, _ in self._foreign.take():
            self._foreign_pending[writer] = self._foreign_pending.get(writer, 0) + 1
            self._foreign_total += 1

    def foreign_publishers_seen(self) -> int:
        """LowCmd_ samples from another participant since the last call (0 = nobody else commands the
        robot). Independent of foreign_publisher(): each reports every sample once."""
        self._poll_foreign()
        n = self._foreign_total - self._foreign_seen_mark
        self._foreign_seen_mark = self._foreign_total
        return n

    def foreign_publisher(self) -> dict | None:
        """None, or, when samples from another rt/lowcmd writer arrived since the last call: ``{"writer":
        its identity (``dds:<GUID>``, ``zenoh:...``), "samples": how many since the last call, "writers": every
        writer heard since the last call}``. An empty take (~1 us) on the foreign reader, nothing decoded;
        the first sample of a DDS writer costs one look-up of its GUID (~20-100 us), cached after."""
        self._poll_foreign()
        if not self._foreign_pending:
            return None
        pending, self._foreign_pending = self._foreign_pending, {}
        names = [self._foreign.identity(w) for w in pending]
        return {"writer": names[0], "samples": sum(pending.values()), "writers": names}

    def ground_truth(self) -> BasePose | None:
        if self._gt_sub is None:
            return None
        data = self._gt_sub.take()
        if data is not None:
            try:
                self._gt = ground_truth_from_cdr(data)[1]
            except BridgeError:  # evaluation only: a bad sample keeps the last pose
                pass
        return self._gt

    def close(self) -> None:
        self._tr.close()
