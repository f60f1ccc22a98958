"""The compiled hot path: numba kernels, the EKF stages on MuJoCo's C API, and the control loop.

A control step of :func:`quadmj.sim.fly` used to be some forty Python-level calls (MuJoCo bindings,
small NumPy operations, compiled kernels), whose interpreter overhead cost more than MuJoCo's own work.
Here each stage is a numba function that calls MuJoCo directly (:mod:`quadmj.mjc`), and
:func:`fly_chunk` runs whole stretches of the flight without returning to Python. Python keeps what is
not per-step arithmetic: building the reference and the gains, fault events that edit the model,
observers, progress, and the run directory.

Three layers, in this order below:

1. math kernels (drag wrench, Kalman update, covariance prediction, LQR law, sensor noise), each the
   compiled twin of a NumPy reference in :mod:`quadmj.ekf`, :mod:`quadmj.plant`, :mod:`quadmj.lqr` or
   :mod:`quadmj.linearize` that the tests hold it to;
2. the estimator's stages (:func:`fd_linearize`, :func:`ekf_update`, :func:`ekf_predict`) — the only
   implementation: :class:`quadmj.ekf.EKF` calls them one at a time, the loop calls them in line;
3. :func:`fly_chunk`, the loop.

All compiled code lives in this one file on purpose: numba's on-disk cache is invalidated by a change
of the function's own source file only, so a kernel in another module could be edited without the loop
that inlined it being recompiled.

Packs (named tuples of arrays and scalars, built once per flight) carry the state between calls:

- :class:`EkfPack` — the estimator's MjData views, estimate, covariance, Jacobians, noise and gates;
- :class:`TruthPack` — the true MjData views, disturbances drawn up front, per-step wind;
- :class:`SensorPack` — noise drawn up front, per-step motion-capture modes (faults);
- :class:`CtrlPack` — reference, gains and the controller's integral state;
- :class:`LogPack` — the log arrays written row by row.

Conventions: quaternions (w, x, y, z); tangent state ``[dp_W, dtheta_B, v_W, omega_B, act]`` of
:mod:`quadmj.plant`.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np
from numba import njit

from quadmj import mjc

__all__ = [
    "quat_to_mat",
    "drag_wrench",
    "kalman_update",
    "imu_mocap_update",
    "cov_predict",
    "cov_predict_aug",
    "lqr_control",
    "imu_mocap_measure",
    "drag_force_jacobian",
    "EkfPack",
    "TruthPack",
    "SensorPack",
    "CtrlPack",
    "LogPack",
    "fd_linearize",
    "linearize_points",
    "ekf_linearize",
    "disturbance_jacobians",
    "ekf_update",
    "ekf_predict",
    "ekf_prior_sensors",
    "fly_chunk",
    "cache_ready",
    "state_add",
    "state_diff",
    "state_diff_rows",
    "SUITE_IMU_MOCAP",
    "SUITE_FULL",
    "CNT_K",
    "CNT_REJ_IMU",
    "CNT_REJ_MOCAP",
    "CNT_GATE_RESETS",
    "CNT_STALE",
    "CNT_REJECTED",
    "DIV_OK",
    "DIV_NONFINITE",
    "DIV_BADQACC",
    "DIV_DISTANCE",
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
    tw = np.empty(6)  # [R'(v - wind); omega]
    for i in range(3):
        tw[i] = R[0, i] * (v[0] - wind[0]) + R[1, i] * (v[1] - wind[1]) + R[2, i] * (v[2] - wind[2])
        tw[3 + i] = omega[i]
    wb = np.zeros(6)  # D tw, by loops (a BLAS matvec call costs more than these 36 products)
    for i in range(6):
        for j in range(6):
            wb[i] += D[i, j] * tw[j]
    for i in range(3):
        out[i] = R[i, 0] * wb[0] + R[i, 1] * wb[1] + R[i, 2] * wb[2]
        out[3 + i] = R[i, 0] * wb[3] + R[i, 1] * wb[4] + R[i, 2] * wb[5]


# The small dense products below keep the innermost loop over contiguous, independent outputs
# (``out[i, :] += a * row``), so LLVM vectorizes them without reassociating sums (no fastmath: results
# stay reproducible), and call no BLAS: at 16 x 16 a dgemm call's overhead exceeds its arithmetic.
@njit(cache=True)
def _symmetrize(M: np.ndarray) -> None:
    """``M <- (M + M') / 2`` in place (square M)."""
    n = M.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (M[i, j] + M[j, i])
            M[i, j] = v
            M[j, i] = v


@njit(cache=True)
def _cholesky(S: np.ndarray, Lc: np.ndarray) -> bool:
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


@njit(cache=True)
def _chol_solve_rows(Lc: np.ndarray, X: np.ndarray) -> None:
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


@njit(cache=True)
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


@njit(cache=True)
def _fused_update(
    P: np.ndarray, Ht: np.ndarray, nu: np.ndarray, S: np.ndarray, PHt: np.ndarray, rows: np.ndarray, dx: np.ndarray
) -> float:
    """Kalman update with the measurement rows ``rows`` of (Ht, nu, S, PHt) (seed eqs. 20-22); returns the NIS.

    ``dx = PHt_a S_a^-1 nu_a`` and ``P <- P - PHt_a S_a^-1 PHt_a'`` (symmetrized), ``_a`` the selected rows.
    ``dx`` is left zero and NaN returned when ``S_a`` is not positive definite.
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
    nis = 0.0
    for i in range(ma):
        nis += nu[rows[i]] * X[i, n]
    for i in range(n):
        s = 0.0
        for l in range(ma):
            s += PHt[i, rows[l]] * X[l, n]
        dx[i] = s
    for i in range(n):
        for l in range(ma):
            a = PHt[i, rows[l]]
            for j in range(n):
                P[i, j] -= a * X[l, j]
    _symmetrize(P)
    return nis


@njit(cache=True)
def _innovation_cov(P: np.ndarray, Ht: np.ndarray, R: np.ndarray, PHt: np.ndarray, S: np.ndarray) -> None:
    """``PHt = P H'`` (n, m) and ``S = H P H' + R`` (m, m) from ``Ht = H'`` (n, m)."""
    n, m = Ht.shape
    PHt[:] = 0.0
    for i in range(n):
        for k in range(n):
            a = P[i, k]
            for j in range(m):
                PHt[i, j] += a * Ht[k, j]
    S[:] = R
    for k in range(n):
        for i in range(m):
            a = Ht[k, i]
            for j in range(m):
                S[i, j] += a * PHt[k, j]
    _symmetrize(S)


@njit(cache=True)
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
    return _fused_update(P, Ht, nu, S, PHt, np.arange(m), dx)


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

    One innovation covariance ``S`` of all the step's rows serves both the per-group gates (its diagonal
    blocks) and the fused update of the accepted groups. ``stats`` (7,) receives ``[nis, dof, rejected,
    nis_imu, nis_mocap, imu_rejected, mocap_rejected]`` of the step (nis NaN when nothing was accepted;
    per-group NIS against the prior, NaN when the group is absent).
    """
    n = P.shape[0]
    m = 12 if has_mocap else 6
    Ht = np.empty((n, m))
    nu = np.empty(m)
    R = np.zeros((m, m))
    for i in range(6):
        r = rows_imu[i]
        for j in range(n):
            Ht[j, i] = C[r, j]
        nu[i] = imu[i] - h_pred[r]
        for j in range(6):
            R[i, j] = R_imu[i, j]
    if has_mocap:
        for i in range(3):
            r = rows_mp[i]
            for j in range(n):
                Ht[j, 6 + i] = C[r, j]
                Ht[j, 9 + i] = H_att[i, j]
            nu[6 + i] = mocap_pos[i] - h_pred[r]
        att = np.empty(3)
        _quat_log_conj_mul(h_pred[mq0 : mq0 + 4], mocap_quat, att)
        nu[9:12] = att
        for i in range(6):
            for j in range(6):
                R[6 + i, 6 + j] = R_mocap[i, j]
    PHt = np.empty((n, m))
    S = np.empty((m, m))
    _innovation_cov(P, Ht, R, PHt, S)
    nis_i = _nis_block(S, nu, 0, 6)
    ok_imu = np.isfinite(nis_i) and nis_i <= gate_imu
    stats[3] = nis_i
    stats[4] = np.nan
    stats[5] = 0 if ok_imu else 1
    stats[6] = 0
    rows = np.empty(m, dtype=np.int64)
    ma = 0
    if ok_imu:
        for i in range(6):
            rows[ma] = i
            ma += 1
    if has_mocap:
        nis_m = _nis_block(S, nu, 6, 6)
        stats[4] = nis_m
        if np.isfinite(nis_m) and nis_m <= gate_mocap:
            for i in range(6):
                rows[ma] = 6 + i
                ma += 1
        else:
            stats[6] = 1
    stats[2] = stats[5] + stats[6]
    if ma == 0:
        dx[:] = 0.0
        stats[0] = np.nan
        stats[1] = 0
        return
    stats[0] = _fused_update(P, Ht, nu, S, PHt, rows[:ma], dx)
    stats[1] = ma


@njit(cache=True)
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
    WP = np.zeros((nx, n))
    for i in range(nx):
        for k in range(n):
            a = A[i, k]
            if a != 0.0:
                for j in range(n):
                    WP[i, j] += a * P[k, j]
    Wt = A[:nx].T.copy()  # (n, nx)
    Pn = np.empty((n, n))
    for i in range(nx):
        for j in range(nx):
            Pn[i, j] = Q[i, j]
        for k in range(n):
            a = WP[i, k]
            for j in range(nx):
                Pn[i, j] += a * Wt[k, j]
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


@njit(cache=True)
def cov_predict(P: np.ndarray, A: np.ndarray, Q: np.ndarray) -> None:
    """``P <- A P A' + Q`` in place (seed eq. 18), kept exactly symmetric."""
    n = P.shape[0]
    AP = np.zeros((n, n))
    for i in range(n):
        for k in range(n):
            a = A[i, k]
            for j in range(n):
                AP[i, j] += a * P[k, j]
    At = A.T.copy()
    P[:] = Q
    for i in range(n):
        for k in range(n):
            a = AP[i, k]
            for j in range(n):
                P[i, j] += a * At[k, j]
    _symmetrize(P)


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
def drag_force_jacobian(
    q: np.ndarray, v: np.ndarray, w: np.ndarray, D: np.ndarray, C: np.ndarray, Gt: np.ndarray
) -> None:
    """Transpose (nx, 6) of the generalized rotor-drag force's Jacobian that a frozen-``xfrc`` FD misses.

    The compiled twin of :func:`quadmj.linearize.drag_jacobian` with ``frozen_seen=True`` before its
    ``M^-1``: the caller solves with MuJoCo's mass matrix (``mj_solveM``). ``C`` is ``[c]x`` of the CoM.
    """
    T = np.empty((7, 3, 3))  # one scratch allocation: R, [vb]x, [f_b]x, [tau_b]x, Dt, R Dvf, Dvf [vb]x - [f_b]x
    R, Svb, Sf, St, Dt, RD, M = T[0], T[1], T[2], T[3], T[4], T[5], T[6]
    quat_to_mat(q, R)
    vb0 = R[0, 0] * v[0] + R[1, 0] * v[1] + R[2, 0] * v[2]  # v_B = R' v
    vb1 = R[0, 1] * v[0] + R[1, 1] * v[1] + R[2, 1] * v[2]
    vb2 = R[0, 2] * v[0] + R[1, 2] * v[1] + R[2, 2] * v[2]
    _skew_into(vb0, vb1, vb2, Svb)
    fb = np.empty(6)  # [f_b; tau_b] = D [v_B; omega]
    for i in range(6):
        fb[i] = D[i, 0] * vb0 + D[i, 1] * vb1 + D[i, 2] * vb2 + D[i, 3] * w[0] + D[i, 4] * w[1] + D[i, 5] * w[2]
    _skew_into(fb[0], fb[1], fb[2], Sf)
    _skew_into(fb[3], fb[4], fb[5], St)
    for i in range(3):
        for j in range(3):
            dt = D[3 + i, j]  # Dt = Dvt + [c]x Dvf
            rd = 0.0
            m = -Sf[i, j]
            for k in range(3):
                dt += C[i, k] * D[k, j]
                rd += R[i, k] * D[k, j]
                m += D[i, k] * Svb[k, j]
            Dt[i, j] = dt
            RD[i, j] = rd
            M[i, j] = m
    Gt[:] = 0.0
    for i in range(3):
        for j in range(3):
            g1 = 0.0  # R (-[f_b]x + Dvf [v_B]x)
            g2 = -St[i, j]  # Dt [v_B]x - ([tau_b]x + [c]x [f_b]x)
            g3 = 0.0  # R Dvf R'
            g4 = 0.0  # Dt R'
            g5 = 0.0  # R Dwf
            g6 = D[3 + i, 3 + j]  # Dwt + [c]x Dwf
            for k in range(3):
                g1 += R[i, k] * M[k, j]
                g2 += Dt[i, k] * Svb[k, j] - C[i, k] * Sf[k, j]
                g3 += RD[i, k] * R[j, k]
                g4 += Dt[i, k] * R[j, k]
                g5 += R[i, k] * D[k, 3 + j]
                g6 += C[i, k] * D[k, 3 + j]
            Gt[3 + j, i] = g1
            Gt[3 + j, 3 + i] = g2
            Gt[6 + j, i] = g3
            Gt[6 + j, 3 + i] = g4
            Gt[9 + j, i] = g5
            Gt[9 + j, 3 + i] = g6


