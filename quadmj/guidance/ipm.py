"""A compiled primal-dual interior point for the condensed energy / fuel cone program of :mod:`.fast`.

The problem, in the variables ``x = (ũ_k, s̃_k)`` of the free knots (thrust and slack over ``m g0``)::

    minimize    f(x) = Σ_k c_k s̃_k^p                    (p = 1.5 energy, 1 fuel)
    subject to  A x = b                                   (6 rows: the final position and velocity)
                G x + s = h,  s ∈ K                        (orthant rows and 4-d second-order cones)

``K`` holds, per free knot, ``s̃ <= s_max``, ``s̃ >= s_min``, ``ũ_z >= cos θ s̃`` (orthant) and
``||ũ|| <= s̃`` (a cone); and per thrust-rate / thrust-change row a *ball* ``||Σ_j c_j ũ_k_j + const|| <= ρ``
over up to three neighbouring knots (the jerk and snap rows of :class:`quadmj.guidance.lcvx._Core`).

Method: the infeasible-start primal-dual path following of CVXOPT's cone solvers (Vandenberghe 2010, "The
CVXOPT linear and quadratic cone program solvers"), with Nesterov-Todd scaling and Mehrotra's
predictor-corrector, and the objective's Hessian in the Newton matrix (as CVXOPT's ``cp``). The thrust
cone's slack *is* ``(s̃, ũ)`` (``G = -I``, ``h = 0``) and starts equal to it, so Newton steps keep it equal and
``s̃ > 0`` wherever ``f`` is evaluated.

Structure: each cone touches at most three consecutive knots, so the reduced Newton matrix
``∇²f + G' W⁻² G`` is banded. Each slack ``s̃_k`` couples only with its own knot's thrust, so it is
eliminated per knot, leaving a band over the thrusts of half-width ``3 span + 2`` (``span`` 2 with snap rows,
1 with jerk rows only, 0 without), factored by a banded Cholesky in ``O(N)``; the six dense equality rows enter
by a 6×6 Schur complement (one pass over the factor for all six). Near the optimum, where ``W⁻²`` spans many
decades, one step of iterative refinement on the unreduced system keeps the dual residual at ~1e-13 (without
it, it grew to 1e-3 as ``s'z`` fell below 1e-9). The small cone kernels are inlined: as calls on array views
they were half the time. Work arrays are allocated once per call; an iteration costs ~50 µs at N = 50.

Status codes (:data:`STATUS`): 0 converged, 1 iteration limit, 2 numerical failure (a non-positive pivot,
a non-finite iterate), 3 diverging (``s'z`` beyond 1e6, or four steps in a row shorter than 1 % of the
Newton step: the signs of an infeasible problem; no certificate is claimed).
"""

from __future__ import annotations

import math

import numpy as np

from quadmj.jitcache import njit

__all__ = ["ipm_solve", "STATUS", "soc_step", "nt_scaling"]

STATUS = ("converged", "iteration limit", "numerical failure", "diverging")
_STEP = 0.99  # fraction of the step to the cone's boundary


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


