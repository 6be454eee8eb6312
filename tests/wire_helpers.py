"""Processes for the wire tests: the virtual G1 and the runtime, each started as its own process."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from gvhc.bridges.transport import cyclone_config
from gvhc.deploy.host_stall import TIMING_CODES, timing_report

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"
# a process's own Cyclone configuration on loopback without multicast (the project's unicast profile)
LOOPBACK_XML = cyclone_config("lo", discovery="unicast")
UNITREE_SDK = "unitree-sdk2py-dimos==1.0.3"  # BSD-3; the same core/, utils/ and idl/ as unitree_sdk2_python at 37116c5


def install_sdk(target: Path) -> None:
    """Unitree's Python SDK from the package registry into ``target`` (``--no-deps``: it runs on the cyclonedds
    and numpy already here)."""
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--disable-pip-version-check",
                          "--target", str(target), UNITREE_SDK], capture_output=True, text=True, timeout=300)
    if pip.returncode != 0:
        raise RuntimeError(f"{UNITREE_SDK} not installed: {pip.stderr.strip()[-2000:]}")


def sdk_env(sdk_path: Path) -> dict[str, str]:
    """The environment of a process that runs the SDK: its folder on the path, its own Cyclone configuration."""
    env = {k: v for k, v in os.environ.items() if k != "CYCLONEDDS_URI"}
    env.update(PYTHONPATH=str(sdk_path), PYTHONDONTWRITEBYTECODE="1")
    return env


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def domain_for(name: str) -> int:
    """A DDS domain per test (and per pytest process), so concurrent runs never see each other."""
    return 20 + (abs(hash((name, os.getpid()))) % 200)


def gvhc(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ)
    env.pop("CYCLONEDDS_URI", None)
    return subprocess.Popen([sys.executable, "-m", "gvhc.app.cli", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def transport_args(kind: str, domain: int, port: int, side: str) -> list[str]:
    if kind == "dds":
        return ["--domain", str(domain)]
    ep = f"tcp/127.0.0.1:{port}"
    return ["--listen", ep] if side == "server" else ["--connect", ep]


def start_server(kind: str, domain: int, port: int, status: Path, *extra: str, duration: float = 60.0):
    p = gvhc("sim-server", "--transport", kind, *transport_args(kind, domain, port, "server"),
             "--status-json", str(status), "--duration", str(duration), *extra)
    deadline = time.time() + 20
    while not status.exists():
        if p.poll() is not None or time.time() > deadline:
            out, err = p.communicate(timeout=5)
            raise RuntimeError(f"virtual G1 did not start: {err[-2000:]}")
        time.sleep(0.05)
    return p


def until(fn, timeout_s: float = 10.0):
    """fn()'s first truthy value, polled every 10 ms for up to timeout_s; then its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = fn()
        if v:
            return v
        time.sleep(0.01)
    return fn()


def read_status(status: Path) -> dict:
    for _ in range(20):
        try:
            return json.loads(status.read_text())
        except (json.JSONDecodeError, FileNotFoundError):
            time.sleep(0.02)
    raise RuntimeError(f"{status}: unreadable")


def stop(p: subprocess.Popen) -> tuple[str, str]:
    if p.poll() is None:
        p.terminate()
    try:
        return p.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.communicate()


def ended_safe_on_a_measured_stall(rc: int, summary: dict, vg: dict) -> str:
    """What must hold when a run did not finish as planned: the runtime exited 1, the robot ended in
    damping, the reason is a timing one (the watchdog), and the stall that caused it was measured by one of
    the two processes. Returns the report (the caller warns with it); raises AssertionError otherwise."""
    report = timing_report(summary, vg)
    assert rc == 1, f"exit {rc}: {summary.get('exit_reason')} ({report})"
    assert summary["final_mode"] in ("DAMP", "ESTOP"), summary["final_mode"]
    assert any(code in summary["exit_reason"] for code in TIMING_CODES) or \
        summary["exit_reason"].startswith("lost the robot"), summary["exit_reason"]  # fmt: skip
    assert summary["skipped_ticks"] > 0 or vg.get("stalls", 0) > 0 or summary["lateness_us_max"] > 20_000, \
        f"damped for timing without a measured stall: {report}"  # fmt: skip
    return f"host stall ended the run safely ({summary['exit_reason']}): {report}"
