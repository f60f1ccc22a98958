"""Riccati solvers: the finite-horizon backward recursion, the continuous Riccati ODE and the DARE.

The deviation ``dx_k = x_k (-) xref_k`` (tangent, :mod:`quadmj.plant`) obeys the linearization
``dx_{k+1} = A_k dx_k + B_k du_k`` with ``A_k, B_k`` from MuJoCo at the reference points. With cost
``sum dx' Q dx + du' R du`` and terminal ``dx_N' Q_T dx_N`` (seed eq. 3), the backward recursion of the
seed's eqs. 13-15 gives the gains:

    K_N = Q_T,   L_k = -(B_k' K_{k+1} B_k + R)^-1 B_k' K_{k+1} A_k,
    K_k = Q + A_k' (K_{k+1} - K_{k+1} B_k (B_k' K_{k+1} B_k + R)^-1 B_k' K_{k+1}) A_k.

(The seed's eq. 15 omits the ``Q_t`` term of the stage cost; it is restored here — without it the
recursion is not the cost-to-go of eq. 3.) The seed's continuous Riccati differential equation
``-P' = A'P + PA - P B R^-1 B' P + Q`` (its Sec. II.B.2) is available too, integrated backward with
``scipy.integrate.solve_ivp``, and the infinite-horizon DARE is the terminal cost and the long-horizon check.

With integral action the pairs are first augmented with the position integral (:func:`augment_integral`);
:func:`riccati_augmented` is the same recursion on the augmented pairs without forming them (the gain window's).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from quadmj.dense import chol_solve_rows, cholesky
from quadmj.errors import ConfigError
from quadmj.jitcache import njit

__all__ = [
    "augment_integral",
    "riccati_recursion",
    "riccati_backward",
    "riccati_augmented",
    "riccati_ode",
    "dare_gain",
    "dare_doubling",
    "DARE_RTOL",
    "DARE_MAX_ITER",
]


def augment_integral(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Append the position integral ``xi+ = xi + dt dp`` to tangent pairs ``A`` (..., nx, nx), ``B`` (..., nx, nu).

    Returns ``(Az, Bz)``, (..., nx + 3, nx + 3) and (..., nx + 3, nu): one pair or a stack of them.
    """
    nx, nu = B.shape[-2:]
    lead = A.shape[:-2]
    Az = np.zeros((*lead, nx + 3, nx + 3))
    Az[..., :nx, :nx] = A
    Az[..., nx:, :3] = dt * np.eye(3)
    Az[..., nx:, nx:] = np.eye(3)
    Bz = np.zeros((*lead, nx + 3, nu))
    Bz[..., :nx, :] = B
    return Az, Bz