@njit
def _newton(prob, scal, fac, b1, b2, b3, b4, dx, dy, dz, ds, work, refine) -> None:
    """Solve the linearized KKT system, then refine it ``refine`` times on its own residual.

    ``H dx + A'dy + G'dz = b1``, ``A dx = b2``, ``G dx + ds = b3``, ``W dz + W⁻¹ ds = b4`` (the last is the
    linearized complementarity in the scaled space). Eliminating ``ds`` and ``dz``
    (``dz = W⁻² (G dx + W b4 - b3)``) leaves ``(H + G'W⁻²G) dx + A'dy = b1 - G'W⁻²(W b4 - b3)``, solved
    with the banded factor and the Schur complement of ``A``.
    """
    c, p, cos_t, bfree, bcoef, aeq, bw = prob
    nl, nq, eta, rr, jw, wl, hdiag = scal
    L, V, S, kus, kss, wu = fac
    t, q, rhs, e1, e2, e3, e4, ddx, ddy, ddz, dds, tmp = work
    n = dx.shape[0]
    nf = n // 4
    m = t.shape[0]
    for j in range(n):
        dx[j] = 0.0
    for r in range(6):
        dy[r] = 0.0
    for i in range(m):
        dz[i] = 0.0
        ds[i] = 0.0
    for j in range(n):
        e1[j] = b1[j]
    for r in range(6):
        e2[r] = b2[r]
    for i in range(m):
        e3[i] = b3[i]
        e4[i] = b4[i]
    for it in range(1 + refine):
        # t = W e4 - e3, q = W⁻² t, rhs = e1 - G'q
        _wmul(nl, eta, rr, wl, e4, t, False)
        for i in range(m):
            t[i] -= e3[i]
        _w2inv_mul(nl, eta, jw, wl, t, q)
        _gtmul(q, nf, cos_t, bfree, bcoef, rhs)
        for j in range(n):
            rhs[j] = e1[j] - rhs[j]
        _kkt_solve(L, bw, V, S, kus, kss, wu, rhs, e2, ddx, ddy)
        # ddz = W⁻² G ddx + q; dds = e3 - G ddx (the linear row, exactly)
        _gmul(ddx, nf, cos_t, bfree, bcoef, tmp)
        _w2inv_mul(nl, eta, jw, wl, tmp, ddz)
        for i in range(m):
            ddz[i] += q[i]
            dds[i] = e3[i] - tmp[i]
        for j in range(n):
            dx[j] += ddx[j]
        for r in range(6):
            dy[r] += ddy[r]
        for i in range(m):
            dz[i] += ddz[i]
            ds[i] += dds[i]
        if it == refine:
            break
        # Residuals of the unreduced system at the current (dx, dy, dz, ds).
        _gtmul(dz, nf, cos_t, bfree, bcoef, e1)
        for f in range(nf):
            e1[4 * f + 3] += hdiag[f] * dx[4 * f + 3]
        _atmul_add(aeq, dy, e1)
        for j in range(n):
            e1[j] = b1[j] - e1[j]
        _amul(aeq, dx, e2)
        for r in range(6):
            e2[r] = b2[r] - e2[r]
        _gmul(dx, nf, cos_t, bfree, bcoef, e3)
        for i in range(m):
            e3[i] = b3[i] - e3[i] - ds[i]
        _wmul(nl, eta, rr, wl, dz, e4, False)
        _wmul(nl, eta, rr, wl, ds, tmp, True)
        for i in range(m):
            e4[i] = b4[i] - e4[i] - tmp[i]


