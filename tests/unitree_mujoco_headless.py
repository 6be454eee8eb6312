"""Unitree's own Python simulator, unitree_mujoco, run headless for the tests. Imports nothing of gvhc.

Its files run unmodified from where they lie (``SIM_DIR``: ``../shared/third_party/unitree_mujoco/simulate_python``).
What this script changes is only what a user of it sets or lacks here, and none of its physics, rates or fields:
  * ``config``: its own ``config.py``, then ROBOT g1 (the 29-DoF scene shipped beside it), DOMAIN_ID, INTERFACE lo
    and USE_JOYSTICK 0; SIMULATE_DT stays as shipped (0.005 s);
  * the viewer: ``mujoco.viewer.launch_passive`` becomes a window that is "open" for SECONDS and draws nothing
    (its physics thread and its SDK bridge run as they are);
  * pygame: imported by its bridge at the top and used only with a joystick: an empty module.

Usage: unitree_mujoco_headless.py SIM_DIR DOMAIN SECONDS [band]. With ``band``, its elastic band
(ENABLE_ELASTIC_BAND, its gantry for humanoids) holds the robot 0.1 m over the floor all along, set there by the
key its window takes. Prints one JSON line at the end: the simulator's base position and time, its step, and
the rate and gaps of the commands its handler took.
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
    """What ``launch_passive`` returns, minus the window: open until the deadline. The keys a user would
    press in it (its band's) are pressed in sync(), where the viewer thread takes its key events."""

    def __init__(self, seconds: float, keys: list[int], key_callback=None) -> None:
        self._deadline = time.monotonic() + seconds
        self._keys = list(keys) if key_callback is not None else []
        self._press = key_callback

    def is_running(self) -> bool:
        return time.monotonic() < self._deadline

    def sync(self) -> None:
        while self._keys:
            self._press(self._keys.pop())  # type: ignore[misc]


def _band_keys() -> list[int]:
    """The band (200 N/m to a point 3 m up) starts at rest length 0: a 35 kg G1 would hang at 1.28 m. Its
    key 8 lengthens it by 0.1 m: four presses hang the robot 0.1 m over the floor, where it stays."""
    import mujoco.glfw

    return [mujoco.glfw.glfw.KEY_8] * 4


def _gaps(times: list[float]) -> dict:
    """The command handler's rate and its gaps [s] (median, p99, max)."""
    if len(times) < 3:
        return {"commands": len(times)}
    gaps = sorted(b - a for a, b in zip(times, times[1:]))
    return {"commands": len(times), "command_rate_hz": (len(times) - 1) / (times[-1] - times[0]),
            "command_gap_s": {"p50": gaps[len(gaps) // 2], "p99": gaps[int(0.99 * (len(gaps) - 1))], "max": gaps[-1]}}


def main() -> None:
    sim_dir, domain, seconds = Path(sys.argv[1]).resolve(), int(sys.argv[2]), float(sys.argv[3])
    band = sys.argv[4:5] == ["band"]
    spec = importlib.util.spec_from_file_location("config", sim_dir / "config.py")
    config = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(config)  # type: ignore[union-attr]
    config.ROBOT = "g1"
    config.ROBOT_SCENE = str(sim_dir.parent / "unitree_robots" / "g1" / "scene_29dof.xml")
    config.DOMAIN_ID = domain
    config.INTERFACE = "lo"
    config.USE_JOYSTICK = 0
    config.ENABLE_ELASTIC_BAND = band
    sys.modules["config"] = config
    sys.modules["pygame"] = types.ModuleType("pygame")
    sys.path.insert(0, str(sim_dir))

    import mujoco.viewer

    mujoco.viewer.launch_passive = lambda model, data, key_callback=None, **_: \
        _NoWindow(seconds, _band_keys() if band else [], key_callback)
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
                      "timestep_s": float(sim["mj_model"].opt.timestep), **_gaps(handled)}), flush=True)
    os._exit(0)  # its publishing threads never stop on their own


if __name__ == "__main__":
    main()