@njit(cache=True)
def _skew_into(a0: float, a1: float, a2: float, S: np.ndarray) -> None:
    """``S = [a]x`` (3, 3) in place."""
    S[0, 0], S[0, 1], S[0, 2] = 0.0, -a2, a1
    S[1, 0], S[1, 1], S[1, 2] = a2, 0.0, -a0
    S[2, 0], S[2, 1], S[2, 2] = -a1, a0, 0.0


SUITE_IMU_MOCAP = 0
SUITE_FULL = 1

# EkfPack.cnt entries
CNT_K, CNT_REJ_IMU, CNT_REJ_MOCAP, CNT_GATE_RESETS, CNT_STALE, CNT_REJECTED = range(6)

# fly_chunk exit codes
DIV_OK, DIV_NONFINITE, DIV_BADQACC, DIV_DISTANCE = range(4)

# Motion-capture modes (values of quadmj.faults.MocapMode)
_MOCAP_OK, _MOCAP_DROPOUT, _MOCAP_STUCK, _MOCAP_GLITCH = range(4)

_WARN_BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)


class EkfPack(NamedTuple):
    """Everything the compiled EKF stages read and write (see :class:`quadmj.ekf.EKF`).

    Integer parameters ``ip``: ``[nq, nv, na, qpos_adr, dof_adr, mocap_quat_adr, jacobian_every, nsub,
    timeout_imu, timeout_mocap, with_drag, need_C, suite, has_drag, centered, n_wrench, accel_adr,
    accel_site, body, n_imu_bias]``; float parameters ``fp``: ``[eps, timestep, gate_imu, gate_mocap,
    gate_full]``.

    The error state is the vehicle's tangent state (``nx``) followed by the parameter states ``dist``:
    ``n_wrench`` (0 or 6) external force at the CoM [N, world] and torque [N m, body], then ``n_imu_bias``
    (0 or 6) gyro [rad/s] and accelerometer [m/s^2] biases in their sensor frames; constants or random walks.
    ``P``, ``A``, ``Q``, ``C`` (sensor Jacobian, ``nsensordata x (nx + n_par)``), ``H_att`` and ``H_full``
    have that width; ``A_fd`` and ``C_fd`` are the vehicle part from ``mjd_transitionFD``.
    """

    mptr: int
    dptr: int
    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray
    ctrl: np.ndarray
    sensordata: np.ndarray
    xfrc: np.ndarray
    x: np.ndarray
    P: np.ndarray
    A: np.ndarray
    A_fd: np.ndarray
    C: np.ndarray
    C_fd: np.ndarray
    dist: np.ndarray
    Jd: np.ndarray
    Xd: np.ndarray
    site_xpos: np.ndarray
    site_xmat: np.ndarray
    body_xpos: np.ndarray
    body_xmat: np.ndarray
    h_pred: np.ndarray
    Q: np.ndarray
    dx: np.ndarray
    stats: np.ndarray
    Gt: np.ndarray
    X: np.ndarray
    Ccom: np.ndarray
    D: np.ndarray
    zero3: np.ndarray
    R_imu: np.ndarray
    R_mocap: np.ndarray
    H_att: np.ndarray
    rows_imu: np.ndarray
    rows_mp: np.ndarray
    last_mp: np.ndarray
    last_mq: np.ndarray
    R_full: np.ndarray
    H_full: np.ndarray
    nu_full: np.ndarray
    cnt: np.ndarray
    ip: np.ndarray
    fp: np.ndarray


