"""The runtime's side of the G1 wire: a Bridge over DDS or Zenoh, to the real robot or the virtual G1.

Echoes ``mode_machine`` from the robot's state, puts a CRC on every command, checks the CRC of every
state (configurable), and watches ``rt/lowcmd`` for any other publisher. In observe and shadow modes it
publishes nothing at all.
"""

from __future__ import annotations

import numpy as np

from bridges.sim_messages import TOPIC_GROUND_TRUTH, GroundTruth_
from bridges.transport import Transport
from bridges.unitree_hg import TOPIC_LOWCMD, TOPIC_LOWSTATE, LowCmd_, LowState_, crc_ok, lowstate_to_state, make_lowcmd
from gvhc_runtime.clock import Clock, WallClock
from gvhc_runtime.records import BasePose, JointCommand, RobotState
from gvhc_runtime.robot_config import RobotConfig


class G1Bridge:
    def __init__(self, robot: RobotConfig, transport: Transport, *, publish: bool = True, check_crc: bool = True,
                 sim_ground_truth: bool = False) -> None:
        self.robot = robot
        self.publish = publish
        self.check_crc = check_crc
        self._tr = transport
        self._clock = WallClock()
        self._state = transport.subscribe(TOPIC_LOWSTATE, LowState_)
        # another process commanding the robot is the most dangerous thing on this wire: listen for it
        self._foreign = transport.subscribe(TOPIC_LOWCMD, LowCmd_, foreign_only=True)
        self._pub = transport.publisher(TOPIC_LOWCMD, LowCmd_) if publish else None
        self._gt_sub = transport.subscribe(TOPIC_GROUND_TRUTH, GroundTruth_) if sim_ground_truth else None
        self._gt: BasePose | None = None
        self.mode_machine: int | None = None  # from the robot's state; no command goes out before it is known
        self.bad_crc = 0
        self.states = 0
        self.sent = 0
        self.last_msg: LowState_ | None = None

    @property
    def clock(self) -> Clock:
        return self._clock

    def read(self) -> RobotState | None:
        msg = self._state.take()
        if msg is None:
            return None
        if self.check_crc and not crc_ok(msg):
            self.bad_crc += 1
            return None
        self.states += 1
        self.last_msg = msg
        self.mode_machine = int(msg.mode_machine)
        return lowstate_to_state(msg, self.robot.n, self._clock.now())

    def write(self, cmd: JointCommand) -> None:
        if self._pub is None or self.mode_machine is None:
            return
        self._pub(make_lowcmd(cmd, mode_machine=self.mode_machine, enabled=~self.robot.locked_mask))
        self.sent += 1

    def foreign_publishers_seen(self) -> int:
        """LowCmd_ samples from another process since the last call (0 = nobody else commands the robot)."""
        before = self._foreign.count
        self._foreign.take()
        return self._foreign.count - before

    def ground_truth(self) -> BasePose | None:
        if self._gt_sub is None:
            return None
        m = self._gt_sub.take()
        if m is not None:
            self._gt = BasePose(np.array(m.pos_w), np.array(m.quat_wxyz), np.array(m.lin_vel_b))
        return self._gt

    def close(self) -> None:
        self._tr.close()
