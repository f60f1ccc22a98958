"""Small dense kernels shared by the compiled filter and regulator.

Cholesky of a symmetric positive-definite matrix and the solve with its factor, rows at a time (the matrices
are at most a few dozen wide; no BLAS).
"""

from __future__ import annotations

import numpy as np

from quadmj.jitcache import njit

__all__ = ["cholesky", "chol_solve_rows"]


@njit
def cholesky(S: np.ndarray, Lc: np.ndarray) -> bool:
    """Lower Cholesky factor of the symmetric positive-definite S into Lc; False if S is not positive definite."""
    m = S.shape[0]
    for j in range(m):
        s = S[j, j]
        for k in range(j):
            s -= Lc[j, k] * Lc[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        Lc[j, j] = d
        for i in range(j + 1, m):
            s = S[i, j]
            for k in range(j):
                s -= Lc[i, k] * Lc[j, k]
            Lc[i, j] = s / d
        for i in range(j):
            Lc[i, j] = 0.0
    return True


@njit
def chol_solve_rows(Lc: np.ndarray, X: np.ndarray) -> None:
    """Overwrite X (m, c) with S^-1 X, S = Lc Lc' (forward then backward substitution, rows at a time)."""
    m, c = X.shape
    for i in range(m):
        for k in range(i):
            a = Lc[i, k]
            for j in range(c):
                X[i, j] -= a * X[k, j]
        inv = 1.0 / Lc[i, i]
        for j in range(c):
            X[i, j] *= inv
    for i in range(m - 1, -1, -1):
        for k in range(i + 1, m):
            a = Lc[k, i]
            for j in range(c):
                X[i, j] -= a * X[k, j]
        inv = 1.0 / Lc[i, i]
        for j in range(c):
            X[i, j] *= inv