class TruthPack(NamedTuple):
    """The true vehicle: MjData views, drag map, command limits, disturbances and wind per step."""

    mptr: int
    dptr: int
    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray
    ctrl: np.ndarray
    sensordata: np.ndarray
    xfrc: np.ndarray
    warning: np.ndarray
    opt_wind: np.ndarray
    D: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    w_noise: np.ndarray
    u_noise: np.ndarray
    winds: np.ndarray
    ip: np.ndarray  # [nq, nv, na, qpos_adr, dof_adr, nsub, has_drag, has_wind, implicit]


class SensorPack(NamedTuple):
    """Noise drawn up front and the per-step motion-capture mode of the faults."""

    n_gyro: np.ndarray
    n_acc: np.ndarray
    n_mp: np.ndarray
    n_mq: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    n_full: np.ndarray
    modes: np.ndarray
    glitch: np.ndarray
    stuck_pos: np.ndarray
    stuck_quat: np.ndarray
    imu: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray
    full: np.ndarray
    ip: np.ndarray  # [suite, mocap_every, gyro_adr, accel_adr, mocap_pos_adr, mocap_quat_adr]


class CtrlPack(NamedTuple):
    """TVLQR along the reference, ``u = clip(u_ref + L [x_hat (-) x_ref; xi])`` (see ``TrackingController``)."""

    ref_state: np.ndarray
    u_ref: np.ndarray
    L: np.ndarray
    z: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    u: np.ndarray
    dt: float
    int_clip: float
    integral: bool


