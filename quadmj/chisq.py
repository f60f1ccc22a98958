"""Chi-square quantiles, without :mod:`scipy.stats` (whose import costs about 0.6 s of every command's start).

``chi2_ppf(q, dof) = 2 P^-1(dof / 2, q)``, the inverse regularized lower incomplete gamma function: the same
expression :mod:`scipy.stats` evaluates for ``chi2.ppf`` (the values agree bit for bit; tested).
"""

from __future__ import annotations

import numpy as np
from scipy.special import gammaincinv

__all__ = ["chi2_ppf"]


def chi2_ppf(q, dof):
    """Quantile ``q`` (0..1) of the chi-square distribution with ``dof`` degrees of freedom (broadcasting)."""
    return 2.0 * gammaincinv(np.asarray(dof, dtype=float) / 2.0, q)
