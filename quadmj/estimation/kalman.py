"""The estimator's compiled Kalman arithmetic: gated, fused measurement updates and covariance prediction.

Small dense kernels (the matrices are 12-28 wide): Cholesky of the innovation covariance, per-group NIS against
chi-square gates (seed eq. 19's innovation), the fused update of the accepted groups (eqs. 20-21) and
``P <- A P A' + Q`` (eq. 17). The three products of width n x n (``A P A'``, ``P H'`` and the update's ``P H' S^-1 H
P``) are BLAS calls (``np.dot``): ``P <- A P A' + Q`` alone 6.5 -> 3.2 µs at n = 28, 3.7 -> 1.9 µs at 16 against
loops, in a micro-benchmark of the kernel (README, "The default 28-state filter's cost"); the rest are loops.
:mod:`quadmj.estimation.stages` calls them.
"""

from __future__ import annotations

import numpy as np

from quadmj.dense import chol_solve_rows as _chol_solve_rows
from quadmj.dense import cholesky as _cholesky
from quadmj.estimation.pack import EkfStat, ImuMocapModel
from quadmj.jitcache import njit

__all__ = [
    "kalman_update",
    "imu_mocap_update",
    "cov_predict_aug",
    "cov_predict",
]


@njit
def _symmetrize(M: np.ndarray) -> None:
    """``M <- (M + M') / 2`` in place (square M)."""
    n = M.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (M[i, j] + M[j, i])
            M[i, j] = v
            M[j, i] = v


@njit
def _nis_block(S: np.ndarray, nu: np.ndarray, i0: int, m: int) -> float:
    """``nu[i0:i0+m]' S_b^-1 nu[i0:i0+m]`` of the diagonal block ``S_b = S[i0:i0+m, i0:i0+m]`` (NaN if not PD)."""
    Sb = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            Sb[i, j] = S[i0 + i, i0 + j]
    Lc = np.empty((m, m))
    if not _cholesky(Sb, Lc):
        return np.nan
    y = np.empty(m)
    nis = 0.0
    for i in range(m):  # ||Lc^-1 nu||^2
        s = nu[i0 + i]
        for k in range(i):
            s -= Lc[i, k] * y[k]
        y[i] = s / Lc[i, i]
        nis += y[i] * y[i]
    return nis


@njit
def _fused_update(
    P: np.ndarray, Ht: np.ndarray, nu: np.ndarray, S: np.ndarray, PHt: np.ndarray, rows: np.ndarray, dx: np.ndarray,
    Kt_out: np.ndarray, keep: bool,
) -> float:  # fmt: skip
    """Kalman update with the measurement rows ``rows`` of (Ht, nu, S, PHt) (seed eqs. 20-22); returns the NIS.

    ``dx = PHt_a S_a^-1 nu_a`` and ``P <- P - PHt_a S_a^-1 PHt_a'`` (symmetrized), ``_a`` the selected rows.
    ``dx`` is left zero and NaN returned when ``S_a`` is not positive definite. With ``keep``, ``Kt_out``
    (``len(rows)``, n) receives the gain's transpose ``K_a' = S_a^-1 PHt_a'``.
    """
    n = P.shape[0]
    ma = rows.shape[0]
    Sa = np.empty((ma, ma))
    for i in range(ma):
        for j in range(ma):
            Sa[i, j] = S[rows[i], rows[j]]
    Lc = np.empty((ma, ma))
    dx[:] = 0.0
    if not _cholesky(Sa, Lc):
        return np.nan
    X = np.empty((ma, n + 1))  # [PHt_a' | nu_a], then S_a^-1 times it
    for i in range(ma):
        r = rows[i]
        for j in range(n):
            X[i, j] = PHt[j, r]
        X[i, n] = nu[r]
    _chol_solve_rows(Lc, X)
    if keep:
        for i in range(ma):
            for j in range(n):
                Kt_out[i, j] = X[i, j]
    nis = 0.0
    for i in range(ma):
        nis += nu[rows[i]] * X[i, n]
    Pa = np.empty((n, ma))  # the accepted columns of P H'
    for i in range(n):
        s = 0.0
        for l in range(ma):
            a = PHt[i, rows[l]]
            Pa[i, l] = a
            s += a * X[l, n]
        dx[i] = s
    D = np.dot(Pa, X[:, :n].copy())
    for i in range(n):
        for j in range(n):
            P[i, j] -= D[i, j]
    _symmetrize(P)
    return nis