class LogPack(NamedTuple):
    """Per-step log rows (schema in :mod:`quadmj.telemetry`)."""

    state: np.ndarray
    est: np.ndarray
    P_hist: np.ndarray
    ctrl: np.ndarray
    meas: np.ndarray
    nis: np.ndarray
    nis_dof: np.ndarray
    rejected: np.ndarray
    dist: np.ndarray
    P_dist: np.ndarray


# ---------------------------------------------------------------------- state algebra
@njit(cache=True)
def state_add(mptr: int, s: np.ndarray, dx: np.ndarray, nq: int, nv: int) -> None:
    """``s <- s (+) dx`` in place (``mj_integratePos`` on qpos, plain sum on qvel and act)."""
    mjc.mj_integratePos(mptr, s.ctypes.data, dx.ctypes.data, 1.0)
    for i in range(s.shape[0] - nq):
        s[nq + i] += dx[nv + i]


@njit(cache=True)
def state_diff(mptr: int, s_a: np.ndarray, s_b: np.ndarray, nq: int, nv: int, out: np.ndarray) -> None:
    """``out = s_a (-) s_b`` (``mj_differentiatePos`` on qpos): the ``dx`` with ``s_b (+) dx == s_a``."""
    mjc.mj_differentiatePos(mptr, out.ctypes.data, 1.0, s_b.ctypes.data, s_a.ctypes.data)
    for i in range(s_a.shape[0] - nq):
        out[nv + i] = s_a[nq + i] - s_b[nq + i]


@njit(cache=True)
def state_diff_rows(mptr: int, S_a: np.ndarray, S_b: np.ndarray, nq: int, nv: int, out: np.ndarray) -> None:
    """Row-wise :func:`state_diff`: ``out[i] = S_a[i] (-) S_b[i]`` (the NEES errors of a whole flight)."""
    for i in range(S_a.shape[0]):
        state_diff(mptr, S_a[i], S_b[i], nq, nv, out[i])


@njit(cache=True)
def _set_state(qpos: np.ndarray, qvel: np.ndarray, act: np.ndarray, s: np.ndarray) -> None:
    nq, nv = qpos.shape[0], qvel.shape[0]
    for i in range(nq):
        qpos[i] = s[i]
    for i in range(nv):
        qvel[i] = s[nq + i]
    for i in range(act.shape[0]):
        act[i] = s[nq + nv + i]


@njit(cache=True)
def _get_state(qpos: np.ndarray, qvel: np.ndarray, act: np.ndarray, s: np.ndarray) -> None:
    nq, nv = qpos.shape[0], qvel.shape[0]
    for i in range(nq):
        s[i] = qpos[i]
    for i in range(nv):
        s[nq + i] = qvel[i]
    for i in range(act.shape[0]):
        s[nq + nv + i] = act[i]


@njit(cache=True)
def _apply_drag(
    qpos: np.ndarray, qvel: np.ndarray, qa: int, va: int, wind: np.ndarray, D: np.ndarray, has_drag: bool,
    xfrc: np.ndarray,
) -> None:  # fmt: skip
    """:meth:`quadmj.plant.Plant.apply_drag`: the rotor-drag wrench of this state into the body's xfrc row."""
    if has_drag:
        drag_wrench(qpos[qa + 3 : qa + 7], qvel[va : va + 3], qvel[va + 3 : va + 6], wind, D, xfrc)
    else:
        xfrc[:] = 0.0


