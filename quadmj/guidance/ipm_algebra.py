"""Second-order-cone algebra and banded factorizations of the re-planner's interior point (:mod:`.ipm`).

Nesterov-Todd scaling of the 4-d thrust cones (``nt_scaling``, ``W`` products, the Jordan product and division),
the step to the cones' boundary, the banded Cholesky of the reduced Newton matrix with its triangular solves, the
6x6 Schur complement of the equality rows, and the KKT solve that puts them together (see :mod:`.ipm` for the
method and the structure they exploit).
"""

from __future__ import annotations

import math

import numpy as np

from quadmj.jitcache import njit

__all__ = ['nt_scaling', 'soc_step']


@njit(inline="always")
def soc_step(u: np.ndarray, d: np.ndarray) -> float:
    """Largest ``α >= 0`` with ``u + α d`` in the closed second-order cone (``u`` interior); ``inf`` if none.

    The boundary is the smaller positive root of ``(u0 + α d0)² - ||u1 + α d1||²``, written
    ``c / (-b + sqrt(b² - a c))`` (no cancellation).
    """
    a = d[0] * d[0] - (d[1] * d[1] + d[2] * d[2] + d[3] * d[3])
    b = u[0] * d[0] - (u[1] * d[1] + u[2] * d[2] + u[3] * d[3])
    c = u[0] * u[0] - (u[1] * u[1] + u[2] * u[2] + u[3] * u[3])
    if a >= 0.0 and d[0] >= 0.0:
        return math.inf
    disc = b * b - a * c
    if disc < 0.0:
        return math.inf
    den = -b + math.sqrt(disc)
    if den <= 0.0:
        return math.inf
    return max(c, 0.0) / den


@njit(inline="always")
def nt_scaling(s: np.ndarray, z: np.ndarray, r: np.ndarray, jw: np.ndarray) -> float:
    """Nesterov-Todd scaling of one 4-d second-order cone: ``W = η P(r)``, ``W² z = s``; returns ``η``.

    ``w̄ = (s̄ + J z̄) / sqrt(2 (1 + s̄'z̄))`` (``s̄, z̄`` normalized to ``x'Jx = 1``) is the point with
    ``η² P(w̄) z = s``, ``P(w) = 2 w w' - J`` the quadratic representation; ``r`` is its Jordan square root
    (so ``W = η (2 r r' - J)``, ``W⁻¹ = (2 Jr (Jr)' - J) / η``), and ``jw = J w̄`` gives
    ``W⁻² = (2 jw jw' - J) / η²``. ``r`` and ``jw`` are written in place.
    """
    sn = math.sqrt(max(s[0] * s[0] - (s[1] * s[1] + s[2] * s[2] + s[3] * s[3]), 1e-300))
    zn = math.sqrt(max(z[0] * z[0] - (z[1] * z[1] + z[2] * z[2] + z[3] * z[3]), 1e-300))
    dot = 0.0
    for i in range(4):
        dot += s[i] * z[i]
    den = math.sqrt(2.0 * (1.0 + dot / (sn * zn)))
    w0 = (s[0] / sn + z[0] / zn) / den
    a = math.sqrt(0.5 * (w0 + 1.0))  # w̄'Jw̄ = 1: the square root's first entry
    r[0] = a
    jw[0] = w0
    for i in range(1, 4):
        wi = (s[i] / sn - z[i] / zn) / den
        r[i] = wi / (2.0 * a)
        jw[i] = -wi
    return math.sqrt(sn / zn)


@njit(inline="always")
def _w_apply(eta: float, r: np.ndarray, v: np.ndarray, out: np.ndarray, inverse: bool) -> None:
    """``out = W v`` (or ``W⁻¹ v``) for ``W = η (2 r r' - J)``."""
    if inverse:
        # W⁻¹ = (2 Jr (Jr)' - J) / η
        d = r[0] * v[0] - r[1] * v[1] - r[2] * v[2] - r[3] * v[3]
        out[0] = (2.0 * r[0] * d - v[0]) / eta
        for i in range(1, 4):
            out[i] = (-2.0 * r[i] * d + v[i]) / eta
    else:
        d = r[0] * v[0] + r[1] * v[1] + r[2] * v[2] + r[3] * v[3]
        out[0] = eta * (2.0 * r[0] * d - v[0])
        for i in range(1, 4):
            out[i] = eta * (2.0 * r[i] * d + v[i])


