"""Real-time scheduling for wall-clock runs: SCHED_FIFO, CPU affinity, locked memory.

The robot's computer is never idle (cameras, perception, logging): at normal priority a 500 Hz Python loop
beside two busy processes was descheduled for most of its ticks and the G1 fell; under SCHED_FIFO the same
run walked. So every wall-clock run (``gvhc run`` without ``--lockstep``, ``gvhc sim-server``) asks for it.

Two steps, because the transport's receive threads are created while the run is built and inherit the
creating thread's scheduling:

1. ``prepare``: before anything is built, the main thread takes its CPU and SCHED_FIFO at ``priority + 1``
   and memory is locked.
2. ``enter_tick``: after the build, the threads it started (Cyclone DDS's receive, event and delivery
   threads, which it creates with explicit SCHED_OTHER attributes; Zenoh's runtime) get ``priority + 1``
   on the tick's CPU, so an arriving state preempts the tick thread's final spin instead of waiting
   behind it; the main thread drops to ``priority``: it is the tick thread now.
3. ``ThreadAdopter``: threads started later (Zenoh starts a link's tx/rx runtimes when the peer connects,
   and a Python callback thread per subscriber declared after step 2) are raised within a second: native
   threads (a transport's) to ``priority + 1``, Python threads (the status writer, a subscriber's callback
   thread) to ``priority - 1``, so a busy one can never starve the tick.
   Left at normal priority beside CPU hogs, the virtual G1's Zenoh tx thread sent its states late and its
   loop stalled on the GIL held by a preempted thread: the runtime damped on stale state (measured).

The default priority (45) stays below the 50 at which a PREEMPT_RT kernel runs its interrupt threads, so
the network card is never starved by a spinning control loop; any SCHED_FIFO priority beats every
normal process. Where the OS refuses, ``report.problems`` says why and how to grant it; with
``require`` the run refuses instead of starting at normal priority.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import resource
import sys
import threading
from dataclasses import asdict, dataclass, field

from gvhc.runtime.errors import GvhcError

MCL_CURRENT, MCL_FUTURE = 1, 2
SWITCH_INTERVAL_S = 0.0002
ADOPT_EVERY_S = 1.0
DEFAULT_PRIORITY = 45

GRANT_HINT = ("grant it: as root, or put '<user> - rtprio 95' and '<user> - memlock unlimited' in "
              "/etc/security/limits.d/99-gvhc.conf and log in again (README: Real-time scheduling)")


class RealtimeError(GvhcError):
    """Real-time scheduling was required and the OS refused it."""


@dataclass(slots=True)
class RealtimeOptions:
    """enabled: ask for real-time scheduling at all; priority: SCHED_FIFO priority of the tick thread
    (receive threads get one more); cpu: the tick thread's CPU (None: the default, see default_cpu; -1:
    no pinning); lock_memory: mlockall; require: refuse to run without all of it."""

    enabled: bool = True
    priority: int = DEFAULT_PRIORITY
    cpu: int | None = None
    lock_memory: bool = True
    require: bool = False

    def validate(self, where: str = "--rt-priority") -> None:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        if not lo < self.priority < hi:  # priority + 1 goes to the receive threads, priority - 1 to helpers
            raise GvhcError(f"{where} {self.priority}: expected {lo + 1}..{hi - 1} (SCHED_FIFO)")
        n = os.cpu_count() or 1
        if self.cpu is not None and not -1 <= self.cpu < n:
            raise GvhcError(f"--cpu {self.cpu}: this computer has CPUs 0..{n - 1} (-1: no pinning)")


@dataclass(slots=True)
class RealtimeReport:
    """What was actually obtained (goes into the pre-flight, the log's metadata and the run summary)."""

    policy: str = "SCHED_OTHER"
    priority: int = 0
    receive_priority: int = 0
    cpus: list[int] = field(default_factory=list)
    memory_locked: bool = False
    problems: list[str] = field(default_factory=list)
    receive_threads: list[str] = field(default_factory=list)  # threads raised to receive_priority (by name)
    receive_cpus: list[int] = field(default_factory=list)  # where they run: off the tick's CPU when possible
    helper_threads: list[str] = field(default_factory=list)  # Python threads started later: priority - 1
    _threads_before: set[int] = field(default_factory=set, repr=False)
    _handled: set[int] = field(default_factory=set, repr=False)

    @property
    def realtime(self) -> bool:
        return self.policy == "SCHED_FIFO" and self.memory_locked

    def line(self) -> str:
        if self.policy == "SCHED_FIFO":
            s = f"SCHED_FIFO {self.priority} (receive threads {self.receive_priority})"
        else:
            s = "normal priority (SCHED_OTHER)"
        s += f" on CPU {','.join(map(str, self.cpus))}" + (", memory locked" if self.memory_locked else "")
        return s

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("_threads_before")
        d.pop("_handled")
        return d | {"realtime": self.realtime, "line": self.line()}


def default_cpu(role: str) -> int:
    """The last CPU for the runtime's tick thread, the one before it for the virtual G1, so the two
    processes of a dry run never share a core; -1 (no pinning) on a one-CPU computer."""
    n = os.cpu_count() or 1
    if n < 2:
        return -1
    return n - 1 if role == "runtime" else n - 2


def _mlockall() -> str | None:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
        return None
    err = ctypes.get_errno()
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    limit = "unlimited" if soft == resource.RLIM_INFINITY else f"{soft // 1024} KiB"
    return f"mlockall refused ({os.strerror(err)}; RLIMIT_MEMLOCK {limit})"


def prepare(opts: RealtimeOptions, role: str = "runtime") -> RealtimeReport:
    """Step 1 (before the run is built): CPU, SCHED_FIFO at priority + 1, locked memory.

    Never raises for a refusal unless ``opts.require``; each refusal is one line in ``problems``."""
    rep = RealtimeReport(cpus=sorted(os.sched_getaffinity(0)), _threads_before=_thread_ids())
    if not opts.enabled:
        return rep
    opts.validate()
    cpu = default_cpu(role) if opts.cpu is None else opts.cpu
    if cpu >= 0:
        try:
            os.sched_setaffinity(0, {cpu})
            rep.cpus = [cpu]
        except OSError as e:
            rep.problems.append(f"CPU {cpu} refused ({e.strerror})")
    # a Python thread waiting for the GIL forces its holder to drop it after this interval: the default
    # 5 ms would let any other Python thread (an operator's Zenoh callback) hold up a tick for 2.5 periods
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        # plain FIFO here (RESET_ON_FORK would also reset the threads the build creates); a child process
        # started during the build (the log writer, the live feed) leaves real time itself (leave_realtime)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(opts.priority + 1))
        rep.policy, rep.priority = "SCHED_FIFO", opts.priority + 1
        rep.receive_priority = opts.priority + 1
    except OSError as e:
        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
        rep.problems.append(f"SCHED_FIFO {opts.priority + 1} refused ({e.strerror}; RLIMIT_RTPRIO {soft})")
    if opts.lock_memory:
        why = _mlockall()
        if why is None:
            rep.memory_locked = True
        else:
            rep.problems.append(why)
    if rep.memory_locked:
        _first_blas_call()
    if rep.problems and opts.require:
        raise RealtimeError(f"real-time scheduling required (--require-realtime) but {'; '.join(rep.problems)}: "
                            f"{GRANT_HINT}")
    return rep


def _first_blas_call() -> None:
    """numpy's first matrix product maps OpenBLAS's work buffer (32 MB here); under mlockall every page of it
    is faulted in at once, 13 ms (measured: the balance rule's first foot-point product, on the tick STAND
    arrived, skipped 6 ticks in every wall-clock run). Made here, before the loop."""
    import numpy as np

    a = np.ones((4, 3))
    a @ np.ones((3, 3))


def enter_tick(opts: RealtimeOptions, rep: RealtimeReport) -> RealtimeReport:
    """Step 2 (after the build, on the thread that will tick): the threads the build started (the
    transport's receive, event and delivery threads: Cyclone DDS creates its own with explicit
    SCHED_OTHER attributes, so they do not inherit) get the receive priority; this thread drops to the
    tick priority."""
    if rep.policy != "SCHED_FIFO":
        return rep
    me = threading.get_native_id()
    # one above the tick thread, on its CPU: an arriving state is taken at once, even during the tick's
    # final spin. Measured beside two CPU hogs on a 2-core VM (dry runs against the virtual G1): 5 of 6
    # runs kept RUN to the end like this, 1 of 3 with the receive threads one below the tick, 1 of 3 with
    # them above it on the other CPU (states late enough to trip the 3-tick watchdog). The price: a
    # receive thread kept busy (a packet storm) delays the tick.
    rep.receive_cpus = list(rep.cpus)
    # RESET_ON_FORK from now on: whatever this thread starts later (a child process above all) runs at normal
    # priority until ``adopt_new_threads`` raises it
    os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(opts.priority))
    rep.priority = opts.priority
    rep._handled.add(me)
    adopt_new_threads(rep)
    return rep