# ---------------------------------------------------------------------- linearization
@njit(cache=True)
def fd_linearize(
    mptr: int, dptr: int, eps: float, centered: bool, A: np.ndarray, B: np.ndarray, C: np.ndarray,
    with_B: bool, with_C: bool, with_drag: bool, qpos: np.ndarray, qvel: np.ndarray, qa: int, va: int,
    D: np.ndarray, Ccom: np.ndarray, Gt: np.ndarray, X: np.ndarray, h: float,
) -> None:  # fmt: skip
    """``mjd_transitionFD`` at the data's state and ctrl, plus the rotor-drag term it cannot see.

    ``mjd_transitionFD`` holds ``xfrc_applied`` fixed, so the drag's dependence on the state is added
    analytically (:func:`quadmj.kernels.drag_force_jacobian`, solved with MuJoCo's mass matrix).
    Semi-implicit Euler: ``v+ = v + h a``, ``q+ = q (+) h v+``, so the drag acceleration enters the
    velocity rows with ``h`` and the position rows with ``h^2``. (:func:`quadmj.linearize.drag_jacobian`
    is the NumPy specification.)
    """
    bp = B.ctypes.data if with_B else 0
    cp = C.ctypes.data if with_C else 0
    mjc.mjd_transitionFD(mptr, dptr, eps, np.uint8(1 if centered else 0), A.ctypes.data, bp, cp, 0)
    if not with_drag:
        return
    drag_force_jacobian(qpos[qa + 3 : qa + 7], qvel[va : va + 3], qvel[va + 3 : va + 6], D, Ccom, Gt)
    nx = Gt.shape[0]
    nv = Gt.shape[1]
    mjc.mj_solveM(mptr, dptr, X.ctypes.data, Gt.ctypes.data, nx)
    hh = h * h
    for i in range(nv):
        for j in range(nx):
            A[nv + i, j] += h * X[j, i]
            A[i, j] += hh * X[j, i]


@njit(cache=True, nogil=True)  # releases the GIL: viewer threads run meanwhile
def linearize_points(
    mptr: int, dptr: int, qpos: np.ndarray, qvel: np.ndarray, act: np.ndarray, ctrl: np.ndarray, xfrc: np.ndarray,
    states: np.ndarray, us: np.ndarray, k0: int, k1: int, eps: float, centered: bool, with_drag: bool,
    has_drag: bool, qa: int, va: int, D: np.ndarray, Ccom: np.ndarray, Gt: np.ndarray, X: np.ndarray, h: float,
    nsub: int, A1: np.ndarray, B1: np.ndarray, C1: np.ndarray, A: np.ndarray, B: np.ndarray,
) -> None:  # fmt: skip
    """Discrete ``(A_k, B_k)`` of one control step at reference points ``k0 .. k1-1`` (the gain schedule's).

    At each point: the state and feed-forward into the data, a forward pass, the rotor drag of that state
    into ``xfrc_applied``, then :func:`fd_linearize`. With ``nsub`` physics steps per control step the input
    is held: ``A = A1^nsub``, ``B = sum_i A1^i B1``.
    """
    zero3 = np.zeros(3)
    nx = A1.shape[0]
    for k in range(k0, k1):
        _set_state(qpos, qvel, act, states[k])
        ctrl[:] = us[k]
        mjc.mj_forward(mptr, dptr)
        _apply_drag(qpos, qvel, qa, va, zero3, D, has_drag, xfrc)
        fd_linearize(
            mptr, dptr, eps, centered, A1, B1, C1, True, False, with_drag, qpos, qvel, qa, va, D, Ccom, Gt, X, h
        )
        if nsub == 1:
            A[k] = A1
            B[k] = B1
        else:
            Ai = np.eye(nx)
            acc = np.zeros_like(B1)
            for _ in range(nsub):
                acc += Ai @ B1
                Ai = Ai @ A1
            A[k] = Ai
            B[k] = acc


@njit(cache=True)
def disturbance_jacobians(e: EkfPack) -> None:
    """The disturbance columns of ``A`` (one physics step) and of the sensor Jacobian, at the data's state.

    The disturbance ``d = [f_W; tau_B]`` is a wrench at the CoM (``c`` in the body frame). On the free
    joint's generalized forces it acts as ``qfrc = [f_W; [c]x R' f_W + tau_B]``, so ``qacc_d = M^-1 Jd d``
    (MuJoCo's mass matrix, ``mj_solveM``). Semi-implicit Euler: velocity rows ``h qacc_d``, position and
    rotation rows ``h^2 qacc_d``. The accelerometer (site ``s``, offset ``r_W`` from the body origin) reads
    ``R_S' (qacc_lin - [r_W]x R qacc_ang + ...)``; gyro and motion capture do not see ``d`` directly.
    Written into ``A_fd``-sized scratch: ``Xd`` (6, 6) = ``M^-1 Jd`` and ``C[:, nx:]``.
    """
    ip = e.ip
    nx = e.A_fd.shape[0]
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = e.body_xmat[3 * i + j]
    c = e.Ccom  # [c]x
    Jt = e.Jd  # transposed: (6 disturbance inputs, 6 dofs), the layout mj_solveM takes
    Jt[:] = 0.0
    for i in range(3):
        Jt[i, i] = 1.0  # f_W -> linear dofs
        Jt[3 + i, 3 + i] = 1.0  # tau_B -> angular dofs
    for a in range(3):  # f_W component a -> angular dofs: ([c]x R')[:, a]
        for i in range(3):
            s = 0.0
            for k in range(3):
                s += c[i, k] * R[a, k]
            Jt[a, 3 + i] = s
    mjc.mj_solveM(e.mptr, e.dptr, e.Xd.ctypes.data, Jt.ctypes.data, 6)  # row j: qacc per unit input j
    C = e.C
    C[:, nx : nx + 6] = 0.0
    a0 = ip[16]
    if a0 >= 0:
        Rs = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                Rs[i, j] = e.site_xmat[3 * i + j]
        r = e.site_xpos - e.body_xpos
        for j in range(6):
            x = e.Xd[j]
            w = np.empty(3)  # R qacc_ang
            for i in range(3):
                w[i] = R[i, 0] * x[3] + R[i, 1] * x[4] + R[i, 2] * x[5]
            a_site = np.empty(3)  # qacc_lin - r x (R qacc_ang)... = qacc_lin + (R qacc_ang) x r
            a_site[0] = x[0] + w[1] * r[2] - w[2] * r[1]
            a_site[1] = x[1] + w[2] * r[0] - w[0] * r[2]
            a_site[2] = x[2] + w[0] * r[1] - w[1] * r[0]
            for i in range(3):
                C[a0 + i, nx + j] = Rs[0, i] * a_site[0] + Rs[1, i] * a_site[1] + Rs[2, i] * a_site[2]


