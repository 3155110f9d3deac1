"""The distribution functions of ``handeyecal._stats`` against ``scipy.stats``."""

import numpy as np
from scipy import stats

from handeyecal import _stats


def test_same_values_as_scipy_stats():
    p = np.array([1e-9, 1e-3, 0.05, 0.5, 0.95, 1 - 1e-3, 1 - 1e-9])
    x = np.array([0.0, 1e-6, 0.3, 2.0, 7.8, 30.0, 200.0])
    for dof in (1, 2, 3, 6, 12):
        np.testing.assert_allclose(_stats.chi2_ppf(p, dof), stats.chi2.ppf(p, dof), rtol=1e-14)
        np.testing.assert_allclose(_stats.chi2_cdf(x, dof), stats.chi2.cdf(x, dof), rtol=1e-14)
        np.testing.assert_allclose(_stats.chi2_sf(x, dof), stats.chi2.sf(x, dof), rtol=1e-14, atol=1e-300)
        np.testing.assert_allclose(_stats.f_sf(x, 1, dof), stats.f.sf(x, 1, dof), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(_stats.f_ppf(p, dof, dof), stats.f.ppf(p, dof, dof), rtol=1e-10)
    np.testing.assert_allclose(_stats.norm_ppf(p), stats.norm.ppf(p), rtol=1e-14)