@njit(inline="always")
def _jordan_div(lam: np.ndarray, d: np.ndarray, out: np.ndarray) -> None:
    """``out = λ ⋄ d``: the ``x`` with ``λ ∘ x = d``, ``(λ∘x) = (λ'x, λ0 x1 + x0 λ1)``."""
    det = lam[0] * lam[0] - (lam[1] * lam[1] + lam[2] * lam[2] + lam[3] * lam[3])
    ld = lam[1] * d[1] + lam[2] * d[2] + lam[3] * d[3]
    x0 = (lam[0] * d[0] - ld) / det
    out[0] = x0
    for i in range(1, 4):
        out[i] = (d[i] - x0 * lam[i]) / lam[0]


@njit(inline="always")
def _soc_prod(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """``out = a ∘ b`` (Jordan product of the second-order cone)."""
    out[0] = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    for i in range(1, 4):
        out[i] = a[0] * b[i] + b[0] * a[i]


@njit
def _band_cholesky(K: np.ndarray, bw: int) -> bool:
    """In place: lower band ``K[i, d] = K_(i, i-d)`` becomes that of ``L`` with ``L L' = K``; False if not PD.

    The diagonal is stored inverted (``K[i, 0] = 1 / L_ii``): the solves then multiply instead of divide.
    """
    n = K.shape[0]
    for i in range(n):
        j0 = max(0, i - bw)
        for j in range(j0, i + 1):
            acc = K[i, i - j]
            k0 = max(j0, j - bw)
            for k in range(k0, j):
                acc -= K[i, i - k] * K[j, j - k]
            if j == i:
                if not acc > 0.0:
                    return False
                K[i, 0] = 1.0 / math.sqrt(acc)
            else:
                K[i, i - j] = acc * K[j, 0]
    return True


@njit
def _band_forward(L: np.ndarray, bw: int, x: np.ndarray) -> None:
    """In place ``x <- L⁻¹ x`` (``L`` from :func:`_band_cholesky`, its diagonal inverted)."""
    n = L.shape[0]
    for i in range(n):
        acc = x[i]
        for k in range(max(0, i - bw), i):
            acc -= L[i, i - k] * x[k]
        x[i] = acc * L[i, 0]


@njit
def _band_forward6(L: np.ndarray, bw: int, X: np.ndarray) -> None:
    """In place ``X[r] <- L⁻¹ X[r]`` for the six rows at once (one pass over ``L``)."""
    n = L.shape[0]
    for i in range(n):
        a0 = X[0, i]
        a1 = X[1, i]
        a2 = X[2, i]
        a3 = X[3, i]
        a4 = X[4, i]
        a5 = X[5, i]
        for k in range(max(0, i - bw), i):
            lik = L[i, i - k]
            a0 -= lik * X[0, k]
            a1 -= lik * X[1, k]
            a2 -= lik * X[2, k]
            a3 -= lik * X[3, k]
            a4 -= lik * X[4, k]
            a5 -= lik * X[5, k]
        d = L[i, 0]
        X[0, i] = a0 * d
        X[1, i] = a1 * d
        X[2, i] = a2 * d
        X[3, i] = a3 * d
        X[4, i] = a4 * d
        X[5, i] = a5 * d


@njit
def _band_backward(L: np.ndarray, bw: int, x: np.ndarray) -> None:
    """In place ``x <- L'⁻¹ x``."""
    n = L.shape[0]
    for i in range(n - 1, -1, -1):
        acc = x[i]
        for k in range(i + 1, min(n, i + bw + 1)):
            acc -= L[k, k - i] * x[k]
        x[i] = acc * L[i, 0]


@njit
def _chol6(S: np.ndarray, m: int) -> bool:
    """Dense Cholesky in place (lower triangle) of the ``m × m`` leading block of ``S``."""
    for j in range(m):
        acc = S[j, j]
        for k in range(j):
            acc -= S[j, k] * S[j, k]
        if not acc > 0.0:
            return False
        S[j, j] = math.sqrt(acc)
        for i in range(j + 1, m):
            acc = S[i, j]
            for k in range(j):
                acc -= S[i, k] * S[j, k]
            S[i, j] = acc / S[j, j]
    return True


@njit
def _chol6_solve(S: np.ndarray, m: int, x: np.ndarray) -> None:
    for i in range(m):
        acc = x[i]
        for k in range(i):
            acc -= S[i, k] * x[k]
        x[i] = acc / S[i, i]
    for i in range(m - 1, -1, -1):
        acc = x[i]
        for k in range(i + 1, m):
            acc -= S[k, i] * x[k]
        x[i] = acc / S[i, i]


@njit
def _gmul(x, nf, cos_t, bfree, bcoef, out) -> None:
    """``out = G x`` in the flat cone space: orthant rows, then the thrust cones, then the balls."""
    nl = 3 * nf
    for f in range(nf):
        b = 4 * f
        out[3 * f] = x[b + 3]
        out[3 * f + 1] = -x[b + 3]
        out[3 * f + 2] = -x[b + 2] + cos_t * x[b + 3]
        o = nl + 4 * f
        out[o] = -x[b + 3]
        for i in range(3):
            out[o + 1 + i] = -x[b + i]
    for c in range(bfree.shape[0]):
        o = nl + 4 * (nf + c)
        for i in range(4):
            out[o + i] = 0.0
        for j in range(3):
            f = bfree[c, j]
            if f >= 0:
                for i in range(3):
                    out[o + 1 + i] -= bcoef[c, j] * x[4 * f + i]


@njit
def _gtmul(z, nf, cos_t, bfree, bcoef, out) -> None:
    """``out = G' z``."""
    nl = 3 * nf
    for f in range(nf):
        b = 4 * f
        o = nl + 4 * f
        out[b + 3] = z[3 * f] - z[3 * f + 1] + cos_t * z[3 * f + 2] - z[o]
        for i in range(3):
            out[b + i] = -z[o + 1 + i]
        out[b + 2] -= z[3 * f + 2]
    for c in range(bfree.shape[0]):
        o = nl + 4 * (nf + c)
        for j in range(3):
            f = bfree[c, j]
            if f >= 0:
                for i in range(3):
                    out[4 * f + i] -= bcoef[c, j] * z[o + 1 + i]


@njit
def _amul(aeq, x, out) -> None:
    """``out = A x`` (row r acts on the ``r % 3`` thrust component of every free knot)."""
    nf = aeq.shape[1]
    for r in range(6):
        acc = 0.0
        for f in range(nf):
            acc += aeq[r, f] * x[4 * f + r % 3]
        out[r] = acc


@njit
def _atmul_add(aeq, y, out) -> None:
    """``out += A' y``."""
    nf = aeq.shape[1]
    for r in range(6):
        for f in range(nf):
            out[4 * f + r % 3] += aeq[r, f] * y[r]


@njit
def _wmul(nl, eta, rr, wl, v, out, inverse) -> None:
    """``out = W v`` (or ``W⁻¹ v``), block by block."""
    for i in range(nl):
        out[i] = v[i] / wl[i] if inverse else v[i] * wl[i]
    for q in range(eta.shape[0]):
        o = nl + 4 * q
        _w_apply(eta[q], rr[q], v[o : o + 4], out[o : o + 4], inverse)


@njit
def _w2inv_mul(nl, eta, jw, wl, v, out) -> None:
    """``out = W⁻² v``."""
    for i in range(nl):
        out[i] = v[i] / (wl[i] * wl[i])
    for q in range(eta.shape[0]):
        o = nl + 4 * q
        _w2inv(eta[q], jw[q], v[o : o + 4], out[o : o + 4])


@njit
def _jprod(nl, nq, a, b, out) -> None:
    """``out = a ∘ b`` (Jordan product, block by block)."""
    for i in range(nl):
        out[i] = a[i] * b[i]
    for q in range(nq):
        o = nl + 4 * q
        _soc_prod(a[o : o + 4], b[o : o + 4], out[o : o + 4])


@njit
def _jdiv(nl, nq, lam, d, out) -> None:
    """``out = λ ⋄ d``."""
    for i in range(nl):
        out[i] = d[i] / lam[i]
    for q in range(nq):
        o = nl + 4 * q
        _jordan_div(lam[o : o + 4], d[o : o + 4], out[o : o + 4])


@njit(inline="always")
def _in_cone(u: np.ndarray, d: np.ndarray, alpha: float) -> bool:
    """Whether ``u + α d`` is inside the second-order cone (no square root: most cones never limit the step)."""
    t = u[0] + alpha * d[0]
    if t <= 0.0:
        return False
    v1 = u[1] + alpha * d[1]
    v2 = u[2] + alpha * d[2]
    v3 = u[3] + alpha * d[3]
    return t * t > v1 * v1 + v2 * v2 + v3 * v3


@njit
def _max_step(nl, nq, s, ds, z, dz, cap) -> float:
    """Largest step up to ``cap`` keeping ``s + α ds`` and ``z + α dz`` in the cone."""
    alpha = cap
    for i in range(nl):
        if ds[i] < 0.0:
            alpha = min(alpha, -s[i] / ds[i])
        if dz[i] < 0.0:
            alpha = min(alpha, -z[i] / dz[i])
    for q in range(nq):
        o = nl + 4 * q
        if not _in_cone(s[o : o + 4], ds[o : o + 4], alpha):
            alpha = min(alpha, soc_step(s[o : o + 4], ds[o : o + 4]))
        if not _in_cone(z[o : o + 4], dz[o : o + 4], alpha):
            alpha = min(alpha, soc_step(z[o : o + 4], dz[o : o + 4]))
    return alpha


@njit(inline="always")
def _w2inv(eta: float, jw: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
    """``out = W⁻² v = (2 jw (jw'v) - J v) / η²``."""
    d = jw[0] * v[0] + jw[1] * v[1] + jw[2] * v[2] + jw[3] * v[3]
    e2 = 1.0 / (eta * eta)
    out[0] = e2 * (2.0 * jw[0] * d - v[0])
    for i in range(1, 4):
        out[i] = e2 * (2.0 * jw[i] * d + v[i])


@njit
def _band_matvec(K: np.ndarray, bw: int, x: np.ndarray, out: np.ndarray) -> None:
    """``out = K x`` for the symmetric matrix of lower band ``K``."""
    n = K.shape[0]
    for i in range(n):
        out[i] = K[i, 0] * x[i]
    for i in range(n):
        for d in range(1, min(bw, i) + 1):
            out[i] += K[i, d] * x[i - d]
            out[i - d] += K[i, d] * x[i]


@njit
def _kkt_solve(L, bw, V, S, kus, kss, wu, r1, r2, dx, dy) -> None:
    """``K dx + A'dy = r1``, ``A dx = r2`` from the factored thrust band and the per-knot slack elimination.

    With ``K = [[K_uu, k_us], [k_us', k_ss]]`` per knot, ``L L' = K_uu - k_us k_us' / k_ss``, ``V = L⁻¹A'`` (rows)
    and ``S = V V'`` factored: ``w = L⁻¹ (r_u - k_us r_s / k_ss)``, ``dy = S⁻¹ (V w - r2)``,
    ``du = L'⁻¹ (w - V'dy)``, ``ds̃ = (r_s - k_us'du) / k_ss``.
    """
    nf = kss.shape[0]
    nu3 = 3 * nf
    for f in range(nf):
        rs = r1[4 * f + 3] / kss[f]
        for i in range(3):
            wu[3 * f + i] = r1[4 * f + i] - kus[f, i] * rs
    _band_forward(L, bw, wu)
    for r in range(6):
        acc = -r2[r]
        for j in range(nu3):
            acc += V[r, j] * wu[j]
        dy[r] = acc
    _chol6_solve(S, 6, dy)
    for j in range(nu3):
        acc = wu[j]
        for r in range(6):
            acc -= V[r, j] * dy[r]
        wu[j] = acc
    _band_backward(L, bw, wu)
    for f in range(nf):
        acc = r1[4 * f + 3]
        for i in range(3):
            dx[4 * f + i] = wu[3 * f + i]
            acc -= kus[f, i] * wu[3 * f + i]
        dx[4 * f + 3] = acc / kss[f]
