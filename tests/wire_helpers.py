"""Processes for the wire tests: the virtual G1 and the runtime, each started as its own process."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"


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
    return subprocess.Popen([sys.executable, "-m", "gvhc_runtime.cli", *args], cwd=ROOT, env=env,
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
