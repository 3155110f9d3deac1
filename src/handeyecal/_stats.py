"""The distribution functions the package needs, from :mod:`scipy.special`.

The same formulas as ``scipy.stats``'s ``chi2``, ``norm`` and ``f`` (which call these special functions), without
importing ``scipy.stats``: its distribution catalogue takes about 0.5 s to import, longer than some whole runs.
"""

from __future__ import annotations

from numpy.typing import ArrayLike
from scipy import special

__all__ = ["chi2_cdf", "chi2_ppf", "chi2_sf", "f_ppf", "f_sf", "norm_ppf"]


def chi2_ppf(p: ArrayLike, dof: ArrayLike) -> ArrayLike:
    """Quantile of the chi-square distribution with ``dof`` degrees of freedom (``scipy.stats.chi2.ppf``)."""
    return 2.0 * special.gammaincinv(0.5 * dof, p)


def chi2_cdf(x: ArrayLike, dof: ArrayLike) -> ArrayLike:
    """Distribution function of the chi-square distribution (``scipy.stats.chi2.cdf``)."""
    return special.chdtr(dof, x)


def chi2_sf(x: ArrayLike, dof: ArrayLike) -> ArrayLike:
    """Upper-tail probability of the chi-square distribution (``scipy.stats.chi2.sf``)."""
    return special.chdtrc(dof, x)


def norm_ppf(p: ArrayLike) -> ArrayLike:
    """Quantile of the standard normal distribution (``scipy.stats.norm.ppf``)."""
    return special.ndtri(p)


def f_sf(x: ArrayLike, dfn: ArrayLike, dfd: ArrayLike) -> ArrayLike:
    """Upper-tail probability of Fisher's F distribution (``scipy.stats.f.sf``; computed directly rather than as
    one minus the distribution function, so small p-values keep their digits)."""
    return special.fdtrc(dfn, dfd, x)


def f_ppf(p: ArrayLike, dfn: ArrayLike, dfd: ArrayLike) -> ArrayLike:
    """Quantile of Fisher's F distribution (``scipy.stats.f.ppf``)."""
    return special.fdtri(dfn, dfd, p)
