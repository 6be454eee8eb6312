"""STAND: from the zero pose to the default pose within 3 s, jerk-limited, robot upright."""

from __future__ import annotations

import numpy as np

from gvhc.runtime.records import Mode
from gvhc.deploy.wiring import RunOptions, build_run
from gvhc.runtime.spatial import tilt_angle


class _Recorder:
    """A TickLog that keeps every commanded q and the pelvis pose in memory."""

    def __init__(self) -> None:
        self.q_cmd: list[np.ndarray] = []
        self.q: list[np.ndarray] = []
        self.tilt: list[float] = []
        self.modes: list[int] = []

    def append(self, state, cmd, mode, **kw) -> None:
        self.q_cmd.append(cmd.q.copy())
        self.q.append(state.q.copy())
        self.tilt.append(tilt_angle(state.quat_wxyz))
        self.modes.append(mode)

    def event(self, t, kind, data) -> None:
        pass


def test_stand_from_zero_pose_reaches_default_within_3s_jerk_limited():
    rec = _Recorder()
    run = build_run(RunOptions(duration_s=4.0, initial_pose="zero", schedule="stand@0"), log=rec)
    robot = run.robot
    try:
        run.runtime.run(4.0)
    finally:
        run.close()
    dt = run.runtime.tick_dt
    q_cmd = np.array(rec.q_cmd)
    q = np.array(rec.q)
    assert set(rec.modes) == {int(Mode.STAND)}
    at_3s = int(round(3.0 / dt))
    # the commanded pose arrives at the default, and the measured pose follows it
    np.testing.assert_allclose(q_cmd[at_3s], robot.q_default, atol=1e-6)
    assert np.abs(q[at_3s] - robot.q_default).max() < 0.08
    # jerk of the commanded setpoints (third finite difference) inside the configured limit
    jerk = np.diff(q_cmd, n=3, axis=0) / dt**3
    assert np.abs(jerk).max() <= robot.stand.max_jerk * 1.01
    vel = np.diff(q_cmd, axis=0) / dt
    assert np.abs(vel).max() <= robot.stand.max_velocity * 1.01
    assert max(rec.tilt) < 0.2, "the robot stays upright"
    assert np.nanmin(run.runtime.stats.base_z[: run.runtime.stats.ticks]) > 0.7