@njit
def _innovation_cov(P: np.ndarray, Ht: np.ndarray, R: np.ndarray, PHt: np.ndarray, S: np.ndarray) -> None:
    """``PHt = P H'`` (n, m) and ``S = H P H' + R`` (m, m) from ``Ht = H'`` (n, m)."""
    PHt[:] = np.dot(P, Ht)
    S[:] = R + np.dot(Ht.T, PHt)
    _symmetrize(S)


@njit
def kalman_update(P: np.ndarray, H: np.ndarray, nu: np.ndarray, R: np.ndarray, gate: float, dx: np.ndarray) -> float:
    """One gated Kalman update (seed eqs. 20-22) in place.

    ``S = H P H' + R``; NIS = ``nu' S^-1 nu``; if NIS <= gate: ``dx = P H' S^-1 nu`` and
    ``P <- P - P H' S^-1 H P`` (symmetrized). Returns the NIS (the caller compares it with the gate to
    know whether the update was applied; ``dx`` is zero when it was not).
    """
    n = P.shape[0]
    m = H.shape[0]
    Ht = H.T.copy()
    PHt = np.empty((n, m))
    S = np.empty((m, m))
    _innovation_cov(P, Ht, R, PHt, S)
    nis = _nis_block(S, nu, 0, m)
    dx[:] = 0.0
    if not np.isfinite(nis) or nis > gate:
        return nis
    return _fused_update(P, Ht, nu, S, PHt, np.arange(m), dx, PHt, False)


