"""The real-time contract: a steady-state tick leaves nothing behind, and wall-clock runs get real-time
scheduling (or say why not)."""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys

import pytest

from gvhc.runtime.realtime import default_cpu
from gvhc.runtime.records import Mode
from gvhc.deploy.wiring import RunOptions, build_run
from tests.conftest import ROOT

POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"


def _blocks() -> int:
    gc.collect()
    return sys.getallocatedblocks()


@pytest.mark.parametrize("with_log", [False, True])
def test_steady_state_run_ticks_do_not_grow_memory_or_import(tmp_path, with_log):
    run = build_run(RunOptions(policy=POLICY, command=(0.5, 0.0, 0.0), schedule="stand@0,run@1",
                               log=tmp_path / "run.mcap" if with_log else None))
    rt = run.runtime
    try:
        rt.run(2.5)  # STAND, then RUN from 1 s
        rt.run(4.0)  # walking: the clamps, their events and the tracker's codes have all occurred once
        assert rt.machine.mode == Mode.RUN
        modules = set(sys.modules)
        rt.run(2.0)  # 1000 RUN ticks
        after_1000 = _blocks()
        rt.run(8.0)  # 4000 more
        after_5000 = _blocks()
        assert rt.machine.mode == Mode.RUN and rt.stats.ticks == 4000
        assert set(sys.modules) == modules, "a tick imported something"
    finally:
        run.close()
    # a leak of even one object per tick would be 4000 blocks here; a few are the interpreter's own caches
    assert after_5000 - after_1000 < 100, (after_1000, after_5000)


