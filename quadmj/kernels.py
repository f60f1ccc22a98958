"""Compiled kernels for the per-step hot path (numba, cached on disk).

Each kernel replaces a dozen small NumPy calls whose interpreter overhead (1-2 µs each on this class
of machine) used to cost more than MuJoCo's own work per control step. The math is exactly that of the
NumPy reference implementations in :mod:`quadmj.ekf`, :mod:`quadmj.plant` and :mod:`quadmj.lqr`,
which the tests check against each other.

Conventions: quaternions (w, x, y, z); tangent layout of :mod:`quadmj.plant`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "quat_to_mat",
    "drag_wrench",
    "kalman_update",
    "imu_mocap_update",
    "cov_predict",
    "lqr_control",
]


@njit(cache=True, fastmath=False)
def quat_to_mat(q: np.ndarray, R: np.ndarray) -> None:
    """Rotation matrix (3, 3) of unit quaternion q (w, x, y, z), body to world, written into R."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)


@njit(cache=True)
def drag_wrench(
    q: np.ndarray, v: np.ndarray, omega: np.ndarray, wind: np.ndarray, D: np.ndarray, out: np.ndarray
) -> None:
    """Rotor-drag wrench in the world frame: ``out = [R f_B; R tau_B]``, ``[f_B; tau_B] = D [R'(v - wind); omega]``.

    Parameters
    ----------
    q : numpy.ndarray
        (4,) attitude quaternion.
    v : numpy.ndarray
        (3,) world velocity of the body origin [m/s].
    omega : numpy.ndarray
        (3,) body rates [rad/s].
    wind : numpy.ndarray
        (3,) world air velocity [m/s].
    D : numpy.ndarray
        (6, 6) body-frame drag map of :class:`quadmj.plant.Plant`.
    out : numpy.ndarray
        (6,) ``xfrc_applied`` row to write (world force [N], world torque about the CoM [N m]).
    """
    R = np.empty((3, 3))
    quat_to_mat(q, R)
    tw = np.empty(6)
    for i in range(3):
        tw[i] = R[0, i] * (v[0] - wind[0]) + R[1, i] * (v[1] - wind[1]) + R[2, i] * (v[2] - wind[2])
        tw[3 + i] = omega[i]
    wb = D @ tw
    for i in range(3):
        out[i] = R[i, 0] * wb[0] + R[i, 1] * wb[1] + R[i, 2] * wb[2]
        out[3 + i] = R[i, 0] * wb[3] + R[i, 1] * wb[4] + R[i, 2] * wb[5]