@njit(cache=True)
def ekf_linearize(e: EkfPack) -> None:
    """Refresh ``A`` (and the sensor Jacobian ``C``) at the prior held in the estimator's MjData.

    Every ``jacobian_every`` updates. ``A`` of one control step (``nsub`` physics steps, the disturbance
    held) is ``[[A1^nsub, sum_i A1^i G1], [0, I]]`` with ``A1`` from :func:`fd_linearize` and ``G1`` the
    disturbance's effect (:func:`disturbance_jacobians`).
    """
    ip = e.ip
    k = e.cnt[CNT_K]
    if k % ip[6] == 0:
        nd = ip[15]
        nx = e.A_fd.shape[0]
        if nd > 0:
            disturbance_jacobians(e)  # before the FD call: it leaves the derived fields perturbed
        fd_linearize(
            e.mptr, e.dptr, e.fp[0], ip[14] != 0, e.A_fd, e.A_fd, e.C_fd, False, ip[11] != 0, ip[10] != 0, e.qpos,
            e.qvel, ip[3], ip[4], e.D, e.Ccom, e.Gt, e.X, e.fp[1],
        )  # fmt: skip
        if ip[11] != 0:
            e.C[:, :nx] = e.C_fd
        nsub = ip[7]
        A = e.A
        if nsub == 1:
            A[:nx, :nx] = e.A_fd
        else:
            M = e.A_fd.copy()
            for _ in range(nsub - 1):
                M = M @ e.A_fd
            A[:nx, :nx] = M
        if nd > 0:
            # G1: one physics step's response to the wrench; held over nsub steps: sum_i A1^i G1.
            h = e.fp[1]
            nv = ip[1]
            G = A[:nx, nx : nx + nd]
            G[:] = 0.0
            for j in range(nd):
                for i in range(nv):
                    G[nv + i, j] = h * e.Xd[j, i]
                    G[i, j] = h * h * e.Xd[j, i]
            if nsub > 1:
                G1 = G.copy()
                Mi = np.eye(nx)
                acc = np.zeros((nx, nd))
                for _ in range(nsub):
                    acc += Mi @ G1
                    Mi = Mi @ e.A_fd
                G[:] = acc
            for i in range(nd):
                A[nx + i, nx + i] = 1.0
    e.cnt[CNT_K] = k + 1


# ---------------------------------------------------------------------- EKF update / prediction
@njit(cache=True)
def _reopen(e: EkfPack, nis: float, dof: int) -> None:
    """Gate timeout: inflate P so that a locked-out group's NIS drops to its degrees of freedom."""
    if np.isfinite(nis) and nis > dof:
        f = nis / dof
        for i in range(e.P.shape[0]):
            for j in range(e.P.shape[1]):
                e.P[i, j] *= f
    e.cnt[CNT_GATE_RESETS] += 1


