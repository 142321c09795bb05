"""flankcam.distributions gives scipy.stats' numbers."""

import numpy as np
from scipy import stats

from flankcam.distributions import f_sf, norm_sf, t_ppf


def test_same_numbers_as_scipy_stats():
    x = np.array([0.0, 0.3, 1.0, 2.5, 9.0, 40.0])
    for d1, d2 in ((1, 5), (3.5, 120.0), (40, 2000)):
        np.testing.assert_allclose(f_sf(x, d1, d2), stats.f.sf(x, d1, d2), rtol=1e-10,
                                   atol=1e-300)
    z = np.array([-3.0, 0.0, 1.96, 6.0, 30.0])
    np.testing.assert_allclose(norm_sf(z), stats.norm.sf(z), rtol=1e-10, atol=1e-300)
    q = np.array([0.6, 0.975, 0.995])
    for df in (1.0, 7.5, 300.0):
        np.testing.assert_allclose(t_ppf(q, df), stats.t.ppf(q, df), rtol=1e-9)
