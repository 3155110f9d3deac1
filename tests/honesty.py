"""Two-sided checks that a reported uncertainty is honest, with bounds set by the number of Monte Carlo runs.

A covariance that is right makes the squared Mahalanobis distance of the truth chi-square with ``dof`` degrees of
freedom; one that is ``c`` times the true covariance makes it ``chi2 / c``. The statistic with the most power
against such a scale error is the pooled mean ``sum(m2) / (K dof)``: under honesty it is ``chi2(K dof) / (K dof)``,
so its two-sided acceptance interval at false-alarm rate ``fa`` follows from the seed count alone, and
:func:`power` says how often a covariance ``c`` times too large (``c > 1``) or too small (``c < 1``) fails it.
Coverage of a ``level`` region over K runs is binomial: :func:`coverage_bounds`.

Every check below fails in both directions: a covariance too small (truth outside too often, m2 too large) and
one too large (the region always covers, m2 too small); the one-sided ``coverage <= 1.0`` cannot do the latter.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

FALSE_ALARM = 1e-3  # two-sided; the seeds are fixed, so this is the chance that a set of seeds is unlucky


def mahalanobis_bounds(k: int, dof: int, false_alarm: float = FALSE_ALARM) -> tuple[float, float]:
    """Acceptance interval of ``mean(m2) / dof`` over ``k`` independent chi-square(``dof``) values."""
    n = k * dof
    return (float(stats.chi2.ppf(0.5 * false_alarm, n) / n), float(stats.chi2.isf(0.5 * false_alarm, n) / n))


def power(k: int, dof: int, scale: float, false_alarm: float = FALSE_ALARM) -> float:
    """Probability that :func:`assert_calibrated` rejects a covariance ``scale`` times the true one."""
    lo, hi = mahalanobis_bounds(k, dof, false_alarm)
    n = k * dof
    # mean(m2) / dof = chi2(n) / (n scale)
    return float(stats.chi2.cdf(lo * n * scale, n) + stats.chi2.sf(hi * n * scale, n))


def assert_calibrated(mahal2, dof: int, false_alarm: float = FALSE_ALARM, what: str = "") -> float:
    """Assert that squared Mahalanobis distances (one per independent run) are chi-square(``dof``) on average:
    ``mean(m2) / dof`` inside :func:`mahalanobis_bounds`. Returns that ratio (the true covariance over the
    reported one, estimated)."""
    m2 = np.asarray(mahal2, dtype=float).ravel()
    assert m2.size and np.all(np.isfinite(m2)), f"{what}: non-finite Mahalanobis distances"
    ratio = float(np.mean(m2) / dof)
    lo, hi = mahalanobis_bounds(m2.size, dof, false_alarm)
    assert lo <= ratio <= hi, (
        f"{what}: mean Mahalanobis^2 / dof = {ratio:.3f} over {m2.size} runs, outside [{lo:.3f}, {hi:.3f}] "
        f"(the reported covariance looks {1 / ratio:.2f}x the true one)"
    )
    return ratio


def coverage_bounds(k: int, level: float = 0.95, false_alarm: float = FALSE_ALARM) -> tuple[float, float]:
    """Acceptance interval of the fraction of ``k`` independent runs inside their ``level`` region."""
    return (float(stats.binom.ppf(0.5 * false_alarm, k, level) / k),
            float(stats.binom.isf(0.5 * false_alarm, k, level) / k))


def assert_coverage(inside, level: float = 0.95, false_alarm: float = FALSE_ALARM, what: str = "") -> float:
    """Assert that the fraction of runs whose truth is inside the ``level`` region is binomially plausible."""
    x = np.asarray(inside, dtype=bool).ravel()
    frac = float(np.mean(x))
    lo, hi = coverage_bounds(x.size, level, false_alarm)
    assert lo <= frac <= hi, f"{what}: coverage {frac:.3f} over {x.size} runs, outside [{lo:.3f}, {hi:.3f}]"
    return frac