@njit(cache=True)
def ekf_update(
    e: EkfPack, has_imu: bool, imu: np.ndarray, has_mocap: bool, mocap_pos: np.ndarray, mocap_quat: np.ndarray,
    has_full: bool, full: np.ndarray, out: np.ndarray,
) -> None:  # fmt: skip
    """Correct the prior with this step's measurements (seed eqs. 20-22, gated); ``out = [nis, dof, rejected]``.

    Linearizes at the prior first. IMU + motion capture: a motion-capture sample identical to the bit to
    the previous one is stale (a frozen tracker; real samples carry noise) and refused; each group has an
    NIS gate and a gate timeout (PX4 EKF2-style recovery, see :class:`quadmj.ekf.EKF`). Full state: one
    gated update with ``H = I``.
    """
    ekf_linearize(e)
    ip = e.ip
    nq, nv = ip[0], ip[1]
    cnt = e.cnt
    if ip[12] == SUITE_IMU_MOCAP:
        if not has_imu:
            out[0], out[1], out[2] = np.nan, 0.0, 0.0
            return
        stale = 0
        if has_mocap:
            same = True
            for i in range(3):
                if mocap_pos[i] != e.last_mp[i]:
                    same = False
            for i in range(4):
                if mocap_quat[i] != e.last_mq[i]:
                    same = False
            if same:
                has_mocap = False
                stale = 1
            else:
                e.last_mp[:] = mocap_pos
                e.last_mq[:] = mocap_quat
        st = e.stats
        imu_mocap_update(
            e.P, e.C, e.h_pred, e.rows_imu, e.rows_mp, ip[5], e.H_att, imu, has_mocap, mocap_pos, mocap_quat,
            e.R_imu, e.R_mocap, e.fp[2], e.fp[3], e.dx, st,
        )  # fmt: skip
        cnt[CNT_STALE] += stale
        rejected = int(st[2]) + stale
        cnt[CNT_REJECTED] += rejected
        if st[1] > 0:
            _add_estimate(e, nq, nv)
        cnt[CNT_REJ_IMU] = cnt[CNT_REJ_IMU] + 1 if st[5] != 0 else 0
        if has_mocap:
            cnt[CNT_REJ_MOCAP] = cnt[CNT_REJ_MOCAP] + 1 if st[6] != 0 else 0
        if ip[8] > 0 and cnt[CNT_REJ_IMU] >= ip[8]:
            _reopen(e, st[3], 6)
            cnt[CNT_REJ_IMU] = 0
        if ip[9] > 0 and cnt[CNT_REJ_MOCAP] >= ip[9]:
            _reopen(e, st[4], 6)
            cnt[CNT_REJ_MOCAP] = 0
        out[0], out[1], out[2] = st[0], st[1], rejected
        return
    if not has_full:
        out[0], out[1], out[2] = np.nan, 0.0, 0.0
        return
    nu = e.nu_full
    state_diff(e.mptr, full, e.x, nq, nv, nu)
    gate = e.fp[4]
    nis = kalman_update(e.P, e.H_full, nu, e.R_full, gate, e.dx)
    if not np.isfinite(nis) or nis > gate:
        cnt[CNT_REJECTED] += 1
        out[0], out[1], out[2] = np.nan, 0.0, 1.0
        return
    _add_estimate(e, nq, nv)
    out[0], out[1], out[2] = nis, float(nu.shape[0]), 0.0


@njit(cache=True)
def _add_estimate(e: EkfPack, nq: int, nv: int) -> None:
    """Apply the correction ``dx``: the vehicle state on its manifold, the disturbance by addition."""
    state_add(e.mptr, e.x, e.dx, nq, nv)
    nx = e.A_fd.shape[0]
    for i in range(e.dist.shape[0]):
        e.dist[i] += e.dx[nx + i]


@njit(cache=True)
def ekf_prior_sensors(e: EkfPack) -> None:
    """Forward pass at the prior and its predicted sensor outputs ``h_pred`` (before any FD call).

    With IMU bias states the predicted gyro and accelerometer readings include the estimated biases.
    """
    mjc.mj_forward(e.mptr, e.dptr)
    e.h_pred[:] = e.sensordata
    if e.ip[19] > 0:
        nd = e.ip[15]
        for i in range(6):
            e.h_pred[e.rows_imu[i]] += e.dist[nd + i]


@njit(cache=True)
def ekf_predict(e: EkfPack, u: np.ndarray) -> None:
    """Seed eqs. 17-18: the estimate through ``mj_step``, the covariance through the last Jacobian.

    The mean is stepped from the estimate with the command ``u`` [N] and the model's rotor drag;
    ``P <- A P A' + Q``; then the prior's sensor outputs are computed.
    """
    ip = e.ip
    _set_state(e.qpos, e.qvel, e.act, e.x)
    e.ctrl[:] = u
    nd = ip[15]
    for _ in range(ip[7]):
        _apply_drag(e.qpos, e.qvel, ip[3], ip[4], e.zero3, e.D, ip[13] != 0, e.xfrc)
        if nd > 0:
            # the estimated disturbance: world force at the CoM, body torque turned to the world frame
            q = e.qpos[ip[3] + 3 : ip[3] + 7]
            R = np.empty((3, 3))
            quat_to_mat(q, R)
            for i in range(3):
                e.xfrc[i] += e.dist[i]
                e.xfrc[3 + i] += R[i, 0] * e.dist[3] + R[i, 1] * e.dist[4] + R[i, 2] * e.dist[5]
        mjc.mj_step(e.mptr, e.dptr)
    _get_state(e.qpos, e.qvel, e.act, e.x)
    cov_predict_aug(e.P, e.A, e.Q, e.A_fd.shape[0])
    ekf_prior_sensors(e)