def test_prepare_gets_fifo_affinity_and_locked_memory_where_allowed():
    # in a child: SCHED_FIFO and mlockall must not leak into the test process
    code = (
        "import json, os\n"
        "from gvhc.runtime.realtime import RealtimeOptions, prepare, enter_tick\n"
        "o = RealtimeOptions(priority=30, cpu=0)\n"
        "r = prepare(o, 'runtime')\n"
        "recv = os.sched_getparam(0).sched_priority\n"
        "import threading; ev = threading.Event(); th = threading.Thread(target=ev.wait, name='helper'); th.start()\n"
        "from cyclonedds.domain import DomainParticipant\n"
        f"dp = DomainParticipant({210 + os.getpid() % 20})  # Cyclone's own native threads, at normal priority\n"
        "enter_tick(o, r)\n"
        "helper = os.sched_getparam(th.native_id).sched_priority\n"
        "py = {t.native_id for t in threading.enumerate()}\n"
        "native = {int(t): os.sched_getparam(int(t)).sched_priority for t in os.listdir('/proc/self/task')"
        " if int(t) in r._handled and int(t) not in py}\n"
        "rx_cpus = sorted({c for t in native for c in os.sched_getaffinity(t)})\n"
        "ev.set(); th.join()\n"
        "print(json.dumps({'report': r.to_dict(), 'recv': recv, 'tick': os.sched_getparam(0).sched_priority,"
        " 'policy': os.sched_getscheduler(0), 'cpus': sorted(os.sched_getaffinity(0)), 'helper': helper,"
        " 'native': sorted(native.values()), 'rx_cpus': rx_cpus}))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    rep = got["report"]
    if os.geteuid() != 0:
        pytest.skip(f"not root: the OS may refuse real-time scheduling here ({rep['problems']})")
    assert rep["realtime"] and rep["problems"] == []
    assert got["policy"] & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO and got["recv"] == 31 and got["tick"] == 30 and got["cpus"] == [0]
    assert "SCHED_FIFO 30 (receive threads 31) on CPU 0, memory locked" == rep["line"]
    # the threads the build started: Cyclone's (native) at the receive priority, a Python one below the tick
    assert got["native"] and set(got["native"]) == {31}, got["native"]
    assert got["helper"] == 29 and rep["helper_threads"] == ["helper"]
    assert {"recv", "tev"} <= set(rep["receive_threads"]), rep["receive_threads"]
    assert got["rx_cpus"] == rep["receive_cpus"] == [0]  # on the tick's CPU, one above it


def test_a_refusal_is_one_line_with_the_fix_or_an_error_when_required():
    code = (
        "import os, resource, json\n"
        "from gvhc.runtime.realtime import RealtimeOptions, RealtimeError, prepare, problem_line\n"
        "resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))\n"
        "resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))\n"
        "if os.geteuid() == 0:\n"
        "    import ctypes; libc = ctypes.CDLL('libc.so.6', use_errno=True)\n"
        "    PR_CAPBSET_DROP = 24\n"
        "    for cap in (14, 23):  # CAP_IPC_LOCK, CAP_SYS_NICE\n"
        "        libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0)\n"
        "    os.setgroups([]); os.setgid(65534); os.setuid(65534)\n"
        "r = prepare(RealtimeOptions(cpu=-1), 'runtime')\n"
        "line = problem_line(r)\n"
        "try:\n"
        "    prepare(RealtimeOptions(cpu=-1, require=True), 'runtime'); err = None\n"
        "except RealtimeError as e:\n"
        "    err = str(e)\n"
        "print(json.dumps({'line': line, 'err': err, 'rt': r.realtime}))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    assert not got["rt"]
    assert "SCHED_FIFO 46 refused" in got["line"] and "mlockall refused" in got["line"]
    assert "rtprio" in got["line"] and "limits.d" in got["line"] and "\n" not in got["line"]
    assert got["err"] is not None and "--require-realtime" in got["err"]


def test_default_cpus_keep_the_two_processes_of_a_dry_run_apart():
    n = os.cpu_count() or 1
    if n < 2:
        assert default_cpu("runtime") == default_cpu("virtual_g1") == -1
    else:
        assert default_cpu("runtime") == n - 1 and default_cpu("virtual_g1") == n - 2


def test_bad_realtime_flags_are_one_line_errors():
    for args, msg in ((["--rt-priority", "0"], "--rt-priority 0"), (["--cpu", "999"], "--cpu 999"),
                      (["--rate", "0"], "--rate 0"), (["--duration", "nan"], "--duration nan"),
                      (["--duration", "-5"], "--duration -5.0")):
        p = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", *args], cwd=ROOT, capture_output=True,
                           text=True, timeout=60)
        assert p.returncode == 2 and msg in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_a_wall_clock_run_records_its_scheduling(tmp_path):
    summary, log = tmp_path / "s.json", tmp_path / "run.mcap"
    p = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--duration", "1.5", "--schedule", "stand@0",
                        "--no-status", "--summary-json", str(summary), "--log", str(log)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    s = json.loads(summary.read_text())
    from gvhc.runtime.log_reader import read_log

    meta = json.loads(read_log(log).metadata["realtime"])
    assert meta["policy"] == s["realtime"]["policy"] and meta["cpus"] == s["realtime"]["cpus"]
    if os.geteuid() == 0:
        assert s["realtime"]["realtime"] and meta["realtime"], s["realtime"]


def test_the_exit_status_says_when_safety_damped_or_the_robot_fell(tmp_path):
    import numpy as np

    from tests.onnx_helpers import constant_policy

    # a policy that throws the legs to one side: the G1 tips over, tilt forces DAMP
    onnx, cfg = constant_policy(tmp_path, np.array([2.0, 1.5, 0.0, -1.0, 1.0, 0.5] * 2))
    summary = tmp_path / "s.json"
    p = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--lockstep", "--policy", str(onnx),
                        "--policy-config", str(cfg), "--duration", "6", "--schedule", "stand@0,run@2", "--no-status",
                        "--summary-json", str(summary)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    s = json.loads(summary.read_text())
    assert p.returncode == 1 and not s["ok"], (p.returncode, s["exit_reason"])
    assert s["safety_forced"] and s["exit_reason"] in p.stderr
    # the operator's own DAMP (no safety) ends ok, even though the G1 sinks in it
    p = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--lockstep", "--duration", "4",
                        "--schedule", "stand@0,damp@2", "--no-status", "--summary-json", str(summary)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    s = json.loads(summary.read_text())
    assert p.returncode == 0 and s["ok"] and s["exit_reason"] == "duration" and s["final_mode"] == "DAMP", s


def test_threads_started_after_the_build_join_real_time_a_zenoh_link_s_included(tmp_path):
    """A Zenoh session listening in a real-time process: the link threads it starts when a peer connects
    (after enter_tick) are raised to the receive priority, the Python threads (the status writer, the
    adopter, a subscriber's callback thread) one below the tick; nothing started after prepare stays at
    normal priority (beside CPU hogs such a thread made the virtual G1 stall)."""
    from tests.wire_helpers import free_port

    port = free_port()
    code = (
        "import json, os, subprocess, sys, threading, time, zenoh\n"
        "from gvhc.runtime.realtime import RealtimeOptions, ThreadAdopter, prepare, enter_tick\n"
        "from gvhc.runtime.status_file import StatusFile\n"
        "o = RealtimeOptions(priority=30, cpu=0)\n"
        "r = prepare(o, 'runtime')\n"
        "before = {int(t) for t in os.listdir('/proc/self/task')}\n"
        f"cfg = zenoh.Config(); cfg.insert_json5('listen/endpoints', json.dumps(['tcp/127.0.0.1:{port}']))\n"
        "cfg.insert_json5('scouting/multicast/enabled', 'false')\n"
        "s = zenoh.open(cfg)\n"
        "enter_tick(o, r)\n"
        "a = ThreadAdopter(r, every_s=0.1)\n"
        "got = []\n"
        "sub = s.declare_subscriber('gvhc/test/key', lambda x: got.append(1))\n"
        "status = StatusFile(__import__('pathlib').Path(sys.argv[1]))\n"
        "peer = subprocess.Popen([sys.executable, '-c', 'import json, time, zenoh\\n'\n"
        "    'c = zenoh.Config(); c.insert_json5(\"connect/endpoints\", json.dumps([\"tcp/127.0.0.1:"
        f"{port}\"]))\\n'\n"
        "    'c.insert_json5(\"scouting/multicast/enabled\", \"false\")\\n'\n"
        "    's = zenoh.open(c); time.sleep(0.5)\\n'\n"
        "    '[s.put(\"gvhc/test/key\", b\"x\") or time.sleep(0.01) for _ in range(100)]\\n'])\n"
        "peer.wait(timeout=30); time.sleep(0.5)\n"
        "out = {}\n"
        "for t in sorted({int(t) for t in os.listdir('/proc/self/task')} - before - {threading.get_native_id()}):\n"
        "    name = open(f'/proc/self/task/{t}/comm').read().strip()\n"
        "    out[f'{t}:{name}'] = [os.sched_getscheduler(t) & ~os.SCHED_RESET_ON_FORK, os.sched_getparam(t).sched_priority]\n"
        "print(json.dumps({'threads': out, 'got': len(got), 'helpers': r.helper_threads,"
        " 'receive': r.receive_threads, 'rt': r.realtime}))\n"
        "a.stop(); status.close(); s.close()\n"
    )
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "status.json")], cwd=ROOT,
                       capture_output=True, text=True, timeout=90)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout.strip().splitlines()[-1])
    if not got["rt"]:
        pytest.skip("the OS refused real-time scheduling here")
    assert got["got"] > 0, "the peer's samples arrived"
    normal = {k: v for k, v in got["threads"].items() if v[0] != os.SCHED_FIFO}
    assert not normal, f"threads left at normal priority: {normal}"
    assert {"rt-adopter", "status-file"} <= set(got["helpers"]), got["helpers"]  # and the callback thread
    prios = {k.split(":", 1)[1]: v[1] for k, v in got["threads"].items()}
    assert {n for n in prios if n.startswith(("tx-", "rx-"))}, f"no link threads seen: {prios}"
    assert all(p == 31 for n, p in prios.items() if n.startswith(("tx-", "rx-", "acc-", "net-")))
    # Python threads (the helpers, the subscriber's callback thread) below the tick (30), nothing above 31
    assert sorted(v[1] for v in got["threads"].values()).count(29) == len(got["helpers"]) >= 3
    assert max(v[1] for v in got["threads"].values()) == 31


def test_a_wall_clock_run_faults_in_no_memory_page_in_its_loop(tmp_path):
    """Under mlockall every page a tick maps is faulted in at once: the first matrix product (OpenBLAS's 32 MB
    work buffer, at the balance rule's first evaluation when STAND arrives) cost 8,192 page faults and 13 ms
    inside the loop. The run below crosses that tick and the policy's engage: no mapping of that kind. The
    Python heap may still grow by an arena (1 MiB, 256 pages: seen on a fresh clone), so the bound is four."""
    summary = tmp_path / "s.json"
    p = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--policy", str(POLICY), "--command", "vx=0.5",
                        "--duration", "4", "--schedule", "stand@0,run@2.5", "--no-status", "--summary-json",
                        str(summary)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads(summary.read_text())
    if not s["realtime"]["memory_locked"]:
        pytest.skip(f"memory not locked here: {s['realtime']['problems']}")
    assert s["final_mode"] == "RUN" and s["page_faults_in_loop"] <= 4 * 256, s
