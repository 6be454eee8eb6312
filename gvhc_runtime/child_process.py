"""The one way the runtime starts a helper process beside the loop (the log writer's child, the live
view's): shared memory with no name to leak, a ``python -m`` child of the installed ``gvhc`` package that
is handed its descriptors and nothing else, and out of real-time scheduling once it runs (the child calls
``realtime.leave_realtime()`` first thing).

What the parent and the child then say to each other is each pair's own protocol (the log's slot frames and
acks, the live view's ready line); this module only starts them alike.
"""

from __future__ import annotations

import mmap
import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence


def shared_memory(name: str, size: int) -> tuple[int, mmap.mmap]:
    """(fd, mapping) of ``size`` bytes of anonymous shared memory: a memfd (Linux), else an unlinked file,
    so nothing is left behind if both processes are killed. The fd is not inheritable; pass it to
    :func:`spawn` in ``pass_fds`` and close it in the parent afterwards."""
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create(name, 0)
    else:  # pragma: no cover - non-Linux fallback
        with tempfile.TemporaryFile() as f:
            fd = os.dup(f.fileno())
    try:
        os.ftruncate(fd, size)
        return fd, mmap.mmap(fd, size)
    except BaseException:
        os.close(fd)
        raise


def spawn(module: str, args: Sequence[str], pass_fds: Sequence[int], *, stdin=subprocess.DEVNULL) -> subprocess.Popen:
    """``python -m module args`` with ``pass_fds`` handed over. stdout is closed (a child must not hold the
    caller's stdout pipe open); stderr is inherited, so a failing child is visible. The environment is the
    parent's: the child finds ``gvhc`` where the parent did (the installed package)."""
    return subprocess.Popen([sys.executable, "-m", module, *args], stdin=stdin, stdout=subprocess.DEVNULL,
                            pass_fds=tuple(pass_fds))