# ---------------------------------------------------------------------- the loop
@njit(cache=True, nogil=True)  # releases the GIL: viewer threads run meanwhile
def fly_chunk(
    k0: int, k1: int, tr: TruthPack, e: EkfPack, sn: SensorPack, ct: CtrlPack, lg: LogPack, diverge: float,
    check_every: int,
) -> tuple[int, int, float]:  # fmt: skip
    """Fly control steps ``k0 .. k1-1`` (see :mod:`quadmj.sim` for the order of a step).

    Returns ``(k_done, code, value)``: the number of the step after the last one completed, a divergence
    code (``DIV_*``; checked every ``check_every`` steps) and, for ``DIV_DISTANCE``, the distance [m].
    """
    tip = tr.ip
    nq, nv = tip[0], tip[1]
    qa, va = tip[3], tip[4]
    nsub = tip[5]
    t_drag = tip[6] != 0
    has_wind = tip[7] != 0
    implicit = tip[8] != 0
    sip = sn.ip
    suite = sip[0]
    every = sip[1]
    nu_ = tr.ctrl.shape[0]
    nx = e.A_fd.shape[0]
    nx_v = nx
    nref = ct.ref_state.shape[0]
    upd = np.empty(3)
    dxc = ct.z[:nx]
    wind = np.zeros(3)
    for k in range(k0, k1):
        # 1. truth forces at x_k (drag + disturbance), forward pass, sensors
        if has_wind:
            wind[:] = tr.winds[k]
            tr.opt_wind[:] = wind
        _apply_drag(tr.qpos, tr.qvel, qa, va, wind, tr.D, t_drag, tr.xfrc)
        for i in range(6):
            tr.xfrc[i] += tr.w_noise[k, i]
        mjc.mj_forward(tr.mptr, tr.dptr)
        has_mocap = False
        if suite == SUITE_IMU_MOCAP:
            mode = sn.modes[k]
            has_mocap = mode != _MOCAP_DROPOUT and k % every == 0
            imu_mocap_measure(
                tr.sensordata, sip[2], sip[3], sip[4], sip[5], sn.gyro_bias, sn.accel_bias, sn.n_gyro[k], sn.n_acc[k],
                sn.n_mp[k], sn.n_mq[k], has_mocap, sn.imu, sn.mocap_pos, sn.mocap_quat,
            )  # fmt: skip
            if has_mocap:
                if mode == _MOCAP_STUCK and np.isnan(sn.stuck_pos[0]):
                    has_mocap = False  # stuck before any sample: the tracker delivers nothing
                elif mode == _MOCAP_STUCK:
                    sn.mocap_pos[:] = sn.stuck_pos
                    sn.mocap_quat[:] = sn.stuck_quat
                else:
                    if mode == _MOCAP_GLITCH:
                        for i in range(3):
                            sn.mocap_pos[i] += sn.glitch[i]
                    sn.stuck_pos[:] = sn.mocap_pos
                    sn.stuck_quat[:] = sn.mocap_quat
        else:
            _get_state(tr.qpos, tr.qvel, tr.act, sn.full)
            state_add(tr.mptr, sn.full, sn.n_full[k], nq, nv)
        # 2. estimator update (measurements only)
        ekf_update(
            e, suite == SUITE_IMU_MOCAP, sn.imu, has_mocap, sn.mocap_pos, sn.mocap_quat, suite == SUITE_FULL,
            sn.full, upd,
        )  # fmt: skip
        # 3. control from the estimate
        kr = min(k, nref - 1)
        state_diff(e.mptr, e.x, ct.ref_state[kr], nq, nv, dxc)
        lqr_control(ct.L[kr], ct.z, ct.u_ref[kr], ct.lo, ct.hi, nx, ct.dt, ct.int_clip, ct.integral, ct.u)
        # 4. truth advances with noisy commands; the estimator predicts with what was sent
        for i in range(nu_):
            tr.ctrl[i] = min(max(ct.u[i] + tr.u_noise[k, i], tr.lo[i]), tr.hi[i])
        mjc.mj_forwardSkip(tr.mptr, tr.dptr, mjc.STAGE_VEL, 1)
        _get_state(tr.qpos, tr.qvel, tr.act, lg.state[k])
        if implicit:
            mjc.mj_implicit(tr.mptr, tr.dptr)
        else:
            mjc.mj_Euler(tr.mptr, tr.dptr)
        for _ in range(nsub - 1):
            _apply_drag(tr.qpos, tr.qvel, qa, va, wind, tr.D, t_drag, tr.xfrc)
            for i in range(6):
                tr.xfrc[i] += tr.w_noise[k, i]
            mjc.mj_step(tr.mptr, tr.dptr)
        lg.est[k] = e.x
        lg.P_hist[k] = e.P[:nx_v, :nx_v]
        lg.dist[k] = e.dist
        for i in range(e.dist.shape[0]):
            lg.P_dist[k, i] = e.P[nx_v + i, nx_v + i]
        lg.ctrl[k] = ct.u
        row = lg.meas[k]
        if suite == SUITE_IMU_MOCAP:
            row[:6] = sn.imu
            if has_mocap:
                row[6:9] = sn.mocap_pos
                row[9:13] = sn.mocap_quat
            else:
                row[6:13] = np.nan
        else:
            row[:] = sn.full
        lg.nis[k] = upd[0]
        lg.nis_dof[k] = upd[1]
        lg.rejected[k] = upd[2]
        ekf_predict(e, ct.u)
        if k % check_every == 0:
            for i in range(nq):
                if not np.isfinite(tr.qpos[i]):
                    return k + 1, DIV_NONFINITE, 0.0
            for i in range(nv):
                if not np.isfinite(tr.qvel[i]):
                    return k + 1, DIV_NONFINITE, 0.0
            if tr.warning[_WARN_BADQACC] > 0:
                return k + 1, DIV_BADQACC, 0.0
            s = 0.0
            for i in range(3):
                dd = lg.state[k, qa + i] - ct.ref_state[min(k, nref - 1), qa + i]
                s += dd * dd
            dist = np.sqrt(s)
            if dist > diverge:
                return k + 1, DIV_DISTANCE, dist
    return k1, DIV_OK, 0.0


def cache_ready() -> bool:
    """Whether the flight loop's machine code is in numba's on-disk cache for this source.

    When it is not (a fresh install, or after this file changed), the first flight of a process compiles the
    loop and the estimator's stages first — about a minute on a 2-core machine; later flights load it in
    milliseconds. Reads numba's cache index (a private API: any failure answers True, i.e. "say nothing").
    """
    try:
        return bool(fly_chunk._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - a courtesy check, never an error
        return True
