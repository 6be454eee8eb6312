"""The one timing helper the micro-benchmarks share."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np


def timeit(fn: Callable[[], object], iters: int, warmup: int = 200) -> np.ndarray:
    """Per-call wall time [us] of fn over iters calls, after min(warmup, iters) untimed calls."""
    for _ in range(min(warmup, iters)):
        fn()
    out = np.empty(iters)
    clock = time.perf_counter_ns
    for i in range(iters):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out / 1e3