@njit
def quat_log_conj_mul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """``out = log(conj(a) * b)``: rotation vector from a to b in a's frame (short arc)."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    w = aw * bw + ax * bx + ay * by + az * bz
    x = aw * bx - ax * bw - ay * bz + az * by
    y = aw * by + ax * bz - ay * bw - az * bx
    z = aw * bz - ax * by + ay * bx - az * bw
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s = np.sqrt(x * x + y * y + z * z)
    k = 2.0 if s < 1e-12 else 2.0 * np.arctan2(s, w) / s
    out[0] = k * x
    out[1] = k * y
    out[2] = k * z


@njit
def imu_mocap_update(
    P: np.ndarray, H_sens: np.ndarray, h_pred: np.ndarray, mm: ImuMocapModel, imu: np.ndarray, has_mocap: bool,
    mocap_pos: np.ndarray, mocap_quat: np.ndarray, dx: np.ndarray, stats: np.ndarray, keep: bool, S_out: np.ndarray,
    nu_out: np.ndarray, Kt_out: np.ndarray,
) -> None:  # fmt: skip
    """The IMU (+ motion capture) update of :class:`quadmj.estimation.EKF`, gated per group, fused in one solve.

    ``H_sens`` is the sensor Jacobian and ``h_pred`` the sensor outputs predicted at the prior; ``mm`` the
    measurement model (rows, noise, gates). One innovation covariance ``S`` of all the step's rows serves both the
    per-group gates (its diagonal blocks) and the fused update of the accepted groups. ``stats`` receives the
    step's outcome by :class:`~quadmj.estimation.pack.EkfStat` (the NIS NaN when nothing was accepted; per-group
    NIS against the prior, NaN when the group is absent). With ``keep`` (an IMU-only update), ``S_out`` (6, 6),
    ``nu_out`` (6,) and ``Kt_out`` (6, n) (not touched otherwise) receive its innovation covariance, innovation
    and, when the update was applied, its gain's transpose: what the delayed fusion's low-rank re-propagation
    re-uses (:mod:`quadmj.estimation.late`).
    """
    n = P.shape[0]
    m = 12 if has_mocap else 6
    Ht = np.empty((n, m))
    nu = np.empty(m)
    R = np.zeros((m, m))
    for i in range(6):
        r = mm.rows_imu[i]
        for j in range(n):
            Ht[j, i] = H_sens[r, j]
        nu[i] = imu[i] - h_pred[r]
        for j in range(6):
            R[i, j] = mm.R_imu[i, j]
    if has_mocap:
        for i in range(3):
            r = mm.rows_mp[i]
            for j in range(n):
                Ht[j, 6 + i] = H_sens[r, j]
                Ht[j, 9 + i] = mm.H_att[i, j]
            nu[6 + i] = mocap_pos[i] - h_pred[r]
        att = np.empty(3)
        quat_log_conj_mul(h_pred[mm.mq0 : mm.mq0 + 4], mocap_quat, att)
        nu[9:12] = att
        for i in range(6):
            for j in range(6):
                R[6 + i, 6 + j] = mm.R_mocap[i, j]
    PHt = np.empty((n, m))
    S = np.empty((m, m))
    _innovation_cov(P, Ht, R, PHt, S)
    if keep:
        for i in range(6):
            nu_out[i] = nu[i]
            for j in range(6):
                S_out[i, j] = S[i, j]
    nis_i = _nis_block(S, nu, 0, 6)
    ok_imu = np.isfinite(nis_i) and nis_i <= mm.gate_imu
    stats[EkfStat.NIS_IMU] = nis_i
    stats[EkfStat.NIS_MOCAP] = np.nan
    stats[EkfStat.IMU_REJECTED] = 0 if ok_imu else 1
    stats[EkfStat.MOCAP_REJECTED] = 0
    rows = np.empty(m, dtype=np.int64)
    ma = 0
    if ok_imu:
        for i in range(6):
            rows[ma] = i
            ma += 1
    if has_mocap:
        nis_m = _nis_block(S, nu, 6, 6)
        stats[EkfStat.NIS_MOCAP] = nis_m
        if np.isfinite(nis_m) and nis_m <= mm.gate_mocap:
            for i in range(6):
                rows[ma] = 6 + i
                ma += 1
        else:
            stats[EkfStat.MOCAP_REJECTED] = 1
    stats[EkfStat.REJECTED] = stats[EkfStat.IMU_REJECTED] + stats[EkfStat.MOCAP_REJECTED]
    if ma == 0:
        dx[:] = 0.0
        stats[EkfStat.NIS] = np.nan
        stats[EkfStat.DOF] = 0
        return
    stats[EkfStat.NIS] = _fused_update(P, Ht, nu, S, PHt, rows[:ma], dx, Kt_out, keep)
    stats[EkfStat.DOF] = ma


@njit
def cov_predict_aug(P: np.ndarray, A: np.ndarray, Q: np.ndarray, nx: int) -> None:
    """``P <- A P A' + Q`` for ``A = [[Av, G], [0, I]]`` (vehicle ``nx`` rows, constant parameters below).

    Only the top ``nx`` rows of ``A`` act: with ``W = A[:nx]``, the new blocks are ``W P W'`` (vehicle),
    ``W P[:, nx:]`` (cross) and ``P[nx:, nx:]`` (parameters), plus ``Q``. Equal to :func:`cov_predict` for
    that structure, at about half its cost.
    """
    n = P.shape[0]
    if nx == n:
        cov_predict(P, A, Q)
        return
    W = A[:nx]  # (nx, n), C-contiguous rows
    WP = np.dot(W, P)
    Pvv = np.dot(WP, W.T)
    Pn = np.empty((n, n))
    for i in range(nx):
        for j in range(nx):
            Pn[i, j] = Pvv[i, j] + Q[i, j]
        for j in range(nx, n):
            Pn[i, j] = WP[i, j] + Q[i, j]
    for i in range(nx, n):
        for j in range(nx, n):
            Pn[i, j] = P[i, j] + Q[i, j]
    for i in range(n):
        P[i, i] = Pn[i, i]
        for j in range(i + 1, n):
            v = Pn[i, j] if i < nx else 0.5 * (Pn[i, j] + Pn[j, i])
            P[i, j] = v
            P[j, i] = v


@njit
def cov_predict(P: np.ndarray, A: np.ndarray, Q: np.ndarray) -> None:
    """``P <- A P A' + Q`` in place (seed eq. 18), kept exactly symmetric."""
    P[:] = Q + np.dot(np.dot(A, P), A.T)
    _symmetrize(P)