@njit(cache=True)
def _chol_solve(S: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve S X = B for symmetric positive-definite S by Cholesky (returns X; S, B untouched)."""
    m = S.shape[0]
    Lc = np.zeros((m, m))
    for j in range(m):
        s = S[j, j]
        for k in range(j):
            s -= Lc[j, k] * Lc[j, k]
        if s <= 0.0:
            return np.full(B.shape, np.nan)
        Lc[j, j] = np.sqrt(s)
        for i in range(j + 1, m):
            s = S[i, j]
            for k in range(j):
                s -= Lc[i, k] * Lc[j, k]
            Lc[i, j] = s / Lc[j, j]
    X = B.copy()
    ncol = B.shape[1]
    for c in range(ncol):
        for i in range(m):
            s = X[i, c]
            for k in range(i):
                s -= Lc[i, k] * X[k, c]
            X[i, c] = s / Lc[i, i]
        for i in range(m - 1, -1, -1):
            s = X[i, c]
            for k in range(i + 1, m):
                s -= Lc[k, i] * X[k, c]
            X[i, c] = s / Lc[i, i]
    return X


@njit(cache=True)
def kalman_update(P: np.ndarray, H: np.ndarray, nu: np.ndarray, R: np.ndarray, gate: float, dx: np.ndarray) -> float:
    """One gated Kalman update (seed eqs. 20-22) in place.

    ``S = H P H' + R``; NIS = ``nu' S^-1 nu``; if NIS <= gate: ``dx = P H' S^-1 nu`` and
    ``P <- P - P H' S^-1 H P`` (symmetrized). Returns the NIS (the caller compares it with the gate to
    know whether the update was applied; ``dx`` is zero when it was not).
    """
    n = P.shape[0]
    m = H.shape[0]
    PHt = P @ H.T
    S = H @ PHt + R
    rhs = np.empty((m, n + 1))
    for i in range(m):
        for j in range(n):
            rhs[i, j] = PHt[j, i]
        rhs[i, n] = nu[i]
    X = _chol_solve(S, rhs)
    nis = 0.0
    for i in range(m):
        nis += nu[i] * X[i, n]
    dx[:] = 0.0
    if not np.isfinite(nis) or nis > gate:
        return nis
    for i in range(n):
        s = 0.0
        for j in range(m):
            s += PHt[i, j] * X[j, n]
        dx[i] = s
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for k in range(m):
                s += PHt[i, k] * X[k, j]
            val = 0.5 * (P[i, j] - s + P[j, i] - s)
            P[i, j] = val
            P[j, i] = val
    return nis


@njit(cache=True)
def _quat_log_conj_mul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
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


@njit(cache=True)
def imu_mocap_update(
    P: np.ndarray, C: np.ndarray, h_pred: np.ndarray, rows_imu: np.ndarray, rows_mp: np.ndarray, mq0: int,
    H_att: np.ndarray, imu: np.ndarray, has_mocap: bool, mocap_pos: np.ndarray, mocap_quat: np.ndarray,
    R_imu: np.ndarray, R_mocap: np.ndarray, gate_imu: float, gate_mocap: float, dx: np.ndarray, stats: np.ndarray,
) -> None:  # fmt: skip
    """The IMU (+ motion capture) update of :class:`quadmj.ekf.EKF`, gated per group, fused in one solve.

    ``stats`` (7,) receives ``[nis, dof, rejected, nis_imu, nis_mocap, imu_rejected, mocap_rejected]`` of the
    step (nis NaN when nothing was accepted; per-group NIS against the prior, NaN when not computed).
    """
    n = P.shape[0]
    H = np.zeros((12, n))
    nu = np.zeros(12)
    Rm = np.zeros((12, 12))
    m = 0
    rejected = 0
    # group 1: gyro + accelerometer
    Hi = np.empty((6, n))
    nui = np.empty(6)
    for i in range(6):
        r = rows_imu[i]
        for j in range(n):
            Hi[i, j] = C[r, j]
        nui[i] = imu[i] - h_pred[r]
    ok_imu = True
    stats[3] = np.nan
    stats[4] = np.nan
    stats[5] = 0
    stats[6] = 0
    if np.isfinite(gate_imu) or has_mocap:
        S = Hi @ P @ Hi.T + R_imu
        X = _chol_solve(S, nui.reshape(6, 1))
        nis_i = 0.0
        for i in range(6):
            nis_i += nui[i] * X[i, 0]
        ok_imu = np.isfinite(nis_i) and nis_i <= gate_imu
        stats[3] = nis_i
    if ok_imu:
        H[0:6] = Hi
        nu[0:6] = nui
        Rm[0:6, 0:6] = R_imu
        m = 6
    else:
        rejected += 1
        stats[5] = 1
    # group 2: motion-capture position and attitude (rotation-vector residual)
    if has_mocap:
        Hm = np.empty((6, n))
        num = np.empty(6)
        for i in range(3):
            r = rows_mp[i]
            for j in range(n):
                Hm[i, j] = C[r, j]
                Hm[3 + i, j] = H_att[i, j]
            num[i] = mocap_pos[i] - h_pred[r]
        att = np.empty(3)
        _quat_log_conj_mul(h_pred[mq0 : mq0 + 4], mocap_quat, att)
        num[3:6] = att
        S = Hm @ P @ Hm.T + R_mocap
        X = _chol_solve(S, num.reshape(6, 1))
        nis_m = 0.0
        for i in range(6):
            nis_m += num[i] * X[i, 0]
        stats[4] = nis_m
        if np.isfinite(nis_m) and nis_m <= gate_mocap:
            H[m : m + 6] = Hm
            nu[m : m + 6] = num
            Rm[m : m + 6, m : m + 6] = R_mocap
            m += 6
        else:
            rejected += 1
            stats[6] = 1
    stats[2] = rejected
    if m == 0:
        dx[:] = 0.0
        stats[0] = np.nan
        stats[1] = 0
        return
    nis = kalman_update(P, H[:m], nu[:m], Rm[:m, :m], np.inf, dx)
    stats[0] = nis
    stats[1] = m


@njit(cache=True)
def cov_predict(P: np.ndarray, A: np.ndarray, Q: np.ndarray) -> None:
    """``P <- A P A' + Q`` in place (seed eq. 18), kept exactly symmetric."""
    AP = A @ P
    n = P.shape[0]
    for i in range(n):
        for j in range(i, n):
            s = Q[i, j]
            for k in range(n):
                s += AP[i, k] * A[j, k]
            P[i, j] = s
            P[j, i] = s


@njit(cache=True)
def lqr_control(
    L: np.ndarray, z: np.ndarray, u_ref: np.ndarray, lo: np.ndarray, hi: np.ndarray, nx: int, dt: float,
    int_clip: float, integral: bool, u: np.ndarray,
) -> None:  # fmt: skip
    """``u = clip(u_ref + L z)``; then the position integral ``xi += dt dp`` (anti-windup clipped), in place."""
    nu, nz = L.shape
    for i in range(nu):
        s = u_ref[i]
        for j in range(nz):
            s += L[i, j] * z[j]
        u[i] = min(max(s, lo[i]), hi[i])
    if integral:
        for i in range(3):
            v = z[nx + i] + dt * z[i]
            z[nx + i] = min(max(v, -int_clip), int_clip)


