"""quadmj.chisq against scipy.stats (which the flight path no longer imports: 0.6 s of every start)."""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from quadmj.chisq import chi2_ppf


def test_quantiles_are_scipy_stats_bit_for_bit() -> None:
    q = np.array([1e-6, 0.025, 0.05, 0.5, 0.95, 0.975, 0.9999])
    for dof in (1, 3, 6, 13, 16, 19, 22, 480):
        np.testing.assert_array_equal(chi2_ppf(q, dof), chi2.ppf(q, dof))
