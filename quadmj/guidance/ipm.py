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

from quadmj.guidance.ipm_algebra import (  # noqa: F401 - soc_step and nt_scaling are re-exported
    _amul,
    _atmul_add,
    _band_cholesky,
    _band_forward6,
    _chol6,
    _gmul,
    _gtmul,
    _jdiv,
    _jprod,
    _kkt_solve,
    _max_step,
    _w2inv_mul,
    _w_apply,
    _wmul,
    nt_scaling,
    soc_step,
)
from quadmj.jitcache import njit

__all__ = ["ipm_solve", "STATUS", "soc_step", "nt_scaling"]

STATUS = ("converged", "iteration limit", "numerical failure", "diverging")
_STEP = 0.99  # fraction of the step to the cone's boundary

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