def adopt_new_threads(rep: RealtimeReport) -> list[str]:
    """Raise every thread this process started since ``prepare`` and not yet handled. A native thread (a
    transport's: Zenoh's link runtimes, Cyclone's) gets the receive priority, as at ``enter_tick``; a Python
    thread (a status writer, a subscriber's callback thread) one below the tick: still never preempted by a
    normal process while it holds the GIL the tick thread waits for, and never ahead of the tick itself,
    so a busy one cannot starve it. Without RESET_ON_FORK, so a transport thread's own new threads inherit
    its priority at once. Returns the names of the threads raised; a refusal goes to ``rep.problems``."""
    if rep.policy != "SCHED_FIFO":
        return []
    python = {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}
    # a Python thread between its start and its first instruction is not listed yet: it waits for the next pass
    starting = bool(getattr(threading, "_limbo", None))
    raised = []
    for tid in sorted(_thread_ids() - rep._threads_before - rep._handled):
        name = python.get(tid)
        if name is None and starting:
            continue
        rep._handled.add(tid)
        helper = name is not None
        prio = rep.priority - 1 if helper else rep.receive_priority
        name = name or _thread_name(tid)
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
        except ProcessLookupError:  # a thread that has ended meanwhile
            continue
        except OSError as e:
            rep.problems.append(f"thread {name!r}: SCHED_FIFO {prio} refused ({e.strerror})")
            continue
        (rep.helper_threads if helper else rep.receive_threads).append(name)
        raised.append(name)
    return raised


