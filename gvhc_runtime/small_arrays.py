"""Reductions over the tick's small arrays (tens of values) at a fraction of numpy's reduce cost.

On arrays this size ``a.min()``, ``a.all()`` and ``a.sum()`` cost 2.5-3.5 us each (numpy 2.4 on this
project's machines), nearly all of it the generic reduction's set-up; ``argmin``/``argmax`` walk the same
memory in ~0.6 us. A tick makes a dozen such reductions, so these are worth their few lines.

Semantics are the reductions': numpy's argmin/argmax return the first NaN, so a NaN anywhere makes
``min_of``/``max_of`` NaN, as ``a.min()``/``a.max()`` are. Arguments are 1-D (pass ``a.ravel()`` of a
contiguous block: a view, no copy).
"""

from __future__ import annotations

import math

import numpy as np


def min_of(a: np.ndarray) -> float:
    """a.min() of a non-empty 1-D array (NaN if any value is NaN)."""
    return float(a[a.argmin()])


def max_of(a: np.ndarray) -> float:
    """a.max() of a non-empty 1-D array (NaN if any value is NaN)."""
    return float(a[a.argmax()])


def all_true(b: np.ndarray) -> bool:
    """b.all() of a non-empty 1-D bool array: its smallest value is True."""
    return bool(b[b.argmin()])


def any_true(b: np.ndarray) -> bool:
    """b.any() of a non-empty 1-D bool array: its largest value is True."""
    return bool(b[b.argmax()])


def all_finite(a: np.ndarray) -> bool:
    """Every value of a non-empty 1-D float array is finite: its min and max are (NaN makes both NaN,
    -inf is the min, +inf the max). Exact, unlike a finite sum, which overflows on huge finite values."""
    return math.isfinite(a[a.argmin()]) and math.isfinite(a[a.argmax()])