@njit(cache=True)
def imu_mocap_measure(
    sd: np.ndarray, g0: int, a0: int, p0: int, q0: int, gyro_bias: np.ndarray, accel_bias: np.ndarray,
    n_gyro: np.ndarray, n_acc: np.ndarray, n_pos: np.ndarray, n_quat: np.ndarray, with_mocap: bool,
    imu: np.ndarray, pos: np.ndarray, quat: np.ndarray,
) -> None:  # fmt: skip
    """Noisy IMU (and motion-capture) samples from MuJoCo sensordata.

    ``imu = [gyro + b_g + n_g, accel + b_a + n_a]``; ``pos = framepos + n_p``; ``quat = framequat * n_q``
    (the attitude noise is a body-frame rotation).
    """
    for i in range(3):
        imu[i] = sd[g0 + i] + gyro_bias[i] + n_gyro[i]
        imu[3 + i] = sd[a0 + i] + accel_bias[i] + n_acc[i]
    if with_mocap:
        for i in range(3):
            pos[i] = sd[p0 + i] + n_pos[i]
        aw, ax, ay, az = sd[q0], sd[q0 + 1], sd[q0 + 2], sd[q0 + 3]
        bw, bx, by, bz = n_quat[0], n_quat[1], n_quat[2], n_quat[3]
        quat[0] = aw * bw - ax * bx - ay * by - az * bz
        quat[1] = aw * bx + ax * bw + ay * bz - az * by
        quat[2] = aw * by - ax * bz + ay * bw + az * bx
        quat[3] = aw * bz + ax * by - ay * bx + az * bw


@njit(cache=True)
def rotor_power(thrust: np.ndarray, coef: float) -> float:
    """Total momentum-theory power ``coef * sum max(T_i, 0)^1.5`` [W] (coef = 1 / sqrt(2 rho A))."""
    s = 0.0
    for t in thrust:
        if t > 0:
            s += t * np.sqrt(t)
    return coef * s


@njit(cache=True)
def _skew(a: np.ndarray) -> np.ndarray:
    S = np.zeros((3, 3))
    S[0, 1], S[0, 2], S[1, 0], S[1, 2], S[2, 0], S[2, 1] = -a[2], a[1], a[2], -a[0], -a[1], a[0]
    return S


@njit(cache=True)
def _mm(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """3x3 product by loops (BLAS call overhead dominates at this size)."""
    C = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(3):
                s += A[i, k] * B[k, j]
            C[i, j] = s
    return C


@njit(cache=True)
def drag_force_jacobian(
    q: np.ndarray, v: np.ndarray, w: np.ndarray, D: np.ndarray, C: np.ndarray, Gt: np.ndarray
) -> None:
    """Transpose (nx, 6) of the generalized rotor-drag force's Jacobian that a frozen-``xfrc`` FD misses.

    The compiled twin of :func:`quadmj.linearize.drag_jacobian` with ``frozen_seen=True`` before its
    ``M^-1``: the caller solves with MuJoCo's mass matrix (``mj_solveM``). ``C`` is ``[c]x`` of the CoM.
    """
    R = np.empty((3, 3))
    quat_to_mat(q, R)
    Rt = R.T.copy()
    vb = np.zeros(3)
    for i in range(3):
        vb[i] = R[0, i] * v[0] + R[1, i] * v[1] + R[2, i] * v[2]
    f_b = np.zeros(3)
    tau_b = np.zeros(3)
    for i in range(3):
        for j in range(3):
            f_b[i] += D[i, j] * vb[j] + D[i, 3 + j] * w[j]
            tau_b[i] += D[3 + i, j] * vb[j] + D[3 + i, 3 + j] * w[j]
    Dvf = D[:3, :3].copy()
    Dvt = D[3:, :3].copy()
    Dwf = D[:3, 3:].copy()
    Dwt = D[3:, 3:].copy()
    Svb = _skew(vb)
    Dt = Dvt + _mm(C, Dvf)
    G1 = _mm(R, -_skew(f_b) + _mm(Dvf, Svb))
    G2 = _mm(Dt, Svb) - (_skew(tau_b) + _mm(C, _skew(f_b)))
    G3 = _mm(_mm(R, Dvf), Rt)
    G4 = _mm(Dt, Rt)
    G5 = _mm(R, Dwf)
    G6 = Dwt + _mm(C, Dwf)
    Gt[:] = 0.0
    for i in range(3):
        for j in range(3):
            Gt[3 + j, i] = G1[i, j]
            Gt[3 + j, 3 + i] = G2[i, j]
            Gt[6 + j, i] = G3[i, j]
            Gt[6 + j, 3 + i] = G4[i, j]
            Gt[9 + j, i] = G5[i, j]
            Gt[9 + j, 3 + i] = G6[i, j]
