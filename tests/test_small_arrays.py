"""The tick's cheap reductions agree with numpy's own on every value they can meet, NaN and inf included."""

import numpy as np
import pytest

from gvhc.runtime.small_arrays import all_finite, all_true, any_true, max_of, min_of

SPECIALS = [np.nan, np.inf, -np.inf, 0.0, -0.0, 1e308, -1e308, 5e-324]


def _arrays(rng, n=400):
    for _ in range(n):
        a = rng.normal(0, 1, rng.integers(1, 60))
        for _ in range(rng.integers(0, 3)):
            a[rng.integers(0, a.size)] = SPECIALS[rng.integers(0, len(SPECIALS))]
        yield a


def _same(x: float, y: float) -> bool:
    return (np.isnan(x) and np.isnan(y)) or x == y


def test_min_max_and_finite_agree_with_numpy_on_random_arrays_with_nan_and_inf():
    rng = np.random.default_rng(7)
    for a in _arrays(rng):
        assert _same(min_of(a), float(a.min())), a
        assert _same(max_of(a), float(a.max())), a
        assert all_finite(a) == bool(np.isfinite(a).all()), a


def test_huge_finite_values_are_finite_where_a_sum_would_overflow():
    a = np.array([1e308, 1e308, -1.0])
    with np.errstate(over="ignore"):
        assert not np.isfinite(a.sum())
    assert all_finite(a)


@pytest.mark.parametrize("n", [1, 2, 29, 58, 145])
def test_all_and_any_agree_with_numpy(n):
    rng = np.random.default_rng(n)
    for p in (0.0, 0.02, 0.5, 0.98, 1.0):
        for _ in range(50):
            b = rng.random(n) < p
            assert all_true(b) == bool(b.all())
            assert any_true(b) == bool(b.any())


def test_a_row_of_a_packed_block_and_its_ravel_are_read_in_place():
    block = np.arange(10.0).reshape(2, 5)
    block[1, 3] = np.nan
    assert min_of(block[0]) == 0.0 and max_of(block[0]) == 4.0
    assert np.isnan(min_of(block.ravel())) and not all_finite(block.ravel())
