"""Unitree's own Python simulator, unitree_mujoco, run headless for the tests. Imports nothing of gvhc.

Its files run unmodified from where they lie (``SIM_DIR``: ``../shared/third_party/unitree_mujoco/simulate_python``).
What this script changes is only what a user of it sets or lacks here, and none of its physics, rates or fields:
  * ``config``: its own ``config.py``, then ROBOT g1 (the 29-DoF scene shipped beside it), DOMAIN_ID, INTERFACE lo
    and USE_JOYSTICK 0; SIMULATE_DT stays as shipped (0.005 s);
  * the viewer: ``mujoco.viewer.launch_passive`` becomes a window that is "open" for SECONDS and draws nothing
    (its physics thread and its SDK bridge run as they are);
  * pygame: imported by its bridge at the top and used only with a joystick: an empty module.

Usage: unitree_mujoco_headless.py SIM_DIR DOMAIN SECONDS [LOWER_AT RELEASE_AT]. With the last two, its elastic band
(ENABLE_ELASTIC_BAND, its gantry for humanoids) holds the robot 0.1 m over the floor from the start, is lowered from
LOWER_AT seconds after the first command arrived and let go at RELEASE_AT, by the keys its window takes (8: longer, 9: off); lowering takes 2 s.
Prints one JSON line at the end: the simulator's base
position and time, and the steps it took.
"""

from __future__ import annotations

import importlib.util
import json
import os
import runpy
import sys
import time
import types
from pathlib import Path


class _NoWindow:
    """What ``launch_passive`` returns, minus the window: open until the deadline. With a band, the keys a
    user presses in the real window come from a timetable instead (in sync(), where the viewer thread takes
    its key events), counted from the first command the simulator applied (its first nonzero ctrl): the user
    lowers the robot once the controller holds it."""

    def __init__(self, seconds: float, band: tuple[float, float] | None, data, key_callback=None) -> None:
        self._t0 = time.monotonic()
        self._deadline = self._t0 + seconds
        self._data = data
        self._press = key_callback
        self._hang: list[int] = []
        self._keys: list[tuple[float, int]] = []
        self._t_cmd: float | None = None
        if band is not None and key_callback is not None:
            import mujoco.glfw

            glfw = mujoco.glfw.glfw
            lower_at, release_at = band
            # The band (200 N/m to a point 3 m up) starts at rest length 0: a 35 kg robot hangs at 1.28 m.
            # 8 lengthens it by 0.1 m per press: four at once hang it 0.1 m over the floor; from lower_at three
            # presses 0.25 s apart set it down slowly (feet down at about 0.4 m/s), then one every 0.1 s hands it
            # its weight: at 2.2 m the band bears 4 N of a standing robot. Then 9 lets go.
            self._hang = [glfw.KEY_8] * BAND_HANG
            down = [lower_at + 0.25 * i for i in range(3)]
            down += [down[-1] + 0.1 * (i + 1) for i in range(BAND_PRESSES - BAND_HANG - 3)]
            self._keys = [(t, glfw.KEY_8) for t in down] + [(release_at, glfw.KEY_9)]
        self.first_command_s: float | None = None  # since the window opened

    def is_running(self) -> bool:
        return time.monotonic() < self._deadline

    def sync(self) -> None:
        while self._hang:
            self._press(self._hang.pop())  # type: ignore[misc]
        now = time.monotonic()
        if self._t_cmd is None:
            if not self._data.ctrl.any():
                return
            self._t_cmd = now
            self.first_command_s = now - self._t0
        while self._keys and self._keys[0][0] <= now - self._t_cmd:
            self._press(self._keys.pop(0)[1])  # type: ignore[misc]


BAND_PRESSES = 22
BAND_HANG = 4


def _gaps(times: list[float]) -> dict:
    """The command handler's rate and its gaps [s] (median, p99, max)."""
    if len(times) < 3:
        return {"commands": len(times)}
    gaps = sorted(b - a for a, b in zip(times, times[1:]))
    return {"commands": len(times), "command_rate_hz": (len(times) - 1) / (times[-1] - times[0]),
            "command_gap_s": {"p50": gaps[len(gaps) // 2], "p99": gaps[int(0.99 * (len(gaps) - 1))], "max": gaps[-1]}}


def main() -> None:
    sim_dir, domain, seconds = Path(sys.argv[1]).resolve(), int(sys.argv[2]), float(sys.argv[3])
    band = (float(sys.argv[4]), float(sys.argv[5])) if len(sys.argv) > 5 else None
    simulate_dt = float(os.environ["SIMULATE_DT"]) if "SIMULATE_DT" in os.environ else None
    spec = importlib.util.spec_from_file_location("config", sim_dir / "config.py")
    config = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(config)  # type: ignore[union-attr]
    config.ROBOT = "g1"
    config.ROBOT_SCENE = str(sim_dir.parent / "unitree_robots" / "g1" / "scene_29dof.xml")
    config.DOMAIN_ID = domain
    config.INTERFACE = "lo"
    config.USE_JOYSTICK = 0
    config.ENABLE_ELASTIC_BAND = band is not None
    if simulate_dt is not None:
        config.SIMULATE_DT = simulate_dt
    sys.modules["config"] = config
    sys.modules["pygame"] = types.ModuleType("pygame")
    sys.path.insert(0, str(sim_dir))

    import mujoco.viewer

    windows: list[_NoWindow] = []

    def launch_passive(model, data, key_callback=None, **_):
        windows.append(_NoWindow(seconds, band, data, key_callback))
        return windows[-1]

    mujoco.viewer.launch_passive = launch_passive
    import unitree_sdk2py_bridge

    # counted, not changed: when its command handler ran (its PD is computed there)
    handled: list[float] = []
    handler = unitree_sdk2py_bridge.UnitreeSdk2Bridge.LowCmdHandler

    def counted(self, msg):
        handled.append(time.monotonic())
        handler(self, msg)

    unitree_sdk2py_bridge.UnitreeSdk2Bridge.LowCmdHandler = counted
    os.chdir(sim_dir)
    sim = runpy.run_path(str(sim_dir / "unitree_mujoco.py"), run_name="__main__")
    for name in ("sim_thread", "viewer_thread"):
        sim[name].join(timeout=seconds + 10)
    d = sim["mj_data"]
    print(json.dumps({"base_pos": [float(v) for v in d.qpos[:3]], "sim_time_s": float(d.time),
                      "timestep_s": float(sim["mj_model"].opt.timestep), "seconds": seconds,
                      "first_command_s": windows[0].first_command_s, **_gaps(handled)}), flush=True)
    os._exit(0)  # its publishing threads never stop on their own


if __name__ == "__main__":
    main()
