"""The tests of the tests: tests/honesty.py accepts honest Monte Carlo results and rejects a covariance of the wrong
size, in both directions, at the seed counts the suite uses (100 and 200 image-level runs, 40 pose-level runs,
80 held-out views)."""

from __future__ import annotations

import numpy as np
import pytest

from honesty import assert_calibrated, assert_coverage, coverage_bounds, mahalanobis_bounds, power

USED = [(100, 12), (100, 6), (100, 3), (200, 12), (40, 12), (80, 6)]


@pytest.mark.parametrize(("k", "dof"), USED)
def test_power_is_the_rejection_rate_of_the_check(k, dof):
    rng = np.random.default_rng(k * dof)
    for scale in (1.0, 1.25, 0.8, 2.0):
        m2 = rng.chisquare(dof, size=(4000, k)) / scale  # a covariance `scale` times the true one
        lo, hi = mahalanobis_bounds(k, dof)
        r = m2.mean(axis=1) / dof
        rate = np.mean((r < lo) | (r > hi))
        expected = power(k, dof, scale)
        assert abs(rate - expected) < 4 * np.sqrt(max(expected * (1 - expected), 1e-3) / 4000) + 1e-3
    assert power(k, dof, 1.0) == pytest.approx(1e-3, rel=1e-6)


def test_the_checks_used_reject_a_wrong_covariance():
    # image level, 100 runs of X and Y (12 dof): 1.25x either way is rejected almost always, 2x and 4x always
    for scale in (1.25, 0.8):
        assert power(100, 12, scale) > 0.97
        assert power(200, 12, scale) > 0.999
    for k, dof in USED:
        for scale in (2.0, 0.5, 4.0, 0.25):
            assert power(k, dof, scale) > 0.999, (k, dof, scale)
    # and on samples: honest ones pass, scaled ones fail
    rng = np.random.default_rng(1)
    m2 = rng.chisquare(12, size=100)
    assert_calibrated(m2, 12)
    for scale in (1.25, 0.8, 2.0, 0.5, 4.0, 0.25):
        with pytest.raises(AssertionError, match="outside"):
            assert_calibrated(m2 / scale, 12)


def test_coverage_bounds_are_two_sided():
    lo, hi = coverage_bounds(600, 0.95)  # the per-axis intervals of 100 runs
    assert 0.91 < lo < 0.93 and 0.97 < hi < 0.98
    assert_coverage(np.arange(600) % 20 != 0, 0.95)  # exactly 95 %
    with pytest.raises(AssertionError, match="outside"):
        assert_coverage(np.ones(600, bool), 0.95)  # a region that always covers: too large
    with pytest.raises(AssertionError, match="outside"):
        assert_coverage(np.arange(100) % 20 >= 3, 0.95)  # 85 % of 100 runs: too small (90 % would pass)
    with pytest.raises(AssertionError, match="non-finite"):
        assert_calibrated([1.0, np.nan], 6)