class ThreadAdopter:
    """``adopt_new_threads`` every ``every_s`` seconds from a helper thread of its own (so neither loop
    changes), until ``stop``."""

    def __init__(self, rep: RealtimeReport, every_s: float = ADOPT_EVERY_S) -> None:
        self._rep = rep
        self._every = every_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rt-adopter", daemon=True)
        if rep.policy == "SCHED_FIFO":
            self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self._every):
            adopt_new_threads(self._rep)

    def stop(self) -> None:
        self._stop.set()


def _thread_ids() -> set[int]:
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def _thread_name(tid: int) -> str:
    try:
        with open(f"/proc/self/task/{tid}/comm") as f:
            return f.read().strip()
    except OSError:
        return str(tid)


def leave_realtime() -> None:
    """For a helper process started by a real-time one (the log writer, the live feed): normal priority
    and every CPU, so it never competes with the tick thread on the tick's own CPU."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    except OSError:  # a CPU set the OS will not give back: keep what was inherited
        pass


def problem_line(rep: RealtimeReport) -> str | None:
    """The one line a run prints when it continues without (all of) real-time scheduling."""
    if not rep.problems:
        return None
    return f"real-time: {'; '.join(rep.problems)}: running with {rep.line()}; {GRANT_HINT}"


def host_steal_s(cpus: set[int] | None = None) -> float | None:
    """Seconds the hypervisor ran something else while this VM's CPUs ``cpus`` (default: this process's
    affinity) wanted to run: /proc/stat's steal column (10 ms resolution), summed. None where the kernel has
    no such figure. A stall of a real-time process that this grows by over the same time was the host's."""
    cpus = os.sched_getaffinity(0) if cpus is None else cpus
    try:
        with open("/proc/stat") as f:
            lines = f.readlines()
    except OSError:
        return None
    ticks = 0
    for line in lines:
        head, _, rest = line.partition(" ")
        if head.startswith("cpu") and head[3:].isdigit() and int(head[3:]) in cpus:
            fields = rest.split()
            if len(fields) < 8:
                return None
            ticks += int(fields[7])
    return ticks / os.sysconf("SC_CLK_TCK")