def riccati_recursion(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, QT: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Backward Riccati recursion (seed eqs. 13-15) for a time-varying system.

    Parameters
    ----------
    A : numpy.ndarray
        (N, n, n) state matrices (a single (n, n) matrix means time-invariant, with N given by ``B``).
    B : numpy.ndarray
        (N, n, m) input matrices.
    Q, R, QT : numpy.ndarray
        Stage and terminal weights.

    Returns
    -------
    L : numpy.ndarray
        (N, m, n) feedback gains, ``du_k = L_k dx_k``.
    P : numpy.ndarray
        (N + 1, n, n) cost-to-go matrices ``K_k``, ``P[N] = QT``.

    Notes
    -----
    Compiled (:func:`riccati_backward`); ``tests/oracles/riccati_numpy.py`` holds the NumPy form it is
    tested against.
    """
    N = B.shape[0]
    if A.ndim == 2:
        A = np.broadcast_to(A, (N, *A.shape))
    A = np.ascontiguousarray(A, dtype=float)
    B = np.ascontiguousarray(B, dtype=float)
    n, m = B.shape[1], B.shape[2]
    L = np.empty((N, m, n))
    P = np.empty((N + 1, n, n))
    riccati_backward(A, B, np.ascontiguousarray(Q, dtype=float), np.ascontiguousarray(R, dtype=float),
                     np.ascontiguousarray(QT, dtype=float), L, P, True)  # fmt: skip
    return L, P


@njit(nogil=True)  # releases the GIL: the gain window is computed on a worker thread while the loop flies
def riccati_backward(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, QT: np.ndarray, L: np.ndarray, P: np.ndarray,
    keep_all: bool,
) -> None:  # fmt: skip
    """Seed eqs. 13-15 backward from ``K_N = QT``: ``L_k = -(B'KB + R)^-1 B'K A``, ``K_k = Q + A'K A - A'K B G``.

    Fills ``L`` (N, m, n) and ``P``: all of ``K_0 .. K_N`` ((N + 1, n, n)) with ``keep_all``, else only
    ``P[0] = K_0`` (a (1, n, n) array is enough).
    """
    N = B.shape[0]
    K = QT.copy()
    if keep_all:
        P[N] = K
    for k in range(N - 1, -1, -1):
        Ak = A[k]
        Bk = B[k]
        KB = K @ Bk
        S = R + Bk.T @ KB
        G = np.linalg.solve(S, np.ascontiguousarray(KB.T @ Ak))  # (m, n) = S^-1 B' K A
        L[k] = -G
        AtKB = Ak.T @ KB
        K = Q + Ak.T @ (K @ Ak) - AtKB @ G
        K = 0.5 * (K + K.T)
        if keep_all:
            P[k] = K
    if not keep_all:
        P[0] = K


@njit(nogil=True)  # releases the GIL: the gain window's recursion, on its worker thread
def riccati_augmented(
    A: np.ndarray, B: np.ndarray, dt: float, ni: int, Q: np.ndarray, R: np.ndarray, QT: np.ndarray, L: np.ndarray,
    fixed_rtol: float = 0.0,
) -> int:  # fmt: skip
    """Seed eqs. 13-15 on the pairs augmented with ``ni`` integral states, without forming them; 0 or -1.

    The augmented pairs are ``Az = [[A_k, 0], [dt E, I]]``, ``Bz = [B_k; 0]`` with ``E`` the first ``ni``
    tangent coordinates (:func:`augment_integral`; ``ni = 0``: the plain pairs). Their zero and identity
    blocks are used as such, exactly: ``M = K Az``, ``G = S^-1 Bz' M`` with ``S = R + Bz' K Bz``,
    ``K <- Q + Az' M - (Bz' M)' G`` (symmetric, so its upper triangle is kept and mirrored). The two products with
    ``A_k`` (``K[:, :nx] A_k`` and ``A_k' M[:nx]``, nine tenths of the arithmetic) are BLAS calls into preallocated
    arrays (0.6 us each where the loops took twice that: numba does not vectorize them); the products with ``B_k``
    skip the entries that are zero at every step (a rotor with a motor lag enters only its own rotor state: 4 of 64
    entries on os4), which leaves every sum as it was. ``S`` is factored by Cholesky. No allocation per step. Equal to
    the recursion on the formed pairs (:func:`riccati_backward`) to rounding.

    With ``fixed_rtol > 0`` the caller states that ``QT`` is the DARE solution of the last pair (the window's
    terminal cost): the rows at the end that repeat the last pair exactly (a hover, a plan's final hold) are then at
    the recursion's fixed point, so their gains are the first step's and ``K`` stays where that step left it,
    provided that step moved ``K`` by at most ``fixed_rtol`` of its largest entry (the DARE's residual; otherwise
    every row is recursed). The rows skipped would have moved ``K`` towards the fixed point by no more than that
    step did (the recursion contracts there), so their gains differ from the recursed ones by the DARE's residual.

    Parameters
    ----------
    A, B : numpy.ndarray
        (N, nx, nx), (N, nx, m) tangent pairs (C-contiguous).
    dt : float
        Control step [s] (the integral's ``xi+ = xi + dt dp``).
    ni : int
        Integral states (3 with integral action, else 0).
    Q, R, QT : numpy.ndarray
        Stage and terminal weights of the augmented state (nz = nx + ni).
    L : numpy.ndarray
        (N, m, nz) output gains, ``du_k = L_k z_k``.
    fixed_rtol : float
        Largest first-step change of ``K`` (relative to its largest entry) for which the repeated last rows are
        taken at the fixed point; 0: recurse every row.

    Returns
    -------
    int
        0, or -1 when ``S`` is not positive definite at some step (R not positive definite).
    """
    N, nx, m = B.shape
    nz = nx + ni
    K = QT.copy()
    Kx = np.ascontiguousarray(K[:, :nx])  # K's tangent columns, the BLAS operand of K Az
    KA = np.empty((nz, nx))
    M = np.empty((nz, nz))
    AtM = np.empty((nx, nz))
    KB = np.empty((nx, m))
    BtM = np.empty((m, nz))
    S = np.empty((m, m))
    C = np.empty((m, m))
    G = np.empty((m, nz))
    rows = np.empty((m, nx), dtype=np.int64)  # rows[j, :cnt[j]]: the p with B_k[p, j] != 0 at some step, ascending
    cnt = np.zeros(m, dtype=np.int64)
    nonzero = np.zeros((nx, m), dtype=np.bool_)
    for k in range(N):  # in memory order
        for p in range(nx):
            for j in range(m):
                if B[k, p, j] != 0.0:
                    nonzero[p, j] = True
    for j in range(m):
        for p in range(nx):
            if nonzero[p, j]:
                rows[j, cnt[j]] = p
                cnt[j] += 1
    tail = 0  # rows at the end that repeat the last pair exactly (used when QT is its fixed point)
    if fixed_rtol > 0.0:
        tail = 1
        while tail < N and _same_pair(A, B, N - 1 - tail, N - 1):
            tail += 1
    for k in range(N - 1, -1, -1):
        if tail > 1 and k < N - 1 and k >= N - tail:
            for i in range(m):
                for j in range(nz):
                    L[k, i, j] = L[N - 1, i, j]
            continue
        Ak = A[k]
        Bk = B[k]
        # M = K Az: the tangent columns K[:, :nx] A_k plus the integral's dt K[:, nx+q]; the integral's are K's own
        np.dot(Kx, Ak, KA)
        for i in range(nz):
            for j in range(nx):
                M[i, j] = KA[i, j]
            for q in range(ni):
                M[i, q] += dt * K[i, nx + q]
                M[i, nx + q] = K[i, nx + q]
        # K Bz (its first nx rows suffice for S), S = R + Bz' K Bz and Bz' M, over B_k's entries
        for i in range(nx):
            for j in range(m):
                s = 0.0
                for t in range(cnt[j]):
                    p = rows[j, t]
                    s += K[i, p] * Bk[p, j]
                KB[i, j] = s
        for i in range(m):
            for j in range(nz):
                s = 0.0
                for t in range(cnt[i]):
                    p = rows[i, t]
                    s += Bk[p, i] * M[p, j]
                BtM[i, j] = s
            for j in range(m):
                s = R[i, j]
                for t in range(cnt[i]):
                    p = rows[i, t]
                    s += Bk[p, i] * KB[p, j]
                S[i, j] = s
        if not cholesky(S, C):
            return -1
        G[:] = BtM
        chol_solve_rows(C, G)
        for i in range(m):
            for j in range(nz):
                L[k, i, j] = -G[i, j]
        # K = Q + Az' M - BtM' G, upper triangle then mirrored: Az' M is A_k' M[:nx] (+ dt M[nx+i]) in the tangent
        # rows and M's own integral rows
        np.dot(Ak.T, M[:nx], AtM)
        for i in range(nz):
            for j in range(i, nz):
                if i < nx:
                    s = AtM[i, j]
                    if i < ni:
                        s += dt * M[nx + i, j]
                else:
                    s = M[i, j]
                for p in range(m):
                    s -= BtM[p, i] * G[p, j]
                s += Q[i, j]
                K[i, j] = s
                K[j, i] = s
        for i in range(nz):
            for j in range(nx):
                Kx[i, j] = K[i, j]
        if tail > 1 and k == N - 1:  # the first step from the DARE solution: is it the fixed point?
            big = 0.0
            moved = 0.0
            for i in range(nz):
                for j in range(nz):
                    big = max(big, abs(QT[i, j]))
                    moved = max(moved, abs(K[i, j] - QT[i, j]))
            if not moved <= fixed_rtol * big:
                tail = 0
    return 0


@njit(nogil=True)
def _same_pair(A: np.ndarray, B: np.ndarray, k: int, j: int) -> bool:
    """True when rows ``k`` and ``j`` of the pairs (C-contiguous) are equal entry for entry."""
    Af = A.reshape(A.shape[0], -1)
    Bf = B.reshape(B.shape[0], -1)
    for q in range(Af.shape[1]):
        if Af[k, q] != Af[j, q]:
            return False
    for q in range(Bf.shape[1]):
        if Bf[k, q] != Bf[j, q]:
            return False
    return True


def riccati_ode(
    Ac: np.ndarray, Bc: np.ndarray, Qc: np.ndarray, Rc: np.ndarray, PT: np.ndarray, t: np.ndarray,
    rtol: float = 1e-8, atol: float = 1e-10,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The seed's continuous Riccati differential equation, integrated backward from ``P(t_N) = PT``.

    ``-P' = A'P + PA - P B R^-1 B' P + Q`` (seed Sec. II.B.2 with N = 0), with ``A, B`` piecewise constant on
    the grid ``t`` (arrays (N, n, n) and (N, n, m)) or constant ((n, n), (n, m)).

    Returns
    -------
    L : numpy.ndarray
        (N, m, n) gains ``du = -R^-1 B' P(t_k) dx`` sampled at the grid points.
    P : numpy.ndarray
        (N + 1, n, n) solution at ``t`` and the final time.
    """
    n = PT.shape[0]
    tv = Ac.ndim == 3
    N = len(t) - 1
    Rinv = np.linalg.inv(Rc)

    def idx(tau: float) -> int:
        return int(np.clip(np.searchsorted(t, tau, side="right") - 1, 0, N - 1))

    def rhs(tau: float, y: np.ndarray) -> np.ndarray:
        P = y.reshape(n, n)
        k = idx(tau)
        A = Ac[k] if tv else Ac
        B = Bc[k] if tv else Bc
        PB = P @ B
        dP = -(A.T @ P + P @ A - PB @ Rinv @ PB.T + Qc)
        return dP.ravel()

    # Imported here: scipy.integrate brings scipy.optimize and scipy.spatial, 0.2 s of every command's start-up,
    # for the one lqr.riccati setting that integrates the ODE.
    from scipy.integrate import solve_ivp

    sol = solve_ivp(rhs, (t[-1], t[0]), PT.ravel(), t_eval=t[::-1], rtol=rtol, atol=atol, method="RK45")
    if not sol.success:
        raise ConfigError(f"Riccati ODE integration failed: {sol.message}")
    Ps = sol.y.T[::-1].reshape(len(t), n, n)
    Ps = 0.5 * (Ps + np.transpose(Ps, (0, 2, 1)))
    m = Bc.shape[-1]
    L = np.empty((N, m, n))
    for k in range(N):
        B = Bc[k] if tv else Bc
        L[k] = -Rinv @ B.T @ Ps[k]
    return L, Ps


def dare_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Infinite-horizon discrete LQR: ``(L, P)`` with ``du = L dx`` from the DARE.

    Solved by the structure-preserving doubling algorithm (:func:`dare_doubling`, compiled, ~10x faster than
    SciPy's Schur method at these sizes); SciPy's ``solve_discrete_are`` when doubling does not converge.
    """
    A = np.ascontiguousarray(A, dtype=float)
    B = np.ascontiguousarray(B, dtype=float)
    Q = np.ascontiguousarray(Q, dtype=float)
    R = np.ascontiguousarray(R, dtype=float)
    P = np.empty_like(Q)
    if dare_doubling(A, B, Q, R, DARE_RTOL, DARE_MAX_ITER, P) < 0:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    L = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return L, P


DARE_RTOL = 1e-13  # doubling stops when the cost-to-go changes by less than this, relative (quadratic convergence)
DARE_MAX_ITER = 64  # doubling covers 2^k steps of the recursion per iteration: 64 is far beyond any horizon


@njit(nogil=True)
def dare_doubling(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, rtol: float, max_iter: int,
                  P: np.ndarray) -> int:  # fmt: skip
    """The DARE ``P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA`` by structured doubling; returns iterations or -1.

    ``A_{j+1} = A_j W^-1 A_j``, ``G_{j+1} = G_j + A_j W^-1 G_j A_j'``, ``H_{j+1} = H_j + A_j' H_j W^-1 A_j``
    with ``W = I + G_j H_j``, from ``A_0 = A``, ``G_0 = B R^-1 B'``, ``H_0 = Q``: ``H_j`` is the cost-to-go of
    ``2^j`` steps of the Riccati recursion (seed eq. 15) from zero, so it converges quadratically to the
    stabilizing solution when ``(A, B)`` is stabilizable and ``(A, Q)`` detectable (Chu, Fan, Lin & Wang
    2004). -1: no convergence (or a non-finite iterate) within ``max_iter``.
    """
    n = A.shape[0]
    Ak = A.copy()
    G = B @ np.linalg.solve(R, np.ascontiguousarray(B.T))
    G = 0.5 * (G + G.T)
    H = Q.copy()
    eye = np.eye(n)
    for it in range(max_iter):
        W = eye + G @ H
        XY = np.linalg.solve(W, np.hstack((Ak, G)))  # [W^-1 A, W^-1 G]: one factorization
        X = np.ascontiguousarray(XY[:, :n])
        Y = np.ascontiguousarray(XY[:, n:])
        Hn = H + Ak.T @ (H @ X)
        Hn = 0.5 * (Hn + Hn.T)
        G = G + Ak @ (Y @ Ak.T)
        G = 0.5 * (G + G.T)
        Ak = Ak @ X
        if not np.all(np.isfinite(Hn)):
            return -1
        diff = np.abs(Hn - H).max()
        H = Hn
        if diff <= rtol * np.abs(H).max():
            P[:, :] = H
            return it + 1
    return -1
