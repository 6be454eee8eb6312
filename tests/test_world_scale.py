"""The metric scale every later stage shares: the whole fitted G1's estimate reconciled with the alignment's."""

from __future__ import annotations

import numpy as np
import pytest

from gvhc.offline.pose.estimate import ALIGNMENT_SCALE_SIGMA, reconcile_scale, scale_uncertainty


def test_many_consistent_samples_outweigh_the_head_height():
    rng = np.random.default_rng(0)
    samples = list(1.011 + rng.normal(0, 0.002, 24))
    k, err = reconcile_scale(samples)
    fit_err = scale_uncertainty(samples)
    assert abs(k - np.median(samples)) < 0.1 * abs(np.median(samples) - 1.0)  # nearly all the fit's
    assert err < min(fit_err, ALIGNMENT_SCALE_SIGMA)  # two estimates know more than either


def test_scattered_samples_lean_on_the_alignment():
    samples = [0.95, 1.05, 0.97, 1.06, 0.99, 1.04]
    k, err = reconcile_scale(samples)
    assert abs(k - 1.0) < abs(np.median(samples) - 1.0)
    assert err < ALIGNMENT_SCALE_SIGMA


@pytest.mark.parametrize("samples", [[], [1.02], [1.02, 1.03]])
def test_too_few_samples_say_so_in_the_uncertainty(samples):
    k, err = reconcile_scale(samples)
    if not samples:
        assert (k, err) == (1.0, ALIGNMENT_SCALE_SIGMA)
    else:  # the median counts as uncertain as the alignment: halfway, and sqrt(2) more certain
        assert k == pytest.approx((1.0 + np.median(samples)) / 2)
        assert err == pytest.approx(ALIGNMENT_SCALE_SIGMA / np.sqrt(2))


def test_identical_samples_are_not_certainty_and_the_result_is_clipped():
    k, err = reconcile_scale([1.3] * 10)
    assert k == 1.1 and err > 0