@njit(nogil=True)  # releases the GIL: a re-plan can run on a worker thread while the flight loop steps
def ipm_solve(
    c: np.ndarray,
    p: float,
    s_max: float,
    s_min: float,
    cos_t: float,
    bfree: np.ndarray,
    bcoef: np.ndarray,
    bh: np.ndarray,
    aeq: np.ndarray,
    beq: np.ndarray,
    bw: int,
    x: np.ndarray,
    max_iter: int,
    tol: float,
    refine: int,
    info: np.ndarray,
) -> int:
    """Solve the condensed problem (module docstring) from the primal guess ``x``, which is overwritten.

    Parameters
    ----------
    c : numpy.ndarray
        (nf,) objective weights of the free knots' slacks.
    p : float
        Objective exponent (1.5 energy, 1 fuel).
    s_max, s_min, cos_t : float
        Slack bounds (thrust over ``m g0``) and the cosine of the tilt limit.
    bfree, bcoef : numpy.ndarray
        (nb, 3) free-knot index (-1: none or fixed) and coefficient of each ball row's terms.
    bh : numpy.ndarray
        (nb, 4) each ball's radius and the constant vector (the fixed knots' terms).
    aeq : numpy.ndarray
        (6, nf) equality coefficients: rows 0-2 act on ``ũ_x, ũ_y, ũ_z`` for the velocity, 3-5 for the position.
    beq : numpy.ndarray
        (6,) right-hand side.
    bw : int
        Half-bandwidth of the Newton matrix.
    x : numpy.ndarray
        (4 nf,) primal guess ``(ũ_k, s̃_k)`` per free knot; the solution on return.
    max_iter : int
        Iteration limit.
    tol : float
        Stop when the dual residual is below ``tol``, the primal one below ``tol / 10`` (it sets the final
        state's error) and ``s'z`` below ``tol`` times ``max(1, f)``.
    refine : int
        Iterative-refinement steps per Newton solve on the unreduced system.
    info : numpy.ndarray
        (6,) out: iterations, primal residual, dual residual, ``s'z``, objective, last step.

    Returns
    -------
    int
        Status code (:data:`STATUS`).
    """
    nf = c.shape[0]
    n = 4 * nf
    nb = bfree.shape[0]
    nl = 3 * nf
    nq = nf + nb
    m = nl + 4 * nq
    nu = nl + nq  # degree of the cone
    h = np.zeros(m)
    for f in range(nf):
        h[3 * f] = s_max
        h[3 * f + 1] = -s_min
    for k in range(nb):
        o = nl + 4 * (nf + k)
        for i in range(4):
            h[o + i] = bh[k, i]
    s = np.empty(m)
    z = np.empty(m)
    gx = np.empty(m)
    _gmul(x, nf, cos_t, bfree, bcoef, gx)
    # Start: the thrust cones' slack is (s̃, ũ) itself; the others pushed inside; duals centred (s∘z = μ0 e).
    mu0 = 1.0 / nu
    for i in range(nl):
        s[i] = max(h[i] - gx[i], 0.1)
        z[i] = mu0 / s[i]
    for q in range(nq):
        o = nl + 4 * q
        vn = 0.0
        for i in range(4):
            s[o + i] = h[o + i] - gx[o + i]
        for i in range(1, 4):
            vn += s[o + i] * s[o + i]
        if q >= nf:
            s[o] = max(h[o], 1.1 * math.sqrt(vn) + 0.1 * h[o])
        det = s[o] * s[o] - vn
        z[o] = mu0 * s[o] / det
        for i in range(1, 4):
            z[o + i] = -mu0 * s[o + i] / det
    y = np.zeros(6)
    rx = np.empty(n)
    ry = np.empty(6)
    rz = np.empty(m)
    hdiag = np.empty(nf)
    nu3 = 3 * nf
    L = np.empty((nu3, bw + 1))
    V = np.empty((6, nu3))
    kus = np.empty((nf, 3))
    kss = np.empty(nf)
    S = np.empty((6, 6))
    wl = np.empty(nl)
    eta = np.empty(nq)
    rr = np.empty((nq, 4))
    jw = np.empty((nq, 4))
    lam = np.empty(m)
    dx = np.empty(n)
    dy = np.empty(6)
    dz = np.empty(m)
    ds = np.empty(m)
    b1 = np.empty(n)
    b2 = np.empty(6)
    b3 = np.empty(m)
    b4 = np.empty(m)
    dsa = np.empty(m)
    dza = np.empty(m)
    ll = np.empty(m)
    tmp = np.empty(m)
    work = (np.empty(m), np.empty(m), np.empty(n), np.empty(n), np.empty(6), np.empty(m), np.empty(m),
            np.empty(n), np.empty(6), np.empty(m), np.empty(m), np.empty(m))  # fmt: skip
    prob = (c, p, cos_t, bfree, bcoef, aeq, bw)
    fac = (L, V, S, kus, kss, np.empty(nu3))
    status = 1
    alpha = 0.0
    stalled = 0
    it = 0
    pres = dres = gap = fval = 0.0
    for it in range(max_iter + 1):
        # Residuals r_x = ∇f + A'y + G'z, r_y = Ax - b, r_z = Gx + s - h.
        fval = 0.0
        ok = True
        for f in range(nf):
            sv = x[4 * f + 3]
            if not sv > 0.0:
                ok = False
                break
            fval += c[f] * sv**p
            hdiag[f] = c[f] * p * (p - 1.0) * sv ** (p - 2.0)
        if not ok:
            status = 2
            break
        _gtmul(z, nf, cos_t, bfree, bcoef, rx)
        for f in range(nf):
            rx[4 * f + 3] += c[f] * p * x[4 * f + 3] ** (p - 1.0)
        _atmul_add(aeq, y, rx)
        dres = 0.0
        for j in range(n):
            dres = max(dres, abs(rx[j]))
        _amul(aeq, x, ry)
        pres = 0.0
        for r in range(6):
            ry[r] -= beq[r]
            pres = max(pres, abs(ry[r]))
        _gmul(x, nf, cos_t, bfree, bcoef, gx)
        gap = 0.0
        for i in range(m):
            rz[i] = gx[i] + s[i] - h[i]
            pres = max(pres, abs(rz[i]))
            gap += s[i] * z[i]
        if not (math.isfinite(gap) and math.isfinite(pres) and math.isfinite(dres)):
            status = 2
            break
        if pres <= 0.1 * tol and dres <= tol and gap <= tol * max(1.0, fval):
            status = 0
            break
        if it == max_iter:
            status = 1
            break
        if gap > 1e6 or stalled >= 4:
            # Duals growing without bound while the steps shrink to nothing: the sign of an infeasible problem
            # for an infeasible-start method (the caller's fallback decides).
            status = 3
            break
        mu = gap / nu
        # Scalings and λ = W z.
        for i in range(nl):
            wl[i] = math.sqrt(s[i] / z[i])
            lam[i] = math.sqrt(s[i] * z[i])
        for q in range(nq):
            o = nl + 4 * q
            eta[q] = nt_scaling(s[o : o + 4], z[o : o + 4], rr[q], jw[q])
            _w_apply(eta[q], rr[q], z[o : o + 4], lam[o : o + 4], False)
        # Newton matrix ∇²f + G' W⁻² G. Each slack s̃_k couples only with its own knot's ũ_k (a 3-vector
        # ``kus`` and a diagonal ``kss``): it is eliminated per knot, leaving a band over the thrusts alone.
        for j in range(nu3):
            for d in range(bw + 1):
                L[j, d] = 0.0
        for f in range(nf):
            b = 3 * f
            q1 = 1.0 / (wl[3 * f] * wl[3 * f]) + 1.0 / (wl[3 * f + 1] * wl[3 * f + 1])
            q3 = 1.0 / (wl[3 * f + 2] * wl[3 * f + 2])
            # Thrust cone: P' W⁻² P with P x = (s̃, ũ); W⁻² = (2 jw jw' - J) / η².
            e2 = 1.0 / (eta[f] * eta[f])
            j0 = jw[f]
            kss[f] = hdiag[f] + q1 + q3 * cos_t * cos_t + e2 * (2.0 * j0[0] * j0[0] - 1.0)
            for i in range(3):
                kus[f, i] = e2 * 2.0 * j0[0] * j0[1 + i]
                for j in range(i + 1):
                    L[b + i, i - j] += e2 * (2.0 * j0[1 + i] * j0[1 + j] + (1.0 if i == j else 0.0))
            kus[f, 2] -= q3 * cos_t
            L[b + 2, 0] += q3
        for k in range(nb):
            e2 = 1.0 / (eta[nf + k] * eta[nf + k])
            j0 = jw[nf + k]
            for a in range(3):
                fa = bfree[k, a]
                if fa < 0:
                    continue
                for bb in range(3):
                    fb = bfree[k, bb]
                    if fb < 0 or fb > fa:
                        continue
                    cc = bcoef[k, a] * bcoef[k, bb] * e2
                    for i in range(3):
                        for j in range(3):
                            row = 3 * fa + i
                            col = 3 * fb + j
                            if col <= row:
                                L[row, row - col] += cc * (2.0 * j0[1 + i] * j0[1 + j] + (1.0 if i == j else 0.0))
        for f in range(nf):
            b = 3 * f
            for i in range(3):
                for j in range(i + 1):
                    L[b + i, i - j] -= kus[f, i] * kus[f, j] / kss[f]
        if not _band_cholesky(L, bw):
            status = 2
            break
        # Schur complement of the equality rows: V = L⁻¹ A' (as rows), S = V V'.
        for r in range(6):
            for j in range(nu3):
                V[r, j] = 0.0
            for f in range(nf):
                V[r, 3 * f + r % 3] = aeq[r, f]
        _band_forward6(L, bw, V)
        for r in range(6):
            for q in range(r + 1):
                acc = 0.0
                for j in range(nu3):
                    acc += V[r, j] * V[q, j]
                S[r, q] = acc
        if not _chol6(S, 6):
            status = 2
            break
        scal = (nl, nq, eta, rr, jw, wl, hdiag)
        for j in range(n):
            b1[j] = -rx[j]
        for r in range(6):
            b2[r] = -ry[r]
        for i in range(m):
            b3[i] = -rz[i]
        # Predictor: λ∘(W dz + W⁻¹ds) = -λ∘λ, i.e. b4 = -λ.
        for i in range(m):
            b4[i] = -lam[i]
        # Refinement only near the optimum, where W⁻² spans many decades.
        nref = refine if mu < 1e-6 else 0
        _newton(prob, scal, fac, b1, b2, b3, b4, dx, dy, dz, ds, work, nref)
        a_aff = _max_step(nl, nq, s, ds, z, dz, 1.0)
        g_aff = 0.0
        for i in range(m):
            g_aff += (s[i] + a_aff * ds[i]) * (z[i] + a_aff * dz[i])
        sigma = min(1.0, max(0.0, g_aff / gap)) ** 3
        # Corrector: b4 = -λ ⋄ (λ∘λ + (W⁻¹Δs_a)∘(WΔz_a) - σμe).
        _wmul(nl, eta, rr, wl, ds, dsa, True)
        _wmul(nl, eta, rr, wl, dz, dza, False)
        _jprod(nl, nq, dsa, dza, tmp)
        _jprod(nl, nq, lam, lam, ll)
        for i in range(m):
            tmp[i] += ll[i]
        for i in range(nl):
            tmp[i] -= sigma * mu
        for q in range(nq):
            tmp[nl + 4 * q] -= sigma * mu
        _jdiv(nl, nq, lam, tmp, b4)
        for i in range(m):
            b4[i] = -b4[i]
        _newton(prob, scal, fac, b1, b2, b3, b4, dx, dy, dz, ds, work, nref)
        alpha = _STEP * _max_step(nl, nq, s, ds, z, dz, 1.0 / _STEP)
        stalled = stalled + 1 if alpha < 1e-2 else 0
        for j in range(n):
            x[j] += alpha * dx[j]
        for r in range(6):
            y[r] += alpha * dy[r]
        for i in range(m):
            s[i] += alpha * ds[i]
            z[i] += alpha * dz[i]
    info[0] = it
    info[1] = pres
    info[2] = dres
    info[3] = gap
    info[4] = fval
    info[5] = alpha
    return status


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
